//! Building blocks shared by the world model's parts: Dreamer's bias-free Linear + LayerNorm +
//! SiLU, an MLP of them, and the stride-2 convolution stack with channel LayerNorm.

use super::layout::{channels_last, is_channels_last};
use super::mixed;
use crate::config::ModelConfig;
use tch::Tensor;
use tch::nn::{self, Module};

/// `SiLU(LayerNorm(W x))`: the Linear has no bias since the LayerNorm brings its own.
#[derive(Debug)]
pub struct LinearNormAct {
    linear: nn::Linear,
    norm: nn::LayerNorm,
    eps: f64,
}

impl LinearNormAct {
    /// A block mapping `inputs` -> `outputs` features under `path`.
    pub fn new(path: &nn::Path, inputs: i64, outputs: i64, eps: f64) -> Self {
        let linear = nn::linear(
            path / "linear",
            inputs,
            outputs,
            nn::LinearConfig {
                bias: false,
                ..Default::default()
            },
        );
        let norm = nn::layer_norm(
            path / "norm",
            vec![outputs],
            nn::LayerNormConfig {
                eps,
                ..Default::default()
            },
        );
        Self { linear, norm, eps }
    }
}

impl Module for LinearNormAct {
    /// In a mixed-precision scope the output stays in the compute kind (the next layer is a
    /// Linear); see [`mixed`].
    fn forward(&self, xs: &Tensor) -> Tensor {
        mixed::layer_norm_silu(&self.norm, &mixed::linear(&self.linear, xs), self.eps)
    }
}

/// `layers` [`LinearNormAct`] blocks of `units` width, then a plain Linear output layer.
#[derive(Debug)]
pub struct Mlp {
    blocks: Vec<LinearNormAct>,
    out: nn::Linear,
}

impl Mlp {
    /// An MLP from `inputs` to `outputs` sized by `cfg.mlp_units` and `cfg.mlp_layers`.
    pub fn new(path: &nn::Path, inputs: i64, outputs: i64, cfg: &ModelConfig) -> Self {
        let mut blocks = Vec::new();
        let mut width = inputs;
        for i in 0..cfg.mlp_layers {
            blocks.push(LinearNormAct::new(
                &(path / format!("layer{i}")),
                width,
                cfg.mlp_units,
                cfg.layer_norm_eps,
            ));
            width = cfg.mlp_units;
        }
        let out = nn::linear(path / "out", width, outputs, Default::default());
        Self { blocks, out }
    }

    /// Sets the output layer's weights and bias to zero (DreamerV3 does this for the reward
    /// and value heads so training starts from a prediction of 0).
    pub fn zero_output(&mut self) {
        tch::no_grad(|| {
            let _ = self.out.ws.zero_();
            if let Some(bias) = self.out.bs.as_mut() {
                let _ = bias.zero_();
            }
        });
    }
}

impl Mlp {
    /// Zeroes the output layer in place through shared tensor handles.
    pub fn zero_output_shared(&self) {
        tch::no_grad(|| {
            let _ = self.out.ws.shallow_clone().zero_();
            if let Some(bias) = &self.out.bs {
                let _ = bias.shallow_clone().zero_();
            }
        });
    }
}

impl Module for Mlp {
    fn forward(&self, xs: &Tensor) -> Tensor {
        let hidden = self
            .blocks
            .iter()
            .fold(xs.shallow_clone(), |x, block| block.forward(&x));
        mixed::float(&mixed::linear(&self.out, &hidden))
    }
}

/// LayerNorm over the channel axis of an NCHW map.
#[derive(Debug)]
pub struct ChannelNorm {
    norm: nn::LayerNorm,
    eps: f64,
}

impl ChannelNorm {
    /// A channel LayerNorm for `channels` channels.
    pub fn new(path: &nn::Path, channels: i64, eps: f64) -> Self {
        let norm = nn::layer_norm(
            path,
            vec![channels],
            nn::LayerNormConfig {
                eps,
                ..Default::default()
            },
        );
        Self { norm, eps }
    }
}

impl ChannelNorm {
    /// `silu(self.forward(xs))`, fused in a mixed-precision scope (see
    /// [`mixed::layer_norm_silu`]); the channel rows of a channels-last map are contiguous.
    pub fn forward_silu(&self, xs: &Tensor) -> Tensor {
        mixed::layer_norm_silu(&self.norm, &xs.permute([0, 2, 3, 1]), self.eps)
            .permute([0, 3, 1, 2])
    }
}

impl Module for ChannelNorm {
    fn forward(&self, xs: &Tensor) -> Tensor {
        mixed::layer_norm(&self.norm, &xs.permute([0, 2, 3, 1]), self.eps).permute([0, 3, 1, 2])
    }
}

/// The stride of every [`ConvStack`] convolution (kernel 4).
const STRIDE: i64 = 2;
/// Their padding.
const PADDING: i64 = 1;

/// Stride-2 convolutions (kernel 4, padding 1) with channel LayerNorm and SiLU, doubling the
/// channels each stage (`depth, 2 depth, 4 depth, ...`) until `cfg.min_resolution`; the output
/// is flattened. Used by the image encoder and the flow encoder.
#[derive(Debug)]
pub struct ConvStack {
    stages: Vec<(nn::Conv2D, ChannelNorm)>,
    /// Flattened output features.
    pub out_features: i64,
}

impl ConvStack {
    /// A stack reading `in_channels` channels of `cfg.image_size` squares.
    pub fn new(path: &nn::Path, in_channels: i64, depth: i64, cfg: &ModelConfig) -> Self {
        let sizes = cfg.encoder_resolutions();
        let conv_cfg = nn::ConvConfig {
            stride: STRIDE,
            padding: PADDING,
            bias: false,
            ..Default::default()
        };
        let mut stages = Vec::new();
        let mut channels = in_channels;
        for i in 0..sizes.len() - 1 {
            let out = depth << i;
            let stage = path / format!("stage{i}");
            stages.push((
                nn::conv2d(&stage / "conv", channels, out, 4, conv_cfg),
                ChannelNorm::new(&(&stage / "norm"), out, cfg.layer_norm_eps),
            ));
            channels = out;
        }
        let last = sizes.last().copied().unwrap_or(1);
        Self {
            stages,
            out_features: channels * last * last,
        }
    }

    /// Stores the convolution weights channels-last (NHWC in memory; the same values), so the
    /// stack's activations stay channels-last from the input on: oneDNN's convolutions then
    /// need no layout reorders and each channel LayerNorm reads contiguous rows. Inference
    /// only (the serving scorer on a CPU); training keeps the default layout.
    pub fn use_channels_last(&mut self) {
        for (conv, _) in &mut self.stages {
            let weight = channels_last(&conv.ws);
            conv.ws.set_data(&weight);
        }
    }

    /// Whether [`ConvStack::use_channels_last`] was applied.
    fn is_channels_last(&self) -> bool {
        self.stages
            .first()
            .is_some_and(|(conv, _)| is_channels_last(&conv.ws))
    }
}

impl Module for ConvStack {
    fn forward(&self, xs: &Tensor) -> Tensor {
        let mut x = if (self.is_channels_last() || mixed::compute_kind().is_some())
            && !is_channels_last(xs)
        {
            channels_last(xs)
        } else {
            xs.shallow_clone()
        };
        for (conv, norm) in &self.stages {
            x = norm.forward_silu(&mixed::conv2d(conv, &x, STRIDE, PADDING));
        }
        mixed::float(&x.flatten(1, -1))
    }
}
