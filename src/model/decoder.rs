//! Image decoder: per camera, an MLP-free Linear to the encoder's last feature map, then
//! transposed convolutions mirroring the encoder back to `S x S x 3`.

use super::layers::ChannelNorm;
use super::mixed;
use crate::config::ModelConfig;
use tch::Tensor;
use tch::nn;

/// One camera's decoder.
#[derive(Debug)]
struct CameraDecoder {
    linear: nn::Linear,
    /// Transposed convolution, its output padding, and the norm (all but the last stage).
    stages: Vec<(nn::ConvTranspose2D, i64, Option<ChannelNorm>)>,
    first_channels: i64,
    first_size: i64,
}

impl CameraDecoder {
    fn new(path: &nn::Path, feat: i64, cfg: &ModelConfig) -> Self {
        let sizes = cfg.encoder_resolutions();
        let stages_count = sizes.len() - 1;
        let first_channels = cfg.cnn_depth << (stages_count - 1);
        let first_size = sizes[stages_count];
        let linear = nn::linear(
            path / "linear",
            feat,
            first_channels * first_size * first_size,
            Default::default(),
        );
        let mut stages = Vec::new();
        let mut channels = first_channels;
        for (i, stage) in (0..stages_count).rev().enumerate() {
            let last = stage == 0;
            let out = if last {
                3
            } else {
                cfg.cnn_depth << (stage - 1)
            };
            // Transposed conv (k 4, s 2, p 1) doubles; output_padding recovers odd encoder sizes.
            let output_padding = sizes[stage] - 2 * sizes[stage + 1];
            let conv_cfg = nn::ConvTransposeConfig {
                stride: 2,
                padding: 1,
                output_padding,
                bias: last,
                ..Default::default()
            };
            let p = path / format!("stage{i}");
            let conv = nn::conv_transpose2d(&p / "conv", channels, out, 4, conv_cfg);
            let norm = (!last).then(|| ChannelNorm::new(&(&p / "norm"), out, cfg.layer_norm_eps));
            stages.push((conv, output_padding, norm));
            channels = out;
        }
        Self {
            linear,
            stages,
            first_channels,
            first_size,
        }
    }

    fn forward(&self, feat: &Tensor) -> Tensor {
        let mut x = mixed::image_layout(&mixed::linear(&self.linear, feat).reshape([
            -1,
            self.first_channels,
            self.first_size,
            self.first_size,
        ]));
        for (conv, output_padding, norm) in &self.stages {
            x = mixed::conv_transpose2d(conv, &x, 2, 1, *output_padding);
            if let Some(norm) = norm {
                x = norm.forward_silu(&x);
            }
        }
        mixed::float(&x)
    }
}

/// Model state -> reconstructed images of every camera (pixels in [-0.5, 0.5] space).
#[derive(Debug)]
pub struct ImageDecoder {
    cameras: Vec<CameraDecoder>,
}

impl ImageDecoder {
    /// A decoder for `cameras` cameras reading features of size `feat`.
    pub fn new(path: &nn::Path, cameras: usize, feat: i64, cfg: &ModelConfig) -> Self {
        Self {
            cameras: (0..cameras)
                .map(|i| CameraDecoder::new(&(path / format!("cam{i}")), feat, cfg))
                .collect(),
        }
    }

    /// Features `[N, feat]` -> images `[N, 3, S, S]` per camera.
    pub fn forward(&self, feat: &Tensor) -> Vec<Tensor> {
        self.cameras
            .iter()
            .map(|camera| camera.forward(feat))
            .collect()
    }
}

/// Model state -> normalized low-dimensional values (training only; MSE against the recorded
/// values): the robot's proprioception, which makes the latent carry where the arm is, or a
/// bundle's reconstruction targets (the object's pose), which make it carry the object.
#[derive(Debug)]
pub struct ProprioDecoder {
    mlp: super::layers::Mlp,
}

impl ProprioDecoder {
    /// A decoder of `dim` values from features of size `feat`.
    pub fn new(path: &nn::Path, feat: i64, dim: usize, cfg: &ModelConfig) -> Self {
        Self {
            mlp: super::layers::Mlp::new(path, feat, dim as i64, cfg),
        }
    }

    /// Features `[N, feat]` -> normalized proprioception `[N, P]`.
    pub fn forward(&self, feat: &Tensor) -> Tensor {
        tch::nn::Module::forward(&self.mlp, feat)
    }
}
