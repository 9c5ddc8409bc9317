//! How close each plan's imagined end state is to the data (issue 23: knowing when not to
//! steer): the largest cosine of its features with a bundle's data bank (`lps data-bank`,
//! `train::bank`), in [-1, 1]; 1 where the plan ends in a state the data imagined.

use super::frontier::Frontier;
use crate::error::{Error, Result};
use tch::{Device, Kind, Tensor};

/// A bundle's data bank, ready to compare with.
#[derive(Debug)]
pub struct DataBank {
    /// `[M, feat]` L2-normalized f32, on the scorer's device.
    features: Tensor,
    /// The steps its entries were imagined over.
    pub horizon: usize,
}

impl DataBank {
    /// The bank of the bundle `dir`, if it has one (`crate::bundle::DATA_BANK_FILE`).
    pub fn load(dir: &std::path::Path, feat: i64, device: Device) -> Result<Option<Self>> {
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
        Ok(Some(Self {
            features: features.to_kind(Kind::Float).to_device(device),
            horizon,
        }))
    }

    /// The bank of `features` (`[M, feat]`, normalized here), for tests.
    pub fn from_features(features: &Tensor, horizon: usize) -> Self {
        Self {
            features: unit_rows(&features.to_kind(Kind::Float)),
            horizon,
        }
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
