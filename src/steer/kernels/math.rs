//! The row arithmetic every kernel shares: the exponential, sums and maxima, LayerNorm, SiLU,
//! loading and storing rows, and row layouts.

use super::{Element, MulAdd};

/// `e^x` for f32, branch-free (see the module docs). Below -87.3 it flushes towards 0, above
/// 88.3 it saturates at about 2.4e38; NaN stays NaN.
#[inline(always)]
pub fn exp<M: MulAdd>(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    const ROUND: f32 = 12_582_912.0; // 1.5 * 2^23: adding and subtracting rounds to an integer
    let x = x.clamp(-87.3, 88.3); // NaN stays NaN
    let shifted = x * LOG2E + ROUND;
    let n = shifted - ROUND;
    let r = M::mul_add(-n, LN2_LO, M::mul_add(-n, LN2_HI, x));
    let p = M::mul_add(1.987_569_1e-4f32, r, 1.398_199_9e-3);
    let p = M::mul_add(p, r, 8.333_452e-3);
    let p = M::mul_add(p, r, 4.166_579_6e-2);
    let p = M::mul_add(p, r, 0.166_666_65);
    let p = M::mul_add(p, r, 0.5);
    let e = M::mul_add(p * r, r, r) + 1.0;
    // 2^n from the integer sitting in the low mantissa bits of `shifted` (no float->int
    // conversion, which would not vectorize).
    e * f32::from_bits(
        shifted
            .to_bits()
            .wrapping_sub(0x4b40_0000)
            .wrapping_add(127)
            << 23,
    )
}

/// `x` limited to `[-limit, limit]` (NaN stays NaN).
#[inline(always)]
pub(super) fn clamp(x: f32, limit: f32) -> f32 {
    x.clamp(-limit, limit)
}

/// Sum of a slice in 16 independent lanes (vectorizable without reordering licence).
#[inline(always)]
pub(super) fn sum(values: &[f32]) -> f32 {
    let mut lanes = [0f32; 16];
    let chunks = values.chunks_exact(16);
    let tail: f32 = chunks.remainder().iter().sum();
    for chunk in chunks {
        for (lane, v) in lanes.iter_mut().zip(chunk) {
            *lane += v;
        }
    }
    lanes.iter().sum::<f32>() + tail
}

/// The largest value of a slice in 16 lanes (NaNs are skipped; they reach the result anyway
/// through the values computed from them).
#[inline(always)]
pub(super) fn max(values: &[f32]) -> f32 {
    let mut lanes = [f32::NEG_INFINITY; 16];
    let chunks = values.chunks_exact(16);
    let tail = chunks
        .remainder()
        .iter()
        .fold(f32::NEG_INFINITY, |m, v| m.max(*v));
    for chunk in chunks {
        for (lane, v) in lanes.iter_mut().zip(chunk) {
            *lane = lane.max(*v);
        }
    }
    lanes.iter().fold(tail, |m, v| m.max(*v))
}

/// LayerNorm of `row` in place: `(x - mean) / sqrt(var + eps) * gamma + beta`, with the
/// variance from the centred values (a one-pass `E[x^2] - E[x]^2` with two accumulators was
/// measured 2x slower here: it did not vectorize as well).
#[inline(always)]
pub(super) fn layer_norm<M: MulAdd>(row: &mut [f32], gamma: &[f32], beta: &[f32], eps: f32) {
    let n = row.len() as f32;
    let mean = sum(row) / n;
    for x in row.iter_mut() {
        *x -= mean;
    }
    let mut lanes = [0f32; 16];
    let chunks = row.chunks_exact(16);
    let tail: f32 = chunks.remainder().iter().map(|x| x * x).sum();
    for chunk in chunks {
        for (lane, v) in lanes.iter_mut().zip(chunk) {
            *lane = M::mul_add(*v, *v, *lane);
        }
    }
    let inv = 1.0 / ((lanes.iter().sum::<f32>() + tail) / n + eps).sqrt();
    for ((x, g), b) in row.iter_mut().zip(gamma).zip(beta) {
        *x = M::mul_add(*x * inv, *g, *b);
    }
}

/// `x * sigmoid(x)` over a row, in place.
#[inline(always)]
pub(super) fn silu<M: MulAdd>(row: &mut [f32]) {
    for x in row.iter_mut() {
        *x /= 1.0 + exp::<M>(-*x);
    }
}

/// LayerNorm with `norm`, then SiLU, of an f32 row in place: the tail of every kernel that
/// ends in a normalized, activated layer output.
#[inline(always)]
pub(super) fn norm_then_silu<M: MulAdd>(row: &mut [f32], norm: &Norm) {
    layer_norm::<M>(row, &norm.gamma, &norm.beta, norm.eps);
    silu::<M>(row);
}

/// `row += bias` where there is one.
#[inline(always)]
pub(super) fn add_bias(row: &mut [f32], bias: Option<&[f32]>) {
    if let Some(bias) = bias {
        for (x, b) in row.iter_mut().zip(bias) {
            *x += b;
        }
    }
}

#[inline(always)]
pub(super) fn load_row<T: Element>(dst: &mut [f32], src: &[T]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = s.load();
    }
}

/// `src` as f32 to work on in place: itself where it is f32 (then it is overwritten), else
/// converted into `scratch`.
#[inline(always)]
pub(super) fn f32_row<'a, T: Element>(src: &'a mut [T], scratch: &'a mut [f32]) -> &'a mut [f32] {
    if T::as_f32_mut(src).is_none() {
        load_row(scratch, src);
        return scratch;
    }
    // Asked twice because a borrow returned from one branch of a match cannot end in the
    // other (a known limit of the borrow checker); a no-op for f32.
    match T::as_f32_mut(src) {
        Some(row) => row,
        None => scratch,
    }
}

#[inline(always)]
pub(super) fn store_row<T: Element>(dst: &mut [T], src: &[f32]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = T::store(*s);
    }
}

/// The parameters of one LayerNorm.
#[derive(Debug, Clone)]
pub struct Norm {
    /// Per-feature scale.
    pub gamma: Vec<f32>,
    /// Per-feature shift.
    pub beta: Vec<f32>,
    /// The epsilon under the square root.
    pub eps: f32,
}

/// Row `r` of a row-major matrix with row stride `stride` and `width` columns from `offset`.
#[inline(always)]
pub(super) fn row<T>(data: &[T], r: usize, stride: usize, offset: usize, width: usize) -> &[T] {
    &data[r * stride + offset..][..width]
}

#[inline(always)]
pub(super) fn row_mut<T>(
    data: &mut [T],
    r: usize,
    stride: usize,
    offset: usize,
    width: usize,
) -> &mut [T] {
    &mut data[r * stride + offset..][..width]
}

/// A strided block of rows: `width` columns from `offset` in rows `stride` apart.
#[derive(Debug, Clone, Copy)]
pub struct Rows {
    /// Distance between two rows, in elements.
    pub stride: usize,
    /// First column.
    pub offset: usize,
    /// Columns per row.
    pub width: usize,
}

impl Rows {
    /// A dense `[rows, width]` block.
    pub fn dense(width: usize) -> Self {
        Self {
            stride: width,
            offset: 0,
            width,
        }
    }
}
