//! `lps train-value`, `lps value-preview` and `lps gates`: the robust value function and the
//! checks of a trained bundle.

use super::device_of;
use anyhow::Result;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct TrainValueArgs {
    /// The finetuned world-model bundle.
    #[arg(long)]
    pub model: PathBuf,
    /// The target data E (robomimic .hdf5 with actions, rewards, dones).
    #[arg(long, required_unless_present = "decisions")]
    pub data: Option<lps::data::source::SourceSpec>,
    /// The policy-samples file (samples/demo_N: [T, K, h, A] in raw action units).
    #[arg(long, conflicts_with_all = ["policy", "decisions"], required_unless_present_any = ["policy", "decisions"])]
    pub samples: Option<PathBuf>,
    /// Or a live policy: the URL of an lps.v1.PolicySampler server (http://host:port).
    #[arg(long, conflicts_with = "decisions")]
    pub policy: Option<String>,
    /// Or a decision log folder (`lps serve --decision-log DIR`): each decision with a reported
    /// outcome is a window from its frame, the executed plan as the data's actions, its reward
    /// at the window's end and its candidates as the policy's plans (instead of --data and
    /// --samples; --context 1).
    #[arg(long, conflicts_with = "data")]
    pub decisions: Option<PathBuf>,
    /// Output bundle directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Updates.
    #[arg(long, default_value_t = 2000)]
    pub steps: u64,
    /// Windows per update.
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    /// Imagination horizon h (the paper: 16).
    #[arg(long, default_value_t = 16)]
    pub horizon: usize,
    /// Frames the start state is filtered over (the current one and context - 1 before it,
    /// with their executed actions); 1 = the current frame alone. Recorded in the bundle; the
    /// server's clients then send context - 1 history steps.
    #[arg(long, default_value_t = 1)]
    pub context: usize,
    /// Discount (DreamerV3: 0.997).
    #[arg(long, default_value_t = 0.997)]
    pub gamma: f64,
    /// Lambda of the lambda-returns (DreamerV3: 0.95).
    #[arg(long, default_value_t = 0.95)]
    pub lambda: f64,
    /// EMA rate of the slow target per update (DreamerV3: 0.02).
    #[arg(long, default_value_t = 0.02)]
    pub ema: f64,
    /// Adam learning rate.
    #[arg(long, default_value_t = 3e-4)]
    pub lr: f64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Ablation: train V on the dataset's imagined states and returns only.
    #[arg(long)]
    pub no_robust: bool,
    /// Ablation: r' = r (no penalty for drifting from the data; = `--shift-weight 0`).
    #[arg(long, conflicts_with = "shift_weight")]
    pub no_shift_penalty: bool,
    /// Weight w of the drift penalty, r' = r + w (cos(s, s') - 1) / 2 (Alg. 1: 1).
    #[arg(long, default_value_t = 1.0)]
    pub shift_weight: f64,
    /// How imagination reads the stochastic state while training: `mode` (Alg. 1 as served by
    /// default) or `probs` (the class probabilities; serve the bundle with `--imagine probs`).
    #[arg(long, value_enum, default_value = "mode")]
    pub imagine: lps::api::Imagination,
    /// Targets of the dataset's imagined states: `imagined` (Alg. 1: lambda-returns inside the
    /// window), `episode` (the recorded episode's discounted return-to-go, for data that holds the
    /// policy's own episodes, failures included) or `episode-absorbing` (the same, each
    /// episode's last state held forever: a recorded success keeps its worth).
    #[arg(long, value_enum, default_value = "imagined")]
    pub data_returns: DataReturnsChoice,
    /// Steps between checkpoints.
    #[arg(long, default_value_t = 500)]
    pub checkpoint_every: u64,
    /// Steps between log lines of value_losses.jsonl.
    #[arg(long, default_value_t = 20)]
    pub log_every: u64,
    /// Continue from OUT/checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// libtorch threads.
    #[arg(long, env = "LPS_THREADS", default_value_t = 1)]
    pub threads: i32,
    /// Device.
    #[arg(long, value_enum, default_value = "cpu")]
    pub device: lps::steer::DeviceChoice,
    /// Compute precision of imagination and the value head (f32 master weights either way).
    #[arg(long, value_enum, default_value = "f32")]
    pub precision: lps::api::Precision,
}

/// `--data-returns` (see `lps::train::value::DataReturns`).
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum DataReturnsChoice {
    Imagined,
    Episode,
    EpisodeAbsorbing,
}

pub fn train_value(args: TrainValueArgs) -> Result<()> {
    tch::set_num_threads(args.threads.max(1));
    let device = device_of(args.device)?;
    super::warn_if_bf16_is_emulated(args.precision, device);
    let options = lps::train::value::ValueOptions {
        model: args.model,
        data: match (&args.data, &args.decisions) {
            (Some(data), _) => data.clone(),
            (None, Some(dir)) => lps::data::source::SourceSpec {
                path: dir.clone(),
                weight: 1.0,
            },
            (None, None) => anyhow::bail!("give --data FILE (or --decisions DIR)"),
        },
        policy: match (args.samples, args.policy, args.decisions) {
            (_, _, Some(dir)) => lps::train::value::PolicySource::Decisions(dir),
            (Some(path), _, _) => lps::train::value::PolicySource::File(path),
            (None, Some(addr), _) => lps::train::value::PolicySource::Live(addr),
            (None, None, None) => {
                anyhow::bail!("give --samples FILE, --policy ADDR or --decisions DIR")
            }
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
        shift_weight: if args.no_shift_penalty {
            0.0
        } else {
            args.shift_weight
        },
        imagination: args.imagine,
        data_returns: match args.data_returns {
            DataReturnsChoice::Imagined => lps::train::value::DataReturns::Imagined,
            DataReturnsChoice::Episode => lps::train::value::DataReturns::Episode,
            DataReturnsChoice::EpisodeAbsorbing => lps::train::value::DataReturns::EpisodeAbsorbing,
        },
        checkpoint_every: args.checkpoint_every,
        log_every: args.log_every,
        resume: args.resume,
        device,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
        precision: args.precision,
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
pub struct ValuePreviewArgs {
    /// The bundle.
    #[arg(long)]
    pub model: PathBuf,
    /// Demos to look along (robomimic .hdf5 with actions).
    #[arg(long)]
    pub data: lps::data::source::SourceSpec,
    /// Policy samples for the score histogram (else perturbed copies of the recorded plans).
    #[arg(long)]
    pub samples: Option<PathBuf>,
    /// Half-width of the uniform action noise (normalized units) of the perturbed rollouts.
    #[arg(long, default_value_t = 0.5)]
    pub perturb: f32,
    /// The PNG to write.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn value_preview(args: ValuePreviewArgs) -> Result<()> {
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
pub struct GatesArgs {
    /// The bundle.
    #[arg(long)]
    pub model: PathBuf,
    /// Held-out robomimic episodes (actions; `robot0_eef_pos` and `object` for the probe).
    #[arg(long)]
    pub data: lps::data::source::SourceSpec,
    /// Windows to measure on.
    #[arg(long, default_value_t = 128)]
    pub windows: usize,
    /// Frames the start state is filtered over (1 = the server's one-frame start).
    #[arg(long, default_value_t = 1)]
    pub context: usize,
    /// Imagined steps.
    #[arg(long, default_value_t = 16)]
    pub horizon: usize,
    /// Window sampling seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Ridge penalty of the probe (standardized features).
    #[arg(long, default_value_t = 100.0)]
    pub ridge: f64,
    /// Episodes to fit the probe on (e.g. the training demos); default: the even-numbered
    /// episodes of --data, scored on the odd-numbered ones.
    #[arg(long)]
    pub probe_data: Option<lps::data::source::SourceSpec>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn gates(args: GatesArgs) -> Result<()> {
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
