//! Fused row kernels for the CPU rollout (issue 10): the elementwise work between the GEMMs of
//! one imagination step, done in one pass per row instead of one libtorch op per tensor.
//!
//! libtorch runs every elementwise op as its own pass over memory, and in bf16 each pass also
//! converts to f32 and back: in a one-off `torch.profiler` run of this rollout in PyTorch
//! (`paper`, bf16, B = 400, H = 16, one thread, AMX CPU) the ops between the GEMMs took 87 of
//! 141 ms (BENCHMARKS.md "Issue 10, second pass" has the end-to-end effect). Here each kernel reads a row once
//! into an f32 scratch row, does all of its work there (LayerNorm, SiLU, the GRU gates, a
//! one-hot product as a sum of table rows, the argmax of every categorical, the two-hot mean)
//! and writes the result once, in f32 or bf16.
//!
//! The transcendental functions use one exponential, [`exp`]: Cody-Waite range reduction to
//! `r` in `[-ln2/2, ln2/2]` and a degree-6 polynomial (the classic `expf` scheme of the Cephes
//! library), written branch-free so the compiler vectorizes it. Its relative error is about
//! 2e-7 (tested against `f32::exp`). Every kernel is compiled three times, plain, for AVX2+FMA
//! and for AVX-512, and the widest the CPU has is picked at run time.

/// An element type the kernels read and write: f32, or bf16 stored as its 16 bits.
pub trait Element: Copy + Send + Sync + 'static {
    /// The value as f32.
    fn load(self) -> f32;
    /// The nearest representable value (round to nearest, ties to even; NaN stays NaN).
    fn store(value: f32) -> Self;
    /// The slice itself where the elements are f32 (so a kernel can work on it in place
    /// instead of copying it to a scratch row), else `None`.
    fn as_f32_mut(slice: &mut [Self]) -> Option<&mut [f32]>;
}

impl Element for f32 {
    #[inline(always)]
    fn load(self) -> f32 {
        self
    }
    #[inline(always)]
    fn store(value: f32) -> Self {
        value
    }
    #[inline(always)]
    fn as_f32_mut(slice: &mut [Self]) -> Option<&mut [f32]> {
        Some(slice)
    }
}

/// A bfloat16 value: the upper 16 bits of an f32 (libtorch's `BFloat16` layout).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(transparent)]
pub struct Bf16(pub u16);

impl Element for Bf16 {
    #[inline(always)]
    fn load(self) -> f32 {
        f32::from_bits((self.0 as u32) << 16)
    }
    #[inline(always)]
    fn store(value: f32) -> Self {
        // Integer-only, so it vectorizes: round to nearest even, quiet NaNs stay NaN.
        let bits = value.to_bits();
        let rounded = bits.wrapping_add(0x7fff + ((bits >> 16) & 1)) >> 16;
        let is_nan = (bits & 0x7fff_ffff) > 0x7f80_0000;
        Bf16(if is_nan {
            (bits >> 16) | 0x0040
        } else {
            rounded
        } as u16)
    }
    #[inline(always)]
    fn as_f32_mut(_: &mut [Self]) -> Option<&mut [f32]> {
        None
    }
}

/// How `a * b + c` is computed: one fused instruction where the CPU has FMA (the AVX2 and
/// AVX-512 variants), a multiply and an add elsewhere (where `f32::mul_add` would be a slow
/// software call).
pub trait MulAdd {
    /// `a * b + c`.
    fn mul_add(a: f32, b: f32, c: f32) -> f32;
}

/// [`MulAdd`] as one fused multiply-add.
#[derive(Debug, Clone, Copy)]
pub struct Fused;

impl MulAdd for Fused {
    #[inline(always)]
    fn mul_add(a: f32, b: f32, c: f32) -> f32 {
        a.mul_add(b, c)
    }
}

/// [`MulAdd`] as a multiply then an add.
#[derive(Debug, Clone, Copy)]
pub struct Separate;

impl MulAdd for Separate {
    #[inline(always)]
    fn mul_add(a: f32, b: f32, c: f32) -> f32 {
        a * b + c
    }
}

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
fn clamp(x: f32, limit: f32) -> f32 {
    x.clamp(-limit, limit)
}

/// Sum of a slice in 16 independent lanes (vectorizable without reordering licence).
#[inline(always)]
fn sum(values: &[f32]) -> f32 {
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
fn max(values: &[f32]) -> f32 {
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
fn layer_norm<M: MulAdd>(row: &mut [f32], gamma: &[f32], beta: &[f32], eps: f32) {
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
fn silu<M: MulAdd>(row: &mut [f32]) {
    for x in row.iter_mut() {
        *x /= 1.0 + exp::<M>(-*x);
    }
}

/// LayerNorm with `norm`, then SiLU, of an f32 row in place: the tail of every kernel that
/// ends in a normalized, activated layer output.
#[inline(always)]
fn norm_then_silu<M: MulAdd>(row: &mut [f32], norm: &Norm) {
    layer_norm::<M>(row, &norm.gamma, &norm.beta, norm.eps);
    silu::<M>(row);
}

/// `row += bias` where there is one.
#[inline(always)]
fn add_bias(row: &mut [f32], bias: Option<&[f32]>) {
    if let Some(bias) = bias {
        for (x, b) in row.iter_mut().zip(bias) {
            *x += b;
        }
    }
}

#[inline(always)]
fn load_row<T: Element>(dst: &mut [f32], src: &[T]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d = s.load();
    }
}

/// `src` as f32 to work on in place: itself where it is f32 (then it is overwritten), else
/// converted into `scratch`.
#[inline(always)]
fn f32_row<'a, T: Element>(src: &'a mut [T], scratch: &'a mut [f32]) -> &'a mut [f32] {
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
fn store_row<T: Element>(dst: &mut [T], src: &[f32]) {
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
fn row<T>(data: &[T], r: usize, stride: usize, offset: usize, width: usize) -> &[T] {
    &data[r * stride + offset..][..width]
}

#[inline(always)]
fn row_mut<T>(data: &mut [T], r: usize, stride: usize, offset: usize, width: usize) -> &mut [T] {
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
                if std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("avx512bw") && std::arch::is_x86_feature_detected!("avx512vl") {
                    // SAFETY: the CPU has every feature `wide` was compiled for.
                    return unsafe { wide::<$($g),*>($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                    // SAFETY: the CPU has every feature `avx2` was compiled for.
                    return unsafe { avx2::<$($g),*>($($arg),*) };
                }
            }
            $body::<$($g,)* Separate>($($arg),*)
        }
    };
}

dispatched! {
    /// For each of `rows` rows: `base[r] + sum_g table[index[r, g]]` (a one-hot product as a
    /// sum of table rows; `table` is `[classes, width]`, `index` holds `groups` flat class
    /// indices per row), then LayerNorm and SiLU, written to `out[r]`.
    pub fn embed_norm_silu<B: Element, T: Element>(rows: usize, base: &[B], base_rows: Rows, table: &[T], index: &[i32], groups: usize, norm: &Norm, out: &mut [T], out_rows: Rows) => embed_norm_silu_body
}

/// Columns summed in registers at once by [`embed_norm_silu`].
const BLOCK: usize = 64;

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn embed_norm_silu_body<B: Element, T: Element, M: MulAdd>(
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
fn norm_silu_body<T: Element, M: MulAdd>(rows: usize, data: &mut [T], width: usize, norm: &Norm) {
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
fn norm_silu_into_body<P: Element, T: Element, M: MulAdd>(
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
fn gru_update_body<P: Element, T: Element, M: MulAdd>(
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
        && std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512bw")
        && std::arch::is_x86_feature_detected!("avx512vl")
    {
        // SAFETY: the CPU has every feature the function was compiled for.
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
fn argmax_groups_body<T: Element, M: MulAdd>(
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

dispatched! {
    /// The expected value of each row's two-hot distribution: `symexp(sum softmax(logits) bins)`
    /// for `logits` rows `stride` elements apart, each starting with its `bins.len()` logits
    /// (a padded product output has more columns), written to `out` (`[rows]`).
    pub fn twohot_mean<T: Element>(rows: usize, logits: &[T], stride: usize, bins: &[f32], out: &mut [f32]) => twohot_mean_body
}

#[inline(always)]
fn twohot_mean_body<T: Element, M: MulAdd>(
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_matches_the_standard_library() {
        let mut worst = 0f32;
        let mut x = -80.0f32;
        while x < 80.0 {
            for approx in [exp::<Separate>(x), exp::<Fused>(x)] {
                worst = worst.max(((approx - x.exp()) / x.exp()).abs());
            }
            x += 0.0137;
        }
        assert!(worst < 5e-7, "worst relative error {worst}");
        assert!(exp::<Separate>(f32::NAN).is_nan());
        assert!(
            exp::<Separate>(-1000.0) < 1e-37
                && exp::<Separate>(1000.0) > 1e38
                && exp::<Separate>(1000.0).is_finite()
        );
    }

    #[test]
    fn bf16_round_trips_like_libtorch() {
        let values = [
            0.0f32,
            1.0,
            -2.5,
            1.0 + 1.0 / 256.0,
            1.234_567_8,
            1e-20,
            -7.7e30,
        ];
        let host = tch::Tensor::from_slice(&values).to_kind(tch::Kind::BFloat16);
        let bits: Vec<i16> = Vec::try_from(host.view_dtype(tch::Kind::Int16)).expect("bits");
        for (v, b) in values.iter().zip(bits) {
            assert_eq!(Bf16::store(*v).0, b as u16, "{v}");
            assert_eq!(
                Bf16(b as u16).load(),
                tch::Tensor::from_slice(&[*v])
                    .to_kind(tch::Kind::BFloat16)
                    .double_value(&[0]) as f32
            );
        }
        assert!(Bf16::store(f32::NAN).load().is_nan());
    }

    #[test]
    fn argmax_takes_the_first_maximum_of_each_group() {
        let logits = [
            1.0f32, 3.0, 3.0, 0.0, /* row 0 group 1 */ -1.0, -2.0, -0.5, -0.5,
        ];
        let mut index = [0i32; 2];
        let mut history = [0i32; 6];
        argmax_groups(
            1,
            &logits,
            None,
            2,
            4,
            &mut index,
            &mut history,
            Rows {
                stride: 6,
                offset: 2,
                width: 2,
            },
        );
        assert_eq!(index, [1, 6]);
        assert_eq!(history, [0, 0, 1, 6, 0, 0]);
    }

    /// 16-, 32- and 64-class groups take the AVX-512 path where the CPU has it, 80 the portable
    /// one: both agree with a plain scan, ties (few distinct values) included.
    #[test]
    fn both_argmax_paths_agree_with_a_plain_scan() {
        let mut next = crate::api::noise(7);
        for classes in [16usize, 32, 64, 80] {
            let groups = 3;
            let logits: Vec<f32> = (0..2 * groups * classes)
                .map(|_| (next() * 7.0).floor())
                .collect();
            let (mut dispatched, mut portable, mut sink) = (
                vec![0i32; 2 * groups],
                vec![0i32; 2 * groups],
                vec![0i32; 2 * groups],
            );
            // The logits lowered by a shift, and the shift as the bias: the same maxima (exact:
            // small integers).
            let shift: Vec<f32> = (0..groups * classes).map(|i| (i % 3) as f32).collect();
            let shifted: Vec<f32> = logits
                .iter()
                .enumerate()
                .map(|(i, v)| v - shift[i % (groups * classes)])
                .collect();
            argmax_groups(
                2,
                &logits,
                None,
                groups,
                classes,
                &mut dispatched,
                &mut sink,
                Rows::dense(groups),
            );
            argmax_groups_portable(
                2,
                &logits,
                None,
                groups,
                classes,
                &mut portable,
                &mut sink,
                Rows::dense(groups),
            );
            let (mut biased, mut biased_portable) =
                (vec![0i32; 2 * groups], vec![0i32; 2 * groups]);
            argmax_groups(
                2,
                &shifted,
                Some(&shift),
                groups,
                classes,
                &mut biased,
                &mut sink,
                Rows::dense(groups),
            );
            argmax_groups_portable(
                2,
                &shifted,
                Some(&shift),
                groups,
                classes,
                &mut biased_portable,
                &mut sink,
                Rows::dense(groups),
            );
            let scan: Vec<i32> = logits
                .chunks(classes)
                .enumerate()
                .map(|(i, group)| {
                    let best = group.iter().cloned().fold(f32::MIN, f32::max);
                    ((i % groups) * classes + group.iter().position(|v| *v == best).unwrap_or(0))
                        as i32
                })
                .collect();
            assert_eq!(dispatched, scan, "{classes} classes");
            assert_eq!(portable, scan, "{classes} classes");
            assert_eq!(biased, scan, "{classes} classes, bias");
            assert_eq!(biased_portable, scan, "{classes} classes, bias");
        }
    }
}

#[cfg(test)]
mod timing {
    use super::*;

    /// `cargo test --release --lib kernel_timing -- --ignored --nocapture`: each kernel on
    /// `paper`-sized rows, for tuning.
    #[test]
    #[ignore]
    fn kernel_timing() {
        let (rows, width, groups, classes) = (6400usize, 512usize, 32usize, 32usize);
        let mut next = crate::api::noise(1);
        let table: Vec<Bf16> = (0..groups * classes * width)
            .map(|_| Bf16::store(next() - 0.5))
            .collect();
        let base: Vec<Bf16> = (0..rows * width)
            .map(|_| Bf16::store(next() - 0.5))
            .collect();
        let index: Vec<i32> = (0..rows * groups)
            .map(|i| {
                ((i % groups) * classes) as i32 + (next() * classes as f32) as i32 % classes as i32
            })
            .collect();
        let norm = Norm {
            gamma: vec![1.0; 3 * width],
            beta: vec![0.0; 3 * width],
            eps: 1e-3,
        };
        let mut out = vec![Bf16::default(); rows * width];
        let time = |label: &str, f: &mut dyn FnMut()| {
            f();
            let t = std::time::Instant::now();
            for _ in 0..5 {
                f();
            }
            eprintln!("{label}: {:.2} ms", t.elapsed().as_secs_f64() * 1e3 / 5.0);
        };
        time("embed_norm_silu 6400x512, 32 groups", &mut || {
            embed_norm_silu::<Bf16, Bf16>(
                rows,
                &base,
                Rows::dense(width),
                &table,
                &index,
                groups,
                &norm,
                &mut out,
                Rows::dense(width),
            )
        });
        time("norm_silu 6400x512", &mut || {
            norm_silu::<Bf16>(rows, &mut out, width, &norm)
        });
        let mut parts: Vec<Bf16> = (0..rows * 3 * width)
            .map(|_| Bf16::store(next() * 4.0 - 2.0))
            .collect();
        let (mut state, mut dense, mut history) = (
            vec![Bf16::default(); rows * width],
            vec![Bf16::default(); rows * width],
            vec![Bf16::default(); rows * width],
        );
        time("gru_update 6400x512", &mut || {
            gru_update::<Bf16, Bf16>(
                rows,
                &mut parts,
                width,
                &norm,
                &mut state,
                Rows::dense(width),
                &mut dense,
                &mut history,
                Rows::dense(width),
            )
        });
        let logits: Vec<Bf16> = (0..rows * groups * classes)
            .map(|_| Bf16::store(next()))
            .collect();
        let (mut idx, mut hist) = (vec![0i32; rows * groups], vec![0i32; rows * groups]);
        time("argmax_groups 6400x32x32", &mut || {
            argmax_groups::<Bf16>(
                rows,
                &logits,
                None,
                groups,
                classes,
                &mut idx,
                &mut hist,
                Rows::dense(groups),
            )
        });
        let bins: Vec<f32> = (0..255).map(|i| -20.0 + 40.0 * i as f32 / 254.0).collect();
        let value_logits: Vec<Bf16> = (0..rows * 255).map(|_| Bf16::store(next())).collect();
        let mut values = vec![0f32; rows];
        time("twohot_mean 6400x255", &mut || {
            twohot_mean::<Bf16>(rows, &value_logits, 255, &bins, &mut values)
        });
        let mut xs: Vec<f32> = (0..rows * width).map(|_| next() * 4.0 - 2.0).collect();
        time("exp 3.3M (dispatched)", &mut || exp_slice(&mut xs));
        time("div 3.3M (dispatched)", &mut || div_slice(&mut xs));
        time("layer_norm 6400x512 (dispatched)", &mut || {
            ln_rows(&mut xs, width, &norm)
        });
    }

    dispatched! {
        pub fn exp_slice<>(xs: &mut [f32]) => exp_slice_body
    }
    #[inline(always)]
    fn exp_slice_body<M: MulAdd>(xs: &mut [f32]) {
        for x in xs.iter_mut() {
            *x = exp::<M>(*x) * 0.5;
        }
    }
    dispatched! {
        pub fn div_slice<>(xs: &mut [f32]) => div_slice_body
    }
    // `dispatched!` hands every body its multiply-add choice; a division has none to make.
    #[allow(clippy::extra_unused_type_parameters)]
    #[inline(always)]
    fn div_slice_body<M: MulAdd>(xs: &mut [f32]) {
        for x in xs.iter_mut() {
            *x = 1.0 / (1.0 + *x);
        }
    }
    dispatched! {
        pub fn ln_rows<>(xs: &mut [f32], width: usize, norm: &Norm) => ln_rows_body
    }
    #[inline(always)]
    fn ln_rows_body<M: MulAdd>(xs: &mut [f32], width: usize, norm: &Norm) {
        for row in xs.chunks_exact_mut(width) {
            layer_norm::<M>(row, &norm.gamma[..width], &norm.beta[..width], norm.eps);
        }
    }
}
