//! The `lps` command line: `init`, `inspect`, `bench` (and later `serve` and training).

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use lps::bench::{self, BenchOptions};
use lps::bundle::Bundle;
use lps::config::{BundleConfig, Preset};
use lps::model::{parameter_counts, MODULES};
use std::path::PathBuf;
use tch::Device;

/// Latent Policy Steering: imagine a policy's candidate plans in a world model and pick the best.
#[derive(Debug, Parser)]
#[command(name = "lps", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Write an untrained model bundle (random weights; for tests and benchmarks).
    Init(InitArgs),
    /// Print a bundle's config, parameter counts per module and action normalization.
    Inspect {
        /// The bundle directory.
        #[arg(env = "LPS_MODEL")]
        model: PathBuf,
    },
    /// Measure Score latency and achieved GFLOP/s on this machine.
    Bench(BenchArgs),
}

#[derive(Debug, clap::Args)]
struct InitArgs {
    /// Model sizes.
    #[arg(long, value_enum, default_value = "small")]
    preset: Preset,
    /// Dimensions of one action of the target robot (robosuite OSC_POSE + gripper: 7).
    #[arg(long)]
    action_dim: usize,
    /// Camera names, in the order the encoder sees them (repeat the flag for several).
    #[arg(long = "camera", required = true)]
    cameras: Vec<String>,
    /// Resize every camera to this square size instead of the preset's.
    #[arg(long)]
    image_size: Option<i64>,
    /// Plan horizon the bundle is meant for.
    #[arg(long, default_value_t = 16)]
    horizon: usize,
    /// Discount applied backwards over a plan's state values (1 = plain mean).
    #[arg(long, default_value_t = 0.9)]
    plan_discount: f64,
    /// Seed of the random weights.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output directory (created; existing bundle files are replaced).
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, clap::Args)]
struct BenchArgs {
    /// Presets to measure, comma separated.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "small,paper")]
    presets: Vec<Preset>,
    /// Plan counts B, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "16,64,400")]
    batches: Vec<usize>,
    /// Plan horizon H.
    #[arg(long, default_value_t = 16)]
    horizon: usize,
    /// libtorch thread counts, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    threads: Vec<i32>,
    /// Number formats, comma separated.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "f32,bf16")]
    precisions: Vec<lps::steer::Precision>,
    /// Timed calls per point.
    #[arg(long, default_value_t = 30)]
    iters: usize,
    /// Untimed calls before timing each point.
    #[arg(long, default_value_t = 3)]
    warmup: usize,
    /// Cameras of the benchmark model (the paper uses two).
    #[arg(long, default_value_t = 2)]
    cameras: usize,
    /// Action dimensions.
    #[arg(long, default_value_t = 7)]
    action_dim: usize,
}

fn init(args: InitArgs) -> Result<()> {
    let mut sizes = args.preset.config();
    if let Some(size) = args.image_size {
        sizes.image_size = size;
    }
    let mut config = BundleConfig::untrained(args.preset, sizes, args.cameras, args.action_dim, args.seed);
    config.horizon = args.horizon;
    config.max_horizon = config.max_horizon.max(args.horizon);
    config.plan_discount = args.plan_discount;
    let bundle = Bundle::untrained(config, args.seed, Device::Cpu)?;
    bundle.save(&args.out).with_context(|| format!("writing the bundle to {}", args.out.display()))?;
    let (_, total) = parameter_counts(&bundle.vs);
    println!("wrote an UNTRAINED {} bundle ({:.2}M parameters) to {}", args.preset.name(), total as f64 / 1e6, args.out.display());
    Ok(())
}

fn inspect(dir: PathBuf) -> Result<()> {
    let bundle = Bundle::load(&dir, Device::Cpu)?;
    let c = &bundle.config;
    println!("bundle          {}", dir.display());
    println!("format version  {}", c.format_version);
    println!("preset          {}", c.preset.name());
    match &c.training {
        lps::config::Training::Untrained { seed } => println!("training        UNTRAINED (random weights, seed {seed}): scores are meaningless"),
        lps::config::Training::Trained { phases } => println!("training        trained: {}", serde_json::to_string(phases)?),
    }
    println!("cameras         {}", c.cameras.join(", "));
    println!("image size      {0}x{0}", c.model.image_size);
    println!("action dim      {}", c.action_dim);
    println!("horizon         {} (max {})", c.horizon, c.max_horizon);
    println!("plan discount   {}", c.plan_discount);
    println!("sizes           {}", serde_json::to_string(&c.model)?);
    println!("normalization   {} (normalized = (raw - shift) / scale)", c.normalization.method);
    println!("  shift         {:?}", c.normalization.shift);
    println!("  scale         {:?}", c.normalization.scale);
    let (counts, total) = parameter_counts(&bundle.vs);
    println!("parameters");
    for module in MODULES {
        println!("  {module:<14}{:>12}", counts.get(module).copied().unwrap_or(0));
    }
    println!("  {:<14}{total:>12}  ({:.2}M)", "total", total as f64 / 1e6);
    Ok(())
}

fn run_bench(args: BenchArgs) -> Result<()> {
    let options = BenchOptions {
        presets: args.presets,
        batches: args.batches,
        horizon: args.horizon,
        threads: args.threads,
        precisions: args.precisions,
        iters: args.iters,
        warmup: args.warmup,
        cameras: args.cameras,
        action_dim: args.action_dim,
    };
    eprintln!("lps bench: untrained models on the CPU; {} timed calls per point", options.iters);
    let rows = bench::run(&options, |row| {
        eprintln!("  {} {} threads={} B={} H={}: p50 {:.1} ms, p95 {:.1} ms", row.preset.name(), row.precision.name(), row.threads, row.batch, row.horizon, row.p50_ms, row.p95_ms)
    })?;
    print!("{}", bench::markdown(&rows));
    Ok(())
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Init(args) => init(args),
        Command::Inspect { model } => inspect(model),
        Command::Bench(args) => run_bench(args),
    }
}
