//! Model sizes, presets and the bundle config that travels with every set of weights.
//!
//! All sizes live in [`ModelConfig`]; nothing else in the crate hard-codes a width. The
//! [`BundleConfig`] is the human-readable `config.json` of a model bundle (see `bundle.rs`).

use serde::{Deserialize, Serialize};

mod normalization;
mod proprio;
pub use normalization::{ActionNormalization, Normalization};
pub use proprio::{MAX_PROPRIO, Proprio};

/// Most history steps (earlier frames with their executed actions) a request may carry.
pub const MAX_HISTORY: usize = 64;

/// Largest width, depth, image size or bin count a config may declare.
pub const MAX_SIZE: i64 = 1 << 14;
/// Most MLP layers a config may declare.
pub const MAX_MLP_LAYERS: i64 = 16;

/// The bundle format this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// Every size of the world model. The defaults of the `paper` preset follow the NM512
/// dreamerv3-torch port (SPEC "World model": deter 512, hidden 512, stoch 32x32, units 512,
/// CNN depth 32, kernel 4, min resolution 4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Side of the square image every camera is resized to (64 Dreamer default, 84 robomimic).
    pub image_size: i64,
    /// Channels of the first encoder stage; stage i has `cnn_depth * 2^i`.
    pub cnn_depth: i64,
    /// The encoder stops halving once the feature map is at most this wide.
    pub min_resolution: i64,
    /// Width of the GRU's deterministic state h.
    pub deter: i64,
    /// Width of the hidden layers inside the RSSM (prior and posterior MLPs).
    pub hidden: i64,
    /// Number of categorical variables in the stochastic state z.
    pub stoch_groups: i64,
    /// Classes per categorical variable.
    pub stoch_classes: i64,
    /// Width of the reward, continue and value MLPs.
    pub mlp_units: i64,
    /// Hidden layers of the reward, continue and value MLPs.
    pub mlp_layers: i64,
    /// Channels of the first flow-encoder stage.
    pub flow_depth: i64,
    /// Uniform mixture weight on the categorical probabilities (DreamerV3: 1%).
    pub unimix: f64,
    /// Bins of the two-hot reward and value distributions (DreamerV3: 255).
    pub twohot_bins: i64,
    /// The two-hot bins span `[-twohot_range, twohot_range]` in symlog space (DreamerV3: 20).
    pub twohot_range: f64,
    /// Epsilon of every LayerNorm (the NM512 port uses 1e-3).
    pub layer_norm_eps: f64,
}

impl ModelConfig {
    /// Flattened size of the stochastic state (groups x classes).
    pub fn stoch_flat(&self) -> i64 {
        self.stoch_groups * self.stoch_classes
    }

    /// Size of the model state feature `concat(h, flatten(z))` the heads read.
    pub fn feat_size(&self) -> i64 {
        self.deter + self.stoch_flat()
    }

    /// Spatial sizes of the encoder's feature maps, input first: each stride-2 stage halves
    /// (kernel 4, padding 1: `floor(s / 2)`), for `floor(log2(image_size / min_resolution))`
    /// stages, as in the NM512 port.
    pub fn encoder_resolutions(&self) -> Vec<i64> {
        let mut sizes = vec![self.image_size];
        let mut ratio = self.image_size / self.min_resolution.max(1);
        while ratio >= 2 {
            let last = *sizes.last().unwrap_or(&self.image_size);
            sizes.push(last / 2);
            ratio /= 2;
        }
        sizes
    }

    /// Checks that the sizes describe a model that can be built, within [`MAX_SIZE`].
    pub(crate) fn validate(&self) -> Result<(), String> {
        let positive = [
            ("image_size", self.image_size),
            ("cnn_depth", self.cnn_depth),
            ("min_resolution", self.min_resolution),
            ("deter", self.deter),
            ("hidden", self.hidden),
            ("stoch_groups", self.stoch_groups),
            ("stoch_classes", self.stoch_classes),
            ("mlp_units", self.mlp_units),
            ("flow_depth", self.flow_depth),
            ("twohot_bins", self.twohot_bins),
        ];
        for (name, value) in positive {
            if value <= 0 {
                return Err(format!("{name} must be positive, got {value}"));
            }
            // Far above any real model (the paper preset is 512-1024 wide), low enough that a
            // hostile config.json cannot make loading allocate without bound.
            if value > MAX_SIZE {
                return Err(format!("{name} = {value} is above the limit of {MAX_SIZE}"));
            }
        }
        if !(1..=MAX_MLP_LAYERS).contains(&self.mlp_layers) {
            return Err(format!(
                "mlp_layers must be in 1..={MAX_MLP_LAYERS}, got {}",
                self.mlp_layers
            ));
        }
        if self.stoch_groups * self.stoch_classes > MAX_SIZE {
            return Err(format!(
                "stoch_groups x stoch_classes = {} is above the limit of {MAX_SIZE}",
                self.stoch_groups * self.stoch_classes
            ));
        }
        if self.encoder_resolutions().len() < 2 {
            return Err(format!(
                "image_size {} must be at least twice min_resolution {}",
                self.image_size, self.min_resolution
            ));
        }
        if !(0.0..1.0).contains(&self.unimix) {
            return Err(format!("unimix must be in [0, 1), got {}", self.unimix));
        }
        if self.twohot_bins < 2 || !self.twohot_range.is_finite() || self.twohot_range <= 0.0 {
            return Err("twohot needs at least 2 bins and a positive range".into());
        }
        Ok(())
    }
}

/// Named model sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// For tests: builds and runs in milliseconds; nothing learned with it means much.
    Tiny,
    /// Real-time on one CPU core: 400 plans x 16 steps well under 100 ms.
    Small,
    /// The paper's size (~33M parameters with two cameras; `lps inspect` prints the count).
    Paper,
}

impl Preset {
    /// The lower-case name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Tiny => "tiny",
            Preset::Small => "small",
            Preset::Paper => "paper",
        }
    }

    /// The sizes of this preset.
    pub fn config(self) -> ModelConfig {
        let dreamer = ModelConfig {
            image_size: 64,
            cnn_depth: 32,
            min_resolution: 4,
            deter: 512,
            hidden: 512,
            stoch_groups: 32,
            stoch_classes: 32,
            mlp_units: 512,
            mlp_layers: 2,
            flow_depth: 32,
            unimix: 0.01,
            twohot_bins: 255,
            twohot_range: 20.0,
            layer_norm_eps: 1e-3,
        };
        match self {
            Preset::Paper => dreamer,
            Preset::Small => ModelConfig {
                cnn_depth: 16,
                deter: 128,
                hidden: 128,
                stoch_groups: 16,
                stoch_classes: 16,
                mlp_units: 128,
                mlp_layers: 1,
                flow_depth: 16,
                ..dreamer
            },
            Preset::Tiny => ModelConfig {
                image_size: 16,
                cnn_depth: 4,
                deter: 32,
                hidden: 32,
                stoch_groups: 4,
                stoch_classes: 8,
                mlp_units: 32,
                mlp_layers: 1,
                flow_depth: 4,
                twohot_bins: 41,
                ..dreamer
            },
        }
    }
}

/// How a bundle's weights came to be.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "lowercase")]
pub enum Training {
    /// Random weights from `lps init`: scores are meaningless (for tests and benchmarks).
    Untrained {
        /// The seed the weights were drawn with.
        seed: u64,
    },
    /// Weights produced by a training run.
    Trained {
        /// Free-form description of each phase that touched the weights (data, steps, flags).
        phases: Vec<serde_json::Value>,
    },
}

/// The human-readable `config.json` of a model bundle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BundleConfig {
    /// Bundle format version; a reader refuses versions it does not know.
    pub format_version: u32,
    /// The preset the sizes came from (informational; `model` is authoritative).
    pub preset: Preset,
    /// Every size of the world model.
    pub model: ModelConfig,
    /// Camera names in the order the encoder sees them (e.g. `agentview_image`).
    pub cameras: Vec<String>,
    /// Dimensions of one action (and of the flow encoder's output).
    pub action_dim: usize,
    /// Raw policy actions -> model actions.
    pub normalization: ActionNormalization,
    /// The plan horizon the model was trained for (the paper: 16).
    pub horizon: usize,
    /// The longest plan a request may carry.
    pub max_horizon: usize,
    /// Plan value weights: `w_k = plan_discount^(H - k)` for imagined step k = 1..H, so later
    /// states weigh more (paper, "Inference"); 1.0 is the plain mean.
    pub plan_discount: f64,
    /// Untrained, or what trained it.
    pub training: Training,
    /// Frames (recent history + the current one) the value function's start state was filtered
    /// over in training (`lps train-value --context`); 1 = the current frame alone, which is
    /// also what bundles written before this field meant.
    #[serde(default = "one_frame")]
    pub context: usize,
    /// The proprioception the world model reads beside the cameras; absent (every bundle
    /// written before this field) = cameras alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub proprio: Option<Proprio>,
    /// Low-dimensional keys the world model learns to reconstruct from its state but never
    /// reads: training targets only (e.g. robosuite's `object` pose), so that the latent carries
    /// what the cameras show in a few pixels. Serving never asks for them. Absent (every bundle
    /// written before this field) = none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub targets: Option<Proprio>,
    /// How the value head imagined in training (`lps train-value --imagine`); scoring imagines
    /// the same way unless told otherwise (`lps serve --imagine`). Absent (bundles written
    /// before this field, and world models without a trained value) = the mode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub imagination: Option<Imagination>,
    /// The action prior's weight this bundle is served with (`lps data-bank
    /// --action-prior-weight` records it; `lps serve --action-prior-weight` overrides it):
    /// scores lose `weight * distance`, `distance` a plan's mean squared difference per
    /// normalized action value from the data bank's nearest recorded chunk. Absent = 0 (off).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_prior_weight: Option<f32>,
    /// The consensus prior's weight this bundle is served with (`lps serve --consensus-weight`
    /// overrides it): scores lose `weight * distance`, `distance` a plan's mean squared
    /// difference per normalized action value from the mean of its request's plans. Absent = 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub consensus_weight: Option<f32>,
    /// The elite this bundle is served with (`lps serve --elite` overrides it): the answer's
    /// plan is the one nearest the mean of the `elite` best-scoring plans. Absent = 1 (the
    /// best-scoring plan); 0 is refused.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub elite: Option<usize>,
}

/// How steering's imagination reads the world model's stochastic state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Imagination {
    /// The most likely class of each categorical (what value training imagines with); the
    /// fused CPU rollout.
    #[default]
    Mode,
    /// The classes' probabilities: imagination keeps differences smaller than a class flip
    /// (it ranked the default bundle's candidates better, BENCHMARKS.md "Issue 18, fifth
    /// pass"); the op-by-op rollout.
    Probs,
}

impl Imagination {
    /// `mode` or `probs`.
    pub fn name(self) -> &'static str {
        match self {
            Imagination::Mode => "mode",
            Imagination::Probs => "probs",
        }
    }
}

fn one_frame() -> usize {
    1
}

impl BundleConfig {
    /// A fresh config for an untrained bundle.
    pub fn untrained(
        preset: Preset,
        model: ModelConfig,
        cameras: Vec<String>,
        action_dim: usize,
        seed: u64,
    ) -> Self {
        Self {
            format_version: FORMAT_VERSION,
            preset,
            model,
            cameras,
            action_dim,
            normalization: ActionNormalization::identity(action_dim),
            horizon: 16,
            max_horizon: 64,
            plan_discount: 0.9,
            training: Training::Untrained { seed },
            context: 1,
            proprio: None,
            targets: None,
            imagination: None,
            action_prior_weight: None,
            consensus_weight: None,
            elite: None,
        }
    }

    /// Values of one step's proprioception (0 for a bundle of cameras alone).
    pub fn proprio_dim(&self) -> usize {
        self.proprio.as_ref().map_or(0, Proprio::dim)
    }

    /// Values of one step's training-only reconstruction targets (0 without
    /// [`Self::targets`]).
    pub fn targets_dim(&self) -> usize {
        self.targets.as_ref().map_or(0, Proprio::dim)
    }

    /// Whether the weights came out of a training run.
    pub fn is_trained(&self) -> bool {
        matches!(self.training, Training::Trained { .. })
    }

    /// Checks every field against the others; the message names the field.
    pub(crate) fn validate(&self) -> Result<(), String> {
        if self.format_version != FORMAT_VERSION {
            return Err(format!(
                "format_version {} is not supported (this build reads {FORMAT_VERSION})",
                self.format_version
            ));
        }
        self.model.validate().map_err(|e| format!("model: {e}"))?;
        if self.cameras.is_empty() {
            return Err("cameras: at least one camera is required".into());
        }
        for (i, name) in self.cameras.iter().enumerate() {
            if name.is_empty() || self.cameras[..i].contains(name) {
                return Err(format!("cameras: name {name:?} is empty or repeated"));
            }
        }
        if self.action_dim == 0 {
            return Err("action_dim must be positive".into());
        }
        self.normalization.validate(self.action_dim)?;
        if self.horizon == 0 || self.max_horizon < self.horizon {
            return Err(format!(
                "horizon {} must be >= 1 and <= max_horizon {}",
                self.horizon, self.max_horizon
            ));
        }
        if !(self.plan_discount > 0.0 && self.plan_discount <= 1.0) {
            return Err(format!(
                "plan_discount must be in (0, 1], got {}",
                self.plan_discount
            ));
        }
        if self.context == 0 || self.context > MAX_HISTORY + 1 {
            return Err(format!(
                "context must be in 1..={} frames, got {}",
                MAX_HISTORY + 1,
                self.context
            ));
        }
        if let Some(proprio) = &self.proprio {
            proprio.validate()?;
        }
        if let Some(targets) = &self.targets {
            targets.validate_as("targets")?;
            if let Some(key) = targets
                .keys
                .iter()
                .find(|k| self.proprio.as_ref().is_some_and(|p| p.keys.contains(k)))
            {
                return Err(format!(
                    "targets: key {key:?} is also proprio (a target is what the model does not read)"
                ));
            }
        }
        for (name, weight) in [
            ("action_prior_weight", self.action_prior_weight),
            ("consensus_weight", self.consensus_weight),
        ] {
            if let Some(w) = weight
                && !(w.is_finite() && w >= 0.0)
            {
                return Err(format!("{name} must be a finite number >= 0, got {w}"));
            }
        }
        if self.elite == Some(0) {
            return Err("elite must be at least 1 (1: the best-scoring plan), got 0".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
