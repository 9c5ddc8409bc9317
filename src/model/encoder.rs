//! Image encoder: one [`ConvStack`] per camera, embeddings concatenated in camera order.

use super::layers::ConvStack;
use crate::config::ModelConfig;
use tch::Tensor;
use tch::nn::{self, Module};

/// Per-camera CNNs; the embedding is the concatenation of their flattened outputs.
#[derive(Debug)]
pub struct ImageEncoder {
    cameras: Vec<ConvStack>,
    /// Size of the concatenated embedding.
    pub embed_size: i64,
}

impl ImageEncoder {
    /// An encoder for `cameras` RGB cameras.
    pub fn new(path: &nn::Path, cameras: usize, cfg: &ModelConfig) -> Self {
        let cameras: Vec<ConvStack> = (0..cameras)
            .map(|i| ConvStack::new(&(path / format!("cam{i}")), 3, cfg.cnn_depth, cfg))
            .collect();
        let embed_size = cameras.iter().map(|c| c.out_features).sum();
        Self {
            cameras,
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

    /// Images `[N, 3, S, S]` per camera (pixels in [-0.5, 0.5]) -> embedding `[N, embed_size]`.
    pub fn forward(&self, images: &[Tensor]) -> Tensor {
        let parts: Vec<Tensor> = self
            .cameras
            .iter()
            .zip(images)
            .map(|(cnn, image)| cnn.forward(image))
            .collect();
        Tensor::cat(&parts, 1)
    }
}
