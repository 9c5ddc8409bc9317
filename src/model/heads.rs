//! Heads on the model state: two-hot regressors (reward, value) and the continue logit.

use super::dist::TwoHot;
use super::layers::Mlp;
use crate::config::ModelConfig;
use tch::Tensor;
use tch::nn::{self, Module};

/// An MLP whose output is a two-hot distribution over symlog bins (reward and value heads).
#[derive(Debug)]
pub struct TwoHotHead {
    mlp: Mlp,
    /// The bins the logits are over.
    pub twohot: TwoHot,
}

impl TwoHotHead {
    /// A head on features of size `feat`.
    pub fn new(path: &nn::Path, feat: i64, cfg: &ModelConfig) -> Self {
        Self {
            mlp: Mlp::new(path, feat, cfg.twohot_bins, cfg),
            twohot: TwoHot::new(cfg.twohot_bins, cfg.twohot_range, path.device()),
        }
    }

    /// Zero the output layer, so the head starts predicting 0 (DreamerV3 init).
    pub fn zero_output(&mut self) {
        self.mlp.zero_output();
    }

    /// [`Self::zero_output`] through a shared reference (the weights are tensors shared with
    /// the var store; this zeroes them in place).
    pub fn zero_output_in_place(&self) {
        self.mlp.zero_output_shared();
    }

    /// Features `[.., feat]` -> logits `[.., bins]`.
    pub fn logits(&self, feat: &Tensor) -> Tensor {
        self.mlp.forward(feat)
    }

    /// Features `[.., feat]` -> expected value `[..]` in raw units.
    pub fn mean(&self, feat: &Tensor) -> Tensor {
        self.twohot.mean(&self.logits(feat))
    }
}

/// Continue head: the logit of "the episode goes on" (Bernoulli).
#[derive(Debug)]
pub struct ContinueHead {
    mlp: Mlp,
}

impl ContinueHead {
    /// A head on features of size `feat`.
    pub fn new(path: &nn::Path, feat: i64, cfg: &ModelConfig) -> Self {
        Self {
            mlp: Mlp::new(path, feat, 1, cfg),
        }
    }

    /// Features `[.., feat]` -> logits `[..]`.
    pub fn logits(&self, feat: &Tensor) -> Tensor {
        self.mlp.forward(feat).squeeze_dim(-1)
    }
}
