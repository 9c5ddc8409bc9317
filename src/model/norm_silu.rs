//! `SiLU(LayerNorm(x))` over rows as one autograd function for CPU training (`norm_silu.cpp`).
//!
//! Why: every encoder and decoder stage ends in a channel LayerNorm and SiLU, and a channel
//! LayerNorm normalizes rows of only 16-128 values (the channels of one pixel). libtorch's
//! LayerNorm kernels are built for long rows, and on the `small` preset's first stage (1M rows
//! of 16) they took a third of a training step (BENCHMARKS.md, "Measurements behind the code":
//! the figures and `bench/pytorch/train_step.py --profile`). The fused
//! function reads each row once forward and once backward, keeps the statistics in f32, and
//! recomputes the normalized row instead of storing it.
//!
//! Values and gradients match libtorch's `layer_norm` + `silu` within rounding (tests below, in
//! f32 and bf16). CPU tensors only; [`norm_silu`] falls back to libtorch's ops elsewhere.

use tch::Tensor;

#[repr(C)]
struct CTensor {
    _private: [u8; 0],
}

unsafe extern "C" {
    fn lps_norm_silu(
        out: *mut *mut CTensor,
        x: *const CTensor,
        weight: *const CTensor,
        bias: *const CTensor,
        eps: f64,
    ) -> *mut std::ffi::c_char;
    fn lps_norm_silu_free_error(error: *mut std::ffi::c_char);
}

/// `silu(layer_norm(x, [C], weight, bias, eps))` for `x` `[M, C]` (f32 or bf16); the result
/// has `x`'s kind. Gradients flow to `x`, `weight` and `bias`.
///
/// # Panics
/// On a shape or kind libtorch's function refuses (a bug in the caller, as for tch's own
/// ops): `x` not 2-d, `weight`/`bias` without `C` elements, `x` neither f32 nor bf16.
pub fn norm_silu(x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f64) -> Tensor {
    if x.device() != tch::Device::Cpu {
        let c = x.size().last().copied().unwrap_or(1);
        return x
            .layer_norm([c].as_slice(), Some(weight), Some(bias), eps, true)
            .silu();
    }
    let mut out: *mut CTensor = std::ptr::null_mut();
    // SAFETY: the handles are live tch tensors (`torch::Tensor*` on both sides); on success the
    // C++ side stores a new heap handle in `out`, which `Tensor::from_ptr` takes ownership of.
    let error = unsafe {
        lps_norm_silu(
            &mut out,
            x.as_ptr().cast(),
            weight.as_ptr().cast(),
            bias.as_ptr().cast(),
            eps,
        )
    };
    if !error.is_null() {
        // SAFETY: a non-null return is a NUL-terminated malloc'd string, freed once here.
        let message = unsafe { std::ffi::CStr::from_ptr(error) }
            .to_string_lossy()
            .into_owned();
        unsafe { lps_norm_silu_free_error(error) };
        panic!("norm_silu: {message}");
    }
    // SAFETY: `out` is the new handle written on success.
    unsafe { Tensor::from_ptr(out.cast()) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// libtorch's LayerNorm then SiLU.
    fn reference(x: &Tensor, g: &Tensor, b: &Tensor) -> Tensor {
        let c = x.size()[1];
        x.layer_norm([c].as_slice(), Some(g), Some(b), 1e-3, false)
            .silu()
    }

    /// Deterministic values in about [-scale, scale] (the tests share no global RNG state).
    fn wave(shape: &[i64], phase: f64, scale: f64) -> Tensor {
        let n: i64 = shape.iter().product();
        ((Tensor::arange(n, (Kind::Float, Device::Cpu)) * 0.731 + phase).sin() * scale)
            .reshape(shape)
    }

    /// Values and gradients (of x, weight, bias) of `f`, computed on inputs of `kind` and
    /// returned in f32.
    fn run(
        kind: Kind,
        inputs: &[Tensor; 4],
        f: &dyn Fn(&Tensor, &Tensor, &Tensor) -> Tensor,
    ) -> [Tensor; 4] {
        let leaf = |t: &Tensor| t.to_kind(kind).detach().set_requires_grad(true);
        let (x, g, b) = (leaf(&inputs[0]), leaf(&inputs[1]), leaf(&inputs[2]));
        let y = f(&x, &g, &b);
        assert_eq!(y.kind(), kind);
        (y.to_kind(Kind::Float) * &inputs[3])
            .sum(Kind::Float)
            .backward();
        [y.detach(), x.grad(), g.grad(), b.grad()].map(|t| t.to_kind(Kind::Float))
    }

    /// The fused function against libtorch's ops. In f32 both must agree within `tolerance`
    /// (relative to each tensor's largest magnitude). In bf16 both are compared with the f32
    /// result on the same (bf16-rounded) inputs: the fused error must be within `tolerance`
    /// and no more than twice libtorch's own bf16 error plus 1e-3.
    fn check(kind: Kind, rows: i64, c: i64, tolerance: f64) {
        let inputs = [
            wave(&[rows, c], 0.1, 3.0) + 0.5,
            wave(&[c], 1.3, 1.0),
            wave(&[c], 2.1, 1.0),
            wave(&[rows, c], 0.7, 1.0),
        ];
        let rounded = [0, 1, 2, 3].map(|i| inputs[i].to_kind(kind).to_kind(Kind::Float));
        let exact = run(Kind::Float, &rounded, &reference);
        let fused = run(kind, &inputs, &|x, g, b| norm_silu(x, g, b, 1e-3));
        let libtorch = run(kind, &inputs, &|x, g, b| {
            reference(x, &g.to_kind(kind), &b.to_kind(kind))
        });
        let relative = |a: &Tensor, e: &Tensor| {
            let scale = e.abs().max().double_value(&[]).max(1e-6);
            (a - e).abs().max().double_value(&[]) / scale
        };
        for (i, name) in ["values", "grad x", "grad weight", "grad bias"]
            .iter()
            .enumerate()
        {
            let ours = relative(&fused[i], &exact[i]);
            let theirs = relative(&libtorch[i], &exact[i]);
            assert!(ours < tolerance, "{kind:?} {name}: relative error {ours}");
            if kind != Kind::Float {
                assert!(
                    ours <= 2.0 * theirs + 1e-3,
                    "{kind:?} {name}: fused error {ours} vs libtorch's {theirs}"
                );
            }
        }
    }

    #[test]
    fn matches_libtorch_in_f32_on_short_and_long_rows() {
        check(Kind::Float, 1000, 16, 1e-4);
        check(Kind::Float, 77, 128, 1e-4);
        check(Kind::Float, 5, 7, 1e-4);
    }

    #[test]
    fn matches_libtorch_in_bf16() {
        check(Kind::BFloat16, 1000, 16, 0.03);
        check(Kind::BFloat16, 77, 128, 0.03);
    }

    #[test]
    fn refuses_a_wrong_shape_with_a_message() {
        let x = Tensor::zeros([2, 3, 4], (Kind::Float, Device::Cpu));
        let g = Tensor::ones([4], (Kind::Float, Device::Cpu));
        let caught = std::panic::catch_unwind(|| norm_silu(&x, &g, &g, 1e-3));
        let message = caught
            .err()
            .and_then(|e| e.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        assert!(message.contains("[M, C]"), "{message}");
    }
}

#[cfg(test)]
mod timing {
    use super::*;
    use tch::{Device, Kind};

    /// `cargo test --release --lib norm_silu_timing -- --ignored --nocapture`: fused against
    /// libtorch's ops, forward + backward, on the first stage's shape.
    #[test]
    #[ignore]
    fn norm_silu_timing() {
        for threads in [1, 2] {
            tch::set_num_threads(threads);
            for kind in [Kind::Float, Kind::BFloat16] {
                let x = Tensor::randn([1 << 20, 16], (Kind::Float, Device::Cpu))
                    .to_kind(kind)
                    .set_requires_grad(true);
                let g = Tensor::ones([16], (Kind::Float, Device::Cpu)).set_requires_grad(true);
                let b = Tensor::zeros([16], (Kind::Float, Device::Cpu)).set_requires_grad(true);
                let time = |f: &dyn Fn() -> Tensor| {
                    let run = || {
                        let y = f();
                        y.to_kind(Kind::Float).sum(Kind::Float).backward();
                    };
                    run();
                    let start = std::time::Instant::now();
                    for _ in 0..5 {
                        run();
                    }
                    start.elapsed().as_secs_f64() * 1e3 / 5.0
                };
                let fused = time(&|| norm_silu(&x, &g, &b, 1e-3));
                let native = time(&|| {
                    x.layer_norm(
                        [16].as_slice(),
                        Some(&g.to_kind(kind)),
                        Some(&b.to_kind(kind)),
                        1e-3,
                        false,
                    )
                    .silu()
                });
                println!(
                    "{threads} threads {kind:?} [1M, 16]: fused {fused:.1} ms, libtorch {native:.1} ms"
                );
            }
        }
    }
}
