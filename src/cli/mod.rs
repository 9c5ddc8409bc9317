//! The `lps` command line: the commands, their dispatch, and helpers they share. One file per
//! command group: `bundle` (init, inspect), `bench`, `serve`, `client` (client, health),
//! `train` (pretrain, finetune, flow), `value` (train-value, value-preview, gates).

use access::ServerArgs;
use anyhow::Result;
use bank::DataBankArgs;
use bank::data_bank;
use bench::BenchArgs;
use bench::ScheduleArgs;
use bench::run_bench;
use bench::schedule;
use bundle::InitArgs;
use bundle::init;
use bundle::inspect;
use clap::Parser;
use clap::Subcommand;
use client::ClientArgs;
use client::ImagineArgs;
use client::client;
use client::health;
use client::imagine;
use serve::ServeArgs;
use serve::serve;
use std::path::PathBuf;
use tch::Device;
use train::FinetuneArgs;
use train::FlowArgs;
use train::PretrainArgs;
use train::finetune;
use train::flow;
use train::pretrain;
use value::GatesArgs;
use value::TrainValueArgs;
use value::ValuePreviewArgs;
use value::gates;
use value::train_value;
use value::value_preview;

pub mod access;
pub mod bank;
pub mod bench;
pub mod bundle;
pub mod client;
pub mod serve;
pub mod train;
pub mod value;

/// Latent Policy Steering: imagine a policy's candidate plans in a world model and pick the best.
#[derive(Debug, Parser)]
#[command(name = "lps", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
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
    /// Store the imagined states of the training data in a bundle: answers then carry each
    /// plan's similarity to the data (`--similarity-weight`, `--fallback-similarity-below`).
    DataBank(DataBankArgs),
    /// The world-model gates on held-out episodes: open-loop error against copying the last
    /// frame, error with shuffled actions over error with the true ones, and a linear probe
    /// from imagined features to the logged end-effector and object positions.
    Gates(GatesArgs),
    /// Compute and cache optical flow for datasets (training then never recomputes it).
    Flow(FlowArgs),
    /// Ask a server's grpc.health.v1 service; exit 0 when SERVING (container health checks).
    Health {
        /// Service name to check ("" = the whole server).
        #[arg(long, default_value = "lps.v1.Steering")]
        service: String,
        /// Server address and TLS (health needs no token).
        #[command(flatten)]
        server: ServerArgs,
    },
    /// Drive a running server with Steer calls from C concurrent clients and report latency
    /// and throughput (the main job's demo loop and the load generator of the benchmarks).
    Client(ClientArgs),
    /// Ask a running server what its world model imagines for a recorded state: the
    /// demonstrated chunk and perturbed copies, drawn as one filmstrip (real frames above the
    /// imagined ones).
    Imagine(ImagineArgs),
    /// Print the successive-halving schedule a server follows for a Steer's `work_fraction`
    /// (segments of plans and steps, and the work they do), as JSON.
    Schedule(ScheduleArgs),
}

pub fn device_of(choice: lps::steer::DeviceChoice) -> Result<Device> {
    Ok(choice.resolve()?)
}

/// Warns when a training command asks for bf16 on a CPU that has no bf16 instructions: libtorch
/// then emulates it, and a `small` training step measured ~10x slower than f32 on such a VM
/// (BENCHMARKS.md, "Issue 19, second pass").
pub fn warn_if_bf16_is_emulated(precision: lps::api::Precision, device: Device) {
    if precision == lps::api::Precision::Bf16
        && device == Device::Cpu
        && lps::steer::dtype::cpu_bf16_features().is_empty()
    {
        eprintln!(
            "warning: --precision bf16 on a CPU without AVX512-BF16 or AMX-BF16: bf16 is emulated \
             here and training runs several times slower than with --precision f32"
        );
    }
}

/// A positive, finite number of seconds from a flag.
pub fn seconds(flag: &str, value: f64) -> Result<std::time::Duration> {
    if !(value.is_finite() && value > 0.0) {
        anyhow::bail!("{flag} must be a finite number of seconds > 0, got {value}");
    }
    Ok(std::time::Duration::from_secs_f64(value))
}

/// Short-lived printing commands end quietly when their stdout pipe closes (`lps inspect |
/// head`), as Unix tools do, instead of panicking inside `println!`. `serve` and the training
/// commands keep Rust's default (SIGPIPE ignored, the write fails): a closed pipe must not kill
/// a server or a run before it has drained or saved its checkpoint.
pub fn end_quietly_on_closed_pipe() {
    // SAFETY: changes one signal's disposition at start-up, before any other thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// Parses the command line and runs the command.
pub fn run() -> Result<()> {
    let cli = Cli::parse();
    if matches!(
        cli.command,
        Command::Init(_)
            | Command::Inspect { .. }
            | Command::Bench(_)
            | Command::Client(_)
            | Command::Imagine(_)
            | Command::Schedule(_)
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
        Command::Imagine(args) => imagine(args),
        Command::Schedule(args) => schedule(args),
        Command::Health { service, server } => health(server.addr, service, server.access.access()),
        Command::Pretrain(args) => pretrain(args),
        Command::Finetune(args) => finetune(args),
        Command::Flow(args) => flow(args),
        Command::TrainValue(args) => train_value(args),
        Command::ValuePreview(args) => value_preview(args),
        Command::Gates(args) => gates(args),
        Command::DataBank(args) => data_bank(args),
    }
}
