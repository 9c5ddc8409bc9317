//! `lps pretrain`, `lps finetune` and `lps flow`: world-model training runs and the flow cache.

use super::device_of;
use anyhow::Result;
use lps::config::BundleConfig;
use lps::config::Preset;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct LoopArgs {
    /// Output directory: checkpoints, losses.jsonl, open-loop pictures, the final bundle.
    #[arg(long)]
    pub out: PathBuf,
    /// Total training steps.
    #[arg(long, default_value_t = 1000)]
    pub steps: u64,
    /// Windows per batch (Dreamer: 16).
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// Steps per window (Dreamer: 64).
    #[arg(long, default_value_t = 64)]
    pub seq_len: usize,
    /// Adam learning rate (the NM512 port: 1e-4).
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f64,
    /// Global grad-norm clip.
    #[arg(long, default_value_t = 1000.0)]
    pub clip: f64,
    /// Data and sampling seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Steps between checkpoints (and open-loop pictures).
    #[arg(long, default_value_t = 200)]
    pub checkpoint_every: u64,
    /// Steps between lines of losses.jsonl.
    #[arg(long, default_value_t = 10)]
    pub log_every: u64,
    /// Continue from OUT/checkpoint (same step, optimizer state and data position).
    #[arg(long)]
    pub resume: bool,
    /// Where computed optical flow is cached.
    #[arg(long, env = "LPS_FLOW_CACHE")]
    pub flow_cache: Option<PathBuf>,
    /// libtorch threads.
    #[arg(long, env = "LPS_THREADS", default_value_t = 1)]
    pub threads: i32,
    /// Training device.
    #[arg(long, value_enum, default_value = "cpu")]
    pub device: lps::steer::DeviceChoice,
    /// Compute precision: `bf16` runs matmuls, convolutions and LayerNorms in bf16 (AMX-BF16 /
    /// AVX512-BF16 on the CPU, tensor cores on CUDA) over f32 master weights and optimizer
    /// state; softmaxes, KL, two-hot, the GRU state and the losses stay f32.
    #[arg(long, value_enum, default_value = "f32")]
    pub precision: lps::api::Precision,
    /// Time each phase of a step (data, encoders, observe scan, decoder, heads, backward,
    /// optimizer) and write OUT/profile.json.
    #[arg(long)]
    pub profile: bool,
    /// Weight of the proprioception reconstruction (squared error summed over its normalized
    /// values) beside the images' (summed over pixels); bundles with --proprio only.
    #[arg(long, default_value_t = 1.0)]
    pub proprio_weight: f64,
    /// Weight of the reconstruction targets' squared error (summed over their normalized
    /// values), in the reconstruction and the imagination objective; bundles with --target
    /// only.
    #[arg(long, default_value_t = 1.0)]
    pub target_weight: f64,
    /// Weight of the imagination objective: from every frame's one-frame start state the prior
    /// runs open loop under the recorded actions and must predict the later frames'
    /// proprioception and rewards (0: off, DreamerV3's objective alone).
    #[arg(long, default_value_t = 0.0)]
    pub imagined_weight: f64,
    /// Open-loop steps of the imagination objective (clamped to --seq-len minus one).
    #[arg(long, default_value_t = 16)]
    pub imagined_horizon: usize,
}

/// One `--proprio KEY:DIM` or `--target KEY:DIM`: a low-dimensional observation key and its
/// width.
#[derive(Debug, Clone, PartialEq)]
pub struct ProprioKey {
    pub key: String,
    pub dim: usize,
}

impl std::str::FromStr for ProprioKey {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        let (key, dim) = text
            .rsplit_once(':')
            .ok_or_else(|| format!("{text:?}: expected KEY:DIM, e.g. robot0_eef_pos:3"))?;
        let dim = dim
            .parse::<usize>()
            .ok()
            .filter(|d| *d > 0)
            .ok_or_else(|| format!("{text:?}: DIM must be a positive integer"))?;
        if key.is_empty() {
            return Err(format!("{text:?}: KEY is empty"));
        }
        Ok(Self {
            key: key.to_string(),
            dim,
        })
    }
}

/// The bundle proprioception of `keys` (none when empty).
pub fn proprio_of(keys: &[ProprioKey]) -> Option<lps::config::Proprio> {
    (!keys.is_empty()).then(|| {
        lps::config::Proprio::new(
            keys.iter().map(|k| k.key.clone()).collect(),
            keys.iter().map(|k| k.dim).collect(),
        )
    })
}

#[derive(Debug, clap::Args)]
pub struct ModelArgs {
    /// Model sizes.
    #[arg(long, value_enum, default_value = "small")]
    pub preset: Preset,
    /// Camera keys (robomimic `obs/<camera>`, or frame sub-folders), in encoder order.
    #[arg(long = "camera", required = true)]
    pub cameras: Vec<String>,
    /// Resize frames to this square size instead of the preset's.
    #[arg(long)]
    pub image_size: Option<i64>,
    /// The target robot's action dim: the flow encoder's output size (7 for OSC_POSE + gripper).
    #[arg(long, default_value_t = 7)]
    pub action_dim: usize,
    /// Proprioception the world model reads and reconstructs, `KEY:DIM` (robomimic
    /// `obs/<KEY>`, e.g. `robot0_eef_pos:3`); repeat in order. Pretraining data without it
    /// reads zeros; finetuning data must have it. None: cameras alone.
    #[arg(long = "proprio")]
    pub proprio: Vec<ProprioKey>,
}

impl ModelArgs {
    pub fn config(&self, seed: u64) -> BundleConfig {
        let mut sizes = self.preset.config();
        if let Some(size) = self.image_size {
            sizes.image_size = size;
        }
        BundleConfig {
            proprio: proprio_of(&self.proprio),
            ..BundleConfig::untrained(
                self.preset,
                sizes,
                self.cameras.clone(),
                self.action_dim,
                seed,
            )
        }
    }
}

#[derive(Debug, clap::Args)]
pub struct PretrainArgs {
    /// Data sources: a robomimic .hdf5 file or a folder of episode folders, optionally with a
    /// sampling weight (`PATH:WEIGHT`). Repeat for several embodiments.
    #[arg(long = "data", required = true)]
    pub data: Vec<lps::data::source::SourceSpec>,
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub run: LoopArgs,
}

#[derive(Debug, clap::Args)]
pub struct FinetuneArgs {
    /// The target robot's demos (robomimic .hdf5 with actions, rewards, dones).
    #[arg(long = "data", required = true)]
    pub data: Vec<lps::data::source::SourceSpec>,
    /// The pretrained bundle to start from.
    #[arg(
        long,
        conflicts_with = "from_scratch",
        required_unless_present = "from_scratch"
    )]
    pub from: Option<PathBuf>,
    /// Start from fresh weights (the paper's no-pretrain ablation); needs the model flags.
    #[arg(long)]
    pub from_scratch: bool,
    /// Model sizes and cameras (for --from-scratch; ignored with --from).
    #[arg(long, value_enum, default_value = "small")]
    pub preset: Preset,
    /// Camera keys (for --from-scratch).
    #[arg(long = "camera")]
    pub cameras: Vec<String>,
    /// Square image size (for --from-scratch).
    #[arg(long)]
    pub image_size: Option<i64>,
    /// Action dim (for --from-scratch).
    #[arg(long, default_value_t = 7)]
    pub action_dim: usize,
    /// Proprioception `KEY:DIM` (for --from-scratch; a --from bundle keeps its own).
    #[arg(long = "proprio")]
    pub proprio: Vec<ProprioKey>,
    /// Reconstruction targets `KEY:DIM` (robomimic `obs/<KEY>`, e.g. `object:14`): values the
    /// world model learns to decode from its state but never reads, so that its latent carries
    /// them (training only; serving never asks for them); repeat in order. With --from, a
    /// bundle without targets grows a fresh targets decoder; one with targets keeps its own.
    #[arg(long = "target")]
    pub targets: Vec<ProprioKey>,
    #[command(flatten)]
    pub run: LoopArgs,
}

#[derive(Debug, clap::Args)]
pub struct FlowArgs {
    /// Data sources (robomimic .hdf5 files or frame folders).
    #[arg(required = true)]
    pub data: Vec<lps::data::source::SourceSpec>,
    /// Camera keys.
    #[arg(long = "camera", required = true)]
    pub cameras: Vec<String>,
    /// Square size frames are resized to (the model's image size).
    #[arg(long, default_value_t = 64)]
    pub image_size: i64,
    /// Where the flow is cached.
    #[arg(long, env = "LPS_FLOW_CACHE")]
    pub flow_cache: Option<PathBuf>,
    /// libtorch threads.
    #[arg(long, env = "LPS_THREADS", default_value_t = 1)]
    pub threads: i32,
}

pub fn train_options(
    phase: lps::train::run::Phase,
    data: Vec<lps::data::source::SourceSpec>,
    start: lps::train::run::Start,
    run: &LoopArgs,
) -> Result<lps::train::run::TrainOptions> {
    tch::set_num_threads(run.threads.max(1));
    let device = device_of(run.device)?;
    super::warn_if_bf16_is_emulated(run.precision, device);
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
        device,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
        precision: run.precision,
        profile: run.profile,
        weights: lps::train::imagined::LossWeights {
            proprio: run.proprio_weight,
            targets: run.target_weight,
            imagined: run.imagined_weight,
            imagined_horizon: run.imagined_horizon.max(1),
        },
    })
}

pub fn report(report: lps::train::run::TrainReport, out: &std::path::Path) {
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
    if let Some(profile) = &report.profile {
        println!("profile (ms per step): {}", profile["ms_per_step"]);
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

pub fn pretrain(args: PretrainArgs) -> Result<()> {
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

pub fn finetune(args: FinetuneArgs) -> Result<()> {
    if args.from.is_some() && !args.proprio.is_empty() {
        anyhow::bail!(
            "--proprio sets a fresh model's inputs (--from-scratch); the --from bundle keeps its own"
        );
    }
    let targets = proprio_of(&args.targets);
    let start = match (&args.from, args.from_scratch) {
        (Some(dir), _) => lps::train::run::Start::From {
            dir: dir.clone(),
            targets,
        },
        (None, _) => {
            if args.cameras.is_empty() {
                anyhow::bail!("--from-scratch needs --camera (and --preset, --action-dim)");
            }
            let model = ModelArgs {
                preset: args.preset,
                cameras: args.cameras.clone(),
                image_size: args.image_size,
                action_dim: args.action_dim,
                proprio: args.proprio.clone(),
            };
            let config = BundleConfig {
                targets,
                ..model.config(args.run.seed)
            };
            lps::train::run::Start::Fresh(Box::new(config))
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

pub fn flow(args: FlowArgs) -> Result<()> {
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
        proprio: Vec::new(),
        targets: Vec::new(),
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
