//! Fused row kernels for the CPU rollout (issue 10): the elementwise work between the GEMMs of
//! one imagination step, done in one pass per row instead of one libtorch op per tensor.
//!
//! libtorch runs every elementwise op as its own pass over memory, and in bf16 each pass also
//! converts to f32 and back: in a `torch.profiler` run of this rollout in PyTorch the ops
//! between the GEMMs took most of the time (BENCHMARKS.md, "Measurements behind the code";
//! "Issue 10, second pass" has the end-to-end effect). Here each kernel reads a row once
//! into an f32 scratch row, does all of its work there (LayerNorm, SiLU, the GRU gates, a
//! one-hot product as a sum of table rows, the argmax of every categorical, the two-hot mean)
//! and writes the result once, in f32 or bf16.
//!
//! The transcendental functions use one exponential, [`exp`]: Cody-Waite range reduction to
//! `r` in `[-ln2/2, ln2/2]` and a degree-6 polynomial (the classic `expf` scheme of the Cephes
//! library), written branch-free so the compiler vectorizes it. Its relative error is about
//! 2e-7 (tested against `f32::exp`). Every kernel is compiled three times, plain, for AVX2+FMA
//! and for AVX-512, and the widest the CPU has is picked at run time, unless capped
//! ([`simd`]: `LPS_SIMD=plain|avx2`).

/// Generates a public kernel that picks, once per call, the widest compiled variant of `body`.
macro_rules! dispatched {
    ($(#[$doc:meta])* pub fn $name:ident<$($g:ident: Element),*>($($arg:ident: $ty:ty),* $(,)?) => $body:ident) => {
        $(#[$doc])*
        #[allow(clippy::too_many_arguments)]
        pub fn $name<$($g: Element),*>($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn wide<$($g: Element),*>($($arg: $ty),*) { $body::<$($g,)* Fused>($($arg),*) }
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn avx2<$($g: Element),*>($($arg: $ty),*) { $body::<$($g,)* Fused>($($arg),*) }
                match $crate::steer::kernels::simd::active() {
                    // SAFETY: `active` is at most what the CPU has (`Simd::detected`).
                    $crate::steer::kernels::simd::Simd::Avx512 => return unsafe { wide::<$($g),*>($($arg),*) },
                    // SAFETY: as above.
                    $crate::steer::kernels::simd::Simd::Avx2 => return unsafe { avx2::<$($g),*>($($arg),*) },
                    $crate::steer::kernels::simd::Simd::Plain => {}
                }
            }
            $body::<$($g,)* Separate>($($arg),*)
        }
    };
}

mod argmax;
#[cfg(test)]
mod bf16_tests;
mod element;
mod math;
mod rows;
pub mod simd;
#[cfg(test)]
mod tests;

pub use argmax::{argmax_groups, argmax_groups_portable};
pub use element::{Bf16, Element, Fused, MulAdd, Separate};
pub use math::{Norm, Rows, exp};
pub use rows::{embed_norm_silu, gru_update, norm_silu, norm_silu_into, twohot_mean};
