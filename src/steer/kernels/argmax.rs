//! The argmax of every categorical of a row of logits: AVX-512 where the CPU has it, else the
//! portable dispatched kernel.

use super::math::*;
use super::{Element, Fused, MulAdd, Separate};

/// The most likely class of each of `groups` categoricals of `classes` classes per row of
/// `logits + bias` (`logits` `[rows, groups * classes]`, `bias` one row or none), as flat
/// indices `g * classes + class` (the first on ties), written to `index` (`[rows, groups]`)
/// and to `history` (rows `stride` apart).
#[allow(clippy::too_many_arguments)]
pub fn argmax_groups<T: Element>(
    rows: usize,
    logits: &[T],
    bias: Option<&[f32]>,
    groups: usize,
    classes: usize,
    index: &mut [i32],
    history: &mut [i32],
    history_rows: Rows,
) {
    #[cfg(target_arch = "x86_64")]
    if classes.is_multiple_of(16)
        && classes <= 64
        && super::simd::active() == super::simd::Simd::Avx512
    {
        // SAFETY: the CPU has every feature the function was compiled for (`active` is at most
        // what it has).
        return unsafe {
            argmax_groups_avx512(
                rows,
                logits,
                bias,
                groups,
                classes,
                index,
                history,
                history_rows,
            )
        };
    }
    argmax_groups_portable(
        rows,
        logits,
        bias,
        groups,
        classes,
        index,
        history,
        history_rows,
    )
}

/// [`argmax_groups`] for `classes` a multiple of 16 up to 64: per group, the maximum of 16-wide
/// vector maxima, then the first lane equal to it from the comparison masks (no branch).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn argmax_groups_avx512<T: Element>(
    rows: usize,
    logits: &[T],
    bias: Option<&[f32]>,
    groups: usize,
    classes: usize,
    index: &mut [i32],
    history: &mut [i32],
    history_rows: Rows,
) {
    use std::arch::x86_64::{
        _mm512_cmpeq_ps_mask, _mm512_loadu_ps, _mm512_max_ps, _mm512_reduce_max_ps, _mm512_set1_ps,
    };
    let width = groups * classes;
    let mut scratch = vec![0f32; width];
    for r in 0..rows {
        load_row(&mut scratch, &logits[r * width..][..width]);
        add_bias(&mut scratch, bias);
        let out = &mut index[r * groups..][..groups];
        for (g, (slot, group)) in out
            .iter_mut()
            .zip(scratch.chunks_exact(classes))
            .enumerate()
        {
            let chunks = group.chunks_exact(16);
            // SAFETY (all loads): every chunk is 16 f32s long.
            let mut vector_max = unsafe { _mm512_loadu_ps(group.as_ptr()) };
            for chunk in chunks.clone().skip(1) {
                vector_max = _mm512_max_ps(vector_max, unsafe { _mm512_loadu_ps(chunk.as_ptr()) });
            }
            let target = _mm512_set1_ps(_mm512_reduce_max_ps(vector_max));
            // All chunks' equality masks in one word; its lowest set bit is the first maximum.
            let mut mask = 0u64;
            for (c, chunk) in chunks.enumerate() {
                mask |= u64::from(_mm512_cmpeq_ps_mask(
                    unsafe { _mm512_loadu_ps(chunk.as_ptr()) },
                    target,
                )) << (16 * c);
            }
            let best = if mask == 0 {
                0
            } else {
                mask.trailing_zeros() as usize
            };
            *slot = (g * classes + best) as i32;
        }
        row_mut(history, r, history_rows.stride, history_rows.offset, groups).copy_from_slice(out);
    }
}

dispatched! {
    /// The most likely class of each of `groups` categoricals of `classes` classes per row of
    /// `logits` (`[rows, groups * classes]`), as flat indices `g * classes + class` (the first
    /// on ties), written to `index` (`[rows, groups]`) and to `history` (rows `stride` apart).
    /// Portable version; [`argmax_groups`] picks the AVX-512 one where it can.
    pub fn argmax_groups_portable<T: Element>(rows: usize, logits: &[T], bias: Option<&[f32]>, groups: usize, classes: usize, index: &mut [i32], history: &mut [i32], history_rows: Rows) => argmax_groups_body
}

#[inline(always)]
#[allow(clippy::too_many_arguments, clippy::extra_unused_type_parameters)]
pub(super) fn argmax_groups_body<T: Element, M: MulAdd>(
    rows: usize,
    logits: &[T],
    bias: Option<&[f32]>,
    groups: usize,
    classes: usize,
    index: &mut [i32],
    history: &mut [i32],
    history_rows: Rows,
) {
    let mut scratch = vec![0f32; groups * classes];
    for r in 0..rows {
        load_row(
            &mut scratch,
            &logits[r * groups * classes..][..groups * classes],
        );
        add_bias(&mut scratch, bias);
        let out = &mut index[r * groups..][..groups];
        for (g, (slot, group)) in out
            .iter_mut()
            .zip(scratch.chunks_exact(classes))
            .enumerate()
        {
            // The maximum in 16 lanes, then its first position: one unpredictable branch per
            // group instead of one per class.
            let best_value = max(group);
            let best = group.iter().position(|v| *v == best_value).unwrap_or(0);
            *slot = (g * classes + best) as i32;
        }
        row_mut(history, r, history_rows.stride, history_rows.offset, groups).copy_from_slice(out);
    }
}
