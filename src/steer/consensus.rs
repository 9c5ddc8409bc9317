//! The priors a plan's score loses before imagination has its say: the action prior (distance
//! to the data bank's recorded chunks, [`super::bank`]) and the consensus prior (distance to
//! the mean of the plans the policy proposed in the same request).
//!
//! The consensus prior needs no data: a base policy's samples scatter around what it believes,
//! and a plan far from their mean is one it rarely proposes, where the world model's error is
//! the likeliest to win the argmax. On Lift the sample nearest the mean, chosen with no model
//! at all, gained about half of what steering gained (BENCHMARKS.md, "does steering beat a
//! world-model-free pick?").

use tch::{Device, Kind, Tensor};

use super::Scorer;
use crate::api::ScoreJob;
use crate::error::Result;

/// What every plan of a batch of jobs loses from its score, in the jobs' order.
pub(super) struct Priors {
    /// Each plan's action distance to the data bank (answers report it); `None` when the
    /// action prior is off.
    pub distance: Option<Vec<f32>>,
    /// Each plan's penalty: `action_prior_weight * distance + consensus_weight * consensus
    /// distance` (0 where both are off).
    pub penalty: Vec<f32>,
}

/// Each plan's mean squared difference per action value from the mean of `plans` (`[B,
/// steps, A]`, normalized): 0 for a lone plan, largest for the one the others least agree with.
pub fn consensus_distance(plans: &Tensor) -> Result<Vec<f32>> {
    let plans = plans.to_kind(Kind::Float);
    let n = plans.size()[0];
    let flat = plans.f_reshape([n, -1])?;
    let values = flat.size()[1].max(1) as f64;
    let mean = flat.f_mean_dim([0].as_slice(), true, Kind::Float)?;
    let squared = (flat - mean)
        .square()
        .sum_dim_intlist([1].as_slice(), false, Kind::Float)
        / values;
    Ok(Vec::<f32>::try_from(
        squared.to_device(Device::Cpu).contiguous(),
    )?)
}

impl Scorer {
    /// Scores lose `weight * distance`, `distance` each plan's mean squared difference per
    /// normalized action value from the mean of the plans of its own request: plans the policy
    /// rarely proposes rank lower. Needs no data bank; 0 turns it off.
    pub fn set_consensus_weight(&mut self, weight: f32) {
        self.consensus_weight = weight;
    }

    /// Each plan's action distance to the data bank (`[total plans]`, each over its own
    /// horizon, not the padding), when the action prior is on; `None` when it is off.
    pub(super) fn action_distances(
        &self,
        jobs: &[ScoreJob<'_>],
        actions: &Tensor,
    ) -> Result<Option<Vec<f32>>> {
        let Some(bank) = self
            .bank
            .as_ref()
            .filter(|_| self.action_prior_weight != 0.0)
        else {
            return Ok(None);
        };
        let mut out = Vec::with_capacity(actions.size()[0] as usize);
        let mut row = 0i64;
        for job in jobs {
            let (b, h) = (job.plans().count as i64, job.plans().horizon as i64);
            let plans = actions.f_narrow(0, row, b)?.f_narrow(1, 0, h)?;
            match bank.action_distance(&plans)? {
                Some(d) => out.extend(d),
                None => return Ok(None),
            }
            row += b;
        }
        Ok(Some(out))
    }

    /// The priors of every plan of `jobs`, whose normalized actions are `actions` (`[total
    /// plans, max horizon, A]`, each job's rows in order): each job's consensus is over its own
    /// plans and horizon, never across the requests a batch shares.
    pub(super) fn priors(&self, jobs: &[ScoreJob<'_>], actions: &Tensor) -> Result<Priors> {
        let distance = self.action_distances(jobs, actions)?;
        let mut penalty: Vec<f32> = match &distance {
            Some(d) => d.iter().map(|&d| self.action_prior_weight * d).collect(),
            None => vec![0.0; actions.size()[0] as usize],
        };
        if self.consensus_weight != 0.0 {
            let mut row = 0usize;
            for job in jobs {
                let (b, h) = (job.plans().count, job.plans().horizon);
                let plans = actions
                    .f_narrow(0, row as i64, b as i64)?
                    .f_narrow(1, 0, h as i64)?;
                for (p, d) in penalty[row..row + b]
                    .iter_mut()
                    .zip(consensus_distance(&plans)?)
                {
                    *p += self.consensus_weight * d;
                }
                row += b;
            }
        }
        Ok(Priors { distance, penalty })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plan_the_others_agree_with_is_nearest_and_an_outlier_farthest() {
        // Three plans of 2 steps x 1 value: 0, 0.3 and 3 everywhere; mean 1.1.
        let plans = Tensor::from_slice(&[0f32, 0.0, 0.3, 0.3, 3.0, 3.0]).reshape([3, 2, 1]);
        let d = consensus_distance(&plans).unwrap();
        let expected = [1.21f32, 0.64, 3.61];
        for (got, want) in d.iter().zip(expected) {
            assert!((got - want).abs() < 1e-5, "{d:?} against {expected:?}");
        }
    }

    #[test]
    fn a_lone_plan_is_its_own_consensus() {
        let plans = Tensor::from_slice(&[0.5f32, -0.2, 0.1]).reshape([1, 3, 1]);
        assert_eq!(consensus_distance(&plans).unwrap(), vec![0.0]);
    }
}
