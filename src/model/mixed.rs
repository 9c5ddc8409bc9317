//! Mixed-precision training: bf16 matmuls and convolutions over f32 master weights.
//!
//! Inside [`compute_in`] with `Some(Kind::BFloat16)` (training's `--precision bf16`), every
//! Linear, convolution and LayerNorm of the model runs in bf16 on bf16 copies of its weights;
//! the weights themselves, their gradients and the optimizer state stay f32 (autograd carries
//! the gradient through the cast back to the f32 weight). Each weight is cast once per
//! [`compute_in`] scope and the copy reused, so the 64 steps of the observe scan share one cast
//! of the GRU weights (PyTorch's autocast keeps the same cache).
//!
//! Every module hands f32 back at its public boundary ([`float`]): logits, softmaxes,
//! the two-hot and KL terms, the GRU state and the reconstruction loss stay f32, which is
//! where DreamerV3 keeps them. LayerNorm on bf16 input accumulates its statistics in f32
//! inside libtorch's kernel. Outside a scope (serving, tests, f32 training) the helpers are
//! the plain f32 layers.

use super::layout::{channels_last, is_channels_last};
use std::cell::{Cell, RefCell};
use std::collections::HashMap;
use tch::nn::{self, Module};
use tch::{Kind, Tensor};

thread_local! {
    static COMPUTE: Cell<Option<Kind>> = const { Cell::new(None) };
    static CASTS: RefCell<HashMap<(usize, i64), Tensor>> = RefCell::new(HashMap::new());
}

/// Runs `f` with the model's layers computing in `kind` (`None`: the weights' own kind).
/// The cast cache lives for this call only, so the next call sees updated weights.
pub fn compute_in<T>(kind: Option<Kind>, f: impl FnOnce() -> T) -> T {
    struct Restore(Option<Kind>);
    impl Drop for Restore {
        fn drop(&mut self) {
            COMPUTE.with(|c| c.set(self.0));
            CASTS.with(|c| c.borrow_mut().clear());
        }
    }
    let _restore = Restore(COMPUTE.with(|c| c.replace(kind)));
    CASTS.with(|c| c.borrow_mut().clear());
    f()
}

/// The kind layers compute in now (`None` outside a mixed scope).
pub fn compute_kind() -> Option<Kind> {
    COMPUTE.with(Cell::get)
}

/// `x` in the compute kind (unchanged outside a mixed scope or when already in it).
pub fn lower(x: &Tensor) -> Tensor {
    match compute_kind() {
        Some(kind) if x.kind() != kind => x.to_kind(kind),
        _ => x.shallow_clone(),
    }
}

/// `x` as f32 (the boundary of every module; a no-op in f32 training and serving).
pub fn float(x: &Tensor) -> Tensor {
    if compute_kind().is_some() && x.kind() != Kind::Float {
        x.to_kind(Kind::Float)
    } else {
        x.shallow_clone()
    }
}

/// A weight in the compute kind, cast once per scope; convolution kernels (4-d) are also laid
/// out channels-last, as the activations are in a scope (oneDNN then needs no reorders).
fn weight(w: &Tensor) -> Tensor {
    let Some(kind) = compute_kind() else {
        return w.shallow_clone();
    };
    let relayout = w.dim() == 4 && !is_channels_last(w);
    if w.kind() == kind && !relayout {
        return w.shallow_clone();
    }
    let key = (w.data_ptr() as usize, kind as i64);
    CASTS.with(|cache| {
        cache
            .borrow_mut()
            .entry(key)
            .or_insert_with(|| {
                let cast = w.to_kind(kind);
                if relayout { channels_last(&cast) } else { cast }
            })
            .shallow_clone()
    })
}

/// A 4-d activation laid out channels-last in a scope (unchanged outside one).
pub fn image_layout(x: &Tensor) -> Tensor {
    if compute_kind().is_some() && !is_channels_last(x) {
        channels_last(x)
    } else {
        x.shallow_clone()
    }
}

/// [`nn::Linear`] in the compute kind.
pub fn linear(layer: &nn::Linear, x: &Tensor) -> Tensor {
    if compute_kind().is_none() {
        return layer.forward(x);
    }
    let bias = layer.bs.as_ref().map(weight);
    lower(x).linear(&weight(&layer.ws), bias.as_ref())
}

/// [`nn::LayerNorm`] with epsilon `eps` (tch keeps its config private) in the compute kind;
/// libtorch's kernel accumulates the statistics in f32 for bf16 input.
pub fn layer_norm(layer: &nn::LayerNorm, x: &Tensor, eps: f64) -> Tensor {
    if compute_kind().is_none() {
        return layer.forward(x);
    }
    let (w, b) = (layer.ws.as_ref().map(weight), layer.bs.as_ref().map(weight));
    lower(x).layer_norm(
        layer.normalized_shape.as_slice(),
        w.as_ref(),
        b.as_ref(),
        eps,
        false,
    )
}

/// `silu(layer_norm(x))` over the last axis: in a scope on the CPU the fused autograd
/// function of [`super::norm_silu`] (reading the f32 master weights directly), else
/// [`layer_norm`] then SiLU.
pub fn layer_norm_silu(layer: &nn::LayerNorm, x: &Tensor, eps: f64) -> Tensor {
    let fused = compute_kind().is_some() && x.device() == tch::Device::Cpu;
    match (fused, &layer.ws, &layer.bs) {
        (true, Some(w), Some(b)) => {
            let shape = x.size();
            let c = shape.last().copied().unwrap_or(1);
            super::norm_silu::norm_silu(&lower(x).reshape([-1, c]), w, b, eps)
                .reshape(shape.as_slice())
        }
        _ => layer_norm(layer, x, eps).silu(),
    }
}

/// A square-stride [`nn::Conv2D`] (dilation 1, one group: the model's only kind) in the
/// compute kind; `stride` and `padding` must be the layer's own.
pub fn conv2d(layer: &nn::Conv2D, x: &Tensor, stride: i64, padding: i64) -> Tensor {
    if compute_kind().is_none() {
        return layer.forward(x);
    }
    let bias = layer.bs.as_ref().map(weight);
    lower(x).conv2d(
        &weight(&layer.ws),
        bias.as_ref(),
        [stride, stride],
        [padding, padding],
        [1, 1],
        1,
    )
}

/// A square-stride [`nn::ConvTranspose2D`] (dilation 1, one group) in the compute kind;
/// `stride`, `padding` and `output_padding` must be the layer's own.
pub fn conv_transpose2d(
    layer: &nn::ConvTranspose2D,
    x: &Tensor,
    stride: i64,
    padding: i64,
    output_padding: i64,
) -> Tensor {
    if compute_kind().is_none() {
        return layer.forward(x);
    }
    let bias = layer.bs.as_ref().map(weight);
    lower(x).conv_transpose2d(
        &weight(&layer.ws),
        bias.as_ref(),
        [stride, stride],
        [padding, padding],
        [output_padding, output_padding],
        1,
        [1, 1],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn bf16_linear_keeps_f32_weights_and_gradients_and_matches_f32() {
        tch::manual_seed(3);
        let vs = nn::VarStore::new(Device::Cpu);
        let layer = nn::linear(vs.root() / "l", 64, 32, Default::default());
        let x = Tensor::randn([8, 64], (Kind::Float, Device::Cpu));
        let exact = linear(&layer, &x);
        let mixed = compute_in(Some(Kind::BFloat16), || {
            let y = linear(&layer, &x);
            assert_eq!(y.kind(), Kind::BFloat16);
            float(&y)
        });
        assert_eq!(mixed.kind(), Kind::Float);
        let error = (&mixed - &exact).abs().max().double_value(&[]);
        let scale = exact.abs().max().double_value(&[]);
        assert!(error < 0.02 * scale, "bf16 error {error} vs scale {scale}");
        assert!(error > 0.0, "the bf16 path must actually run in bf16");
        mixed.sum(Kind::Float).backward();
        assert_eq!(layer.ws.kind(), Kind::Float);
        assert_eq!(layer.ws.grad().kind(), Kind::Float);
        assert!(layer.ws.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0);
        assert_eq!(compute_kind(), None, "the scope ends with the call");
    }

    #[test]
    fn a_weight_is_cast_once_per_scope_and_again_in_the_next() {
        let vs = nn::VarStore::new(Device::Cpu);
        let layer = nn::linear(vs.root() / "l", 4, 4, Default::default());
        let (first, second) = compute_in(Some(Kind::BFloat16), || {
            (weight(&layer.ws).data_ptr(), weight(&layer.ws).data_ptr())
        });
        assert_eq!(first, second, "one cast per scope");
        tch::no_grad(|| {
            let _ = layer.ws.shallow_clone().fill_(2.0);
        });
        let after = compute_in(Some(Kind::BFloat16), || weight(&layer.ws));
        assert_eq!(
            after.double_value(&[0, 0]),
            2.0,
            "a new scope sees new weights"
        );
    }
}
