//! The kernels in bf16, once per SIMD variant this CPU has (plain, AVX2, AVX-512), against the
//! same maths done in f64 from the same bf16 inputs: each output may differ from the exact one
//! by its bf16 rounding (at most one unit in the last place, 2^-7 relative, when the f32 result
//! sits beside a rounding boundary) plus f32 summation order, and by nothing else.
use super::simd::{self, Simd, Uncapped};
use super::*;

const ROWS: usize = 5;
const WIDTH: usize = 72; // one 64-column block and a remainder
const GROUPS: usize = 3;
const CLASSES: usize = 4;

fn widths() -> Vec<Simd> {
    [Simd::Plain, Simd::Avx2, Simd::Avx512]
        .into_iter()
        .filter(|w| *w <= Simd::detected())
        .collect()
}

fn bf16_values(count: usize, scale: f32, seed: u64) -> Vec<Bf16> {
    let mut next = crate::api::noise(seed);
    (0..count)
        .map(|_| Bf16::store(scale * (2.0 * next() - 1.0)))
        .collect()
}

fn norm(width: usize) -> Norm {
    Norm {
        gamma: (0..width).map(|i| 0.5 + (i % 7) as f32 * 0.1).collect(),
        beta: (0..width).map(|i| (i % 5) as f32 * 0.05 - 0.1).collect(),
        eps: 1e-3,
    }
}

/// LayerNorm then SiLU in f64.
fn norm_silu_exact(row: &[f64], norm: &Norm) -> Vec<f64> {
    let n = row.len() as f64;
    let mean = row.iter().sum::<f64>() / n;
    let var = row.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    let inv = 1.0 / (var + norm.eps as f64).sqrt();
    row.iter()
        .enumerate()
        .map(|(i, x)| {
            let y = (x - mean) * inv * norm.gamma[i] as f64 + norm.beta[i] as f64;
            y / (1.0 + (-y).exp())
        })
        .collect()
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// Each bf16 output within its rounding (and f32 summation order) of the exact value.
fn assert_rounded(got: &[Bf16], exact: &[f64], what: &str, width: Simd) {
    assert_eq!(got.len(), exact.len());
    for (i, (g, e)) in got.iter().zip(exact).enumerate() {
        let g = g.load() as f64;
        let bound = e.abs() * 2f64.powi(-7) + 1e-5;
        assert!(
            (g - e).abs() <= bound,
            "{what} ({}): element {i} is {g}, exactly {e}",
            width.name()
        );
    }
}

#[test]
fn norm_silu_in_bf16_rounds_the_exact_result_on_every_width() {
    let _restore = Uncapped::hold();
    let input = bf16_values(ROWS * WIDTH, 3.0, 1);
    let norm = norm(WIDTH);
    let exact: Vec<f64> = input
        .chunks(WIDTH)
        .flat_map(|row| {
            let row: Vec<f64> = row.iter().map(|v| v.load() as f64).collect();
            norm_silu_exact(&row, &norm)
        })
        .collect();
    for width in widths() {
        simd::cap(width);
        let mut data = input.clone();
        norm_silu::<Bf16>(ROWS, &mut data, WIDTH, &norm);
        assert_rounded(&data, &exact, "norm_silu", width);
    }
}

#[test]
fn embed_norm_silu_in_bf16_rounds_the_exact_result_on_every_width() {
    let _restore = Uncapped::hold();
    let base = bf16_values(ROWS * WIDTH, 1.0, 2);
    let table = bf16_values(GROUPS * CLASSES * WIDTH, 1.0, 3);
    let index: Vec<i32> = (0..ROWS * GROUPS)
        .map(|i| ((i % GROUPS) * CLASSES + (i * 7 + 1) % CLASSES) as i32)
        .collect();
    let norm = norm(WIDTH);
    let exact: Vec<f64> = (0..ROWS)
        .flat_map(|r| {
            let mut row: Vec<f64> = base[r * WIDTH..][..WIDTH]
                .iter()
                .map(|v| v.load() as f64)
                .collect();
            for &class in &index[r * GROUPS..][..GROUPS] {
                for (x, t) in row
                    .iter_mut()
                    .zip(&table[class as usize * WIDTH..][..WIDTH])
                {
                    *x += t.load() as f64;
                }
            }
            norm_silu_exact(&row, &norm)
        })
        .collect();
    for width in widths() {
        simd::cap(width);
        let mut out = vec![Bf16::default(); ROWS * WIDTH];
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
        );
        assert_rounded(&out, &exact, "embed_norm_silu", width);
    }
}

#[test]
fn the_gru_update_in_bf16_rounds_the_exact_result_on_every_width() {
    let _restore = Uncapped::hold();
    let deter = WIDTH;
    let parts = bf16_values(ROWS * 3 * deter, 2.0, 4);
    let state = bf16_values(ROWS * deter, 1.0, 5);
    let norm = norm(3 * deter);
    let exact: Vec<f64> = (0..ROWS)
        .flat_map(|r| {
            let gates: Vec<f64> = parts[r * 3 * deter..][..3 * deter]
                .iter()
                .map(|v| v.load() as f64)
                .collect();
            // The LayerNorm over all 3 D gates, without the SiLU.
            let n = gates.len() as f64;
            let mean = gates.iter().sum::<f64>() / n;
            let var = gates.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
            let inv = 1.0 / (var + norm.eps as f64).sqrt();
            let normed: Vec<f64> = gates
                .iter()
                .enumerate()
                .map(|(i, x)| (x - mean) * inv * norm.gamma[i] as f64 + norm.beta[i] as f64)
                .collect();
            let h = &state[r * deter..][..deter];
            (0..deter)
                .map(|i| {
                    let (reset, candidate, update) =
                        (normed[i], normed[deter + i], normed[2 * deter + i]);
                    let h = h[i].load() as f64;
                    h + sigmoid(update - 1.0) * ((sigmoid(reset) * candidate).tanh() - h)
                })
                .collect::<Vec<_>>()
        })
        .collect();
    for width in widths() {
        simd::cap(width);
        let mut gates = parts.clone();
        let mut got = state.clone();
        let (mut dense, mut history) = (
            vec![Bf16::default(); ROWS * deter],
            vec![Bf16::default(); ROWS * deter],
        );
        gru_update::<Bf16, Bf16>(
            ROWS,
            &mut gates,
            deter,
            &norm,
            &mut got,
            Rows::dense(deter),
            &mut dense,
            &mut history,
            Rows::dense(deter),
        );
        assert_rounded(&got, &exact, "gru_update (state)", width);
        assert_eq!(
            dense.iter().map(|v| v.0).collect::<Vec<_>>(),
            got.iter().map(|v| v.0).collect::<Vec<_>>()
        );
        assert_eq!(
            history.iter().map(|v| v.0).collect::<Vec<_>>(),
            got.iter().map(|v| v.0).collect::<Vec<_>>()
        );
    }
}

#[test]
fn the_twohot_mean_of_bf16_logits_is_the_exact_one_on_every_width() {
    let _restore = Uncapped::hold();
    let bins: Vec<f32> = (0..41).map(|i| -4.0 + 8.0 * i as f32 / 40.0).collect();
    let stride = bins.len() + 3; // a padded product's rows
    let logits = bf16_values(ROWS * stride, 4.0, 6);
    let exact: Vec<f64> = (0..ROWS)
        .map(|r| {
            let row: Vec<f64> = logits[r * stride..][..bins.len()]
                .iter()
                .map(|v| v.load() as f64)
                .collect();
            let max = row.iter().cloned().fold(f64::MIN, f64::max);
            let weights: Vec<f64> = row.iter().map(|x| (x - max).exp()).collect();
            let total: f64 = weights.iter().sum();
            let y: f64 = weights
                .iter()
                .zip(&bins)
                .map(|(w, b)| w * *b as f64)
                .sum::<f64>()
                / total;
            y.signum() * (y.abs().exp() - 1.0)
        })
        .collect();
    for width in widths() {
        simd::cap(width);
        let mut got = vec![0f32; ROWS];
        twohot_mean::<Bf16>(ROWS, &logits, stride, &bins, &mut got);
        for (g, e) in got.iter().zip(&exact) {
            // f32 output: only the exponential's 2e-7 and summation order.
            assert!(
                (*g as f64 - e).abs() <= e.abs() * 1e-5 + 1e-6,
                "twohot_mean ({}): {g}, exactly {e}",
                width.name()
            );
        }
    }
}
