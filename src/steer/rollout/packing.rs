//! Weight layouts for the fused rollout's products: output columns padded to a multiple the
//! bf16 kernels run fastest at, and the per-step weights packed for the block (brgemm) bf16
//! products where the CPU and the shapes allow.

use super::block::elements;
use super::{Packed, Weights, to_f32_vec};
use crate::error::{Error, Result};
use crate::steer::brgemm::PackedWeight;
use crate::steer::kernels::Bf16;
use tch::Tensor;

/// Columns a product's output is padded to: a multiple of 16, where libtorch's bf16 `mm` is
/// fastest (a 255-column product is slower than a 256-column one: BENCHMARKS.md,
/// "Measurements behind the code").
const PADDED_MULTIPLE: usize = 16;

/// `t` (`[K, N]`) with zero columns appended up to the next multiple of [`PADDED_MULTIPLE`].
pub(super) fn padded_columns(t: &Tensor) -> Tensor {
    let n = t.size()[1] as usize;
    let extra = (n.next_multiple_of(PADDED_MULTIPLE) - n) as i64;
    if extra == 0 {
        return t.shallow_clone();
    }
    Tensor::cat(
        &[
            t.shallow_clone(),
            Tensor::zeros([t.size()[0], extra], (t.kind(), t.device())),
        ],
        1,
    )
    .contiguous()
}

/// The three per-step weights packed, if the CPU and their shapes allow (all or none).
pub(super) fn pack(w: &Weights) -> Result<Option<Packed>> {
    let one = |t: &Tensor| -> Result<Option<PackedWeight>> {
        let (k, n) = match t.size().as_slice() {
            [k, n] => (*k as usize, *n as usize),
            other => {
                return Err(Error::internal(
                    "bundle",
                    format!("a rollout weight has shape {other:?}, not [K, N]"),
                ));
            }
        };
        PackedWeight::new(elements::<Bf16>(t), k, n)
    };
    Ok(match (one(&w.gru_t)?, one(&w.out_t)?, one(&w.logits_t)?) {
        (Some(gru), Some(out), Some(logits)) => Some(Packed {
            gru,
            out,
            logits,
            logits_bias: to_f32_vec(&w.logits_bias)?,
        }),
        _ => None,
    })
}
