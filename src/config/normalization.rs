//! The affine map between raw units (a policy's actions, a robot's proprioception) and the
//! model's normalized ones, with the statistics that make it and the checks a bundle's copy
//! must pass.

use serde::{Deserialize, Serialize};

/// Affine map between raw values (a policy's actions, a robot's proprioception) and the
/// model's normalized units: `normalized = (raw - shift) / scale`, per dimension.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    /// How the statistics were made: `identity`, `minmax` (to [-1, 1]) or `meanstd`.
    pub method: String,
    /// Subtracted from each raw dimension.
    pub shift: Vec<f32>,
    /// Each shifted dimension is divided by this (always > 0).
    pub scale: Vec<f32>,
}

/// The normalization of a bundle's actions (the name its older callers know).
pub type ActionNormalization = Normalization;

impl Normalization {
    /// The identity map for `dim` action dimensions (an untrained bundle's default).
    pub fn identity(dim: usize) -> Self {
        Self {
            method: "identity".into(),
            shift: vec![0.0; dim],
            scale: vec![1.0; dim],
        }
    }

    /// Min/max statistics mapping `[low, high]` onto `[-1, 1]` per dimension; a constant
    /// dimension (high == low) gets scale 1 so it maps to 0 rather than dividing by zero.
    pub fn min_max(low: &[f32], high: &[f32]) -> Self {
        let shift = low.iter().zip(high).map(|(l, h)| 0.5 * (l + h)).collect();
        let scale = low
            .iter()
            .zip(high)
            .map(|(l, h)| if h > l { 0.5 * (h - l) } else { 1.0 })
            .collect();
        Self {
            method: "minmax".into(),
            shift,
            scale,
        }
    }

    /// Number of action dimensions.
    pub fn dim(&self) -> usize {
        self.shift.len()
    }

    /// Raw action units -> model units, in place over rows of `dim()` values.
    pub fn normalize(&self, raw: &mut [f32]) {
        let dim = self.dim();
        for (i, value) in raw.iter_mut().enumerate() {
            let d = i % dim;
            *value = (*value - self.shift[d]) / self.scale[d];
        }
    }

    /// Model units -> raw action units, in place (the inverse of [`Self::normalize`]).
    pub fn denormalize(&self, normalized: &mut [f32]) {
        let dim = self.dim();
        for (i, value) in normalized.iter_mut().enumerate() {
            let d = i % dim;
            *value = *value * self.scale[d] + self.shift[d];
        }
    }

    pub(super) fn validate(&self, action_dim: usize) -> Result<(), String> {
        if self.shift.len() != action_dim || self.scale.len() != action_dim {
            return Err(format!(
                "normalization has {} shifts and {} scales, action_dim is {action_dim}",
                self.shift.len(),
                self.scale.len()
            ));
        }
        if let Some(d) = self.shift.iter().position(|v| !v.is_finite()) {
            return Err(format!("normalization shift[{d}] is not finite"));
        }
        if let Some(d) = self.scale.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(format!(
                "normalization scale[{d}] = {} must be finite and > 0",
                self.scale[d]
            ));
        }
        Ok(())
    }
}
