//! Batched plan scoring (SPEC "Steering inference"), free of gRPC.
//!
//! For each observation: encode it once (posterior from the learned initial state with a zero
//! action, the paper's choice), fan its state out to its plans, then roll *all* plans of all
//! observations through the prior together, one batched tensor per step, with the most likely
//! stochastic class at each step (deterministic, so the same request always gets the same
//! scores). Every imagined state is valued by the value head (mean of its two-hot
//! distribution, symexp'd); a plan's score is the weighted average of its H values with
//! `w_k = plan_discount^(H - k)`. No gradients are recorded and no loop runs per plan.

pub mod agreement;
pub mod bank;
pub mod brgemm;
pub mod dtype;
pub mod input;
pub mod kernels;
pub mod rollout;
pub mod weights;

pub use crate::api::budget;
mod consensus;
mod elite;
mod features;
mod flops;
mod frames;
mod frontier;
mod serving;
mod start;
mod within;

use frontier::{Frontier, Prepared};

pub use flops::rollout_flops_per_step;
pub use serving::provoke_libtorch_error;

pub use crate::api::{
    CameraImage, DeviceChoice, ModelSummary, Observation, Plans, Precision, ScoreJob, ScoreOutput,
    argmax, synthetic_inputs,
};

pub use crate::api::Imagination;
use crate::bundle::Bundle;
use crate::config::BundleConfig;
use crate::error::{Error, Result};
use crate::model::{Draw, State, inference};
use tch::{Device, Kind, Tensor};

/// The steering model: a bundle ready to score plans. It owns tensors, so it lives on one
/// thread (`Send`, not `Sync`).
#[derive(Debug)]
pub struct Scorer {
    bundle: Bundle,
    device: Device,
    precision: Precision,
    /// The fused CPU rollout ([`rollout`]); `None` on a GPU or when asked for the op-by-op one.
    fused: Option<rollout::FastRollout>,
    /// Threads the fused rollout splits the plans over (each runs its GEMMs on one thread).
    rollout_threads: usize,
    /// The prior of the first step (from the learned initial state with a zero action, one
    /// row): the same for every observation, so it is computed once.
    first_prior: State,
    /// How imagination reads the stochastic state: [`Draw::Mode`] (served by default, fused on
    /// the CPU) or [`Draw::Probs`] (soft; the op-by-op rollout).
    imagination: Draw,
    /// The bundle's data bank, when it has one: exact answers then carry each plan's
    /// similarity to the data ([`bank`]).
    bank: Option<bank::DataBank>,
    /// Added to each plan's score: `weight * (similarity - 1) / 2` (0: scores are the values).
    similarity_weight: f32,
    /// Subtracted from each plan's score, times its action distance to the bank's recorded
    /// chunks ([`bank::DataBank::action_distance`]): the action prior (0: off).
    action_prior_weight: f32,
    /// Subtracted from each plan's score, times its distance to the mean of its request's
    /// plans ([`consensus::consensus_distance`]): the consensus prior (0: off).
    consensus_weight: f32,
    /// The answer's plan is the most typical of this many best-scoring plans
    /// ([`elite::elite_choice`]); 1: the best-scoring plan.
    elite: usize,
}

/// The first step's prior of every request without history: the learned initial state with a
/// zero action, drawn `how`.
fn first_prior(bundle: &Bundle, device: Device, precision: Precision, how: Draw) -> State {
    tch::no_grad(|| {
        let zero = Tensor::zeros(
            [1, bundle.config.action_dim as i64],
            (precision.kind(), device),
        );
        let rssm = &bundle.model.rssm;
        rssm.img_step(&rssm.initial_drawn(1, how), &zero, how)
    })
}

impl Scorer {
    /// Wraps a loaded bundle whose weights live on `device`, casting them to `precision`.
    /// On the CPU the fused rollout is used, on one thread; see [`Scorer::use_reference_rollout`]
    /// and [`Scorer::set_rollout_threads`].
    pub fn new(mut bundle: Bundle, device: Device, precision: Precision) -> Self {
        bundle.vs.set_kind(precision.kind());
        if device == Device::Cpu {
            // Channels-last convolutions are faster for this encoder in both number formats
            // (BENCHMARKS.md, "Measurements behind the code").
            bundle.model.encoder.use_channels_last();
        }
        let fused = fused_rollout(&bundle, device, precision);
        let first_prior = first_prior(&bundle, device, precision, Draw::Mode);
        let trained_with = bundle.config.imagination;
        let mut scorer = Self {
            bundle,
            device,
            precision,
            fused,
            rollout_threads: 1,
            first_prior,
            imagination: Draw::Mode,
            bank: None,
            similarity_weight: 0.0,
            action_prior_weight: 0.0,
            consensus_weight: 0.0,
            elite: 1,
        };
        // Imagine as the value head was trained to (the bundle's record), mode when unrecorded.
        if let Some(imagination) = trained_with.filter(|i| *i != Imagination::Mode) {
            scorer.set_imagination(imagination);
        }
        scorer
    }

    /// Compares every exactly scored plan's imagined end state with `bank`.
    pub fn set_data_bank(&mut self, bank: Option<bank::DataBank>) {
        self.bank = bank;
    }

    /// Whether answers carry the plans' similarity to the data.
    pub fn has_data_bank(&self) -> bool {
        self.bank.is_some()
    }

    /// Scores become `value + weight * (similarity - 1) / 2` (the shift penalty of Alg. 1 at
    /// inference, against the data bank); 0 leaves them the values. Needs a data bank.
    pub fn set_similarity_weight(&mut self, weight: f32) {
        self.similarity_weight = weight;
    }

    /// Scores become `value - weight * distance` (plus the similarity term), `distance` each
    /// plan's mean squared difference per normalized action value from the nearest action chunk
    /// the data recorded: plans unlike anything the data did rank lower, where the world model
    /// imagines them no worse. 0 turns it off. Needs a data bank with action chunks
    /// ([`bank::DataBank::has_actions`]).
    pub fn set_action_prior_weight(&mut self, weight: f32) {
        self.action_prior_weight = weight;
    }

    /// Whether the data bank keeps action chunks (the action prior can run).
    pub fn has_action_bank(&self) -> bool {
        self.bank.as_ref().is_some_and(bank::DataBank::has_actions)
    }

    /// Sets how imagination reads the stochastic state (every draw of steering: the start
    /// state, the history filter and the imagined steps). [`Imagination::Probs`] runs the
    /// op-by-op rollout; [`Imagination::Mode`] brings the fused one back where there is one.
    pub fn set_imagination(&mut self, imagination: Imagination) {
        self.imagination = imagination.into();
        self.first_prior = first_prior(&self.bundle, self.device, self.precision, self.imagination);
        match imagination {
            Imagination::Probs => self.fused = None,
            Imagination::Mode => self.use_fused_rollout(),
        }
    }

    /// How imagination reads the stochastic state.
    pub fn imagination(&self) -> Imagination {
        if self.imagination == Draw::Probs {
            Imagination::Probs
        } else {
            Imagination::Mode
        }
    }

    /// Switches to the op-by-op rollout (one libtorch op per tensor, the model code as
    /// written); tests and `lps bench --rollout` compare the two.
    pub fn use_reference_rollout(&mut self) {
        self.fused = None;
    }

    /// Switches (back) to the fused rollout where there is one (on the CPU).
    pub fn use_fused_rollout(&mut self) {
        if self.fused.is_none() && self.imagination == Draw::Mode {
            self.fused = fused_rollout(&self.bundle, self.device, self.precision);
        }
    }

    /// Threads the fused rollout splits the plans over.
    pub fn rollout_threads(&self) -> usize {
        self.rollout_threads
    }

    /// `fused` or `reference`: which rollout [`Scorer::score_many`] runs.
    pub fn rollout_name(&self) -> &'static str {
        if self.fused.is_some() {
            "fused"
        } else {
            "reference"
        }
    }

    /// Whether the fused rollout's per-step products run on weights packed once
    /// ([`brgemm`]: bf16 on a CPU where libtorch can pack them) instead of libtorch `mm`s.
    pub fn packed_products(&self) -> bool {
        self.fused
            .as_ref()
            .is_some_and(rollout::FastRollout::packed)
    }

    /// Splits the fused rollout's plans over `threads` threads, each running its own GEMMs
    /// single-threaded (so no OpenMP team spins between the small per-step GEMMs).
    /// With the fused rollout this also sets the calling thread's libtorch to one thread: the
    /// encoder then runs there alone, and no OpenMP team is left spin-waiting on a core the
    /// rollout threads need (measured: the slower of two rollout threads lost ~30%).
    pub fn set_rollout_threads(&mut self, threads: usize) {
        self.rollout_threads = threads.max(1);
        if self.fused.is_some() {
            tch::set_num_threads(1);
        }
    }

    /// The number format scoring runs in.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The bundle's config.
    pub fn config(&self) -> &BundleConfig {
        &self.bundle.config
    }

    /// The underlying bundle.
    pub fn bundle(&self) -> &Bundle {
        &self.bundle
    }

    /// Scores one observation's plans.
    pub fn score(
        &self,
        observation: &Observation,
        plans: &Plans,
        with_step_values: bool,
    ) -> Result<ScoreOutput> {
        let job = ScoreJob::check(observation, plans, &self.bundle.config)?;
        let mut outputs = self.score_many(&[job], with_step_values)?;
        outputs
            .pop()
            .ok_or_else(|| Error::internal("scorer", "no output produced"))
    }

    /// Scores several observations' plan sets: the jobs without a compute budget in one model
    /// call (each observation is encoded once and all plans are rolled out together; jobs may
    /// have different horizons: shorter plans are padded and their padded steps get weight 0),
    /// each budgeted one alone by successive halving ([`budget`]) and each that asks for its
    /// imagined frames alone on the op-by-op rollout ([`ScoreJob::with_frames`]). Outputs are
    /// in job order. The jobs were checked when they were made ([`ScoreJob::check`]), so
    /// nothing is checked again here.
    pub fn score_many(
        &self,
        jobs: &[ScoreJob<'_>],
        with_step_values: bool,
    ) -> Result<Vec<ScoreOutput>> {
        let mut outputs = self.score_unchosen(jobs, with_step_values)?;
        for (job, output) in jobs.iter().zip(&mut outputs) {
            self.choose_elite(job, output)?;
        }
        Ok(outputs)
    }

    /// [`Self::score_many`] with each answer's plan the best-scoring one (before the elite
    /// pick).
    fn score_unchosen(
        &self,
        jobs: &[ScoreJob<'_>],
        with_step_values: bool,
    ) -> Result<Vec<ScoreOutput>> {
        let alone = |job: &ScoreJob<'_>| job.work_fraction().is_some() || job.wants_frames();
        if !jobs.iter().any(alone) {
            return self.score_exact(jobs, with_step_values);
        }
        let together: Vec<ScoreJob<'_>> = jobs.iter().filter(|j| !alone(j)).copied().collect();
        let mut together = self.score_exact(&together, with_step_values)?.into_iter();
        jobs.iter()
            .map(|job| match (job.wants_frames(), job.work_fraction()) {
                (true, _) => self.imagine_frames(job, with_step_values),
                (false, Some(budget)) => self.score_within(job, budget, with_step_values),
                (false, None) => together
                    .next()
                    .ok_or_else(|| Error::internal("scorer", "an exact job got no output")),
            })
            .collect()
    }

    /// Scores jobs exactly, all in one model call (see [`Self::score_many`]).
    fn score_exact(
        &self,
        jobs: &[ScoreJob<'_>],
        with_step_values: bool,
    ) -> Result<Vec<ScoreOutput>> {
        let config = &self.bundle.config;
        if jobs.is_empty() {
            return Ok(Vec::new());
        }
        let (values, end, priors) = inference(|| -> Result<_> {
            let prepared = self.prepare(jobs)?;
            let priors = self.priors(jobs, &prepared.actions)?;
            let (values, end) = self.roll(prepared.start, &prepared.actions)?;
            Ok((values, end, priors))
        })?;
        let max_h = jobs.iter().map(|j| j.plans().horizon).max().unwrap_or(1);
        // Similarity to the data where every plan ended at its own horizon (no padded steps).
        let similarity = match &self.bank {
            Some(bank) if jobs.iter().all(|j| j.plans().horizon == max_h) => {
                Some(bank.similarity(&end, config.model.stoch_classes)?)
            }
            _ => None,
        };
        let mut outputs = Vec::with_capacity(jobs.len());
        let mut row = 0;
        for job in jobs {
            let (b, h) = (job.plans().count, job.plans().horizon);
            let w = weights::plan_weights(h, config.plan_discount);
            let mut scores = Vec::with_capacity(b);
            let mut steps = with_step_values.then(|| Vec::with_capacity(b * h));
            let job_similarity = similarity.as_ref().map(|s| s[row..row + b].to_vec());
            let job_distance = priors.distance.as_ref().map(|d| d[row..row + b].to_vec());
            for plan in 0..b {
                let plan_values = &values[(row + plan) * max_h..(row + plan) * max_h + h];
                let penalty = job_similarity
                    .as_ref()
                    .map_or(0.0, |s| self.similarity_weight * (s[plan] - 1.0) / 2.0)
                    - priors.penalty[row + plan];
                scores.push(weights::weighted_value(plan_values, &w) + penalty);
                if let Some(steps) = steps.as_mut() {
                    steps.extend_from_slice(plan_values);
                }
            }
            row += b;
            if let Some(i) = scores.iter().position(|s| !s.is_finite()) {
                return Err(Error::Torch(tch::TchError::Kind(format!(
                    "the model produced a non-finite score for plan {i}"
                ))));
            }
            outputs.push(ScoreOutput {
                best_index: argmax(&scores),
                scores,
                step_values: steps,
                work: None,
                frames: None,
                similarity: job_similarity,
                action_distance: job_distance,
            });
        }
        Ok(outputs)
    }

    /// Imagines each plan of `from` under its `actions` (`[N, steps, A]`, normalized): every
    /// imagined state's value, row-major `[N, steps]`, and where each plan ended.
    fn roll(&self, from: Frontier, actions: &Tensor) -> Result<(Vec<f32>, Frontier)> {
        let (n, steps) = (actions.size()[0], actions.size()[1]);
        match (from, &self.fused) {
            (Frontier::Fused { deter, index }, Some(fused)) => {
                let imagined = fused.imagine_from(&deter, &index, actions, self.rollout_threads)?;
                Ok((
                    imagined.values,
                    Frontier::Fused {
                        deter: imagined.deter,
                        index: imagined.index,
                    },
                ))
            }
            (Frontier::Ops(state), _) => {
                let (values, _, end) = self.roll_ops(state, actions);
                let values = values.to_device(Device::Cpu).contiguous();
                let mut out = vec![0f32; (n * steps) as usize];
                values.f_copy_data(&mut out, (n * steps) as usize)?;
                Ok((out, Frontier::Ops(end)))
            }
            (Frontier::Fused { .. }, None) => Err(Error::internal(
                "scorer",
                "a fused start state reached the op-by-op rollout",
            )),
        }
    }

    /// The op-by-op rollout of `state` under `actions` (`[N, steps, A]`, normalized): every
    /// imagined state's value `[N, steps]` (f32, on the model's device), their features
    /// `[N, steps, feat]`, and the last state.
    fn roll_ops(&self, mut state: State, actions: &Tensor) -> (Tensor, Tensor, State) {
        let model = &self.bundle.model;
        let actions = actions.to_kind(self.precision.kind());
        let steps = actions.size()[1];
        let mut feats = Vec::with_capacity(steps as usize);
        for k in 0..steps {
            state = model
                .rssm
                .img_step(&state, &actions.select(1, k), self.imagination);
            feats.push(state.feat());
        }
        // One value-head call over every imagined state: [N, steps, feat] -> [N, steps].
        let feats = Tensor::stack(&feats, 1);
        let values = model.value.mean(&feats).to_kind(Kind::Float);
        (values, feats, state)
    }
}

/// The fused rollout for a bundle already cast to `precision`: on the CPU only, and `None`
/// (with a warning; the op-by-op rollout then runs) if its weights cannot be arranged.
fn fused_rollout(
    bundle: &Bundle,
    device: Device,
    precision: Precision,
) -> Option<rollout::FastRollout> {
    if device != Device::Cpu {
        return None;
    }
    rollout::FastRollout::new(&bundle.vs.variables(), &bundle.config.model, bundle.config.action_dim, precision.kind())
        .map_err(|e| tracing::warn!(error = %e, "the fused CPU rollout is unavailable for this bundle; using the op-by-op one"))
        .ok()
}

#[cfg(test)]
mod tests;
