//! The `lps` command line: `init`, `inspect`, `bench` (and later `serve` and training).

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use lps::bench::{self, BenchOptions};
use lps::bundle::Bundle;
use lps::config::{BundleConfig, Preset};
use lps::model::{MODULES, parameter_counts};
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
    /// Serve the gRPC steering service (lps.v1.Steering + health + reflection + /metrics).
    Serve(ServeArgs),
    /// Embodiment-agnostic pretraining: videos of many embodiments, optical flow as the
    /// transition input, no actions.
    Pretrain(PretrainArgs),
    /// Finetune on the target robot's demos with normalized actions (from a pretrained bundle,
    /// or --from-scratch: the paper's no-pretrain ablation).
    Finetune(FinetuneArgs),
    /// Train the robust value function (Alg. 1) on imagined rollouts of dataset actions and of
    /// the user's policy's plans; writes a bundle `lps serve` steers with.
    TrainValue(TrainValueArgs),
    /// Draw how a value head sees the data: V along demos vs perturbed rollouts, and a
    /// histogram of plan scores (one PNG).
    ValuePreview(ValuePreviewArgs),
    /// The world-model gates on held-out episodes: open-loop error against copying the last
    /// frame, error with shuffled actions over error with the true ones, and a linear probe
    /// from imagined features to the logged end-effector and object positions.
    Gates(GatesArgs),
    /// Compute and cache optical flow for datasets (training then never recomputes it).
    Flow(FlowArgs),
    /// Ask a server's grpc.health.v1 service; exit 0 when SERVING (container health checks).
    Health {
        /// Server address.
        #[arg(
            long,
            env = "LPS_CLIENT_ADDR",
            default_value = "http://127.0.0.1:50051"
        )]
        addr: String,
        /// Service name to check ("" = the whole server).
        #[arg(long, default_value = "lps.v1.Steering")]
        service: String,
        /// TLS (health needs no token).
        #[command(flatten)]
        access: AccessArgs,
    },
    /// Drive a running server with Steer calls from C concurrent clients and report latency
    /// and throughput (the main job's demo loop and the load generator of the benchmarks).
    Client(ClientArgs),
}

#[derive(Debug, clap::Args)]
struct LoopArgs {
    /// Output directory: checkpoints, losses.jsonl, open-loop pictures, the final bundle.
    #[arg(long)]
    out: PathBuf,
    /// Total training steps.
    #[arg(long, default_value_t = 1000)]
    steps: u64,
    /// Windows per batch (Dreamer: 16).
    #[arg(long, default_value_t = 16)]
    batch: usize,
    /// Steps per window (Dreamer: 64).
    #[arg(long, default_value_t = 64)]
    seq_len: usize,
    /// Adam learning rate (the NM512 port: 1e-4).
    #[arg(long, default_value_t = 1e-4)]
    lr: f64,
    /// Global grad-norm clip.
    #[arg(long, default_value_t = 1000.0)]
    clip: f64,
    /// Data and sampling seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Steps between checkpoints (and open-loop pictures).
    #[arg(long, default_value_t = 200)]
    checkpoint_every: u64,
    /// Steps between lines of losses.jsonl.
    #[arg(long, default_value_t = 10)]
    log_every: u64,
    /// Continue from OUT/checkpoint (same step, optimizer state and data position).
    #[arg(long)]
    resume: bool,
    /// Where computed optical flow is cached.
    #[arg(long, env = "LPS_FLOW_CACHE")]
    flow_cache: Option<PathBuf>,
    /// libtorch threads.
    #[arg(long, env = "LPS_THREADS", default_value_t = 1)]
    threads: i32,
    /// Training device.
    #[arg(long, value_enum, default_value = "cpu")]
    device: lps::steer::DeviceChoice,
}

#[derive(Debug, clap::Args)]
struct ModelArgs {
    /// Model sizes.
    #[arg(long, value_enum, default_value = "small")]
    preset: Preset,
    /// Camera keys (robomimic `obs/<camera>`, or frame sub-folders), in encoder order.
    #[arg(long = "camera", required = true)]
    cameras: Vec<String>,
    /// Resize frames to this square size instead of the preset's.
    #[arg(long)]
    image_size: Option<i64>,
    /// The target robot's action dim: the flow encoder's output size (7 for OSC_POSE + gripper).
    #[arg(long, default_value_t = 7)]
    action_dim: usize,
}

impl ModelArgs {
    fn config(&self, seed: u64) -> BundleConfig {
        let mut sizes = self.preset.config();
        if let Some(size) = self.image_size {
            sizes.image_size = size;
        }
        BundleConfig::untrained(
            self.preset,
            sizes,
            self.cameras.clone(),
            self.action_dim,
            seed,
        )
    }
}

#[derive(Debug, clap::Args)]
struct PretrainArgs {
    /// Data sources: a robomimic .hdf5 file or a folder of episode folders, optionally with a
    /// sampling weight (`PATH:WEIGHT`). Repeat for several embodiments.
    #[arg(long = "data", required = true)]
    data: Vec<lps::data::source::SourceSpec>,
    #[command(flatten)]
    model: ModelArgs,
    #[command(flatten)]
    run: LoopArgs,
}

#[derive(Debug, clap::Args)]
struct FinetuneArgs {
    /// The target robot's demos (robomimic .hdf5 with actions, rewards, dones).
    #[arg(long = "data", required = true)]
    data: Vec<lps::data::source::SourceSpec>,
    /// The pretrained bundle to start from.
    #[arg(
        long,
        conflicts_with = "from_scratch",
        required_unless_present = "from_scratch"
    )]
    from: Option<PathBuf>,
    /// Start from fresh weights (the paper's no-pretrain ablation); needs the model flags.
    #[arg(long)]
    from_scratch: bool,
    /// Model sizes and cameras (for --from-scratch; ignored with --from).
    #[arg(long, value_enum, default_value = "small")]
    preset: Preset,
    /// Camera keys (for --from-scratch).
    #[arg(long = "camera")]
    cameras: Vec<String>,
    /// Square image size (for --from-scratch).
    #[arg(long)]
    image_size: Option<i64>,
    /// Action dim (for --from-scratch).
    #[arg(long, default_value_t = 7)]
    action_dim: usize,
    #[command(flatten)]
    run: LoopArgs,
}

#[derive(Debug, clap::Args)]
struct TrainValueArgs {
    /// The finetuned world-model bundle.
    #[arg(long)]
    model: PathBuf,
    /// The target data E (robomimic .hdf5 with actions, rewards, dones).
    #[arg(long)]
    data: lps::data::source::SourceSpec,
    /// The policy-samples file (samples/demo_N: [T, K, h, A] in raw action units).
    #[arg(long, conflicts_with = "policy", required_unless_present = "policy")]
    samples: Option<PathBuf>,
    /// Or a live policy: the URL of an lps.v1.PolicySampler server (http://host:port).
    #[arg(long)]
    policy: Option<String>,
    /// Output bundle directory.
    #[arg(long)]
    out: PathBuf,
    /// Updates.
    #[arg(long, default_value_t = 2000)]
    steps: u64,
    /// Windows per update.
    #[arg(long, default_value_t = 32)]
    batch: usize,
    /// Imagination horizon h (the paper: 16).
    #[arg(long, default_value_t = 16)]
    horizon: usize,
    /// Frames the start state is filtered over (the current one and context - 1 before it,
    /// with their executed actions); 1 = the current frame alone. Recorded in the bundle; the
    /// server's clients then send context - 1 history steps.
    #[arg(long, default_value_t = 1)]
    context: usize,
    /// Discount (DreamerV3: 0.997).
    #[arg(long, default_value_t = 0.997)]
    gamma: f64,
    /// Lambda of the lambda-returns (DreamerV3: 0.95).
    #[arg(long, default_value_t = 0.95)]
    lambda: f64,
    /// EMA rate of the slow target per update (DreamerV3: 0.02).
    #[arg(long, default_value_t = 0.02)]
    ema: f64,
    /// Adam learning rate.
    #[arg(long, default_value_t = 3e-4)]
    lr: f64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Ablation: train V on the dataset's imagined states and returns only.
    #[arg(long)]
    no_robust: bool,
    /// Ablation: r' = r (no penalty for drifting from the data).
    #[arg(long)]
    no_shift_penalty: bool,
    /// Targets of the dataset's imagined states: `imagined` (Alg. 1: lambda-returns inside the
    /// window) or `episode` (the recorded episode's discounted return-to-go, for data that holds
    /// the policy's own episodes, failures included).
    #[arg(long, value_enum, default_value = "imagined")]
    data_returns: DataReturnsChoice,
    /// Steps between checkpoints.
    #[arg(long, default_value_t = 500)]
    checkpoint_every: u64,
    /// Steps between log lines of value_losses.jsonl.
    #[arg(long, default_value_t = 20)]
    log_every: u64,
    /// Continue from OUT/checkpoint.
    #[arg(long)]
    resume: bool,
    /// libtorch threads.
    #[arg(long, env = "LPS_THREADS", default_value_t = 1)]
    threads: i32,
    /// Device.
    #[arg(long, value_enum, default_value = "cpu")]
    device: lps::steer::DeviceChoice,
}

/// `--data-returns` (see `lps::train::value::DataReturns`).
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum DataReturnsChoice {
    Imagined,
    Episode,
}

fn train_value(args: TrainValueArgs) -> Result<()> {
    tch::set_num_threads(args.threads.max(1));
    let options = lps::train::value::ValueOptions {
        model: args.model,
        data: args.data,
        policy: match (args.samples, args.policy) {
            (Some(path), _) => lps::train::value::PolicySource::File(path),
            (None, Some(addr)) => lps::train::value::PolicySource::Live(addr),
            (None, None) => anyhow::bail!("give --samples FILE or --policy ADDR"),
        },
        out: args.out.clone(),
        steps: args.steps,
        batch: args.batch.max(1),
        horizon: args.horizon,
        context: args.context,
        gamma: args.gamma,
        lambda: args.lambda,
        ema: args.ema,
        lr: args.lr,
        seed: args.seed,
        robust: !args.no_robust,
        shift_penalty: !args.no_shift_penalty,
        data_returns: match args.data_returns {
            DataReturnsChoice::Imagined => lps::train::value::DataReturns::Imagined,
            DataReturnsChoice::Episode => lps::train::value::DataReturns::Episode,
        },
        checkpoint_every: args.checkpoint_every,
        log_every: args.log_every,
        resume: args.resume,
        device: device_of(args.device)?,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
    };
    let report = lps::train::value::train_value(&options)?;
    println!(
        "value loss {:.4} -> {:.4} over {} updates",
        report.first_loss, report.last_loss, report.step
    );
    if report.interrupted {
        println!(
            "interrupted: checkpoint saved in {}/checkpoint; continue with --resume",
            args.out.display()
        );
    } else {
        println!("wrote the bundle {}", args.out.display());
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
struct ValuePreviewArgs {
    /// The bundle.
    #[arg(long)]
    model: PathBuf,
    /// Demos to look along (robomimic .hdf5 with actions).
    #[arg(long)]
    data: lps::data::source::SourceSpec,
    /// Policy samples for the score histogram (else perturbed copies of the recorded plans).
    #[arg(long)]
    samples: Option<PathBuf>,
    /// Half-width of the uniform action noise (normalized units) of the perturbed rollouts.
    #[arg(long, default_value_t = 0.5)]
    perturb: f32,
    /// The PNG to write.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, clap::Args)]
struct GatesArgs {
    /// The bundle.
    #[arg(long)]
    model: PathBuf,
    /// Held-out robomimic episodes (actions; `robot0_eef_pos` and `object` for the probe).
    #[arg(long)]
    data: lps::data::source::SourceSpec,
    /// Windows to measure on.
    #[arg(long, default_value_t = 128)]
    windows: usize,
    /// Frames the start state is filtered over (1 = the server's one-frame start).
    #[arg(long, default_value_t = 1)]
    context: usize,
    /// Imagined steps.
    #[arg(long, default_value_t = 16)]
    horizon: usize,
    /// Window sampling seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Ridge penalty of the probe (standardized features).
    #[arg(long, default_value_t = 100.0)]
    ridge: f64,
    /// Episodes to fit the probe on (e.g. the training demos); default: the even-numbered
    /// episodes of --data, scored on the odd-numbered ones.
    #[arg(long)]
    probe_data: Option<lps::data::source::SourceSpec>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

fn gates(args: GatesArgs) -> Result<()> {
    tch::set_num_threads(1);
    let options = lps::train::gates::GateOptions {
        model: args.model,
        data: args.data,
        windows: args.windows,
        context: args.context,
        horizon: args.horizon,
        seed: args.seed,
        ridge: args.ridge,
        probe_data: args.probe_data,
    };
    let g = lps::train::gates::gates(&options)?;
    if args.json {
        println!("{}", serde_json::to_string(&g)?);
        return Ok(());
    }
    let r2 = |v: Option<f64>| {
        v.map_or("n/a (no such key in the data)".to_string(), |v| {
            format!("{v:.3}")
        })
    };
    println!(
        "{} windows, start state filtered over {} frame(s), {} imagined steps",
        g.windows, g.context, g.horizon
    );
    println!(
        "open-loop image MSE {:.5} vs copy-last-frame {:.5} ({})",
        g.model_mse,
        g.copy_last_mse,
        if g.model_mse < g.copy_last_mse {
            "beats the copy"
        } else {
            "worse than the copy"
        }
    );
    println!(
        "shuffled-actions MSE {:.5}: ratio {:.3} (goal >= 1.3)",
        g.shuffled_mse, g.shuffle_ratio
    );
    println!(
        "probe R^2 (held-out windows): end effector {}, object {} (goal >= 0.7)",
        r2(g.probe_eef_r2),
        r2(g.probe_object_r2)
    );
    let curve: Vec<String> = g
        .shift_penalty
        .iter()
        .map(|(a, p)| format!("{a}: {p:.5}"))
        .collect();
    println!(
        "mean shift penalty by perturbation amplitude: {}",
        curve.join(", ")
    );
    Ok(())
}

fn value_preview(args: ValuePreviewArgs) -> Result<()> {
    tch::set_num_threads(1);
    let summary = lps::train::preview::preview(
        &args.model,
        &args.data,
        args.samples.as_deref(),
        &args.out,
        args.perturb,
    )?;
    let (lo, hi) = summary
        .scores
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
    println!(
        "mean V along the demos {:.4}, along perturbed rollouts {:.4}; {} plan scores in [{lo:.4}, {hi:.4}]; wrote {}",
        summary.mean_value_demos,
        summary.mean_value_perturbed,
        summary.scores.len(),
        args.out.display()
    );
    Ok(())
}

#[derive(Debug, clap::Args)]
struct FlowArgs {
    /// Data sources (robomimic .hdf5 files or frame folders).
    #[arg(required = true)]
    data: Vec<lps::data::source::SourceSpec>,
    /// Camera keys.
    #[arg(long = "camera", required = true)]
    cameras: Vec<String>,
    /// Square size frames are resized to (the model's image size).
    #[arg(long, default_value_t = 64)]
    image_size: i64,
    /// Where the flow is cached.
    #[arg(long, env = "LPS_FLOW_CACHE")]
    flow_cache: Option<PathBuf>,
    /// libtorch threads.
    #[arg(long, env = "LPS_THREADS", default_value_t = 1)]
    threads: i32,
}

fn device_of(choice: lps::steer::DeviceChoice) -> Result<Device> {
    Ok(choice.resolve()?)
}

fn train_options(
    phase: lps::train::run::Phase,
    data: Vec<lps::data::source::SourceSpec>,
    start: lps::train::run::Start,
    run: &LoopArgs,
) -> Result<lps::train::run::TrainOptions> {
    tch::set_num_threads(run.threads.max(1));
    Ok(lps::train::run::TrainOptions {
        phase,
        sources: data,
        start,
        out: run.out.clone(),
        steps: run.steps,
        batch: run.batch.max(1),
        seq_len: run.seq_len.max(2),
        lr: run.lr,
        clip: run.clip,
        seed: run.seed,
        checkpoint_every: run.checkpoint_every,
        log_every: run.log_every,
        resume: run.resume,
        flow_cache: run
            .flow_cache
            .clone()
            .unwrap_or_else(lps::data::source::default_flow_cache),
        device: device_of(run.device)?,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
    })
}

fn report(report: lps::train::run::TrainReport, out: &std::path::Path) {
    let fmt = |m: &std::collections::BTreeMap<String, f64>| {
        m.iter()
            .filter(|(k, _)| *k != "grad_norm")
            .map(|(k, v)| format!("{k} {v:.3}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    println!(
        "step {}: first losses [{}]",
        report.step,
        fmt(&report.first_losses)
    );
    println!(
        "step {}: last losses [{}]",
        report.step,
        fmt(&report.last_losses)
    );
    if let Some(o) = report.open_loop {
        println!(
            "open-loop MSE {:.5} (copy-last-frame baseline {:.5})",
            o.model_mse, o.copy_last_mse
        );
    }
    if report.interrupted {
        println!(
            "interrupted at step {}: checkpoint saved in {}/checkpoint; continue with --resume",
            report.step,
            out.display()
        );
    } else {
        println!("wrote the bundle {}", out.display());
    }
}

fn pretrain(args: PretrainArgs) -> Result<()> {
    let start = lps::train::run::Start::Fresh(Box::new(args.model.config(args.run.seed)));
    let options = train_options(
        lps::train::run::Phase::Pretrain,
        args.data,
        start,
        &args.run,
    )?;
    report(lps::train::run::train(&options)?, &args.run.out);
    Ok(())
}

fn finetune(args: FinetuneArgs) -> Result<()> {
    let start = match (&args.from, args.from_scratch) {
        (Some(dir), _) => lps::train::run::Start::From(dir.clone()),
        (None, _) => {
            if args.cameras.is_empty() {
                anyhow::bail!("--from-scratch needs --camera (and --preset, --action-dim)");
            }
            let model = ModelArgs {
                preset: args.preset,
                cameras: args.cameras.clone(),
                image_size: args.image_size,
                action_dim: args.action_dim,
            };
            lps::train::run::Start::Fresh(Box::new(model.config(args.run.seed)))
        }
    };
    let options = train_options(
        lps::train::run::Phase::Finetune,
        args.data,
        start,
        &args.run,
    )?;
    report(lps::train::run::train(&options)?, &args.run.out);
    Ok(())
}

fn flow(args: FlowArgs) -> Result<()> {
    tch::set_num_threads(args.threads.max(1));
    let cache = args
        .flow_cache
        .unwrap_or_else(lps::data::source::default_flow_cache);
    let options = lps::data::source::LoadOptions {
        cameras: args.cameras,
        image_size: args.image_size,
        with_actions: false,
        with_flow: true,
        flow_cache: cache.clone(),
    };
    for spec in &args.data {
        let started = std::time::Instant::now();
        let (source, computed) = lps::data::source::load(spec, &options)?;
        let frames: usize = source
            .episodes
            .iter()
            .map(|e| e.len().saturating_sub(1))
            .sum();
        let seconds = started.elapsed().as_secs_f64();
        println!(
            "{}: {} episodes, {frames} flow fields per camera; {computed} episodes computed ({:.1} frame pairs/s incl. loading), the rest from the dataset or the cache {}",
            spec.path.display(),
            source.episodes.len(),
            frames as f64 * options.cameras.len() as f64 / seconds,
            cache.display()
        );
    }
    Ok(())
}

/// How a client reaches a server: TLS and the bearer token.
#[derive(Debug, Clone, clap::Args)]
struct AccessArgs {
    /// PEM root CA of the server's certificate (turns TLS on; use an https:// address).
    #[arg(long, env = "LPS_TLS_CA")]
    tls_ca: Option<PathBuf>,
    /// Server name to verify, when it differs from the address's host.
    #[arg(long, env = "LPS_TLS_DOMAIN")]
    tls_domain: Option<String>,
    /// PEM client certificate, for servers that require mutual TLS (with --tls-client-key).
    #[arg(long, env = "LPS_TLS_CLIENT_CERT", requires = "tls_client_key")]
    tls_client_cert: Option<PathBuf>,
    /// PEM client key.
    #[arg(long, env = "LPS_TLS_CLIENT_KEY", requires = "tls_client_cert")]
    tls_client_key: Option<PathBuf>,
    /// Bearer token: read from this environment variable only (not a flag, so it never shows
    /// in process lists).
    #[arg(skip = std::env::var("LPS_TOKEN").ok())]
    token: Option<String>,
}

impl AccessArgs {
    fn access(&self) -> lps::access::ClientAccess {
        lps::access::ClientAccess {
            tls_ca: self.tls_ca.clone(),
            tls_domain: self.tls_domain.clone(),
            tls_client_cert: self
                .tls_client_cert
                .clone()
                .zip(self.tls_client_key.clone()),
            token: self.token.clone(),
        }
    }
}

#[derive(Debug, clap::Args)]
struct ClientArgs {
    /// Server address.
    #[arg(
        long,
        env = "LPS_CLIENT_ADDR",
        default_value = "http://127.0.0.1:50051"
    )]
    addr: String,
    /// Plans per request (B).
    #[arg(long, default_value_t = 400)]
    plans: usize,
    /// Steps per plan (H); 0 = the model's horizon.
    #[arg(long, default_value_t = 0)]
    horizon: usize,
    /// Requests per client.
    #[arg(long, default_value_t = 20)]
    requests: usize,
    /// Concurrent clients, each with its own connection.
    #[arg(long, default_value_t = 1)]
    concurrency: usize,
    /// Print each step's chosen plan, score and latency (client 0).
    #[arg(long)]
    print_steps: bool,
    /// Per-call deadline in milliseconds.
    #[arg(long, default_value_t = 30000)]
    timeout_ms: u64,
    /// Also print the summary as one JSON object.
    #[arg(long)]
    json: bool,
    /// A robomimic HDF5 dataset: send its real observations, each with the demonstrated action
    /// chunk among B - 1 perturbed copies, and report where the model ranked the demonstrated
    /// one (default: synthetic noise observations and uniform plans).
    #[arg(long, env = "LPS_CLIENT_OBSERVATIONS")]
    observations: Option<PathBuf>,
    /// TLS and token.
    #[command(flatten)]
    access: AccessArgs,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum LogFormat {
    /// Human-readable lines.
    Text,
    /// One JSON object per line.
    Json,
}

#[derive(Debug, clap::Args)]
struct ServeArgs {
    /// The model bundle directory (config.json + model.safetensors).
    #[arg(long, env = "LPS_MODEL")]
    model: PathBuf,
    /// gRPC listen address; port 0 picks a free port (see --ready-file).
    #[arg(long, env = "LPS_ADDR", default_value = "127.0.0.1:50051")]
    addr: String,
    /// Prometheus listen address; `/metrics` is served there.
    #[arg(long, env = "LPS_METRICS_ADDR", default_value = "127.0.0.1:9464")]
    metrics_addr: String,
    /// Where the model runs: cpu, cuda (fails without a GPU) or auto.
    #[arg(long, env = "LPS_DEVICE", value_enum, default_value = "cpu")]
    device: lps::steer::DeviceChoice,
    /// Number format: f32, bf16 (faster on CPUs with AVX512-BF16/AMX and on GPUs), or auto
    /// (bf16 where the device has native bf16, else f32; the reason is logged). Default f32:
    /// bf16 reorders close plan scores (BENCHMARKS.md, "bf16 accuracy").
    #[arg(
        long = "dtype",
        visible_alias = "precision",
        env = "LPS_DTYPE",
        value_enum,
        default_value = "f32"
    )]
    dtype: lps::steer::dtype::DtypeChoice,
    /// Compute threads of the model. On the CPU (the fused rollout) the plans of a batch are
    /// split over this many rollout threads, each running its GEMMs on one libtorch thread, so
    /// no OpenMP team spins between them; set it to the cores given to lps. On a GPU: libtorch
    /// intra-op threads. 0 = every core.
    #[arg(long, env = "LPS_THREADS", default_value_t = 1)]
    threads: i32,
    /// Threads of the async runtime that runs gRPC and the batcher.
    #[arg(long, env = "LPS_IO_THREADS", default_value_t = 1)]
    io_threads: usize,
    /// Most plans one request may carry (more: INVALID_ARGUMENT).
    #[arg(long, env = "LPS_MAX_PLANS_PER_REQUEST", default_value_t = 1024)]
    max_plans_per_request: usize,
    /// Largest request message in bytes (more: RESOURCE_EXHAUSTED).
    #[arg(long, env = "LPS_MAX_MESSAGE_BYTES", default_value_t = 32 << 20)]
    max_message_bytes: usize,
    /// Total plans in one model call, all requests together; a larger request runs alone.
    #[arg(long, env = "LPS_MAX_BATCH_PLANS", default_value_t = 1024)]
    max_batch_plans: usize,
    /// How long, in milliseconds, the oldest queued request may wait for company before its
    /// batch starts (0 = as soon as the model is free).
    #[arg(long, env = "LPS_MAX_BATCH_DELAY_MS", default_value_t = 0.0)]
    max_batch_delay_ms: f64,
    /// Requests queued or running at once; more are refused at once with RESOURCE_EXHAUSTED.
    #[arg(long, env = "LPS_MAX_QUEUED_REQUESTS", default_value_t = 256)]
    max_queued_requests: usize,
    /// Synthetic requests the model runs before health reports SERVING.
    #[arg(long, env = "LPS_WARMUP_REQUESTS", default_value_t = 1)]
    warmup_requests: usize,
    /// Write {"grpc": ADDR, "metrics": ADDR} here once the listeners are bound.
    #[arg(long, env = "LPS_READY_FILE")]
    ready_file: Option<PathBuf>,
    /// Log format.
    #[arg(long, env = "LPS_LOG_FORMAT", value_enum, default_value = "text")]
    log_format: LogFormat,
    /// PEM certificate chain: serve gRPC over TLS (with --tls-key).
    #[arg(long, env = "LPS_TLS_CERT", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, env = "LPS_TLS_KEY", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// PEM CA: require client certificates signed by it (mutual TLS).
    #[arg(long, env = "LPS_TLS_CLIENT_CA", requires = "tls_cert")]
    tls_client_ca: Option<PathBuf>,
    /// File of accepted bearer tokens, one per line (also: comma-separated in LPS_TOKENS).
    /// With any token, every RPC except health needs `authorization: Bearer <token>`.
    #[arg(long, env = "LPS_TOKEN_FILE")]
    token_file: Option<PathBuf>,
    /// Require a bearer token on /metrics as well (by default it is open but bound to loopback).
    #[arg(long, env = "LPS_METRICS_REQUIRE_TOKEN")]
    metrics_require_token: bool,
    /// Most client connections open at once; more are closed at accept.
    #[arg(long, env = "LPS_MAX_CONNECTIONS", default_value_t = 256)]
    max_connections: usize,
    /// Close a connection that sends no byte for this many seconds (keep-alive pings every
    /// 20 s keep healthy idle clients talking).
    #[arg(long, env = "LPS_IDLE_TIMEOUT_S", default_value_t = 60.0)]
    idle_timeout_s: f64,
    /// Longest one RPC may take, its upload included; a stalled upload ends CANCELLED.
    #[arg(long, env = "LPS_REQUEST_TIMEOUT_S", default_value_t = 30.0)]
    request_timeout_s: f64,
    /// Fault drills only: honour `lps-inject-fault` request metadata (the request's model call
    /// fails with a libtorch error). Never enable in production.
    #[arg(long, hide = true)]
    allow_fault_injection: bool,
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
    /// Plan horizons H, comma separated (every B is measured at every H).
    #[arg(
        long = "horizons",
        visible_alias = "horizon",
        value_delimiter = ',',
        default_value = "16"
    )]
    horizons: Vec<usize>,
    /// libtorch thread counts, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    threads: Vec<i32>,
    /// Number formats, comma separated.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "f32,bf16")]
    precisions: Vec<lps::steer::Precision>,
    /// Rollouts to time: fused (the CPU default) and/or reference (op by op, as on a GPU).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "fused")]
    rollouts: Vec<lps::bench::Rollout>,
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
    /// Where the model runs: cpu, cuda or auto.
    #[arg(long, value_enum, default_value = "cpu")]
    device: lps::steer::DeviceChoice,
    /// Instead of timing: score this bundle on the CPU (f32) and on --device in each of
    /// --precisions, print the largest score difference, and fail beyond --tolerance of the
    /// score spread (the GPU smoke test).
    #[arg(long)]
    check_bundle: Option<PathBuf>,
    /// Largest accepted |device - CPU| f32 score difference for --check-bundle, as a fraction
    /// of the CPU scores' spread (bf16 differences are reported, not gated).
    #[arg(long, default_value_t = 1e-3)]
    tolerance: f64,
}

fn init(args: InitArgs) -> Result<()> {
    let mut sizes = args.preset.config();
    if let Some(size) = args.image_size {
        sizes.image_size = size;
    }
    let mut config =
        BundleConfig::untrained(args.preset, sizes, args.cameras, args.action_dim, args.seed);
    config.horizon = args.horizon;
    config.max_horizon = config.max_horizon.max(args.horizon);
    config.plan_discount = args.plan_discount;
    let bundle = Bundle::untrained(config, args.seed, Device::Cpu)?;
    bundle
        .save(&args.out)
        .with_context(|| format!("writing the bundle to {}", args.out.display()))?;
    let (_, total) = parameter_counts(&bundle.vs);
    println!(
        "wrote an UNTRAINED {} bundle ({:.2}M parameters) to {}",
        args.preset.name(),
        total as f64 / 1e6,
        args.out.display()
    );
    Ok(())
}

fn inspect(dir: PathBuf) -> Result<()> {
    let bundle = Bundle::load(&dir, Device::Cpu)?;
    let c = &bundle.config;
    println!("bundle          {}", dir.display());
    println!("format version  {}", c.format_version);
    println!("preset          {}", c.preset.name());
    match &c.training {
        lps::config::Training::Untrained { seed } => println!(
            "training        UNTRAINED (random weights, seed {seed}): scores are meaningless"
        ),
        lps::config::Training::Trained { phases } => println!(
            "training        trained: {}",
            serde_json::to_string(phases)?
        ),
    }
    println!("cameras         {}", c.cameras.join(", "));
    println!("image size      {0}x{0}", c.model.image_size);
    println!("action dim      {}", c.action_dim);
    println!("horizon         {} (max {})", c.horizon, c.max_horizon);
    println!("plan discount   {}", c.plan_discount);
    println!("sizes           {}", serde_json::to_string(&c.model)?);
    println!(
        "normalization   {} (normalized = (raw - shift) / scale)",
        c.normalization.method
    );
    println!("  shift         {:?}", c.normalization.shift);
    println!("  scale         {:?}", c.normalization.scale);
    let (counts, total) = parameter_counts(&bundle.vs);
    println!("parameters");
    for module in MODULES {
        println!(
            "  {module:<14}{:>12}",
            counts.get(module).copied().unwrap_or(0)
        );
    }
    println!("  {:<14}{total:>12}  ({:.2}M)", "total", total as f64 / 1e6);
    Ok(())
}

fn run_bench(args: BenchArgs) -> Result<()> {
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

fn init_logging(format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().init(),
    }
}

/// Resolves on SIGTERM or SIGINT.
async fn termination() {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = match signal(SignalKind::terminate()) {
        Ok(s) => s,
        Err(e) => {
            tracing::error!("cannot watch SIGTERM: {e}");
            return std::future::pending().await;
        }
    };
    tokio::select! {
        _ = term.recv() => tracing::info!("SIGTERM"),
        _ = tokio::signal::ctrl_c() => tracing::info!("SIGINT"),
    }
}

/// A positive, finite number of seconds from a flag.
fn seconds(flag: &str, value: f64) -> Result<std::time::Duration> {
    if !(value.is_finite() && value > 0.0) {
        anyhow::bail!("{flag} must be a finite number of seconds > 0, got {value}");
    }
    Ok(std::time::Duration::from_secs_f64(value))
}

fn serve(args: ServeArgs) -> Result<()> {
    init_logging(args.log_format);
    // Before any thread allocates: freed blocks stay in the process for the next request.
    if lps::serve::memory::keep_freed_memory() {
        tracing::info!(
            "allocator: freed memory kept for reuse (glibc mmap and trim thresholds raised; no fresh page faults per request)"
        );
    } else {
        tracing::info!("allocator: thresholds left as they are (not glibc, or glibc refused them)");
    }
    if !(args.max_batch_delay_ms.is_finite() && args.max_batch_delay_ms >= 0.0) {
        anyhow::bail!(
            "--max-batch-delay-ms must be a finite number >= 0, got {}",
            args.max_batch_delay_ms
        );
    }
    let options = lps::serve::ServeOptions {
        engine: lps::serve::engine::EngineOptions {
            model_dir: args.model,
            device: args.device,
            dtype: args.dtype,
            threads: args.threads,
            policy: lps::serve::batch::BatchPolicy {
                max_batch_plans: args.max_batch_plans.max(1),
                max_delay: std::time::Duration::from_secs_f64(args.max_batch_delay_ms / 1e3),
            },
            max_queued_requests: args.max_queued_requests,
            warmup_requests: args.warmup_requests,
        },
        max_plans_per_request: args.max_plans_per_request,
        max_message_bytes: args.max_message_bytes,
        ready_file: args.ready_file,
        tls: args
            .tls_cert
            .clone()
            .zip(args.tls_key.clone())
            .map(|(cert, key)| lps::serve::security::TlsFiles {
                cert,
                key,
                client_ca: args.tls_client_ca.clone(),
            }),
        tokens: lps::serve::security::Tokens::load(
            args.token_file.as_deref(),
            std::env::var("LPS_TOKENS").ok().as_deref(),
        )?,
        metrics_require_token: args.metrics_require_token,
        connections: lps::serve::connections::ConnectionLimits {
            max_connections: args.max_connections.max(1),
            idle_timeout: seconds("--idle-timeout-s", args.idle_timeout_s)?,
        },
        request_timeout: seconds("--request-timeout-s", args.request_timeout_s)?,
        allow_fault_injection: args.allow_fault_injection,
    };
    if options.allow_fault_injection {
        tracing::warn!(
            "--allow-fault-injection is on: requests may ask for model failures (fault drills only)"
        );
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(args.io_threads.max(1))
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let grpc = tokio::net::TcpListener::bind(&args.addr)
            .await
            .with_context(|| format!("binding --addr {}", args.addr))?;
        let metrics = tokio::net::TcpListener::bind(&args.metrics_addr)
            .await
            .with_context(|| format!("binding --metrics-addr {}", args.metrics_addr))?;
        lps::serve::run(options, grpc, metrics, termination()).await
    })
}

fn client(args: ClientArgs) -> Result<()> {
    let options = lps::loadgen::LoadOptions {
        addr: args.addr,
        plans: args.plans,
        horizon: args.horizon,
        requests: args.requests,
        concurrency: args.concurrency,
        print_steps: args.print_steps,
        timeout: std::time::Duration::from_millis(args.timeout_ms),
        access: args.access.access(),
        observations: args.observations,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let report = runtime
        .block_on(lps::loadgen::run(&options))
        .map_err(anyhow::Error::msg)?;
    println!(
        "C={} B={}: {}",
        options.concurrency,
        options.plans,
        report.summary()
    );
    if let Some(tally) = &report.replay {
        println!("{}", tally.summary(options.plans));
    }
    if args.json {
        let q = |v: &[f64], p| lps::loadgen::quantile(v, p);
        println!(
            "{}",
            serde_json::json!({
                "concurrency": options.concurrency, "plans": options.plans, "ok": report.ok, "errors": report.errors,
                "requests_per_second": report.requests_per_second(), "plans_per_second": report.plans_per_second(),
                "p50_ms": q(&report.latencies_ms, 0.5), "p95_ms": q(&report.latencies_ms, 0.95), "p99_ms": q(&report.latencies_ms, 0.99),
                "model_p50_ms": q(&report.model_ms, 0.5), "queue_p50_ms": q(&report.queue_ms, 0.5),
                "mean_batch_requests": report.mean_batch_requests, "overhead_share": report.overhead_share(),
                "replay": report.replay.as_ref().map(|t| serde_json::json!({"requests": t.requests, "chosen": t.chosen, "top_tenth": t.top_tenth, "mean_rank_share": t.mean_rank_share()})),
            })
        );
    }
    if report.ok == 0 {
        anyhow::bail!("no request succeeded: {:?}", report.errors);
    }
    Ok(())
}

fn health(addr: String, service: String, access: lps::access::ClientAccess) -> Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let status = runtime.block_on(async {
        let channel = access
            .endpoint(&addr)
            .map_err(anyhow::Error::msg)?
            .connect_timeout(std::time::Duration::from_secs(2))
            .connect()
            .await?;
        let mut client = tonic_health::pb::health_client::HealthClient::new(channel);
        let reply = client
            .check(tonic_health::pb::HealthCheckRequest {
                service: service.clone(),
            })
            .await?;
        anyhow::Ok(reply.into_inner().status)
    })?;
    let name = tonic_health::pb::health_check_response::ServingStatus::try_from(status)
        .map(|s| s.as_str_name())
        .unwrap_or("UNKNOWN");
    println!("{addr} {service:?}: {name}");
    if status != tonic_health::pb::health_check_response::ServingStatus::Serving as i32 {
        anyhow::bail!("not serving");
    }
    Ok(())
}

/// Short-lived printing commands end quietly when their stdout pipe closes (`lps inspect |
/// head`), as Unix tools do, instead of panicking inside `println!`. `serve` and the training
/// commands keep Rust's default (SIGPIPE ignored, the write fails): a closed pipe must not kill
/// a server or a run before it has drained or saved its checkpoint.
fn end_quietly_on_closed_pipe() {
    // SAFETY: changes one signal's disposition at start-up, before any other thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    if matches!(
        cli.command,
        Command::Init(_)
            | Command::Inspect { .. }
            | Command::Bench(_)
            | Command::Client(_)
            | Command::Health { .. }
            | Command::Flow(_)
            | Command::ValuePreview(_)
            | Command::Gates(_)
    ) {
        end_quietly_on_closed_pipe();
    }
    match cli.command {
        Command::Init(args) => init(args),
        Command::Inspect { model } => inspect(model),
        Command::Bench(args) => run_bench(args),
        Command::Serve(args) => serve(args),
        Command::Client(args) => client(args),
        Command::Health {
            addr,
            service,
            access,
        } => health(addr, service, access.access()),
        Command::Pretrain(args) => pretrain(args),
        Command::Finetune(args) => finetune(args),
        Command::Flow(args) => flow(args),
        Command::TrainValue(args) => train_value(args),
        Command::ValuePreview(args) => value_preview(args),
        Command::Gates(args) => gates(args),
    }
}
