//! The fused rollout kernels' timing harness (issue 10's tuning aid, moved out of the library by
//! issue 21): each kernel of `steer::kernels` on `paper`-sized rows, in bf16, once per SIMD
//! variant this CPU has, side by side in one run (ratios, not absolute times, are what to
//! compare on a noisy machine).
//!
//!   cargo bench --locked --bench kernels            # every variant the CPU has
//!   LPS_BENCH_REPEATS=20 cargo bench --bench kernels
//!
//! Each line: kernel, shape, variant, milliseconds per call (mean of the repeats after one
//! warm-up call).

use lps::steer::kernels::simd::{self, Simd};
use lps::steer::kernels::{
    Bf16, Element, Norm, Rows, argmax_groups, embed_norm_silu, gru_update, norm_silu, twohot_mean,
};
use std::time::Instant;

const ROWS: usize = 6400;
const WIDTH: usize = 512;
const GROUPS: usize = 32;
const CLASSES: usize = 32;
const BINS: usize = 255;

/// Milliseconds per call of `f`: one warm-up call, then the mean of `repeats`.
fn millis(repeats: usize, f: &mut dyn FnMut()) -> f64 {
    f();
    let started = Instant::now();
    for _ in 0..repeats {
        f();
    }
    started.elapsed().as_secs_f64() * 1e3 / repeats as f64
}

/// `count` bf16 values of `next`, scaled to `[lo, hi)`.
fn values(count: usize, lo: f32, hi: f32, next: &mut impl FnMut() -> f32) -> Vec<Bf16> {
    (0..count)
        .map(|_| Bf16::store(lo + (hi - lo) * next()))
        .collect()
}

fn main() {
    let repeats = std::env::var("LPS_BENCH_REPEATS")
        .ok()
        .and_then(|r| r.parse().ok())
        .unwrap_or(5usize)
        .max(1);
    let mut next = lps::api::noise(1);
    let table = values(GROUPS * CLASSES * WIDTH, -0.5, 0.5, &mut next);
    let base = values(ROWS * WIDTH, -0.5, 0.5, &mut next);
    let index: Vec<i32> = (0..ROWS * GROUPS)
        .map(|i| ((i % GROUPS) * CLASSES + (next() * CLASSES as f32) as usize % CLASSES) as i32)
        .collect();
    let norm = Norm {
        gamma: vec![1.0; 3 * WIDTH],
        beta: vec![0.0; 3 * WIDTH],
        eps: 1e-3,
    };
    let gates = values(ROWS * 3 * WIDTH, -2.0, 2.0, &mut next);
    let logits = values(ROWS * GROUPS * CLASSES, 0.0, 1.0, &mut next);
    let bins: Vec<f32> = (0..BINS)
        .map(|i| -20.0 + 40.0 * i as f32 / (BINS - 1) as f32)
        .collect();
    let value_logits = values(ROWS * BINS, 0.0, 1.0, &mut next);
    let mut out = vec![Bf16::default(); ROWS * WIDTH];
    let (mut state, mut dense, mut history) = (out.clone(), out.clone(), out.clone());
    let (mut idx, mut hist) = (vec![0i32; ROWS * GROUPS], vec![0i32; ROWS * GROUPS]);
    let mut expected = vec![0f32; ROWS];

    let detected = Simd::detected();
    println!("kernel | shape | variant | ms per call ({repeats} repeats, bf16)");
    for variant in [Simd::Plain, Simd::Avx2, Simd::Avx512] {
        if variant > detected {
            continue;
        }
        simd::cap(variant);
        let v = variant.name();
        let t = millis(repeats, &mut || {
            embed_norm_silu::<Bf16, Bf16>(
                ROWS,
                &base,
                Rows::dense(WIDTH),
                &table,
                &index,
                GROUPS,
                &norm,
                &mut out,
                Rows::dense(WIDTH),
            )
        });
        println!("embed_norm_silu | {ROWS}x{WIDTH}, {GROUPS} groups | {v} | {t:.2}");
        let t = millis(repeats, &mut || {
            norm_silu::<Bf16>(ROWS, &mut out, WIDTH, &norm)
        });
        println!("norm_silu | {ROWS}x{WIDTH} | {v} | {t:.2}");
        let t = millis(repeats, &mut || {
            let mut parts = gates.clone();
            gru_update::<Bf16, Bf16>(
                ROWS,
                &mut parts,
                WIDTH,
                &norm,
                &mut state,
                Rows::dense(WIDTH),
                &mut dense,
                &mut history,
                Rows::dense(WIDTH),
            )
        });
        println!("gru_update (with a copy of its input) | {ROWS}x{WIDTH} | {v} | {t:.2}");
        let t = millis(repeats, &mut || {
            argmax_groups::<Bf16>(
                ROWS,
                &logits,
                None,
                GROUPS,
                CLASSES,
                &mut idx,
                &mut hist,
                Rows::dense(GROUPS),
            )
        });
        println!("argmax_groups | {ROWS}x{GROUPS}x{CLASSES} | {v} | {t:.2}");
        let t = millis(repeats, &mut || {
            twohot_mean::<Bf16>(ROWS, &value_logits, BINS, &bins, &mut expected)
        });
        println!("twohot_mean | {ROWS}x{BINS} | {v} | {t:.2}");
    }
}
