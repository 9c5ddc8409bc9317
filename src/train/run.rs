//! The resumable world-model training loop of `lps pretrain` and `lps finetune`.
//!
//! Layout of `--out DIR`:
//! * `checkpoint/config.json`, `checkpoint/model-STEP.safetensors`,
//!   `checkpoint/optimizer-STEP.safetensors`, `checkpoint/state.json` (written last, atomically:
//!   it names the step whose files are complete);
//! * `losses.jsonl`: one line of losses per `--log-every` steps;
//! * `openloop-STEP.png`: the open-loop prediction picture at each checkpoint;
//! * `config.json` + `model.safetensors`: the final bundle, loadable by `lps serve`.
//!
//! * `profile.json` (with `--profile`): mean milliseconds per step of each phase.
//!
//! `--precision bf16` computes in bf16 over f32 master weights (see `model::mixed`); the
//! bundle's training record names the precision of every phase.
//!
//! Resuming (`--resume`) restores weights, optimizer moments and the step; the data of step k
//! and the RNG of step k are functions of (seed, k), so a resumed run continues exactly where an
//! uninterrupted one would be. SIGINT/SIGTERM save a checkpoint and stop.

use super::checkpoint::{
    checkpoint_dir, io, restore_checkpoint, resume_state, save_checkpoint, to_json,
};
use super::loss::{Transition, world_model_loss_profiled};
use super::openloop::{OpenLoop, open_loop, save_picture};
use super::optim::Adam;
use super::profile::Phases;
use super::start::{
    TARGETS_DECODER, action_statistics, grow_targets, load_sources, low_dim_statistics,
};
use crate::api::Precision;
use crate::bundle::{self, Bundle};
use crate::config::{BundleConfig, Training};
use crate::data::sampler::Sampler;
use crate::data::source::SourceSpec;
use crate::model::{Init, WorldModel, mixed};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;
use tch::{Device, nn};

/// Which phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Embodiment-agnostic: flow in place of actions, no actions read.
    Pretrain,
    /// Target robot: normalized actions; all world-model weights trained.
    Finetune,
}

/// Where the weights start.
#[derive(Debug, Clone)]
pub enum Start {
    /// Fresh weights with this config (pretraining, or `finetune --from-scratch`).
    Fresh(Box<BundleConfig>),
    /// A bundle's weights (`finetune --from DIR`), with the reconstruction targets to grow a
    /// fresh decoder for when the bundle has none (`--target`; a bundle with targets must
    /// name the same).
    From {
        /// The bundle.
        dir: PathBuf,
        /// `finetune --target`.
        targets: Option<crate::config::Proprio>,
    },
}

/// Everything a run needs.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// Pretrain or finetune.
    pub phase: Phase,
    /// Data sources with weights.
    pub sources: Vec<SourceSpec>,
    /// Initial weights.
    pub start: Start,
    /// Output directory.
    pub out: PathBuf,
    /// Total steps of the run.
    pub steps: u64,
    /// Windows per batch.
    pub batch: usize,
    /// Steps per window.
    pub seq_len: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Grad-norm clip.
    pub clip: f64,
    /// Data and RNG seed.
    pub seed: u64,
    /// Steps between checkpoints.
    pub checkpoint_every: u64,
    /// Steps between log lines.
    pub log_every: u64,
    /// Continue from `out/checkpoint`.
    pub resume: bool,
    /// Flow cache folder.
    pub flow_cache: PathBuf,
    /// Training device.
    pub device: Device,
    /// Draw a progress bar.
    pub progress: bool,
    /// The compute precision (master weights and optimizer state are f32 either way).
    pub precision: Precision,
    /// Time each phase of every step after the first and write `profile.json`.
    pub profile: bool,
    /// Weights of the objective's optional parts (proprioception, the imagination objective;
    /// see [`super::loss::world_model_loss`]).
    pub weights: super::imagined::LossWeights,
}

/// The kind the model computes in for a training precision. Both run in a
/// [`mixed::compute_in`] scope, so f32 training gets channels-last convolutions too.
pub fn compute_kind(precision: Precision) -> Option<tch::Kind> {
    Some(precision.kind())
}

/// How a run ended.
#[derive(Debug)]
pub struct TrainReport {
    /// Steps completed.
    pub step: u64,
    /// Whether a signal stopped it early (a checkpoint was saved).
    pub interrupted: bool,
    /// Mean losses over the first and the last logged window of steps.
    pub first_losses: BTreeMap<String, f64>,
    /// See `first_losses`.
    pub last_losses: BTreeMap<String, f64>,
    /// The last open-loop diagnostic.
    pub open_loop: Option<OpenLoop>,
    /// The per-phase profile (`--profile`).
    pub profile: Option<serde_json::Value>,
}

/// Runs (or resumes) a training run.
pub fn train(options: &TrainOptions) -> crate::Result<TrainReport> {
    crate::heap::keep_every_freed_block();
    let ckpt = checkpoint_dir(&options.out);
    let resume_state = resume_state(&options.out, options.resume)?;
    if resume_state.is_none() && options.resume {
        eprintln!(
            "--resume: no checkpoint in {}; starting fresh",
            ckpt.display()
        );
    }
    let (mut config, initial_weights) = match (&resume_state, &options.start) {
        (Some(_), _) => (bundle::read_config(&ckpt)?, None),
        (None, Start::Fresh(config)) => ((**config).clone(), None),
        (None, Start::From { dir, targets }) => {
            let mut config = bundle::read_config(dir)?;
            grow_targets(&mut config, targets.as_ref(), dir)?;
            (config, Some(dir.join(bundle::WEIGHTS_FILE)))
        }
    };
    let sources = load_sources(
        &options.sources,
        options.phase == Phase::Finetune,
        &options.flow_cache,
        &config,
    )?;
    if resume_state.is_none() {
        if options.phase == Phase::Finetune {
            config.normalization = action_statistics(&sources, config.action_dim);
            // Proprioception is normalized once, by the first finetuning that sees it; a
            // bundle that already has its statistics keeps them (its weights learned them).
            if let Some(proprio) = config.proprio.as_mut()
                && proprio.normalization.method == "identity"
            {
                proprio.normalization =
                    low_dim_statistics(&sources, proprio.dim(), |e| e.proprio.as_ref());
            }
            if let Some(targets) = config.targets.as_mut()
                && targets.normalization.method == "identity"
            {
                targets.normalization =
                    low_dim_statistics(&sources, targets.dim(), |e| e.targets.as_ref());
            }
        }
        io(&ckpt, std::fs::create_dir_all(&ckpt))?;
        let text = to_json(&config)?;
        io(&ckpt, std::fs::write(ckpt.join(bundle::CONFIG_FILE), text))?;
    }

    tch::manual_seed(options.seed as i64);
    let vs = nn::VarStore::new(options.device);
    let model = WorldModel::new(&vs.root(), &config, Init::Dreamer);
    let mut adam = Adam::new(options.lr, options.clip);
    let start_step = match &resume_state {
        Some(state) => {
            restore_checkpoint(&options.out, state.step, &vs, &mut adam, options.device)?;
            eprintln!("resuming at step {}", state.step);
            state.step
        }
        None => {
            if let Some(weights) = &initial_weights {
                bundle::load_weights_growing(weights, &vs, &[TARGETS_DECODER])?;
            }
            crate::model::sync_value_target(&vs);
            0
        }
    };
    let params: BTreeMap<String, tch::Tensor> = vs
        .variables()
        .into_iter()
        .filter(|(name, _)| !name.starts_with("value"))
        .collect();
    let sampler = Sampler::new(&sources, options.seq_len, options.seed)?;
    let transition = match options.phase {
        Phase::Pretrain => Transition::Flow,
        Phase::Finetune => Transition::Actions,
    };

    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone())
            .map_err(|e| crate::Error::internal("signals", e.to_string()))?;
    }
    let log_path = options.out.join("losses.jsonl");
    let kept: Vec<String> = std::fs::read_to_string(&log_path)
        .unwrap_or_default()
        .lines()
        .filter(|line| {
            serde_json::from_str::<serde_json::Value>(line)
                .ok()
                .and_then(|v| v["step"].as_u64())
                .is_some_and(|s| s <= start_step)
        })
        .map(str::to_string)
        .collect();
    let mut log = io(&log_path, std::fs::File::create(&log_path))?;
    for line in kept {
        io(&log_path, writeln!(log, "{line}"))?;
    }

    let bar = if options.progress {
        indicatif::ProgressBar::new(options.steps)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:30} {pos}/{len} [{elapsed_precise}<{eta_precise}] {per_sec} {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_position(start_step);
    let mut report = TrainReport {
        step: start_step,
        interrupted: false,
        first_losses: BTreeMap::new(),
        last_losses: BTreeMap::new(),
        open_loop: None,
        profile: None,
    };
    let mut window: BTreeMap<String, f64> = BTreeMap::new();
    let mut window_steps = 0u64;
    let mut tick = Instant::now();
    // The first step builds libtorch's kernels; the profile starts after it.
    let mut phases = Phases::off();
    let kind = compute_kind(options.precision);
    for step in start_step..options.steps {
        if options.profile && step == start_step + 1 {
            phases = Phases::on(options.device);
        }
        phases.restart();
        tch::manual_seed((options.seed ^ step.wrapping_mul(0x9e37_79b9)) as i64);
        let batch = sampler.batch(step, options.batch, options.device);
        phases.mark("data");
        let losses = mixed::compute_in(kind, || {
            world_model_loss_profiled(
                &model,
                &batch,
                transition,
                &config,
                &options.weights,
                &mut phases,
            )
        });
        losses.total.backward();
        phases.mark("backward");
        let grad_norm = adam.step(&params);
        phases.mark("optimizer");
        phases.end_step();
        for (name, value) in &losses.parts {
            *window.entry(name.to_string()).or_default() += value;
        }
        *window.entry("grad_norm".into()).or_default() += grad_norm;
        window_steps += 1;
        report.step = step + 1;
        bar.inc(1);
        if report.step.is_multiple_of(options.log_every.max(1)) || report.step == options.steps {
            let means: BTreeMap<String, f64> = window
                .iter()
                .map(|(k, v)| (k.clone(), v / window_steps as f64))
                .collect();
            let per_second = window_steps as f64 / tick.elapsed().as_secs_f64();
            let mut line =
                serde_json::json!({ "step": report.step, "steps_per_second": per_second });
            for (k, v) in &means {
                line[k] = serde_json::json!(v);
            }
            io(&log_path, writeln!(log, "{line}"))?;
            bar.set_message(format!(
                "loss {:.2} rec {:.2} kl {:.2}",
                means["loss"], means["rec"], means["kl_dyn"]
            ));
            if report.first_losses.is_empty() {
                report.first_losses = means.clone();
            }
            report.last_losses = means;
            window.clear();
            window_steps = 0;
            tick = Instant::now();
        }
        let interrupted = stop.load(Ordering::Relaxed);
        if phases.enabled() && (report.step == options.steps || interrupted) {
            let profile = phases.to_json();
            let path = options.out.join("profile.json");
            io(&path, std::fs::write(&path, to_json(&profile)?))?;
            report.profile = Some(profile);
        }
        if report.step.is_multiple_of(options.checkpoint_every.max(1))
            || report.step == options.steps
            || interrupted
        {
            save_checkpoint(
                &options.out,
                report.step,
                &vs,
                &adam,
                &format!("{:?}", options.phase),
            )?;
            let probe = sampler.batch(u64::MAX - 1, 4.min(options.batch), options.device);
            let context = (options.seq_len as i64 / 2).max(1);
            let (errors, predicted) = open_loop(&model, &probe, context, transition, &config);
            save_picture(
                &options.out.join(format!("openloop-{:08}.png", report.step)),
                &probe.images[0],
                &predicted[0],
                context,
            )?;
            report.open_loop = Some(errors);
            // Loss curves so far: total (black), reconstruction (blue), KL dyn (red), reward (green).
            let curves: Vec<(Vec<f64>, [u8; 3])> = [
                ("loss", [0, 0, 0]),
                ("rec", [40, 80, 200]),
                ("kl_dyn", [220, 40, 40]),
                ("reward", [30, 160, 60]),
            ]
            .into_iter()
            .map(|(key, color)| (super::plot::series_from_log(&log_path, key), color))
            .collect();
            super::plot::save_curves(&options.out.join("losses.png"), &curves)?;
        }
        if interrupted {
            report.interrupted = true;
            bar.abandon_with_message(format!(
                "interrupted at step {}; checkpoint saved, continue with --resume",
                report.step
            ));
            return Ok(report);
        }
    }
    bar.finish();

    let phase = serde_json::json!({
        "phase": match options.phase { Phase::Pretrain => "pretrain", Phase::Finetune => "finetune" },
        "data": options.sources.iter().map(|s| format!("{}:{}", s.path.display(), s.weight)).collect::<Vec<_>>(),
        "from": match &options.start { Start::From { dir, .. } => dir.display().to_string(), Start::Fresh(_) => "scratch".to_string() },
        "steps": report.step, "batch": options.batch, "seq_len": options.seq_len, "lr": options.lr, "seed": options.seed,
        "precision": options.precision.name(),
        "proprio_weight": options.weights.proprio,
        "target_weight": options.weights.targets,
        "imagined_weight": options.weights.imagined,
        "imagined_horizon": options.weights.imagined_horizon,
        "final_losses": report.last_losses,
        "open_loop": report.open_loop.map(|o| serde_json::json!({ "model_mse": o.model_mse, "copy_last_mse": o.copy_last_mse })),
    });
    let mut phases = match &config.training {
        Training::Trained { phases } => phases.clone(),
        Training::Untrained { .. } => Vec::new(),
    };
    phases.push(phase);
    config.training = Training::Trained { phases };
    let bundle = Bundle { config, vs, model };
    bundle.save(&options.out)?;
    Ok(report)
}
