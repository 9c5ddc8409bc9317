//! The robot's own state a bundle reads beside its cameras: the low-dimensional keys, their
//! sizes and their normalization, checked against each other.

use super::Normalization;
use serde::{Deserialize, Serialize};

/// The robot's own state (proprioception) a world model reads beside its cameras and learns to
/// reconstruct, as DreamerV3 does with vector observations: the end-effector pose and the
/// gripper, so that the latent carries where the arm is at the precision that separates one
/// state's candidate plans (BENCHMARKS.md, "Issue 18, fourth pass").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Proprio {
    /// Low-dimensional observation keys (robomimic `obs/<key>`, e.g. `robot0_eef_pos`), in the
    /// order their values are concatenated.
    pub keys: Vec<String>,
    /// Values per key.
    pub dims: Vec<usize>,
    /// Raw values -> model units (`meanstd` over the finetuning data; `identity` until then).
    pub normalization: Normalization,
}

/// Most values a bundle's proprioception may declare.
pub const MAX_PROPRIO: usize = 256;

impl Proprio {
    /// Proprioception of `keys` with `dims` values each, not yet normalized.
    pub fn new(keys: Vec<String>, dims: Vec<usize>) -> Self {
        let total = dims.iter().sum();
        Self {
            keys,
            dims,
            normalization: Normalization::identity(total),
        }
    }

    /// Values of one step: the sum of `dims`.
    pub fn dim(&self) -> usize {
        self.dims.iter().sum()
    }

    /// `KEY:DIM` of every key, in order, joined by ", " (e.g. `robot0_eef_pos:3,
    /// robot0_gripper_qpos:2`): how errors and `lps inspect` name the layout.
    pub fn layout(&self) -> String {
        self.keys
            .iter()
            .zip(&self.dims)
            .map(|(k, d)| format!("{k}:{d}"))
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// Mean/std statistics of `values` (rows of [`Self::dim`]); a dimension whose spread is
    /// below `floor` gets scale `floor`, so a near-constant value does not blow up.
    pub fn mean_std(dim: usize, values: &[f32], floor: f32) -> Normalization {
        let rows = (values.len() / dim.max(1)).max(1) as f64;
        let mut mean = vec![0f64; dim];
        let mut square = vec![0f64; dim];
        for (i, v) in values.iter().enumerate() {
            mean[i % dim] += *v as f64 / rows;
            square[i % dim] += (*v as f64).powi(2) / rows;
        }
        Normalization {
            method: "meanstd".into(),
            shift: mean.iter().map(|m| *m as f32).collect(),
            scale: mean
                .iter()
                .zip(&square)
                .map(|(m, s)| ((s - m * m).max(0.0).sqrt() as f32).max(floor))
                .collect(),
        }
    }

    pub(super) fn validate(&self) -> Result<(), String> {
        self.validate_as("proprio")
    }

    /// [`Self::validate`] with errors named `what` (`proprio`, or `targets` for the
    /// training-only reconstruction targets of [`super::BundleConfig::targets`]).
    pub(super) fn validate_as(&self, what: &str) -> Result<(), String> {
        if self.keys.is_empty() || self.keys.len() != self.dims.len() {
            return Err(format!(
                "{what}: {} keys and {} dims (one dim per key, at least one key)",
                self.keys.len(),
                self.dims.len()
            ));
        }
        for (i, key) in self.keys.iter().enumerate() {
            if key.is_empty() || self.keys[..i].contains(key) {
                return Err(format!("{what}: key {key:?} is empty or repeated"));
            }
        }
        if self.dims.contains(&0) || self.dim() > MAX_PROPRIO {
            return Err(format!(
                "{what}: dims {:?} must be positive and sum to at most {MAX_PROPRIO}",
                self.dims
            ));
        }
        self.normalization
            .validate(self.dim())
            .map_err(|e| format!("{what}: {e}"))
    }
}
