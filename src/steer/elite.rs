//! The elite pick: the answer's plan is the most typical of the K best-scoring plans rather
//! than the single best one.
//!
//! Ranking B plans by a noisy score and taking the top one picks, among near-equals, the plan
//! whose score error is the largest (the winner's curse): the more plans, the more the argmax
//! rewards the world model's mistakes. The K best plans are the ones the model prefers; the
//! one nearest their mean is the one that preference agrees on, and it lies where the policy
//! proposes plans, so the world model's error there is the least likely to have chosen it.
//! K = 1 is the argmax; K = B is the consensus of every plan, with no model at all. Scores are
//! unchanged: only the chosen index moves.

use super::Scorer;
use crate::api::{ScoreJob, ScoreOutput};
use crate::error::{Error, Result};

/// Among the `elite` highest `scores` of the plans `eligible` says may be chosen (ties go to
/// the lower index), the one whose `plans` row (each `width` values, normalized actions) is
/// nearest, in squared distance, to the mean of those rows (ties again to the lower index).
/// `None` when no plan is eligible.
pub fn elite_choice(
    scores: &[f32],
    plans: &[f32],
    width: usize,
    eligible: &[bool],
    elite: usize,
) -> Option<usize> {
    let mut ranked: Vec<usize> = (0..scores.len()).filter(|&p| eligible[p]).collect();
    ranked.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    ranked.truncate(elite.max(1));
    let row = |p: usize| &plans[p * width..(p + 1) * width];
    let mut mean = vec![0f64; width];
    for &p in &ranked {
        for (m, &v) in mean.iter_mut().zip(row(p)) {
            *m += f64::from(v);
        }
    }
    let n = ranked.len().max(1) as f64;
    let distance = |p: usize| -> f64 {
        row(p)
            .iter()
            .zip(&mean)
            .map(|(&v, &m)| (f64::from(v) - m / n).powi(2))
            .sum()
    };
    ranked
        .iter()
        .copied()
        .map(|p| (p, distance(p)))
        .fold(None, |best: Option<(usize, f64)>, (p, d)| match best {
            Some((q, e)) if e < d || (e == d && q < p) => Some((q, e)),
            _ => Some((p, d)),
        })
        .map(|(p, _)| p)
}

impl Scorer {
    /// The answer's plan becomes the one nearest the mean of the `elite` best-scoring plans
    /// (normalized actions; [`elite::elite_choice`]) instead of the best-scoring one; scores
    /// are unchanged. 1 (or 0) is the argmax.
    pub fn set_elite(&mut self, elite: usize) {
        self.elite = elite.max(1);
    }

    /// How many of the best-scoring plans the answer's plan is the most typical of (1: the
    /// argmax).
    pub fn elite(&self) -> usize {
        self.elite
    }

    /// Moves `output`'s chosen plan to the elite pick of `job`'s plans ([`elite_choice`]) when
    /// the elite is above 1; within a budget only the plans imagined over the whole horizon
    /// may be chosen.
    pub(super) fn choose_elite(&self, job: &ScoreJob<'_>, output: &mut ScoreOutput) -> Result<()> {
        if self.elite <= 1 {
            return Ok(());
        }
        let plans = job.plans();
        let width = plans.horizon * plans.action_dim;
        let mut normalized = plans.values[..plans.count * width].to_vec();
        self.bundle.config.normalization.normalize(&mut normalized);
        let eligible: Vec<bool> = match &output.work {
            Some(work) => work
                .steps_imagined
                .iter()
                .map(|&s| s as usize == plans.horizon)
                .collect(),
            None => vec![true; plans.count],
        };
        output.best_index = elite_choice(&output.scores, &normalized, width, &eligible, self.elite)
            .ok_or_else(|| Error::internal("scorer", "no plan reached the full horizon"))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::elite_choice;

    #[test]
    fn an_elite_of_one_is_the_argmax() {
        let scores = [0.1, 0.9, 0.5];
        let plans = [0.0, 5.0, 0.1];
        assert_eq!(elite_choice(&scores, &plans, 1, &[true; 3], 1), Some(1));
    }

    #[test]
    fn the_typical_plan_of_the_best_wins_over_the_outlying_top_one() {
        // The top plan (score 0.9) sits at 3.0, the next three best at 0.0, 0.2 and 0.4: the
        // four's mean is 0.9, and the plan nearest it is the one at 0.4.
        let scores = [0.9, 0.8, 0.7, 0.6, -1.0];
        let plans = [3.0, 0.0, 0.2, 0.4, 0.9];
        assert_eq!(elite_choice(&scores, &plans, 1, &[true; 5], 4), Some(3));
        // The worst plan sits at the four's mean but is outside their elite; with every plan
        // in the elite (their mean is 0.9 too) it wins.
        assert_eq!(elite_choice(&scores, &plans, 1, &[true; 5], 5), Some(4));
    }

    #[test]
    fn plans_that_may_not_be_chosen_neither_count_nor_win() {
        let scores = [0.9, 0.8, 0.7, 0.6];
        let plans = [0.0, 0.0, 10.0, 10.0, 0.1, 0.1, 9.0, 9.0];
        // All four in the elite: mean (4.775, 4.775); plan 2 (0.1) is at 4.675, plan 3 (9.0)
        // at 4.225 per value: plan 3.
        assert_eq!(elite_choice(&scores, &plans, 2, &[true; 4], 4), Some(3));
        // Plan 3 not eligible: the elite is 0, 1, 2 with mean 3.37; plan 2 (0.1) is nearest.
        let eligible = [true, true, true, false];
        assert_eq!(elite_choice(&scores, &plans, 2, &eligible, 4), Some(2));
        assert_eq!(elite_choice(&scores, &plans, 2, &[false; 4], 4), None);
    }
}
