//! The fused row kernels between the GEMMs of one imagination step: embedding sums with
//! LayerNorm and SiLU, the GRU update, and the two-hot mean of the value head.

use super::math::*;
use super::{Element, Fused, MulAdd, Separate};

dispatched! {
    /// For each of `rows` rows: `base[r] + sum_g table[index[r, g]]` (a one-hot product as a
    /// sum of table rows; `table` is `[classes, width]`, `index` holds `groups` flat class
    /// indices per row), then LayerNorm and SiLU, written to `out[r]`.
    pub fn embed_norm_silu<B: Element, T: Element>(rows: usize, base: &[B], base_rows: Rows, table: &[T], index: &[i32], groups: usize, norm: &Norm, out: &mut [T], out_rows: Rows) => embed_norm_silu_body
}

/// Columns summed in registers at once by [`embed_norm_silu`].
pub(super) const BLOCK: usize = 64;

#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn embed_norm_silu_body<B: Element, T: Element, M: MulAdd>(
    rows: usize,
    base: &[B],
    base_rows: Rows,
    table: &[T],
    index: &[i32],
    groups: usize,
    norm: &Norm,
    out: &mut [T],
    out_rows: Rows,
) {
    let width = out_rows.width;
    let mut scratch = vec![0f32; width];
    for r in 0..rows {
        load_row(
            &mut scratch,
            row(base, r, base_rows.stride, base_rows.offset, width),
        );
        let classes = &index[r * groups..(r + 1) * groups];
        // BLOCK columns at a time, summed over all groups in registers and stored once.
        let mut blocks = scratch.chunks_exact_mut(BLOCK);
        for (b, block) in (&mut blocks).enumerate() {
            let mut acc = [0f32; BLOCK];
            acc.copy_from_slice(block);
            for &class in classes {
                let entry = &table[class as usize * width + b * BLOCK..][..BLOCK];
                for (a, t) in acc.iter_mut().zip(entry) {
                    *a += t.load();
                }
            }
            block.copy_from_slice(&acc);
        }
        let done = width - blocks.into_remainder().len();
        for &class in classes {
            let entry = &table[class as usize * width..][done..width];
            for (s, t) in scratch[done..].iter_mut().zip(entry) {
                *s += t.load();
            }
        }
        norm_then_silu::<M>(&mut scratch, norm);
        store_row(
            row_mut(out, r, out_rows.stride, out_rows.offset, width),
            &scratch,
        );
    }
}

dispatched! {
    /// LayerNorm then SiLU of each row of `data` (`[rows, width]`) in place.
    pub fn norm_silu<T: Element>(rows: usize, data: &mut [T], width: usize, norm: &Norm) => norm_silu_body
}

#[inline(always)]
pub(super) fn norm_silu_body<T: Element, M: MulAdd>(
    rows: usize,
    data: &mut [T],
    width: usize,
    norm: &Norm,
) {
    let mut scratch = vec![0f32; width];
    for r in 0..rows {
        let target = &mut data[r * width..][..width];
        load_row(&mut scratch, target);
        norm_then_silu::<M>(&mut scratch, norm);
        store_row(target, &scratch);
    }
}

dispatched! {
    /// LayerNorm then SiLU of each row of `input` (`[rows, width]`, f32 or `T`), written to
    /// `out` (`[rows, width]`).
    /// An f32 `input` is overwritten (normalized in place, which saves a copy per row).
    pub fn norm_silu_into<P: Element, T: Element>(rows: usize, input: &mut [P], width: usize, norm: &Norm, out: &mut [T]) => norm_silu_into_body
}

#[inline(always)]
pub(super) fn norm_silu_into_body<P: Element, T: Element, M: MulAdd>(
    rows: usize,
    input: &mut [P],
    width: usize,
    norm: &Norm,
    out: &mut [T],
) {
    let mut scratch = vec![0f32; width];
    for r in 0..rows {
        let values = f32_row(&mut input[r * width..][..width], &mut scratch);
        norm_then_silu::<M>(values, norm);
        store_row(&mut out[r * width..][..width], values);
    }
}

dispatched! {
    /// The GRU update of DreamerV3 from the gate pre-activations `parts` (`[rows, 3 D]`, the
    /// product of `[x, h]` with the GRU weight): LayerNorm over all `3 D`, split into reset,
    /// candidate and update, `h' = h + sigmoid(update - 1) (tanh(sigmoid(reset) candidate) - h)`.
    /// Reads `h` from `state` and writes `h'` back there, to `dense` (`[rows, D]`) and to
    /// `history` (another strided block). `parts` may be f32 (a packed bf16 product's output;
    /// then it is overwritten: normalized in place, which saves a copy per row) or the
    /// state's type.
    pub fn gru_update<P: Element, T: Element>(rows: usize, parts: &mut [P], deter: usize, norm: &Norm, state: &mut [T], state_rows: Rows, dense: &mut [T], history: &mut [T], history_rows: Rows) => gru_update_body
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn gru_update_body<P: Element, T: Element, M: MulAdd>(
    rows: usize,
    parts: &mut [P],
    deter: usize,
    norm: &Norm,
    state: &mut [T],
    state_rows: Rows,
    dense: &mut [T],
    history: &mut [T],
    history_rows: Rows,
) {
    let mut scratch = vec![0f32; 3 * deter];
    let mut h = vec![0f32; deter];
    for r in 0..rows {
        let gates = f32_row(&mut parts[r * 3 * deter..][..3 * deter], &mut scratch);
        layer_norm::<M>(gates, &norm.gamma, &norm.beta, norm.eps);
        let state_row = row_mut(state, r, state_rows.stride, state_rows.offset, deter);
        load_row(&mut h, state_row);
        let (reset, rest) = gates.split_at(deter);
        let (candidate, update) = rest.split_at(deter);
        for (((h, reset), candidate), update) in h.iter_mut().zip(reset).zip(candidate).zip(update)
        {
            // h' = h + sigmoid(u - 1) (tanh(y) - h), y = sigmoid(reset) candidate, with two
            // divisions instead of three (divisions bound this loop): tanh(y) = (1 - e)/(1 + e)
            // with e = exp(-2y), sigmoid(u - 1) = 1/(1 + f) with f = exp(1 - u), so
            // h' = h + (1 - e - h (1 + e)) / ((1 + e)(1 + f)). Both exponents are clamped to
            // +-30, where tanh and sigmoid are already +-1 or 0 to f32 precision, so the
            // product of the denominators cannot overflow.
            let y = candidate / (1.0 + exp::<M>(-reset));
            let e = exp::<M>(clamp(-2.0 * y, 30.0));
            let f = exp::<M>(clamp(1.0 - update, 30.0));
            *h += (1.0 - e - *h * (1.0 + e)) / ((1.0 + e) * (1.0 + f));
        }
        store_row(state_row, &h);
        let stored = &mut dense[r * deter..][..deter];
        store_row(stored, &h);
        row_mut(history, r, history_rows.stride, history_rows.offset, deter)
            .copy_from_slice(stored);
    }
}

dispatched! {
    /// The expected value of each row's two-hot distribution: `symexp(sum softmax(logits) bins)`
    /// for `logits` rows `stride` elements apart, each starting with its `bins.len()` logits
    /// (a padded product output has more columns), written to `out` (`[rows]`).
    pub fn twohot_mean<T: Element>(rows: usize, logits: &[T], stride: usize, bins: &[f32], out: &mut [f32]) => twohot_mean_body
}

#[inline(always)]
pub(super) fn twohot_mean_body<T: Element, M: MulAdd>(
    rows: usize,
    logits: &[T],
    stride: usize,
    bins: &[f32],
    out: &mut [f32],
) {
    let width = bins.len();
    let mut scratch = vec![0f32; width];
    for (r, slot) in out.iter_mut().enumerate().take(rows) {
        load_row(&mut scratch, row(logits, r, stride, 0, width));
        let max = max(&scratch);
        for x in scratch.iter_mut() {
            *x = exp::<M>(*x - max);
        }
        let total = sum(&scratch);
        for (x, b) in scratch.iter_mut().zip(bins) {
            *x *= b;
        }
        let y = sum(&scratch) / total;
        *slot = y.signum() * (y.abs().exp() - 1.0);
    }
}
