//! bf16 matrix products with the weights packed once, for the fused CPU rollout's per-step
//! GEMMs (issue 10): libtorch's batch-reduce GEMM micro-kernel (`at::native::cpublas::brgemm`,
//! oneDNN's brgemm ukernel, on AMX tiles where the CPU has them) through the small C ABI in
//! `brgemm.cpp`.
//!
//! Why not `Tensor::mm`: a bf16 `mm` repacks its right-hand matrix into the micro-kernel's
//! layout on every call, which for the GRU's `[1024, 1536]` weight is a 3 MB read and write in
//! front of a product of only 200-400 rows. Packed once here, the `paper` preset's three
//! per-step products take about 30% less time (BENCHMARKS.md, "Issue 10, third pass", with the
//! command). The products are accumulated and returned in f32, which the rollout's kernels
//! read directly (no bf16 rounding of the GEMM outputs).
//!
//! The weight is cut into column panels 64 wide (the last one 16, 32 or 48), each packed
//! contiguously; a product walks the panels, and within a panel blocks of 64 rows, so each
//! panel (128 KB for K = 1024) is read from memory once and reused from cache.

use super::kernels::Bf16;
use crate::error::{Error, Result};
use std::ffi::{CStr, c_char, c_int, c_void};
use std::sync::OnceLock;

unsafe extern "C" {
    fn lps_brgemm_bf16_available() -> c_int;
    fn lps_brgemm_pack_bf16(
        k: i64,
        width: i64,
        ld_in: i64,
        input: *const c_void,
        output: *mut c_void,
    ) -> *mut c_char;
    fn lps_brgemm_bf16(
        m: i64,
        n: i64,
        k: i64,
        ld_a: i64,
        ld_b: i64,
        ld_c: i64,
        add_c: c_int,
        a: *const c_void,
        b: *const c_void,
        c: *mut f32,
    ) -> *mut c_char;
    fn lps_brgemm_release();
    fn lps_brgemm_free_error(error: *mut c_char);
}

/// Widest column panel the packing accepts (it takes 16, 32, 48 or 64).
const PANEL: usize = 64;
/// Rows per micro-kernel call.
const ROW_BLOCK: usize = 64;

/// Turns a returned C++ error (NULL = none) into ours, freeing it.
fn check(error: *mut c_char, what: &str) -> Result<()> {
    if error.is_null() {
        return Ok(());
    }
    // SAFETY: a non-null return is a NUL-terminated string from malloc in brgemm.cpp, freed
    // once, here, after it is copied.
    let message = unsafe { CStr::from_ptr(error) }
        .to_string_lossy()
        .into_owned();
    unsafe { lps_brgemm_free_error(error) };
    Err(Error::internal("rollout", format!("{what}: {message}")))
}

/// Whether libtorch can pack bf16 weights for its micro-kernel on this CPU (it needs
/// AVX512-BF16 or AMX); asked once.
pub fn available() -> bool {
    static AVAILABLE: OnceLock<bool> = OnceLock::new();
    // SAFETY: a query without arguments; it catches its own exceptions.
    *AVAILABLE.get_or_init(|| unsafe { lps_brgemm_bf16_available() } == 1)
}

/// 64 bytes, 64-byte aligned: the unit of [`AlignedBf16`].
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
struct CacheLine([u16; 32]);

/// bf16 values starting on a cache line. The micro-kernel's tile loads read 64-byte rows: a
/// panel that starts mid-line makes each of them touch two lines (the `paper` GRU product then
/// takes over twice as long: BENCHMARKS.md, "Measurements behind the code").
#[derive(Debug, Clone)]
pub struct AlignedBf16 {
    lines: Vec<CacheLine>,
    len: usize,
}

impl AlignedBf16 {
    /// `len` zeros.
    pub fn zeros(len: usize) -> Self {
        Self {
            lines: vec![CacheLine([0; 32]); len.div_ceil(32)],
            len,
        }
    }

    /// The values.
    pub fn as_slice(&self) -> &[Bf16] {
        // SAFETY: `lines` holds at least `len` u16s, contiguous (repr(C) arrays), and Bf16 is
        // a transparent u16.
        unsafe { std::slice::from_raw_parts(self.lines.as_ptr().cast::<Bf16>(), self.len) }
    }

    /// The values, for writing.
    pub fn as_mut_slice(&mut self) -> &mut [Bf16] {
        // SAFETY: as in `as_slice`, borrowed mutably through `self`.
        unsafe { std::slice::from_raw_parts_mut(self.lines.as_mut_ptr().cast::<Bf16>(), self.len) }
    }
}

/// A `[K, N]` bf16 weight (the transposed `nn::Linear` weight) packed for the micro-kernel.
#[derive(Debug)]
pub struct PackedWeight {
    k: usize,
    n: usize,
    /// `(first column, width)` of each panel; panel data starts at `first column * k` (a
    /// multiple of 64 values: every panel starts on a cache line).
    panels: Vec<(usize, usize)>,
    data: AlignedBf16,
}

impl PackedWeight {
    /// Packs `weight`, row-major `[k, n]`; `None` where the micro-kernel cannot take it (no
    /// support on this CPU, `n` not a multiple of 16, or `k` odd).
    pub fn new(weight: &[Bf16], k: usize, n: usize) -> Result<Option<Self>> {
        if weight.len() != k * n {
            return Err(Error::internal(
                "rollout",
                format!("a [{k}, {n}] weight to pack has {} elements", weight.len()),
            ));
        }
        if !available() || k == 0 || !k.is_multiple_of(2) || n == 0 || !n.is_multiple_of(16) {
            return Ok(None);
        }
        let panels: Vec<(usize, usize)> = (0..n)
            .step_by(PANEL)
            .map(|start| (start, PANEL.min(n - start)))
            .collect();
        let mut data = AlignedBf16::zeros(k * n);
        let packed = data.as_mut_slice();
        for &(start, width) in &panels {
            // SAFETY: the input block is k rows of `width` values `n` apart from `start`, inside
            // `weight`; the output is the k * width elements from start * k, inside `data`.
            check(
                unsafe {
                    lps_brgemm_pack_bf16(
                        k as i64,
                        width as i64,
                        n as i64,
                        weight[start..].as_ptr().cast(),
                        packed[start * k..].as_mut_ptr().cast(),
                    )
                },
                "packing a rollout weight",
            )?;
        }
        Ok(Some(Self { k, n, panels, data }))
    }

    /// Output columns.
    pub fn n(&self) -> usize {
        self.n
    }

    /// `c[r, ..n] = a[r, ..k] W` for `rows` rows, in f32; `a` has rows `ld_a` elements apart,
    /// `c` rows `ld_c` apart.
    pub fn product(
        &self,
        a: &[Bf16],
        rows: usize,
        ld_a: usize,
        c: &mut [f32],
        ld_c: usize,
    ) -> Result<()> {
        let (k, n) = (self.k, self.n);
        if rows == 0 {
            return Ok(());
        }
        if ld_a < k
            || ld_c < n
            || a.len() < (rows - 1) * ld_a + k
            || c.len() < (rows - 1) * ld_c + n
        {
            return Err(Error::internal(
                "rollout",
                format!(
                    "a product with a [{k}, {n}] weight got {} input and {} output elements for {rows} rows (strides {ld_a}, {ld_c})",
                    a.len(),
                    c.len()
                ),
            ));
        }
        let mut blocks = || -> Result<()> {
            for &(start, width) in &self.panels {
                for first in (0..rows).step_by(ROW_BLOCK) {
                    let m = ROW_BLOCK.min(rows - first);
                    // SAFETY: rows first..first + m of `a` (k values each) and of `c` (columns
                    // start..start + width) lie inside the slices (checked above); the panel is
                    // k * width packed values inside `data`.
                    check(
                        unsafe {
                            lps_brgemm_bf16(
                                m as i64,
                                width as i64,
                                k as i64,
                                ld_a as i64,
                                width as i64,
                                ld_c as i64,
                                0,
                                a[first * ld_a..].as_ptr().cast(),
                                self.data.as_slice()[start * k..].as_ptr().cast(),
                                c[first * ld_c + start..].as_mut_ptr(),
                            )
                        },
                        "a rollout product",
                    )?;
                }
            }
            Ok(())
        };
        let result = blocks();
        // SAFETY: releases this thread's micro-kernel state (also after an error); no arguments.
        unsafe { lps_brgemm_release() };
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::steer::kernels::Element;

    /// The packed product equals an f32 product of the same bf16 values (to f32 summation
    /// order), for panel remainders (N = 48, 96), row-block tails (1, 63, 65 rows), strided
    /// input and output rows, and the `paper` GRU shape; skipped, saying so, on a CPU where
    /// libtorch cannot pack bf16.
    #[test]
    fn the_packed_product_matches_a_plain_one() {
        if !available() {
            eprintln!("libtorch cannot pack bf16 on this CPU: the packed product is not exercised");
            return;
        }
        let mut next = crate::api::noise(5);
        for (k, n) in [(32usize, 48usize), (64, 96), (1024, 1536)] {
            for rows in [1usize, 63, 65, 200] {
                let (ld_a, ld_c) = (k + 8, n + 16);
                let a: Vec<Bf16> = (0..rows * ld_a)
                    .map(|_| Bf16::store(next() - 0.5))
                    .collect();
                let w: Vec<Bf16> = (0..k * n).map(|_| Bf16::store(next() - 0.5)).collect();
                let packed = PackedWeight::new(&w, k, n)
                    .expect("pack")
                    .expect("supported shape");
                let mut c = vec![f32::NAN; rows * ld_c];
                packed
                    .product(&a, rows, ld_a, &mut c, ld_c)
                    .expect("product");
                for r in 0..rows {
                    for j in 0..n {
                        let expected: f32 = (0..k)
                            .map(|i| a[r * ld_a + i].load() * w[i * n + j].load())
                            .sum();
                        let got = c[r * ld_c + j];
                        assert!(
                            (got - expected).abs() <= 1e-5 * k as f32,
                            "[{k}, {n}], {rows} rows: ({r}, {j}) {got} vs {expected}"
                        );
                    }
                    assert!(
                        c[r * ld_c + n..(r + 1) * ld_c].iter().all(|v| v.is_nan()),
                        "wrote past the {n} columns of row {r}"
                    );
                }
            }
        }
        assert!(
            PackedWeight::new(&[Bf16::default(); 32 * 40], 32, 40)
                .expect("pack")
                .is_none(),
            "N = 40 is not a multiple of 16"
        );
        let packed = PackedWeight::new(&[Bf16::default(); 32 * 32], 32, 32)
            .expect("pack")
            .expect("supported");
        let err = packed
            .product(&[Bf16::default(); 31], 1, 32, &mut [0f32; 32], 32)
            .expect_err("short input");
        assert!(err.to_string().contains("31 input"), "{err}");
    }

    /// `cargo test --release --lib packed_product_timing -- --ignored --nocapture`: the
    /// `paper` rollout's three per-step products for 200 and 400 rows on one thread, packed vs
    /// libtorch's bf16 `mm_out`, alternating, median of 60 calls each.
    #[test]
    #[ignore]
    fn packed_product_timing() {
        if !available() {
            eprintln!("libtorch cannot pack bf16 on this CPU");
            return;
        }
        tch::set_num_threads(1);
        let mut next = crate::api::noise(3);
        for (k, n) in [(1024usize, 1536usize), (512, 512), (512, 1024)] {
            for rows in [200usize, 400] {
                // Inputs on cache lines, as the rollout's libtorch buffers are.
                let mut a = AlignedBf16::zeros(rows * k);
                a.as_mut_slice()
                    .iter_mut()
                    .for_each(|v| *v = Bf16::store(next() - 0.5));
                let a = a.as_slice();
                let w: Vec<Bf16> = (0..k * n).map(|_| Bf16::store(next() - 0.5)).collect();
                let packed = PackedWeight::new(&w, k, n)
                    .expect("pack")
                    .expect("supported shape");
                let c_t = tch::Tensor::zeros(
                    [rows as i64, n as i64],
                    (tch::Kind::Float, tch::Device::Cpu),
                );
                // SAFETY: a contiguous f32 CPU tensor of rows * n elements, alive for the test.
                let c =
                    unsafe { std::slice::from_raw_parts_mut(c_t.data_ptr() as *mut f32, rows * n) };
                let as_tensor = |v: &[Bf16], shape: [i64; 2]| {
                    tch::Tensor::from_slice(&v.iter().map(|x| x.load()).collect::<Vec<_>>())
                        .reshape(shape)
                        .to_kind(tch::Kind::BFloat16)
                };
                let (a_t, w_t) = (
                    as_tensor(a, [rows as i64, k as i64]),
                    as_tensor(&w, [k as i64, n as i64]),
                );
                let out_t = tch::Tensor::empty(
                    [rows as i64, n as i64],
                    (tch::Kind::BFloat16, tch::Device::Cpu),
                );
                let median = |f: &mut dyn FnMut()| {
                    for _ in 0..5 {
                        f();
                    }
                    let mut times: Vec<f64> = (0..60)
                        .map(|_| {
                            let t = std::time::Instant::now();
                            f();
                            t.elapsed().as_secs_f64() * 1e3
                        })
                        .collect();
                    times.sort_by(f64::total_cmp);
                    times[times.len() / 2]
                };
                for _ in 0..2 {
                    let ours = median(&mut || packed.product(a, rows, k, c, n).expect("product"));
                    let torch = median(&mut || {
                        let _ = a_t.mm_out(&out_t, &w_t);
                    });
                    let gflop = 2.0 * (rows * k * n) as f64 / 1e9;
                    eprintln!(
                        "[{rows}, {k}] x [{k}, {n}]: packed {ours:.3} ms ({:.0} GFLOP/s), libtorch mm {torch:.3} ms ({:.0} GFLOP/s)",
                        gflop / ours * 1e3,
                        gflop / torch * 1e3
                    );
                }
            }
        }
    }
}
