//! The DreamerV3-style world model of LPS, in tch. Nothing here knows about gRPC.
//!
//! Module names are the stable prefixes of the tensors in `model.safetensors`:
//! `encoder`, `rssm`, `decoder`, `reward`, `cont`, `flow_encoder`, `value`, `value_target`.

pub mod decoder;
pub mod dist;
pub mod encoder;
pub mod flow_encoder;
pub mod heads;
pub mod layers;
pub mod layout;
pub mod mixed;
pub mod norm_silu;
pub mod rssm;

use crate::config::BundleConfig;
use std::collections::BTreeMap;
use tch::nn;

pub use decoder::{ImageDecoder, ProprioDecoder};
pub use encoder::ImageEncoder;
pub use flow_encoder::FlowEncoder;
pub use heads::{ContinueHead, TwoHotHead};
pub use rssm::{Draw, Rssm, State};

/// The top-level module names, in the order `lps inspect` prints them.
pub const MODULES: [&str; 8] = [
    "encoder",
    "rssm",
    "decoder",
    "reward",
    "cont",
    "flow_encoder",
    "value",
    "value_target",
];

/// How fresh weights are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Init {
    /// DreamerV3: reward and value output layers start at zero (every score is then equal).
    Dreamer,
    /// All layers random (tch's default init); for untrained bundles used in tests and
    /// benchmarks, whose scores should differ between plans.
    Random,
}

/// Every part of the world model plus the value function that steering needs.
#[derive(Debug)]
pub struct WorldModel {
    /// Images -> embedding.
    pub encoder: ImageEncoder,
    /// Dynamics.
    pub rssm: Rssm,
    /// State -> images (training only).
    pub decoder: ImageDecoder,
    /// State -> proprioception (training only; bundles with proprioception), under
    /// `decoder.proprio`.
    pub proprio_decoder: Option<ProprioDecoder>,
    /// State -> the training-only reconstruction targets (bundles with
    /// [`BundleConfig::targets`]), under `decoder.targets`.
    pub target_decoder: Option<ProprioDecoder>,
    /// State -> reward distribution.
    pub reward: TwoHotHead,
    /// State -> continue logit.
    pub cont: ContinueHead,
    /// Optical flow -> pseudo-action (pretraining only).
    pub flow_encoder: FlowEncoder,
    /// State -> value distribution (the robust value function of Alg. 1).
    pub value: TwoHotHead,
    /// The slow copy of `value` that lambda-returns bootstrap from.
    pub value_target: TwoHotHead,
}

impl WorldModel {
    /// Builds the model under `root` with the sizes of `config`.
    pub fn new(root: &nn::Path, config: &BundleConfig, init: Init) -> Self {
        let cfg = &config.model;
        let cameras = config.cameras.len();
        let action_dim = config.action_dim as i64;
        let feat = cfg.feat_size();
        let proprio_dim = config.proprio_dim();
        let targets_dim = config.targets_dim();
        let encoder = ImageEncoder::new(&(root / "encoder"), cameras, proprio_dim, cfg);
        let rssm = Rssm::new(&(root / "rssm"), action_dim, encoder.embed_size, cfg);
        let mut model = Self {
            decoder: ImageDecoder::new(&(root / "decoder"), cameras, feat, cfg),
            proprio_decoder: (proprio_dim > 0).then(|| {
                ProprioDecoder::new(&(root / "decoder" / "proprio"), feat, proprio_dim, cfg)
            }),
            target_decoder: (targets_dim > 0).then(|| {
                ProprioDecoder::new(&(root / "decoder" / "targets"), feat, targets_dim, cfg)
            }),
            reward: TwoHotHead::new(&(root / "reward"), feat, cfg),
            cont: ContinueHead::new(&(root / "cont"), feat, cfg),
            flow_encoder: FlowEncoder::new(&(root / "flow_encoder"), cameras, action_dim, cfg),
            value: TwoHotHead::new(&(root / "value"), feat, cfg),
            value_target: TwoHotHead::new(&(root / "value_target"), feat, cfg),
            encoder,
            rssm,
        };
        if init == Init::Dreamer {
            model.reward.zero_output();
            model.value.zero_output();
        }
        model
    }
}

/// Parameters per top-level module of `vs` (name -> count), plus their total.
pub fn parameter_counts(vs: &nn::VarStore) -> (BTreeMap<String, i64>, i64) {
    let mut counts = BTreeMap::new();
    for (name, tensor) in vs.variables() {
        let module = name.split('.').next().unwrap_or("").to_string();
        *counts.entry(module).or_insert(0) += tensor.numel() as i64;
    }
    let total = counts.values().sum();
    (counts, total)
}

/// Moves every `value_target` weight towards its `value` twin: `target = (1 - rate) target +
/// rate value` (the slow target's EMA; `rate = 1` copies).
pub fn blend_value_target(vs: &nn::VarStore, rate: f64) {
    let vars = vs.variables();
    tch::no_grad(|| {
        for (name, source) in &vars {
            if let Some(rest) = name.strip_prefix("value.")
                && let Some(target) = vars.get(&format!("value_target.{rest}"))
            {
                let mixed = target * (1.0 - rate) + source * rate;
                target.shallow_clone().copy_(&mixed);
            }
        }
    });
}

/// Copies every `value` weight into `value_target` (the start of the EMA).
pub fn sync_value_target(vs: &nn::VarStore) {
    blend_value_target(vs, 1.0);
}

/// Runs `f` with gradients off; a thin alias that makes call sites read as intent.
pub fn inference<T>(f: impl FnOnce() -> T) -> T {
    tch::no_grad(f)
}

#[cfg(test)]
mod tests;
