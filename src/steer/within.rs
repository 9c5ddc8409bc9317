//! Scoring one job within its compute budget: successive halving over the horizon
//! ([`super::budget`]), on whichever rollout the scorer runs.

use super::budget;
use super::{Scorer, weights};
use crate::api::{ScoreJob, ScoreOutput, Work, WorkFraction};
use crate::error::{Error, Result};
use crate::model::inference;

impl Scorer {
    /// Scores `job` within `budget`: every plan is imagined over the first segment of the
    /// horizon, the better half by its weighted value so far goes on, and so on; the chosen
    /// plan is the best of those that reached the full horizon (their scores are exact). A
    /// dropped plan's score is its weighted value over the steps it was imagined for. The priors
    /// (the action and consensus priors, a constant per plan) are subtracted at every
    /// comparison and from every score.
    pub(super) fn score_within(
        &self,
        job: &ScoreJob<'_>,
        budget: WorkFraction,
        with_step_values: bool,
    ) -> Result<ScoreOutput> {
        let plans = job.plans();
        let (b, h) = (plans.count, plans.horizon);
        let schedule = budget::schedule(b, h, budget.get());
        let w = weights::plan_weights(h, self.bundle.config.plan_discount);
        let groups = self.bundle.config.model.stoch_groups as usize;
        let mut sums = vec![0f64; b];
        let mut imagined = vec![0usize; b];
        // Plan-steps the rollouts answered for: the work done, counted rather than planned.
        let mut rolled = 0usize;
        let mut step_values = with_step_values.then(|| vec![f32::NAN; b * h]);
        // Each plan's priors (`consensus::Priors::penalty`), 0 when they are off.
        let mut prior = vec![0f64; b];
        let mut distance = None;
        let prefix_weight = |steps: usize| w[..steps].iter().map(|&x| f64::from(x)).sum::<f64>();
        inference(|| -> Result<()> {
            let prepared = self.prepare(std::slice::from_ref(job))?;
            let priors = self.priors(std::slice::from_ref(job), &prepared.actions)?;
            for (p, &penalty) in prior.iter_mut().zip(&priors.penalty) {
                *p = f64::from(penalty);
            }
            distance = priors.distance;
            let mut frontier = prepared.start;
            // `alive[r]`: the plan whose state is row r of the frontier.
            let mut alive: Vec<usize> = (0..b).collect();
            let mut offset = 0;
            for (i, segment) in schedule.iter().enumerate() {
                let rows = tch::Tensor::f_from_slice(
                    &alive.iter().map(|&p| p as i64).collect::<Vec<_>>(),
                )?
                .to_device(prepared.actions.device());
                let actions = prepared
                    .actions
                    .index_select(0, &rows)
                    .narrow(1, offset as i64, segment.steps as i64)
                    .contiguous();
                let (values, end) = self.roll(frontier, &actions)?;
                if values.len() != alive.len() * segment.steps {
                    return Err(Error::internal(
                        "scorer",
                        format!(
                            "a budgeted segment of {} plans x {} steps answered {} values",
                            alive.len(),
                            segment.steps,
                            values.len()
                        ),
                    ));
                }
                rolled += values.len();
                for (r, &plan) in alive.iter().enumerate() {
                    for k in 0..segment.steps {
                        let v = values[r * segment.steps + k];
                        sums[plan] += f64::from(v * w[offset + k]);
                        if let Some(steps) = step_values.as_mut() {
                            steps[plan * h + offset + k] = v;
                        }
                    }
                    imagined[plan] += segment.steps;
                }
                offset += segment.steps;
                frontier = end;
                if let Some(next) = schedule.get(i + 1) {
                    // The live plans share `offset` imagined steps: comparing weighted sums
                    // less the prior times their common weight compares the scores.
                    let shared = prefix_weight(offset);
                    let priced: Vec<f64> = (0..b).map(|p| sums[p] - prior[p] * shared).collect();
                    let kept = best_rows(&alive, &priced, next.plans);
                    frontier = frontier.select(&kept, groups, self.device)?;
                    alive = kept.iter().map(|&r| alive[r]).collect();
                }
            }
            Ok(())
        })?;
        let scores: Vec<f32> = (0..b)
            .map(|p| (sums[p] / prefix_weight(imagined[p]) - prior[p]) as f32)
            .collect();
        if let Some(i) = scores.iter().position(|s| !s.is_finite()) {
            return Err(Error::Torch(tch::TchError::Kind(format!(
                "the model produced a non-finite score for plan {i}"
            ))));
        }
        let best_index = (0..b)
            .filter(|&p| imagined[p] == h)
            .fold(None, |best: Option<usize>, p| match best {
                Some(q) if scores[q] >= scores[p] => Some(q),
                _ => Some(p),
            })
            .ok_or_else(|| Error::internal("scorer", "no plan reached the full horizon"))?;
        Ok(ScoreOutput {
            scores,
            best_index,
            step_values,
            work: Some(Work {
                fraction: (rolled as f64 / (b * h) as f64) as f32,
                steps_imagined: imagined.iter().map(|&s| s as u32).collect(),
                predicted_ms: None,
            }),
            frames: None,
            similarity: None,
            action_distance: distance,
        })
    }
}

/// The frontier rows of the `keep` plans of `alive` with the highest weighted sums so far
/// (the lower plan index first on ties), in row order.
fn best_rows(alive: &[usize], sums: &[f64], keep: usize) -> Vec<usize> {
    let mut rows: Vec<usize> = (0..alive.len()).collect();
    rows.sort_by(|&x, &y| {
        sums[alive[y]]
            .total_cmp(&sums[alive[x]])
            .then(alive[x].cmp(&alive[y]))
    });
    rows.truncate(keep);
    rows.sort_unstable();
    rows
}

#[cfg(test)]
mod tests {
    use super::best_rows;

    #[test]
    fn the_best_sums_survive_in_row_order_and_ties_keep_the_lower_plan() {
        // Plans 7, 3, 5, 1 in rows 0..4 with sums 0.1, 0.9, 0.5, 0.5.
        let alive = [7, 3, 5, 1];
        let mut sums = vec![0.0; 8];
        sums[7] = 0.1;
        sums[3] = 0.9;
        sums[5] = 0.5;
        sums[1] = 0.5;
        assert_eq!(best_rows(&alive, &sums, 2), vec![1, 3]);
        assert_eq!(best_rows(&alive, &sums, 3), vec![1, 2, 3]);
    }
}
