//! Heads on the model state: two-hot regressors (reward, value) and the continue logit.

use super::dist::TwoHot;
use super::layers::Mlp;
use crate::config::ModelConfig;
use tch::nn::{self, Module};
use tch::Tensor;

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
        Self { mlp: Mlp::new(path, feat, cfg.twohot_bins, cfg), twohot: TwoHot::new(cfg.twohot_bins, cfg.twohot_range, path.device()) }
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
    /// The expected value of states given as `deter` `[M, D]` and the flat one-hot indices
    /// `[M, G]` (`g * classes + class`) of their stochastic part, without building the one-hot
    /// features: the first layer's product with the one-hot part is a sum of G weight rows
    /// (`embedding_bag`), G*C/G = C times fewer multiply-adds than the dense product. Equal to
    /// `mean(cat([deter, one_hot]))` up to float summation order.
    pub fn mean_one_hot(&self, deter: &Tensor, flat_index: &Tensor) -> Tensor {
        let (m, groups) = (flat_index.size()[0], flat_index.size()[1]);
        let d = deter.size()[1];
        let w = self.mlp.first_weight();
        let stoch_rows = w.narrow(1, d, w.size()[1] - d).transpose(0, 1).contiguous();
        let offsets = Tensor::arange_start_step(0, m * groups, groups, (tch::Kind::Int64, deter.device()));
        let (gathered, _, _, _) = Tensor::embedding_bag::<Tensor>(&stoch_rows, &flat_index.reshape([-1]), &offsets, false, 0, false, None, false);
        let pre = deter.matmul(&w.narrow(1, 0, d).transpose(0, 1)) + gathered;
        self.twohot.mean(&self.mlp.forward_from_first_linear(&pre))
    }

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
        Self { mlp: Mlp::new(path, feat, 1, cfg) }
    }

    /// Features `[.., feat]` -> logits `[..]`.
    pub fn logits(&self, feat: &Tensor) -> Tensor {
        self.mlp.forward(feat).squeeze_dim(-1)
    }
}
