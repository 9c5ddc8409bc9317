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

use super::optim::Adam;
use super::run::{CheckpointState, checkpoint_dir, restore_checkpoint, save_checkpoint};
use crate::bundle::{self, Bundle};
use crate::config::Training;
use crate::data::sampler::{Sampler, SplitMix};
use crate::data::samples::{self, PolicySamples};
use crate::data::source::{self, LoadOptions, Source, SourceSpec};
use crate::data::to_model_pixels;
use crate::model::{Draw, Init, State, WorldModel};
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
    /// Penalise drift from the data (`r'`); false = the no-shift-penalty ablation.
    pub shift_penalty: bool,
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
}

/// `G_t = r_t + gamma G_{t+1}`, `G_{T-1} = r_{T-1}`: the discounted return-to-go of each step
/// of `rewards` `[T]`, the episode ending after its last step.
pub fn returns_to_go(rewards: &Tensor, gamma: f64) -> Result<Tensor, tch::TchError> {
    let values = Vec::<f64>::try_from(rewards.to_kind(Kind::Double).flatten(0, -1))?;
    let mut out = vec![0.0f32; values.len()];
    let mut next = 0.0f64;
    for t in (0..values.len()).rev() {
        next = values[t] + gamma * next;
        out[t] = next as f32;
    }
    Ok(Tensor::from_slice(&out))
}

/// Where value training gets the policy's plans.
#[derive(Debug, Clone)]
pub enum PolicySource {
    /// A policy-samples file (`data::samples`).
    File(PathBuf),
    /// A live `lps.v1.PolicySampler` server at this URL (`http://host:port`); it receives each
    /// window's first observation at the model's image size and returns plans.
    Live(String),
}

impl PolicySource {
    fn describe(&self) -> String {
        match self {
            PolicySource::File(path) => format!("file:{}", path.display()),
            PolicySource::Live(addr) => format!("policy:{addr}"),
        }
    }
}

/// A connected live policy.
struct LivePolicy {
    runtime: tokio::runtime::Runtime,
    client:
        crate::wire::proto::policy_sampler_client::PolicySamplerClient<tonic::transport::Channel>,
    addr: String,
}

impl LivePolicy {
    fn connect(addr: &str) -> anyhow::Result<Self> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        let client = runtime
            .block_on(
                crate::wire::proto::policy_sampler_client::PolicySamplerClient::connect(
                    addr.to_string(),
                ),
            )
            .map_err(|e| anyhow::anyhow!("cannot reach the policy sampler at {addr}: {e}"))?;
        Ok(Self {
            runtime,
            client,
            addr: addr.to_string(),
        })
    }

    /// One plan `[h, A]` for a frame `[cameras, 3, S, S]` uint8.
    fn sample(
        &mut self,
        frame: &Tensor,
        cameras: &[String],
        horizon: usize,
        action_dim: usize,
    ) -> anyhow::Result<Tensor> {
        use crate::wire::proto;
        let images = crate::data::frame_images(frame, cameras)
            .into_iter()
            .map(crate::wire::raw_image)
            .collect();
        let request = proto::SampleRequest {
            observation: Some(proto::Observation {
                images,
                history: Vec::new(),
            }),
            num_plans: 1,
            horizon: horizon as u32,
        };
        let reply = self
            .runtime
            .block_on(self.client.sample(request))
            .map_err(|status| anyhow::anyhow!("policy sampler {}: {status}", self.addr))?
            .into_inner();
        let plans = reply
            .plans
            .ok_or_else(|| anyhow::anyhow!("policy sampler {}: reply without plans", self.addr))?;
        let want = [1, horizon as i64, action_dim as i64];
        if plans.shape.len() != 3
            || plans.shape[0] < 1
            || plans.shape[1] != want[1]
            || plans.shape[2] != want[2]
            || plans.dtype != proto::DType::DtypeFloat32 as i32
        {
            anyhow::bail!(
                "policy sampler {}: expected float32 plans [K >= 1, {horizon}, {action_dim}], got shape {:?} dtype {}",
                self.addr,
                plans.shape,
                plans.dtype
            );
        }
        let expected = (plans.shape[0] * want[1] * want[2]) as usize * 4;
        if plans.data.len() != expected {
            anyhow::bail!(
                "policy sampler {}: shape {:?} needs {expected} bytes, got {}",
                self.addr,
                plans.shape,
                plans.data.len()
            );
        }
        let values: Vec<f32> = plans
            .data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if values.iter().any(|v| !v.is_finite()) {
            anyhow::bail!(
                "policy sampler {}: plans hold NaN or infinite values",
                self.addr
            );
        }
        Ok(Tensor::from_slice(&values)
            .reshape([plans.shape[0], want[1], want[2]])
            .get(0))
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

/// `R_k = r_k + gamma ((1 - lambda) v_{k+1} + lambda R_{k+1})`, `R_{h-1} = v_{h-1}`; returns the
/// targets of states `0..h-1`, `[B, h - 1]`.
pub fn lambda_returns(rewards: &Tensor, values: &Tensor, gamma: f64, lambda: f64) -> Tensor {
    let h = rewards.size()[1];
    let mut next = values.select(1, h - 1);
    let mut out = Vec::with_capacity(h as usize - 1);
    for k in (0..h - 1).rev() {
        let r = rewards.select(1, k)
            + (values.select(1, k + 1) * (1.0 - lambda) + &next * lambda) * gamma;
        out.push(r.shallow_clone());
        next = r;
    }
    out.reverse();
    Tensor::stack(&out, 1)
}

/// Rolls `state` through `actions` `[B, h, A]` (normalized) with the prior; features `[B, h, F]`.
pub fn imagine(model: &WorldModel, start: &State, actions: &Tensor) -> Tensor {
    let mut state = State {
        deter: start.deter.shallow_clone(),
        stoch: start.stoch.shallow_clone(),
        logits: start.logits.shallow_clone(),
    };
    let mut feats = Vec::new();
    for k in 0..actions.size()[1] {
        state = model
            .rssm
            .img_step(&state, &actions.select(1, k), Draw::Mode);
        feats.push(state.feat());
    }
    Tensor::stack(&feats, 1)
}

struct Windows {
    /// Per camera, `[B, context, 3, S, S]`: the frames the start state is filtered over, the
    /// last one the frame the plans start from.
    images: Vec<Tensor>,
    /// `[B, context - 1, A]` normalized: the actions executed between those frames.
    context_actions: Tensor,
    actions: Tensor,
    plans: Tensor,
    rewards: Tensor,
    /// `[B, h]`: the recorded return-to-go of each step of the window (with
    /// `DataReturns::Episode`; else empty).
    episode_returns: Tensor,
}

/// The start state of each window: the posterior filtered over its context frames and actions
/// (`context = 1`: the learned initial state corrected by the one frame, as at inference
/// without history).
fn start_state(model: &WorldModel, w: &Windows, action_dim: usize, device: Device) -> State {
    let (b, c) = (w.images[0].size()[0], w.images[0].size()[1]);
    let flat: Vec<Tensor> = w.images.iter().map(|i| i.flatten(0, 1)).collect();
    let embed = model.encoder.forward(&flat).reshape([b, c, -1]);
    let mut action = Tensor::zeros([b, action_dim as i64], (Kind::Float, device));
    let mut state = model.rssm.initial(b);
    for t in 0..c {
        if t > 0 {
            action = w.context_actions.select(1, t - 1);
        }
        state = model
            .rssm
            .obs_step(&state, &action, &embed.select(1, t), Draw::Mode)
            .0;
    }
    state
}

#[allow(clippy::too_many_arguments)]
fn windows(
    sampler: &Sampler<'_>,
    sources: &[Source],
    to_go: &[Tensor],
    policy: &mut Plans,
    step: u64,
    options: &ValueOptions,
    cameras: &[String],
    action_dim: usize,
    normalize: &dyn Fn(&Tensor) -> Tensor,
) -> anyhow::Result<Windows> {
    let h = options.horizon as i64;
    let context = options.context as i64;
    let mut images: Vec<Vec<Tensor>> = Vec::new();
    let (mut context_actions, mut actions, mut plans, mut rewards, mut episode_returns) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in 0..options.batch {
        // A window of context - 1 + h steps: the context frames, then the imagined steps from
        // the last of them.
        let (s, e, first) = sampler.window(step, i);
        let start = first + options.context - 1;
        let episode = &sources[s].episodes[e];
        let frames = episode.frames.narrow(0, first as i64, context);
        let frame = episode.frames.get(start as i64);
        if images.is_empty() {
            images = (0..frame.size()[0]).map(|_| Vec::new()).collect();
        }
        for (c, list) in images.iter_mut().enumerate() {
            list.push(frames.select(1, c as i64));
        }
        let ep_actions = episode
            .actions
            .as_ref()
            .ok_or_else(|| anyhow::anyhow!("{}: no actions", episode.name))?;
        context_actions.push(ep_actions.narrow(0, first as i64, context - 1));
        actions.push(ep_actions.narrow(0, start as i64, h));
        rewards.push(
            episode
                .rewards
                .as_ref()
                .ok_or_else(|| anyhow::anyhow!("{}: no rewards", episode.name))?
                .narrow(0, start as i64, h),
        );
        if let Some(returns) = to_go.get(e) {
            episode_returns.push(returns.narrow(0, start as i64, h));
        }
        plans.push(match policy {
            Plans::File(file) => {
                let k = SplitMix::new(options.seed ^ 0x5eed, step.wrapping_mul(1 << 20) + i as u64)
                    .below(file.per_step);
                file.plans[e]
                    .get(start as i64)
                    .get(k as i64)
                    .narrow(0, 0, h)
            }
            Plans::Live(live) => live.sample(&frame, cameras, options.horizon, action_dim)?,
        });
    }
    let stack = |v: &[Tensor]| Tensor::stack(v, 0).to_device(options.device);
    Ok(Windows {
        images: images
            .iter()
            .map(|list| to_model_pixels(&stack(list)))
            .collect(),
        context_actions: normalize(&stack(&context_actions)),
        actions: normalize(&stack(&actions)),
        plans: normalize(&stack(&plans)),
        rewards: stack(&rewards),
        episode_returns: if episode_returns.is_empty() {
            Tensor::zeros([0], (Kind::Float, options.device))
        } else {
            stack(&episode_returns)
        },
    })
}

/// Trains the value head of `options.model` and writes the bundle to `options.out`.
pub fn train_value(options: &ValueOptions) -> anyhow::Result<ValueReport> {
    let ckpt = checkpoint_dir(&options.out);
    let resume: Option<CheckpointState> = if options.resume && ckpt.join("state.json").exists() {
        Some(serde_json::from_slice(&std::fs::read(
            ckpt.join("state.json"),
        )?)?)
    } else {
        None
    };
    let mut config = bundle::read_config(&options.model)?;
    let load = LoadOptions {
        cameras: config.cameras.clone(),
        image_size: config.model.image_size,
        with_actions: true,
        with_flow: false,
        flow_cache: PathBuf::new(),
    };
    let (source, _) = source::load(&options.data, &load)?;
    let mut policy = match &options.policy {
        PolicySource::File(path) => {
            let file = samples::read(path, &source.episodes, config.action_dim)?;
            if options.horizon < 2 || options.horizon > file.horizon {
                anyhow::bail!(
                    "--horizon {} must be in 2..={} (the samples' plan horizon)",
                    options.horizon,
                    file.horizon
                );
            }
            Plans::File(file)
        }
        PolicySource::Live(addr) => {
            if options.horizon < 2 {
                anyhow::bail!("--horizon {} must be at least 2", options.horizon);
            }
            Plans::Live(Box::new(LivePolicy::connect(addr)?))
        }
    };
    let to_go: Vec<Tensor> = match options.data_returns {
        DataReturns::Imagined => Vec::new(),
        DataReturns::Episode => source
            .episodes
            .iter()
            .map(|e| {
                let rewards = e
                    .rewards
                    .as_ref()
                    .ok_or_else(|| anyhow::anyhow!("{}: no rewards", e.name))?;
                Ok(returns_to_go(rewards, options.gamma)?)
            })
            .collect::<anyhow::Result<_>>()?,
    };
    let sources = vec![source];
    if options.context < 1 || options.context > crate::config::MAX_HISTORY + 1 {
        anyhow::bail!(
            "--context {} must be in 1..={}",
            options.context,
            crate::config::MAX_HISTORY + 1
        );
    }
    let sampler = Sampler::new(
        &sources,
        options.context - 1 + options.horizon,
        options.seed,
    )
    .map_err(anyhow::Error::msg)?;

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
    let normalize = |raw: &Tensor| super::loss::normalize_actions(&normalization, raw);

    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone())?;
    }
    std::fs::create_dir_all(&options.out)?;
    let log_path = options.out.join("value_losses.jsonl");
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)?;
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
        )?;
        let (states, targets) = tch::no_grad(|| {
            let start = start_state(&model, &w, config.action_dim, options.device);
            let data_feat = imagine(&model, &start, &w.actions);
            let policy_feat = imagine(&model, &start, &w.plans);
            let shifted = if options.shift_penalty {
                &w.rewards
                    + (Tensor::cosine_similarity(&data_feat, &policy_feat, -1, 1e-8) - 1.0) / 2.0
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
                DataReturns::Episode => w.episode_returns.narrow(1, 0, h - 1),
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
        });
        let loss = model
            .value
            .twohot
            .loss(&model.value.logits(&states), &targets)
            .mean(Kind::Float);
        loss.backward();
        adam.step(&params);
        crate::model::blend_value_target(&vs, options.ema);
        window_loss += loss.double_value(&[]);
        window_steps += 1;
        report.step = step + 1;
        bar.inc(1);
        if report.step.is_multiple_of(options.log_every.max(1)) || report.step == options.steps {
            let mean = window_loss / window_steps as f64;
            writeln!(
                log,
                "{}",
                serde_json::json!({ "step": report.step, "value_loss": mean })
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
                std::fs::create_dir_all(&ckpt)?;
                std::fs::write(
                    ckpt.join(bundle::CONFIG_FILE),
                    serde_json::to_vec_pretty(&config)?,
                )?;
            }
            save_checkpoint(&options.out, report.step, &vs, &adam, "value")?;
            let curve = super::plot::series_from_log(&log_path, "value_loss");
            super::plot::save_curves(
                &options.out.join("value_losses.png"),
                &[(curve, [40, 80, 200])],
            )
            .map_err(anyhow::Error::msg)?;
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
                   "robust": options.robust, "shift_penalty": options.shift_penalty,
                   "data_returns": format!("{:?}", options.data_returns).to_lowercase(), "batch": options.batch, "seed": options.seed },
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
    Bundle { config, vs, model }.save(&options.out)?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn floats(t: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(t.to_kind(Kind::Float).flatten(0, -1)).expect("floats")
    }

    #[test]
    fn returns_to_go_discount_the_rest_of_the_episode_and_stop_at_its_end() {
        let g = returns_to_go(&Tensor::from_slice(&[0.0f32, 0.0, 1.0, 1.0]), 0.5).expect("returns");
        assert_eq!(floats(&g), vec![0.375, 0.75, 1.5, 1.0]);
        let failed = returns_to_go(&Tensor::from_slice(&[0.0f32; 5]), 0.9).expect("returns");
        assert_eq!(
            floats(&failed),
            vec![0.0; 5],
            "a failed episode has no future reward at any step"
        );
    }

    #[test]
    fn lambda_returns_with_lambda_one_are_the_discounted_rewards_plus_the_bootstrap() {
        let rewards = Tensor::from_slice(&[1.0f32, 0.0, 2.0]).reshape([1, 3]);
        let values = Tensor::from_slice(&[9.0f32, 9.0, 4.0]).reshape([1, 3]);
        // R_1 = r_1 + g v_2 = 0 + 0.5 * 4 = 2; R_0 = r_0 + g R_1 = 1 + 1 = 2.
        assert_eq!(
            floats(&lambda_returns(&rewards, &values, 0.5, 1.0)),
            vec![2.0, 2.0]
        );
        // lambda 0: one-step targets r_k + g v_{k+1}.
        assert_eq!(
            floats(&lambda_returns(&rewards, &values, 0.5, 0.0)),
            vec![5.5, 2.0]
        );
    }
}
