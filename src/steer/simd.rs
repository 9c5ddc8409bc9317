//! AVX-512 versions of the rollout's hottest row kernels (issue 10), written with intrinsics
//! where the portable versions in [`super::kernels`] leave speed behind: the compiler
//! vectorizes those, but it keeps their one-hot row sums at about a third of the machine's add
//! rate, and it can only divide with `vdivps`, the slowest vector instruction these kernels
//! use. Here:
//! * one-hot row sums keep 8 accumulators (128 columns) in registers over all groups, bf16
//!   table rows widened with one zero-extension and one shift per 16 values;
//! * every `1 / d` is `vrcp14ps` plus one Newton step (relative error ~1e-7 instead of
//!   ~6e-8 for the division: well inside f32 noise for the gates and SiLU);
//! * `e^x` is the same Cephes scheme as [`super::kernels::exp`], with `vscalefps` for the
//!   `2^n` factor and `vrndscaleps` for the rounding.
//!
//! Rows must be a multiple of 16 wide ([`usable`] says whether a call can come here); the
//! maths is that of the portable kernels, which the tests compare against.

#![cfg(target_arch = "x86_64")]

use super::kernels::{Element, Norm, Rows};
use std::arch::x86_64::*;

/// Whether this CPU runs the kernels of this module (AVX-512 F/BW/VL) and `width` suits them.
pub fn usable(width: usize) -> bool {
    width.is_multiple_of(16) && std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("avx512bw") && std::arch::is_x86_feature_detected!("avx512vl")
}

/// 16 elements from `p` as f32.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
unsafe fn load<T: Element>(p: *const T) -> __m512 {
    if T::BF16 {
        // SAFETY: the caller guarantees 16 readable elements (32 bytes).
        let raw = unsafe { _mm256_loadu_si256(p as *const __m256i) };
        _mm512_castsi512_ps(_mm512_slli_epi32::<16>(_mm512_cvtepu16_epi32(raw)))
    } else {
        // SAFETY: as above, 64 bytes.
        unsafe { _mm512_loadu_ps(p as *const f32) }
    }
}

/// 16 f32 lanes stored at `p` as `T` (bf16: round to nearest even, NaN stays NaN, exactly as
/// [`super::kernels::Bf16`]'s `store`).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
unsafe fn store<T: Element>(p: *mut T, v: __m512) {
    if T::BF16 {
        let bits = _mm512_castps_si512(v);
        let odd = _mm512_and_si512(_mm512_srli_epi32::<16>(bits), _mm512_set1_epi32(1));
        let rounded = _mm512_srli_epi32::<16>(_mm512_add_epi32(_mm512_add_epi32(bits, _mm512_set1_epi32(0x7fff)), odd));
        let quiet = _mm512_or_si512(_mm512_srli_epi32::<16>(bits), _mm512_set1_epi32(0x40));
        let nan = _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(v, v);
        let halves = _mm512_cvtepi32_epi16(_mm512_mask_blend_epi32(nan, rounded, quiet));
        // SAFETY: the caller guarantees 16 writable elements (32 bytes).
        unsafe { _mm256_storeu_si256(p as *mut __m256i, halves) }
    } else {
        // SAFETY: as above, 64 bytes.
        unsafe { _mm512_storeu_ps(p as *mut f32, v) }
    }
}

/// `e^x` per lane: [`super::kernels::exp`]'s clamp, reduction and polynomial.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn exp(x: __m512) -> __m512 {
    // max/min return their second operand when either is NaN: NaN passes through.
    let x = _mm512_min_ps(_mm512_set1_ps(88.3), _mm512_max_ps(_mm512_set1_ps(-87.3), x));
    let n = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm512_mul_ps(x, _mm512_set1_ps(std::f32::consts::LOG2_E)));
    let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693_359_4), x);
    let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(-2.121_944_4e-4), r);
    let p = _mm512_fmadd_ps(_mm512_set1_ps(1.987_569_1e-4), r, _mm512_set1_ps(1.398_199_9e-3));
    let p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(8.333_452e-3));
    let p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(4.166_579_6e-2));
    let p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(0.166_666_65));
    let p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(0.5));
    let e = _mm512_add_ps(_mm512_fmadd_ps(_mm512_mul_ps(p, r), r, r), _mm512_set1_ps(1.0));
    _mm512_scalef_ps(e, n)
}

/// `1 / d` per lane: the 14-bit hardware estimate refined by one Newton step.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn recip(d: __m512) -> __m512 {
    let r = _mm512_rcp14_ps(d);
    _mm512_mul_ps(r, _mm512_fnmadd_ps(d, r, _mm512_set1_ps(2.0)))
}

/// `x` limited to `[-30, 30]` per lane (NaN stays NaN).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn clamp30(x: __m512) -> __m512 {
    _mm512_min_ps(_mm512_set1_ps(30.0), _mm512_max_ps(_mm512_set1_ps(-30.0), x))
}

/// `x * sigmoid(x)` per lane.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn silu(x: __m512) -> __m512 {
    let one = _mm512_set1_ps(1.0);
    _mm512_mul_ps(x, recip(_mm512_add_ps(one, exp(_mm512_sub_ps(_mm512_setzero_ps(), x)))))
}

/// LayerNorm of an f32 row in place (16-multiple wide), then SiLU if `then_silu`.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn layer_norm(row: &mut [f32], norm: &Norm, then_silu: bool) {
    let n = row.len();
    let (gamma, beta) = (&norm.gamma[..n], &norm.beta[..n]);
    let mut total = _mm512_setzero_ps();
    for c in (0..n).step_by(16) {
        // SAFETY (every load and store here): c + 16 <= n, the length of each slice.
        total = _mm512_add_ps(total, unsafe { _mm512_loadu_ps(row.as_ptr().add(c)) });
    }
    let mean = _mm512_set1_ps(_mm512_reduce_add_ps(total) / n as f32);
    let mut squares = _mm512_setzero_ps();
    for c in (0..n).step_by(16) {
        let centred = _mm512_sub_ps(unsafe { _mm512_loadu_ps(row.as_ptr().add(c)) }, mean);
        squares = _mm512_fmadd_ps(centred, centred, squares);
    }
    let inv = _mm512_set1_ps(1.0 / (_mm512_reduce_add_ps(squares) / n as f32 + norm.eps).sqrt());
    for c in (0..n).step_by(16) {
        let centred = _mm512_sub_ps(unsafe { _mm512_loadu_ps(row.as_ptr().add(c)) }, mean);
        let y = _mm512_fmadd_ps(_mm512_mul_ps(centred, inv), unsafe { _mm512_loadu_ps(gamma.as_ptr().add(c)) }, unsafe { _mm512_loadu_ps(beta.as_ptr().add(c)) });
        let y = if then_silu { silu(y) } else { y };
        unsafe { _mm512_storeu_ps(row.as_mut_ptr().add(c), y) };
    }
}

/// `width` values from `src` into the f32 row `dst`.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn load_row<T: Element>(dst: &mut [f32], src: &[T]) {
    assert!(src.len() >= dst.len());
    for c in (0..dst.len()).step_by(16) {
        // SAFETY: c + 16 <= dst.len() <= src.len().
        unsafe { _mm512_storeu_ps(dst.as_mut_ptr().add(c), load(src.as_ptr().add(c))) };
    }
}

/// The f32 row `src` into `dst` as `T`.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn store_row<T: Element>(dst: &mut [T], src: &[f32]) {
    assert!(dst.len() >= src.len());
    for c in (0..src.len()).step_by(16) {
        // SAFETY: c + 16 <= src.len() <= dst.len().
        unsafe { store(dst.as_mut_ptr().add(c), _mm512_loadu_ps(src.as_ptr().add(c))) };
    }
}

/// Columns summed in registers at once (8 of the 32 vector registers).
const BLOCK: usize = 128;

/// Adds table rows `classes` to the f32 row `acc` (`table` is `[classes, acc.len()]`).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
fn add_table_rows<T: Element>(acc: &mut [f32], table: &[T], classes: &[i32]) {
    let width = acc.len();
    let rows = table.len() / width.max(1);
    // Bounds once here, so the loops below can read without checks.
    assert!(classes.iter().all(|&c| c >= 0 && (c as usize) < rows), "a class index is outside the table");
    let mut start = 0;
    while start + BLOCK <= width {
        // SAFETY (all pointer reads/writes): start + BLOCK <= width, and every class row has
        // `width` elements inside `table` (checked above).
        let base = unsafe { acc.as_mut_ptr().add(start) };
        let mut sums = [_mm512_setzero_ps(); BLOCK / 16];
        for (j, sum) in sums.iter_mut().enumerate() {
            *sum = unsafe { _mm512_loadu_ps(base.add(16 * j)) };
        }
        for &class in classes {
            let entry = unsafe { table.as_ptr().add(class as usize * width + start) };
            for (j, sum) in sums.iter_mut().enumerate() {
                *sum = _mm512_add_ps(*sum, unsafe { load(entry.add(16 * j)) });
            }
        }
        for (j, sum) in sums.iter().enumerate() {
            unsafe { _mm512_storeu_ps(base.add(16 * j), *sum) };
        }
        start += BLOCK;
    }
    while start < width {
        let base = unsafe { acc.as_mut_ptr().add(start) };
        let mut sum = unsafe { _mm512_loadu_ps(base) };
        for &class in classes {
            sum = _mm512_add_ps(sum, unsafe { load(table.as_ptr().add(class as usize * width + start)) });
        }
        unsafe { _mm512_storeu_ps(base, sum) };
        start += 16;
    }
}

/// [`super::kernels::embed_norm_silu`] (same arguments).
///
/// # Safety
/// The CPU must pass [`usable`] for `out_rows.width`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
#[allow(clippy::too_many_arguments)]
pub unsafe fn embed_norm_silu<B: Element, T: Element>(rows: usize, base: &[B], base_rows: Rows, table: &[T], index: &[i32], groups: usize, norm: &Norm, out: &mut [T], out_rows: Rows) {
    let width = out_rows.width;
    let mut scratch = vec![0f32; width];
    for r in 0..rows {
        load_row(&mut scratch, &base[r * base_rows.stride + base_rows.offset..][..width]);
        add_table_rows(&mut scratch, table, &index[r * groups..(r + 1) * groups]);
        layer_norm(&mut scratch, norm, true);
        store_row(&mut out[r * out_rows.stride + out_rows.offset..][..width], &scratch);
    }
}

/// [`super::kernels::norm_silu`] (same arguments).
///
/// # Safety
/// The CPU must pass [`usable`] for `width`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
pub unsafe fn norm_silu<T: Element>(rows: usize, data: &mut [T], width: usize, norm: &Norm) {
    let mut scratch = vec![0f32; width];
    for r in 0..rows {
        let target = &mut data[r * width..][..width];
        load_row(&mut scratch, target);
        layer_norm(&mut scratch, norm, true);
        store_row(target, &scratch);
    }
}

/// [`super::kernels::gru_update`] (same arguments and formula).
///
/// # Safety
/// The CPU must pass [`usable`] for `deter`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
#[allow(clippy::too_many_arguments)]
pub unsafe fn gru_update<T: Element>(rows: usize, parts: &[T], deter: usize, norm: &Norm, state: &mut [T], state_rows: Rows, dense: &mut [T], history: &mut [T], history_rows: Rows) {
    let mut gates = vec![0f32; 3 * deter];
    let mut h = vec![0f32; deter];
    let one = _mm512_set1_ps(1.0);
    for r in 0..rows {
        load_row(&mut gates, &parts[r * 3 * deter..][..3 * deter]);
        layer_norm(&mut gates, norm, false);
        let state_row = &mut state[r * state_rows.stride + state_rows.offset..][..deter];
        load_row(&mut h, state_row);
        for c in (0..deter).step_by(16) {
            // SAFETY: c + 16 <= deter, and gates holds 3 deter values.
            let (reset, candidate, update) = unsafe { (_mm512_loadu_ps(gates.as_ptr().add(c)), _mm512_loadu_ps(gates.as_ptr().add(deter + c)), _mm512_loadu_ps(gates.as_ptr().add(2 * deter + c))) };
            let old = unsafe { _mm512_loadu_ps(h.as_ptr().add(c)) };
            // As the portable kernel: y = sigmoid(reset) candidate, e = exp(-2y), f = exp(1 - u),
            // h' = h + (1 - e - h (1 + e)) / ((1 + e)(1 + f)).
            let y = _mm512_mul_ps(candidate, recip(_mm512_add_ps(one, exp(_mm512_sub_ps(_mm512_setzero_ps(), reset)))));
            let e = exp(clamp30(_mm512_mul_ps(_mm512_set1_ps(-2.0), y)));
            let f = exp(clamp30(_mm512_sub_ps(one, update)));
            let one_e = _mm512_add_ps(one, e);
            let numerator = _mm512_sub_ps(_mm512_sub_ps(one, e), _mm512_mul_ps(old, one_e));
            let new = _mm512_fmadd_ps(numerator, recip(_mm512_mul_ps(one_e, _mm512_add_ps(one, f))), old);
            unsafe { _mm512_storeu_ps(h.as_mut_ptr().add(c), new) };
        }
        store_row(state_row, &h);
        let stored = &mut dense[r * deter..][..deter];
        store_row(stored, &h);
        history[r * history_rows.stride + history_rows.offset..][..deter].copy_from_slice(stored);
    }
}
