//! Observation encoder: one [`ConvStack`] per camera, embeddings concatenated in camera order,
//! then (for a bundle with proprioception) an MLP embedding of the robot's normalized state.

use super::layers::{ConvStack, Mlp};
use crate::config::ModelConfig;
use tch::Tensor;
use tch::nn::{self, Module};

/// Per-camera CNNs and the optional proprioception MLP; the embedding is the concatenation of
/// their outputs.
#[derive(Debug)]
pub struct ImageEncoder {
    cameras: Vec<ConvStack>,
    /// Normalized proprioception `[N, P]` -> `[N, mlp_units]`, with its `P`.
    proprio: Option<(Mlp, i64)>,
    /// Size of the concatenated embedding.
    pub embed_size: i64,
}

impl ImageEncoder {
    /// An encoder for `cameras` RGB cameras and `proprio_dim` proprioceptive values (0: none).
    pub fn new(path: &nn::Path, cameras: usize, proprio_dim: usize, cfg: &ModelConfig) -> Self {
        let cameras: Vec<ConvStack> = (0..cameras)
            .map(|i| ConvStack::new(&(path / format!("cam{i}")), 3, cfg.cnn_depth, cfg))
            .collect();
        let proprio = (proprio_dim > 0).then(|| {
            let dim = proprio_dim as i64;
            (Mlp::new(&(path / "proprio"), dim, cfg.mlp_units, cfg), dim)
        });
        let embed_size = cameras.iter().map(|c| c.out_features).sum::<i64>()
            + proprio.as_ref().map_or(0, |_| cfg.mlp_units);
        Self {
            cameras,
            proprio,
            embed_size,
        }
    }

    /// Lays every camera's convolution weights out channels-last (see
    /// [`ConvStack::use_channels_last`]); for inference on a CPU.
    pub fn use_channels_last(&mut self) {
        self.cameras
            .iter_mut()
            .for_each(ConvStack::use_channels_last);
    }

    /// Images `[N, 3, S, S]` per camera (pixels in [-0.5, 0.5]) and, for an encoder with
    /// proprioception, its normalized values `[N, P]` -> embedding `[N, embed_size]`. Missing
    /// proprioception (data without it, such as pretraining video) reads as zeros: the
    /// training data's mean.
    pub fn forward(&self, images: &[Tensor], proprio: Option<&Tensor>) -> Tensor {
        let mut parts: Vec<Tensor> = self
            .cameras
            .iter()
            .zip(images)
            .map(|(cnn, image)| cnn.forward(image))
            .collect();
        if let Some((mlp, dim)) = &self.proprio {
            let rows = parts.first().map_or(0, |p| p.size()[0]);
            // The images' kind is the weights' (bf16 when steering in bf16).
            let (kind, device) = (images[0].kind(), images[0].device());
            let values = match proprio {
                Some(values) => values.to_kind(kind),
                None => Tensor::zeros([rows, *dim], (kind, device)),
            };
            parts.push(mlp.forward(&values).to_kind(parts[0].kind()));
        }
        Tensor::cat(&parts, 1)
    }
}
