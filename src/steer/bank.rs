//! How close each plan is to the data, against a bundle's data bank (`lps data-bank`,
//! `train::bank`):
//! - in the latent (issue 23: knowing when not to steer): the largest cosine of its imagined
//!   end state's features with the bank's, in [-1, 1]; 1 where the plan ends in a state the
//!   data imagined;
//! - in action space (the action prior, issue 18): the mean squared difference, per action
//!   value, between its normalized actions and the nearest recorded chunk of the bank, over
//!   the steps both have; 0 where the plan is a chunk the data did.

use super::frontier::Frontier;
use crate::error::{Error, Result};
use tch::{Device, Kind, Tensor};

/// The bank's tensor of recorded action chunks, `[M, horizon, A]` normalized f32.
pub const ACTIONS_TENSOR: &str = "actions";

/// A bundle's data bank, ready to compare with.
#[derive(Debug)]
pub struct DataBank {
    /// `[M, feat]` L2-normalized f32, on the scorer's device.
    features: Tensor,
    /// `[M, horizon, A]` normalized f32 recorded action chunks, on the scorer's device; `None`
    /// in banks written before they were kept.
    actions: Option<Tensor>,
    /// The steps its entries were imagined over.
    pub horizon: usize,
}

impl DataBank {
    /// The bank of the bundle `dir`, if it has one (`crate::bundle::DATA_BANK_FILE`), for a
    /// model of `feat` features and `action_dim` actions.
    pub fn load(
        dir: &std::path::Path,
        feat: i64,
        action_dim: i64,
        device: Device,
    ) -> Result<Option<Self>> {
        let path = dir.join(crate::bundle::DATA_BANK_FILE);
        if !path.is_file() {
            return Ok(None);
        }
        let named = crate::bundle::read_tensors(&path)?;
        let bad = |reason: String| Error::Config {
            path: path.clone(),
            reason,
        };
        let features = named
            .get("features")
            .ok_or_else(|| bad("no `features` tensor".into()))?;
        if features.dim() != 2 || features.size()[1] != feat || features.size()[0] == 0 {
            return Err(bad(format!(
                "`features` must be [M >= 1, {feat}] (this bundle's feature size), got {:?}",
                features.size()
            )));
        }
        let horizon = named
            .get("horizon")
            .and_then(|h| h.f_double_value(&[0]).ok())
            .unwrap_or(0.0) as usize;
        let actions = match named.get(ACTIONS_TENSOR) {
            None => None,
            Some(a) => {
                let rows = features.size()[0];
                if a.dim() != 3
                    || a.size()[0] != rows
                    || a.size()[1] == 0
                    || a.size()[2] != action_dim
                {
                    return Err(bad(format!(
                        "`{ACTIONS_TENSOR}` must be [{rows} (one per entry), horizon >= 1, {action_dim} (this bundle's action dim)], got {:?}",
                        a.size()
                    )));
                }
                Some(a.to_kind(Kind::Float).to_device(device))
            }
        };
        Ok(Some(Self {
            features: features.to_kind(Kind::Float).to_device(device),
            actions,
            horizon,
        }))
    }

    /// The bank of `features` (`[M, feat]`, normalized here), for tests.
    pub fn from_features(features: &Tensor, horizon: usize) -> Self {
        Self {
            features: unit_rows(&features.to_kind(Kind::Float)),
            actions: None,
            horizon,
        }
    }

    /// The same bank with `actions` (`[M, steps, A]`, normalized) as its recorded chunks, for
    /// tests.
    pub fn with_actions(mut self, actions: &Tensor) -> Self {
        self.actions = Some(actions.to_kind(Kind::Float));
        self
    }

    /// Whether the bank keeps its entries' action chunks (the action prior needs them).
    pub fn has_actions(&self) -> bool {
        self.actions.is_some()
    }

    /// Each plan's distance to the data in action space: for plans `[N, steps, A]` (normalized),
    /// the mean squared difference per action value to the nearest recorded chunk, over the
    /// first `min(steps, bank steps)` steps; `None` for a bank without action chunks.
    pub(super) fn action_distance(&self, plans: &Tensor) -> Result<Option<Vec<f32>>> {
        let Some(bank) = &self.actions else {
            return Ok(None);
        };
        let steps = plans.size()[1].min(bank.size()[1]);
        let n = plans.size()[0];
        let flat = |t: &Tensor, rows: i64| -> Result<Tensor> {
            Ok(t.f_narrow(1, 0, steps)?
                .to_kind(Kind::Float)
                .to_device(bank.device())
                .f_reshape([rows, -1])?)
        };
        let p = flat(plans, n)?;
        let b = flat(bank, bank.size()[0])?;
        let values = p.size()[1].max(1) as f64;
        // |p - b|^2 = |p|^2 + |b|^2 - 2 p.b, the nearest entry's, never below 0 (rounding).
        let squared = p
            .square()
            .sum_dim_intlist([1].as_slice(), true, Kind::Float)
            + b.square()
                .sum_dim_intlist([1].as_slice(), false, Kind::Float)
                .unsqueeze(0)
            - p.matmul(&b.tr()) * 2.0;
        let nearest = squared.amin([1].as_slice(), false).clamp_min(0.0) / values;
        let nearest = nearest.to_device(Device::Cpu).contiguous();
        Ok(Some(Vec::<f32>::try_from(nearest)?))
    }

    /// Each plan's similarity to the data, from where its rollout ended (`classes` per
    /// stochastic group, for the fused rollout's class indices).
    pub(super) fn similarity(&self, end: &Frontier, classes: i64) -> Result<Vec<f32>> {
        let device = self.features.device();
        let feat = match end {
            Frontier::Ops(state) => state.feat().to_kind(Kind::Float),
            Frontier::Fused { deter, index } => {
                let n = deter.size()[0];
                let groups = index.len() as i64 / n.max(1);
                let flat: Vec<i64> = index.iter().map(|&i| i as i64).collect();
                let flat = Tensor::f_from_slice(&flat)?
                    .f_reshape([n, groups])?
                    .to_device(device);
                let one_hot = Tensor::zeros([n, groups * classes], (Kind::Float, device))
                    .scatter_value(1, &flat, 1.0);
                Tensor::cat(&[deter.to_kind(Kind::Float), one_hot], 1)
            }
        };
        let best = unit_rows(&feat)
            .matmul(&self.features.tr())
            .amax([1].as_slice(), false)
            .to_device(Device::Cpu)
            .contiguous();
        Ok(Vec::<f32>::try_from(best)?)
    }
}

/// Each row of `rows` (`[N, D]`) scaled to length 1 (an all-zero row stays zero): what the bank
/// stores and what its cosines are taken of.
pub fn unit_rows(rows: &Tensor) -> Tensor {
    rows / rows
        .norm_scalaropt_dim(2.0, [-1].as_slice(), true)
        .clamp_min(1e-12)
}
