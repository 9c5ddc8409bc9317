//! The model as a server sees it: its summary, the choices of number format and device, and the
//! [`Backend`] trait the serving engine runs.

use super::{ScoreJob, ScoreOutput};
use crate::config::BundleConfig;

/// The number format scoring runs in.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// fp32 weights and activations (bit-for-bit what training produced).
    F32,
    /// bfloat16 weights and activations; softmaxes and the plan average stay fp32. On CPUs
    /// with AMX-BF16/AVX512-BF16 (and on GPUs) the GEMMs run several times faster.
    Bf16,
}

impl Precision {
    /// The lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::Bf16 => "bf16",
        }
    }
}

/// Where the model runs, as the user asks for it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DeviceChoice {
    /// The CPU.
    Cpu,
    /// The first CUDA GPU; refused when none is visible.
    Cuda,
    /// A CUDA GPU when one is visible, else the CPU.
    Auto,
}

/// What a server needs to know about the loaded model, in plain types.
#[derive(Debug, Clone)]
pub struct ModelSummary {
    /// The bundle's config.
    pub config: BundleConfig,
    /// Parameter count of every module together.
    pub parameters: i64,
    /// The number format scoring runs in.
    pub precision: Precision,
    /// `cpu` or `cuda:N`.
    pub device: String,
    /// How imagination reads the stochastic state (`mode` or `probs`).
    pub imagination: &'static str,
}

pub use crate::config::Imagination;

/// The number format as the user asks for it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DtypeChoice {
    /// fp32 everywhere.
    F32,
    /// bf16 weights and activations (softmaxes and the plan average stay fp32).
    Bf16,
    /// bf16 where the device computes it natively, else f32.
    Auto,
}

/// Where a server's model comes from and how it runs, in plain types.
#[derive(Debug, Clone)]
pub struct LoadOptions {
    /// The bundle directory.
    pub model_dir: std::path::PathBuf,
    /// Where to run it.
    pub device: DeviceChoice,
    /// Number format (auto: bf16 where the device computes it natively).
    pub dtype: DtypeChoice,
    /// libtorch intra-op threads (0 = libtorch's default).
    pub threads: i32,
    /// How imagination reads the stochastic state; `None`: as the bundle's value head was
    /// trained to (its `imagination`, the mode when unrecorded).
    pub imagination: Option<Imagination>,
    /// Scores become `value + weight * (similarity - 1) / 2` against the bundle's data bank
    /// (0: the values alone; above 0 needs a bank).
    pub similarity_weight: f32,
    /// The action prior's weight (scores lose `weight * action distance` to the bank's
    /// recorded chunks); `None`: the bundle's record (`action_prior_weight`), else 0. Above 0
    /// needs a data bank with action chunks.
    pub action_prior_weight: Option<f32>,
    /// The consensus prior's weight (scores lose `weight * distance` to the mean of the
    /// request's plans); `None`: the bundle's record (`consensus_weight`), else 0.
    pub consensus_weight: Option<f32>,
    /// The answer's plan is the most typical of this many best-scoring plans; `None`: the
    /// bundle's record (`elite`), else 1 (the best-scoring plan). 0 is refused.
    pub elite: Option<usize>,
}

/// A model that scores plans: what the serving engine owns on its model thread. The tch
/// scorer (`steer::Scorer`) is the real one; tests drive the engine with fakes.
pub trait Backend {
    /// The plain-type summary a server reports.
    fn summary(&self) -> ModelSummary;
    /// Scores every job in one model call, in order; `with_step_values` also returns the value
    /// of each imagined state. Jobs have passed the input rules (`api::rules`).
    fn score_many(
        &self,
        jobs: &[ScoreJob<'_>],
        with_step_values: bool,
    ) -> crate::Result<Vec<ScoreOutput>>;
    /// Fails as a device or kernel fault would (the server's fault drills only).
    fn provoke_fault(&self) -> crate::Result<()>;
    /// A stateless function that shrinks an observation's images larger than the model's
    /// input (its second argument) to it, exactly as `score_many` would: the server runs it
    /// while decoding, off the model thread. `None`: images are kept as sent.
    fn shrinker(&self) -> Option<Shrink> {
        None
    }
}

/// See [`Backend::shrinker`].
pub type Shrink = fn(&mut super::Observation, usize) -> crate::Result<()>;
