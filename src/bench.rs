//! `lps bench`: Score latency on this machine, against its measured matmul peak.
//!
//! For each preset, libtorch thread count and batch size B, a full `Scorer::score` call
//! (observation resize + encode, normalization, the batched rollout, the value head) is timed
//! `iters` times after `warmup` calls; p50/p95 are reported with the rollout's achieved
//! GFLOP/s (the analytic FLOPs of `rollout_flops_per_step` over the p50) and the peak of a
//! 1024^3 matmul in the same precision measured in the same run on the same thread count.

use crate::bundle::Bundle;
use crate::client::loadgen::quantile;
use crate::config::{BundleConfig, Preset};
use crate::error::Result;
use crate::steer::{Precision, Scorer, rollout_flops_per_step, synthetic_inputs};
use std::time::Instant;
use tch::{Device, Kind, Tensor};

/// What to measure.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Model sizes to measure.
    pub presets: Vec<Preset>,
    /// Plan counts B.
    pub batches: Vec<usize>,
    /// Plan horizons H.
    pub horizons: Vec<usize>,
    /// libtorch intra-op thread counts.
    pub threads: Vec<i32>,
    /// Number formats.
    pub precisions: Vec<Precision>,
    /// Timed calls per point.
    pub iters: usize,
    /// Untimed calls before timing.
    pub warmup: usize,
    /// Cameras of the benchmark model.
    pub cameras: usize,
    /// Action dimensions.
    pub action_dim: usize,
    /// Where the model runs.
    pub device: Device,
    /// Which rollouts to time (the fused one is the CPU default).
    pub rollouts: Vec<Rollout>,
}

/// A rollout implementation of [`Scorer`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Rollout {
    /// The fused CPU rollout (`steer::rollout`), plans split over the threads.
    Fused,
    /// The op-by-op rollout (one libtorch op per tensor; the only one on a GPU).
    Reference,
}

/// One measured point.
#[derive(Debug, Clone)]
pub struct BenchRow {
    /// Model size.
    pub preset: Preset,
    /// Parameters of the model.
    pub parameters: i64,
    /// libtorch threads.
    pub threads: i32,
    /// `fused` or `reference` (what ran: a GPU always runs the reference one).
    pub rollout: &'static str,
    /// Number format.
    pub precision: Precision,
    /// Plans per call.
    pub batch: usize,
    /// Steps per plan.
    pub horizon: usize,
    /// Median latency, ms.
    pub p50_ms: f64,
    /// 95th-percentile latency, ms.
    pub p95_ms: f64,
    /// Rollout GFLOP/s at the median.
    pub gflops: f64,
    /// Measured fp32 matmul peak at this thread count, GFLOP/s.
    pub peak_gflops: f64,
}

/// Best-of-10 GFLOP/s of a matmul in `kind` on `device` (1024^3 on the CPU, 4096^3 on a GPU)
/// with the current thread setting.
pub fn matmul_peak_gflops(kind: Kind, device: Device) -> f64 {
    let n = if device.is_cuda() { 4096 } else { 1024 };
    let a = Tensor::randn([n, n], (Kind::Float, device)).to_kind(kind);
    let b = Tensor::randn([n, n], (Kind::Float, device)).to_kind(kind);
    let _ = a.matmul(&b);
    let mut best = f64::MAX;
    for _ in 0..10 {
        let t = Instant::now();
        let c = a.matmul(&b);
        let _ = c.double_value(&[0, 0]);
        best = best.min(t.elapsed().as_secs_f64());
    }
    2.0 * (n as f64).powi(3) / best / 1e9
}

/// Runs the benchmark, calling `report` after each point.
pub fn run(options: &BenchOptions, mut report: impl FnMut(&BenchRow)) -> Result<Vec<BenchRow>> {
    let mut rows = Vec::new();
    for &preset in &options.presets {
        let cameras = (0..options.cameras).map(|i| format!("camera{i}")).collect();
        let config =
            BundleConfig::untrained(preset, preset.config(), cameras, options.action_dim, 0);
        for &precision in &options.precisions {
            let bundle = Bundle::untrained(config.clone(), 0, options.device)?;
            let (_, parameters) = crate::model::parameter_counts(&bundle.vs);
            let mut scorer = Scorer::new(bundle, options.device, precision);
            for &rollout in &options.rollouts {
                match rollout {
                    Rollout::Fused => scorer.use_fused_rollout(),
                    Rollout::Reference => scorer.use_reference_rollout(),
                }
                for &threads in &options.threads {
                    tch::set_num_threads(threads);
                    let peak_gflops = matmul_peak_gflops(precision.kind(), options.device);
                    // After the peak: with the fused rollout this puts the caller on one thread.
                    scorer.set_rollout_threads(threads.max(1) as usize);
                    for (&batch, &horizon) in options
                        .batches
                        .iter()
                        .flat_map(|b| options.horizons.iter().map(move |h| (b, h)))
                    {
                        let (observation, plans) = synthetic_inputs(&config, batch, horizon);
                        for _ in 0..options.warmup {
                            scorer.score(&observation, &plans, false)?;
                        }
                        let mut times = Vec::with_capacity(options.iters);
                        for _ in 0..options.iters.max(1) {
                            let t = Instant::now();
                            scorer.score(&observation, &plans, false)?;
                            times.push(t.elapsed().as_secs_f64() * 1e3);
                        }
                        times.sort_by(f64::total_cmp);
                        let p50_ms = quantile(&times, 0.5);
                        let flops = rollout_flops_per_step(&config.model, config.action_dim)
                            * (batch * horizon) as f64;
                        let row = BenchRow {
                            preset,
                            parameters,
                            threads,
                            rollout: scorer.rollout_name(),
                            precision,
                            batch,
                            horizon,
                            p50_ms,
                            p95_ms: quantile(&times, 0.95),
                            gflops: flops / (p50_ms / 1e3) / 1e9,
                            peak_gflops,
                        };
                        report(&row);
                        rows.push(row);
                    }
                }
            }
        }
    }
    Ok(rows)
}

/// The rows as a Markdown table.
pub fn markdown(rows: &[BenchRow]) -> String {
    let mut out = String::from(
        "| preset | params | rollout | precision | threads | B | H | p50 ms | p95 ms | rollout GFLOP/s | matmul peak GFLOP/s | % of peak |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        out.push_str(&format!(
            "| {} | {:.2}M | {} | {} | {} | {} | {} | {:.1} | {:.1} | {:.0} | {:.0} | {:.0}% |\n",
            r.preset.name(),
            r.parameters as f64 / 1e6,
            r.rollout,
            r.precision.name(),
            r.threads,
            r.batch,
            r.horizon,
            r.p50_ms,
            r.p95_ms,
            r.gflops,
            r.peak_gflops,
            100.0 * r.gflops / r.peak_gflops
        ));
    }
    out
}

/// The same bundle scored on the CPU in f32 and on `device` in `precision`, on synthetic
/// inputs of `batch` plans: the device smoke test of a GPU build.
#[derive(Debug, Clone, Copy)]
pub struct DeviceCheck {
    /// Largest |device score - CPU f32 score|.
    pub max_abs_diff: f64,
    /// The CPU scores' spread (max - min), the scale the difference is judged against.
    pub spread: f64,
    /// Whether both pick the same plan.
    pub same_argmax: bool,
}

/// Runs [`DeviceCheck`] for the bundle in `dir`.
pub fn device_check(
    dir: &std::path::Path,
    device: Device,
    precision: Precision,
    batch: usize,
) -> Result<DeviceCheck> {
    let reference = Scorer::new(Bundle::load(dir, Device::Cpu)?, Device::Cpu, Precision::F32);
    let candidate = Scorer::new(Bundle::load(dir, device)?, device, precision);
    let (observation, plans) =
        synthetic_inputs(reference.config(), batch, reference.config().horizon);
    let a = reference.score(&observation, &plans, false)?;
    let b = candidate.score(&observation, &plans, false)?;
    let max_abs_diff = a
        .scores
        .iter()
        .zip(&b.scores)
        .map(|(x, y)| f64::from((x - y).abs()))
        .fold(0.0, f64::max);
    let (lo, hi) = a
        .scores
        .iter()
        .fold((f32::MAX, f32::MIN), |(l, h), v| (l.min(*v), h.max(*v)));
    Ok(DeviceCheck {
        max_abs_diff,
        spread: f64::from(hi - lo),
        same_argmax: a.best_index == b.best_index,
    })
}

/// Least-squares line `y = intercept + slope * x`: (intercept, slope, R^2).
pub fn linear_fit(xs: &[f64], ys: &[f64]) -> (f64, f64, f64) {
    let n = xs.len().min(ys.len()) as f64;
    let (mx, my) = (xs.iter().sum::<f64>() / n, ys.iter().sum::<f64>() / n);
    let sxy: f64 = xs.iter().zip(ys).map(|(x, y)| (x - mx) * (y - my)).sum();
    let sxx: f64 = xs.iter().map(|x| (x - mx).powi(2)).sum();
    let slope = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    let intercept = my - slope * mx;
    let ss_res: f64 = xs
        .iter()
        .zip(ys)
        .map(|(x, y)| (y - intercept - slope * x).powi(2))
        .sum();
    let ss_tot: f64 = ys.iter().map(|y| (y - my).powi(2)).sum();
    (
        intercept,
        slope,
        if ss_tot > 0.0 {
            1.0 - ss_res / ss_tot
        } else {
            1.0
        },
    )
}

/// Scaling fits as a Markdown table: for each preset, precision and thread count, p50 vs B
/// at each H with >= 3 batch sizes, and p50 vs H at each B with >= 3 horizons.
pub fn scaling_markdown(rows: &[BenchRow]) -> String {
    let mut out = String::from(
        "| preset | precision | threads | fit | points | intercept ms | slope | R^2 |\n|---|---|---|---|---|---|---|---|\n",
    );
    let mut groups: Vec<(Preset, Precision, i32)> = rows
        .iter()
        .map(|r| (r.preset, r.precision, r.threads))
        .collect();
    groups.dedup();
    for (preset, precision, threads) in groups {
        let group: Vec<&BenchRow> = rows
            .iter()
            .filter(|r| r.preset == preset && r.precision == precision && r.threads == threads)
            .collect();
        let mut horizons: Vec<usize> = group.iter().map(|r| r.horizon).collect();
        horizons.sort_unstable();
        horizons.dedup();
        let mut batches: Vec<usize> = group.iter().map(|r| r.batch).collect();
        batches.sort_unstable();
        batches.dedup();
        let mut line =
            |fit: String, points: &[&&BenchRow], x: &dyn Fn(&BenchRow) -> f64, unit: &str| {
                let (xs, ys): (Vec<f64>, Vec<f64>) =
                    points.iter().map(|r| (x(r), r.p50_ms)).unzip();
                let (intercept, slope, r2) = linear_fit(&xs, &ys);
                out.push_str(&format!(
                "| {} | {} | {threads} | {fit} | {} | {intercept:.2} | {:.3} {unit} | {r2:.4} |\n",
                preset.name(),
                precision.name(),
                points.len(),
                slope
            ));
            };
        for &h in &horizons {
            let points: Vec<&&BenchRow> = group.iter().filter(|r| r.horizon == h).collect();
            if points.len() >= 3 {
                line(
                    format!(
                        "vs B ({}..{}), H = {h}",
                        batches[0],
                        batches[batches.len() - 1]
                    ),
                    &points,
                    &|r| r.batch as f64,
                    "ms per plan",
                );
            }
        }
        for &b in &batches {
            let points: Vec<&&BenchRow> = group.iter().filter(|r| r.batch == b).collect();
            if points.len() >= 3 {
                line(
                    format!(
                        "vs H ({}..{}), B = {b}",
                        horizons[0],
                        horizons[horizons.len() - 1]
                    ),
                    &points,
                    &|r| r.horizon as f64,
                    "ms per step",
                );
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_is_fitted_exactly() {
        let (a, b, r2) = linear_fit(
            &[16.0, 64.0, 400.0],
            &[2.0 + 0.1 * 16.0, 2.0 + 0.1 * 64.0, 2.0 + 0.1 * 400.0],
        );
        assert!((a - 2.0).abs() < 1e-9 && (b - 0.1).abs() < 1e-12 && (r2 - 1.0).abs() < 1e-12);
    }
}
