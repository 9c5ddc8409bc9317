//! `lps bench`: Score latency on this machine, against its measured matmul peak.
//!
//! For each preset, libtorch thread count and batch size B, a full `Scorer::score` call
//! (observation resize + encode, normalization, the batched rollout, the value head) is timed
//! `iters` times after `warmup` calls; p50/p95 are reported with the rollout's achieved
//! GFLOP/s (the analytic FLOPs of `rollout_flops_per_step` over the p50) and the peak of a
//! 1024^3 matmul in the same precision measured in the same run on the same thread count.

use crate::bundle::Bundle;
use crate::config::{BundleConfig, Preset};
use crate::error::Result;
use crate::loadgen::quantile;
use crate::steer::{rollout_flops_per_step, synthetic_inputs, Precision, Scorer};
use std::time::Instant;
use tch::{Device, Kind, Tensor};

/// What to measure.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Model sizes to measure.
    pub presets: Vec<Preset>,
    /// Plan counts B.
    pub batches: Vec<usize>,
    /// Plan horizon H.
    pub horizon: usize,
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

/// Best-of-10 GFLOP/s of a 1024^3 matmul in `kind` with the current thread setting.
pub fn matmul_peak_gflops(kind: Kind) -> f64 {
    let n = 1024;
    let a = Tensor::randn([n, n], (Kind::Float, Device::Cpu)).to_kind(kind);
    let b = Tensor::randn([n, n], (Kind::Float, Device::Cpu)).to_kind(kind);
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
        let config = BundleConfig::untrained(preset, preset.config(), cameras, options.action_dim, 0);
        for &precision in &options.precisions {
            let bundle = Bundle::untrained(config.clone(), 0, Device::Cpu)?;
            let (_, parameters) = crate::model::parameter_counts(&bundle.vs);
            let scorer = Scorer::new(bundle, Device::Cpu, precision);
            for &threads in &options.threads {
                tch::set_num_threads(threads);
                let peak_gflops = matmul_peak_gflops(precision.kind());
                for &batch in &options.batches {
                    let (observation, plans) = synthetic_inputs(&config, batch, options.horizon);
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
                    let flops = rollout_flops_per_step(&config.model, config.action_dim) * (batch * options.horizon) as f64;
                    let row = BenchRow {
                        preset,
                        parameters,
                        threads,
                        precision,
                        batch,
                        horizon: options.horizon,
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
    Ok(rows)
}

/// The rows as a Markdown table.
pub fn markdown(rows: &[BenchRow]) -> String {
    let mut out = String::from("| preset | params | precision | threads | B | H | p50 ms | p95 ms | rollout GFLOP/s | matmul peak GFLOP/s | % of peak |\n|---|---|---|---|---|---|---|---|---|---|---|\n");
    for r in rows {
        out.push_str(&format!(
            "| {} | {:.2}M | {} | {} | {} | {} | {:.1} | {:.1} | {:.0} | {:.0} | {:.0}% |\n",
            r.preset.name(), r.parameters as f64 / 1e6, r.precision.name(), r.threads, r.batch, r.horizon, r.p50_ms, r.p95_ms, r.gflops, r.peak_gflops, 100.0 * r.gflops / r.peak_gflops
        ));
    }
    out
}
