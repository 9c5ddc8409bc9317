//! The flow encoder of embodiment-agnostic pretraining (SPEC "Three phases"): optical flow
//! between frames t and t+1 -> an n-dimensional vector, n = the target robot's action dim,
//! which takes the place of the action as the RSSM's transition input.
//!
//! The flow of every camera is stacked on the channel axis (2 channels per camera: dx, dy in
//! pixels). The output goes through `tanh` so it lives in the same [-1, 1] range as the
//! normalized actions that replace it at finetuning time.

use super::layers::ConvStack;
use super::mixed;
use crate::config::ModelConfig;
use tch::Tensor;
use tch::nn::{self, Module};

/// Flow images -> pseudo-actions.
#[derive(Debug)]
pub struct FlowEncoder {
    cnn: ConvStack,
    out: nn::Linear,
}

impl FlowEncoder {
    /// A flow encoder for `cameras` cameras producing `action_dim` values.
    pub fn new(path: &nn::Path, cameras: usize, action_dim: i64, cfg: &ModelConfig) -> Self {
        let cnn = ConvStack::new(&(path / "cnn"), 2 * cameras as i64, cfg.flow_depth, cfg);
        let out = nn::linear(
            path / "out",
            cnn.out_features,
            action_dim,
            Default::default(),
        );
        Self { cnn, out }
    }

    /// Flow `[N, 2 * cameras, S, S]` -> pseudo-action `[N, action_dim]` in (-1, 1).
    pub fn forward(&self, flow: &Tensor) -> Tensor {
        mixed::float(&mixed::linear(&self.out, &self.cnn.forward(flow))).tanh()
    }
}
