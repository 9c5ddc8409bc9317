//! `lps bench`: Score latency and achieved GFLOP/s on this machine.

use anyhow::Result;
use lps::bench;
use lps::bench::BenchOptions;
use lps::config::Preset;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Presets to measure, comma separated.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "small,paper")]
    pub presets: Vec<Preset>,
    /// Plan counts B, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "16,64,400")]
    pub batches: Vec<usize>,
    /// Plan horizons H, comma separated (every B is measured at every H).
    #[arg(
        long = "horizons",
        visible_alias = "horizon",
        value_delimiter = ',',
        default_value = "16"
    )]
    pub horizons: Vec<usize>,
    /// libtorch thread counts, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    pub threads: Vec<i32>,
    /// Number formats, comma separated.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "f32,bf16")]
    pub precisions: Vec<lps::steer::Precision>,
    /// Rollouts to time: fused (the CPU default) and/or reference (op by op, as on a GPU).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "fused")]
    pub rollouts: Vec<lps::bench::Rollout>,
    /// Timed calls per point.
    #[arg(long, default_value_t = 30)]
    pub iters: usize,
    /// Untimed calls before timing each point.
    #[arg(long, default_value_t = 3)]
    pub warmup: usize,
    /// Cameras of the benchmark model (the paper uses two).
    #[arg(long, default_value_t = 2)]
    pub cameras: usize,
    /// Action dimensions.
    #[arg(long, default_value_t = 7)]
    pub action_dim: usize,
    /// Where the model runs: cpu, cuda or auto.
    #[arg(long, value_enum, default_value = "cpu")]
    pub device: lps::steer::DeviceChoice,
    /// Instead of timing: score this bundle on the CPU (f32) and on --device in each of
    /// --precisions, print the largest score difference, and fail beyond --tolerance of the
    /// score spread (the GPU smoke test).
    #[arg(long)]
    pub check_bundle: Option<PathBuf>,
    /// Largest accepted |device - CPU| f32 score difference for --check-bundle, as a fraction
    /// of the CPU scores' spread (bf16 differences are reported, not gated).
    #[arg(long, default_value_t = 1e-3)]
    pub tolerance: f64,
}

pub fn run_bench(args: BenchArgs) -> Result<()> {
    let device = args.device.resolve()?;
    if let Some(bundle) = &args.check_bundle {
        let mut failed = Vec::new();
        for &precision in &args.precisions {
            for &batch in &args.batches {
                let check = bench::device_check(bundle, device, precision, batch)?;
                let relative = check.max_abs_diff / check.spread.max(1e-12);
                // Only f32 is gated: bf16 reorders near-ties of untrained models by design
                // (BENCHMARKS.md, "bf16 accuracy"); its difference is reported.
                let gated = precision == lps::steer::Precision::F32;
                let verdict = match (gated, relative <= args.tolerance) {
                    (false, _) => "reported, not gated",
                    (true, true) => "ok",
                    (true, false) => "FAIL",
                };
                println!(
                    "check {device:?} {} B={batch}: max |device - cpu f32| = {:.3e} ({relative:.2e} of the spread {:.3e}), same argmax: {}, bound {:.1e}: {verdict}",
                    precision.name(),
                    check.max_abs_diff,
                    check.spread,
                    check.same_argmax,
                    args.tolerance
                );
                if gated && relative > args.tolerance {
                    failed.push(format!("{} B={batch}", precision.name()));
                }
            }
        }
        if !failed.is_empty() {
            anyhow::bail!("device scores differ from the CPU's beyond the bound for {failed:?}");
        }
        return Ok(());
    }
    let options = BenchOptions {
        device,
        presets: args.presets,
        batches: args.batches,
        horizons: args.horizons,
        threads: args.threads,
        precisions: args.precisions,
        iters: args.iters,
        warmup: args.warmup,
        cameras: args.cameras,
        action_dim: args.action_dim,
        rollouts: args.rollouts,
    };
    eprintln!(
        "lps bench: untrained models on {:?}; {} timed calls per point",
        options.device, options.iters
    );
    let rows = bench::run(&options, |row| {
        eprintln!(
            "  {} {} {} threads={} B={} H={}: p50 {:.1} ms, p95 {:.1} ms",
            row.preset.name(),
            row.rollout,
            row.precision.name(),
            row.threads,
            row.batch,
            row.horizon,
            row.p50_ms,
            row.p95_ms
        )
    })?;
    print!("{}", bench::markdown(&rows));
    let fits = bench::scaling_markdown(&rows);
    if fits.lines().count() > 2 {
        println!();
        print!("{fits}");
    }
    Ok(())
}

/// `lps schedule`: the successive-halving schedule a server follows for a work fraction.
#[derive(Debug, clap::Args)]
pub struct ScheduleArgs {
    /// Plans (B).
    #[arg(long)]
    pub plans: usize,
    /// Steps per plan (H).
    #[arg(long)]
    pub horizon: usize,
    /// The request's `work_fraction` (0 or at least 1 = exact).
    #[arg(long)]
    pub work_fraction: f32,
}

/// Prints the schedule as one JSON object: `segments` as `[plans, steps]` pairs, the work they
/// do and the exact rollout's, in imagined plan-steps. Offline replays (`bench/budget_tune.py`)
/// read it instead of re-implementing the rule.
pub fn schedule(args: ScheduleArgs) -> Result<()> {
    if args.plans == 0 || args.horizon == 0 {
        anyhow::bail!("--plans and --horizon must be at least 1");
    }
    let segments = match lps::api::WorkFraction::new(args.work_fraction)? {
        Some(fraction) => lps::steer::budget::schedule(args.plans, args.horizon, fraction.get()),
        None => vec![lps::steer::budget::Segment {
            plans: args.plans,
            steps: args.horizon,
        }],
    };
    println!(
        "{}",
        serde_json::json!({
            "plans": args.plans,
            "horizon": args.horizon,
            "work_fraction": args.work_fraction,
            "segments": segments.iter().map(|s| [s.plans, s.steps]).collect::<Vec<_>>(),
            "work": lps::steer::budget::work(&segments),
            "exact": args.plans * args.horizon,
        })
    );
    Ok(())
}
