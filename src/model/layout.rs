//! Memory layouts of 4-d image tensors: channels-last (channel stride 1), used by CPU inference's
//! convolution stacks and by mixed-precision training's convolutions.

use tch::Tensor;

/// `x` (`[N, C, H, W]`) with the same shape and values, laid out channels-last in memory.
pub(crate) fn channels_last(x: &Tensor) -> Tensor {
    x.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2])
}

/// Whether a 4-d tensor is laid out channels-last (the channel stride is 1).
pub(crate) fn is_channels_last(x: &Tensor) -> bool {
    x.dim() == 4 && x.stride().get(1) == Some(&1) && x.size().get(1).is_some_and(|&c| c > 1)
}
