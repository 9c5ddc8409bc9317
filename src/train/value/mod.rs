//! The robust value function of LPS (paper Alg. 1), trained on imagined rollouts with the
//! world model frozen.
//!
//! Per update, for windows `x_{t:t+h}, a_{t:t+h}, r_{t:t+h}` of the target data E and a plan
//! `a'_{t:t+h}` the user's policy sampled at `x_t`: `s_t` = posterior of `x_t` (from the learned
//! initial state, as at inference); imagine `s` with the dataset actions and `s'` with the
//! plan, both from `s_t`, without gradient into the world model; `r' = r + (cos(s, s') - 1)/2`
//! per step (cosine over the model state features); lambda-returns `R` from `(r, V_target(s))`
//! and `R'` from `(r', V_target(s'))`; two-hot loss of `V` on both state sets towards both
//! returns; `V_target` follows `V` by EMA. `--no-robust` keeps only `(s, R)`;
//! `--no-shift-penalty` sets `r' = r`. The policy's plans come from a samples file or from a
//! live `PolicySampler` server (`PolicySource`). Beyond the paper, `DataReturns::Episode` takes
//! the dataset branch's targets from the recorded episodes' returns-to-go, so data with the
//! policy's failed episodes teaches the value what failure looks like.

use super::checkpoint::{
    checkpoint_dir, io, restore_checkpoint, resume_state, save_checkpoint, to_json,
};
use super::optim::Adam;
use crate::bundle::{self, Bundle};
use crate::config::Training;
use crate::data::sampler::Sampler;
use crate::data::samples::{self, PolicySamples};
use crate::data::source::{self, LoadOptions, SourceSpec};
use crate::model::{Init, WorldModel};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use tch::{Device, Kind, Tensor, nn};

/// Everything a value-training run needs.
#[derive(Debug, Clone)]
pub struct ValueOptions {
    /// The finetuned world-model bundle.
    pub model: PathBuf,
    /// The target data E.
    pub data: SourceSpec,
    /// Where the policy's plans come from.
    pub policy: PolicySource,
    /// Output bundle directory.
    pub out: PathBuf,
    /// Updates.
    pub steps: u64,
    /// Windows per update.
    pub batch: usize,
    /// Imagination horizon h (at most the samples' horizon).
    pub horizon: usize,
    /// Frames the start state is filtered over (1 = the current frame alone, as the paper).
    pub context: usize,
    /// Discount.
    pub gamma: f64,
    /// Lambda of the lambda-returns.
    pub lambda: f64,
    /// EMA rate of V_target towards V per update.
    pub ema: f64,
    /// Adam learning rate.
    pub lr: f64,
    /// Seed.
    pub seed: u64,
    /// Train on the policy's states too (Alg. 1); false = the no-robust ablation.
    pub robust: bool,
    /// How imagination reads the stochastic state (serve the head with the same
    /// `lps serve --imagine`).
    pub imagination: crate::api::Imagination,
    /// Weight of the penalty for drifting from the data: `r' = r + w (cos(s, s') - 1) / 2`.
    /// 1 is Alg. 1 as the paper writes it; 0 is the no-shift-penalty ablation (`r' = r`);
    /// larger weights make the robust value prefer plans that stay near the data more strongly.
    pub shift_weight: f64,
    /// The targets of the dataset's imagined states.
    pub data_returns: DataReturns,
    /// Steps between checkpoints.
    pub checkpoint_every: u64,
    /// Steps between log lines.
    pub log_every: u64,
    /// Continue from `out/checkpoint`.
    pub resume: bool,
    /// Device.
    pub device: Device,
    /// Draw a progress bar.
    pub progress: bool,
    /// Compute precision (f32 master weights and optimizer state either way).
    pub precision: crate::api::Precision,
}

/// The targets of the dataset branch (`s`, imagined with the dataset's actions).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataReturns {
    /// Alg. 1: lambda-returns inside the imagination window, bootstrapped from `V_target`.
    Imagined,
    /// The recorded episode's discounted return-to-go from each step to the episode's end: the
    /// real outcome, however far away, and zero future at the end of a failed episode. Needs
    /// data whose episodes run to their outcome (the policy's own episodes, failures kept).
    Episode,
    /// Like `Episode`, each episode's last state absorbing (its last reward earned forever, see
    /// [`returns_to_go`]): a recorded success keeps its worth to its last step.
    EpisodeAbsorbing,
}

/// Where value training gets the policy's plans.
#[derive(Debug, Clone)]
pub enum PolicySource {
    /// A policy-samples file (`data::samples`).
    File(PathBuf),
    /// A live `lps.v1.PolicySampler` server at this URL (`http://host:port`); it receives each
    /// window's first observation at the model's image size and returns plans.
    Live(String),
    /// A decision log folder (`lps serve --decision-log`): the data and the plans both come
    /// from it ([`from_decisions`]); `data` names the same folder.
    Decisions(PathBuf),
}

impl PolicySource {
    fn describe(&self) -> String {
        match self {
            PolicySource::File(path) => format!("file:{}", path.display()),
            PolicySource::Live(addr) => format!("policy:{addr}"),
            PolicySource::Decisions(dir) => format!("decisions:{}", dir.display()),
        }
    }
}

enum Plans {
    File(PolicySamples),
    Live(Box<LivePolicy>),
}

/// How a run ended.
#[derive(Debug)]
pub struct ValueReport {
    /// Updates done.
    pub step: u64,
    /// Mean loss of the first and the last logged window.
    pub first_loss: f64,
    /// See `first_loss`.
    pub last_loss: f64,
    /// Whether a signal stopped it (checkpoint saved).
    pub interrupted: bool,
}

/// Trains the value head of `options.model` and writes the bundle to `options.out`.
pub fn train_value(options: &ValueOptions) -> crate::Result<ValueReport> {
    if !(options.shift_weight.is_finite() && options.shift_weight >= 0.0) {
        return Err(crate::Error::usage(
            format!("--shift-weight {}", options.shift_weight),
            "must be a finite number at least 0",
        ));
    }
    crate::heap::keep_every_freed_block();
    let ckpt = checkpoint_dir(&options.out);
    let resume = resume_state(&options.out, options.resume)?;
    let mut config = bundle::read_config(&options.model)?;
    let (source, mut policy) = match &options.policy {
        PolicySource::Decisions(dir) => {
            if options.context != 1 {
                return Err(crate::Error::usage(
                    format!("--context {} with --decisions", options.context),
                    "a decision log keeps only each decision's own frame, so the context must be 1",
                ));
            }
            if options.horizon < 2 {
                return Err(crate::Error::usage(
                    format!("--horizon {}", options.horizon),
                    "must be at least 2",
                ));
            }
            let log = from_decisions::load(dir, &config, options.horizon)?;
            eprintln!(
                "decision log {}: {} decisions used, {} without an outcome and {} shorter than the horizon skipped",
                dir.display(),
                log.used,
                log.without_outcome,
                log.too_short
            );
            (log.source, Plans::File(log.samples))
        }
        PolicySource::File(path) => {
            let (source, _) = source::load(&options.data, &LoadOptions::actions_for(&config))?;
            let file = samples::read(path, &source.episodes, config.action_dim)?;
            if options.horizon < 2 || options.horizon > file.horizon {
                return Err(crate::Error::usage(
                    format!("--horizon {}", options.horizon),
                    format!(
                        "must be in 2..={} (the samples' plan horizon)",
                        file.horizon
                    ),
                ));
            }
            (source, Plans::File(file))
        }
        PolicySource::Live(addr) => {
            if options.horizon < 2 {
                return Err(crate::Error::usage(
                    format!("--horizon {}", options.horizon),
                    "must be at least 2",
                ));
            }
            let (source, _) = source::load(&options.data, &LoadOptions::actions_for(&config))?;
            (source, Plans::Live(Box::new(LivePolicy::connect(addr)?)))
        }
    };
    let to_go: Vec<Tensor> = match options.data_returns {
        DataReturns::Imagined => Vec::new(),
        DataReturns::Episode | DataReturns::EpisodeAbsorbing => source
            .episodes
            .iter()
            .map(|e| {
                let rewards = e
                    .rewards
                    .as_ref()
                    .ok_or_else(|| crate::Error::missing(&e.name, "rewards"))?;
                let absorbing = options.data_returns == DataReturns::EpisodeAbsorbing;
                Ok(returns_to_go(rewards, options.gamma, absorbing)?)
            })
            .collect::<crate::Result<_>>()?,
    };
    let sources = vec![source];
    if options.context < 1 || options.context > crate::config::MAX_HISTORY + 1 {
        return Err(crate::Error::usage(
            format!("--context {}", options.context),
            format!("must be in 1..={}", crate::config::MAX_HISTORY + 1),
        ));
    }
    let sampler = Sampler::new(
        &sources,
        options.context - 1 + options.horizon,
        options.seed,
    )?;

    tch::manual_seed(options.seed as i64);
    let vs = nn::VarStore::new(options.device);
    let model = WorldModel::new(&vs.root(), &config, Init::Dreamer);
    let mut adam = Adam::new(options.lr, 100.0);
    let start_step = match &resume {
        Some(state) => {
            restore_checkpoint(&options.out, state.step, &vs, &mut adam, options.device)?;
            state.step
        }
        None => {
            bundle::load_weights(&options.model.join(bundle::WEIGHTS_FILE), &vs)?;
            // A fresh value function (Dreamer init: zero output), its target a copy.
            model.value.zero_output_in_place();
            crate::model::sync_value_target(&vs);
            0
        }
    };
    let params: BTreeMap<String, Tensor> = vs
        .variables()
        .into_iter()
        .filter(|(name, _)| name.starts_with("value."))
        .collect();
    let normalization = config.normalization.clone();
    let normalize = |raw: &Tensor| super::loss::normalize_values(&normalization, raw);

    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone())
            .map_err(|e| crate::Error::internal("signals", e.to_string()))?;
    }
    io(&options.out, std::fs::create_dir_all(&options.out))?;
    let log_path = options.out.join("value_losses.jsonl");
    let mut log = io(
        &log_path,
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path),
    )?;
    let bar = if options.progress {
        indicatif::ProgressBar::new(options.steps)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_position(start_step);
    let mut report = ValueReport {
        step: start_step,
        first_loss: f64::NAN,
        last_loss: f64::NAN,
        interrupted: false,
    };
    let (mut window_loss, mut window_steps) = (0.0, 0u64);
    for step in start_step..options.steps {
        tch::manual_seed((options.seed ^ step.wrapping_mul(0x9e37_79b9)) as i64);
        let w = windows(
            &sampler,
            &sources,
            &to_go,
            &mut policy,
            step,
            options,
            &config.cameras,
            config.action_dim,
            &normalize,
            config.proprio.as_ref(),
        )?;
        let kind = crate::train::run::compute_kind(options.precision);
        let (states, targets) = crate::model::mixed::compute_in(kind, || {
            tch::no_grad(|| {
                let how = crate::model::Draw::from(options.imagination);
                let start = start_state(&model, &w, config.action_dim, options.device, how);
                let data_feat = imagine_drawn(&model, &start, &w.actions, how);
                let policy_feat = imagine_drawn(&model, &start, &w.plans, how);
                let shifted = if options.shift_weight > 0.0 {
                    &w.rewards
                        + (Tensor::cosine_similarity(&data_feat, &policy_feat, -1, 1e-8) - 1.0)
                            * (options.shift_weight / 2.0)
                } else {
                    w.rewards.shallow_clone()
                };
                let h = options.horizon as i64;
                let returns = match options.data_returns {
                    DataReturns::Imagined => lambda_returns(
                        &w.rewards,
                        &model.value_target.mean(&data_feat),
                        options.gamma,
                        options.lambda,
                    ),
                    DataReturns::Episode | DataReturns::EpisodeAbsorbing => {
                        w.episode_returns.narrow(1, 0, h - 1)
                    }
                };
                if options.robust {
                    let policy_returns = lambda_returns(
                        &shifted,
                        &model.value_target.mean(&policy_feat),
                        options.gamma,
                        options.lambda,
                    );
                    (
                        Tensor::cat(
                            &[
                                data_feat.narrow(1, 0, h - 1),
                                policy_feat.narrow(1, 0, h - 1),
                            ],
                            0,
                        ),
                        Tensor::cat(&[returns, policy_returns], 0),
                    )
                } else {
                    (data_feat.narrow(1, 0, h - 1), returns)
                }
            })
        });
        // A scope of its own: the casts above were made without gradients.
        let logits = crate::model::mixed::compute_in(kind, || model.value.logits(&states));
        let loss = model.value.twohot.loss(&logits, &targets).mean(Kind::Float);
        loss.backward();
        adam.step(&params);
        crate::model::blend_value_target(&vs, options.ema);
        window_loss += loss.double_value(&[]);
        window_steps += 1;
        report.step = step + 1;
        bar.inc(1);
        if report.step.is_multiple_of(options.log_every.max(1)) || report.step == options.steps {
            let mean = window_loss / window_steps as f64;
            io(
                &log_path,
                writeln!(
                    log,
                    "{}",
                    serde_json::json!({ "step": report.step, "value_loss": mean })
                ),
            )?;
            if report.first_loss.is_nan() {
                report.first_loss = mean;
            }
            report.last_loss = mean;
            (window_loss, window_steps) = (0.0, 0);
        }
        let interrupted = stop.load(Ordering::Relaxed);
        if report.step.is_multiple_of(options.checkpoint_every.max(1))
            || report.step == options.steps
            || interrupted
        {
            if resume.is_none() && !ckpt.join(bundle::CONFIG_FILE).exists() {
                io(&ckpt, std::fs::create_dir_all(&ckpt))?;
                let path = ckpt.join(bundle::CONFIG_FILE);
                io(&path, std::fs::write(&path, to_json(&config)?))?;
            }
            save_checkpoint(&options.out, report.step, &vs, &adam, "value")?;
            let curve = super::plot::series_from_log(&log_path, "value_loss");
            super::plot::save_curves(
                &options.out.join("value_losses.png"),
                &[(curve, [40, 80, 200])],
            )?;
        }
        if interrupted {
            report.interrupted = true;
            return Ok(report);
        }
    }
    bar.finish_and_clear();
    let phase = serde_json::json!({
        "phase": "value",
        "data": format!("{}", options.data.path.display()),
        "samples": options.policy.describe(),
        "flags": { "horizon": options.horizon, "context": options.context, "gamma": options.gamma, "lambda": options.lambda, "ema": options.ema, "lr": options.lr,
                   "robust": options.robust, "shift_penalty": options.shift_weight > 0.0, "shift_weight": options.shift_weight, "imagination": options.imagination.name(),
                   "data_returns": format!("{:?}", options.data_returns).to_lowercase(), "batch": options.batch, "seed": options.seed,
                   "precision": options.precision.name() },
        "steps": report.step,
        "final_loss": report.last_loss,
    });
    let mut phases = match &config.training {
        Training::Trained { phases } => phases.clone(),
        Training::Untrained { .. } => Vec::new(),
    };
    phases.push(phase);
    config.training = Training::Trained { phases };
    config.horizon = options.horizon;
    config.context = options.context;
    config.imagination = Some(options.imagination);
    Bundle { config, vs, model }.save(&options.out)?;
    Ok(report)
}

pub mod from_decisions;
mod live;
mod returns;
mod windows;

use live::LivePolicy;
pub use returns::{imagine, imagine_drawn, lambda_returns, returns_to_go};
use windows::{start_state, windows};

#[cfg(test)]
mod tests;
