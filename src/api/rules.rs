//! The input rules of steering, checked before any tensor is built; each failure names the
//! field, the rule and the value received.

use super::{CameraImage, Observation, Plans};
use crate::config::BundleConfig;
use crate::error::{Error, Result};

pub use crate::error::Rule;

/// Largest side of an image, raw or encoded, in pixels: the one bound the library's rules, the
/// server's decoding and its memory admission all apply.
pub const MAX_IMAGE_SIDE: u32 = 4096;

/// Whether a `width x height` image is within `1..=MAX_IMAGE_SIDE` on both sides.
pub fn sides_within_bounds(width: u64, height: u64) -> bool {
    let side = 1..=u64::from(MAX_IMAGE_SIDE);
    side.contains(&width) && side.contains(&height)
}

/// Checks a `[count, horizon, action_dim]` plan shape against the model.
pub fn validate_plan_shape(
    count: usize,
    horizon: usize,
    action_dim: usize,
    config: &BundleConfig,
) -> Result<()> {
    if count == 0 {
        return Err(Error::invalid(
            Rule::Shape,
            "plans.shape",
            "B (the number of plans) must be at least 1, got 0",
        ));
    }
    if horizon == 0 || horizon > config.max_horizon {
        return Err(Error::invalid(
            Rule::Horizon,
            "plans.shape",
            format!("H must be in 1..={}, got {horizon}", config.max_horizon),
        ));
    }
    if action_dim != config.action_dim {
        return Err(Error::invalid(
            Rule::ActionDim,
            "plans.shape",
            format!(
                "A must be the model's action dim {}, got {action_dim}",
                config.action_dim
            ),
        ));
    }
    Ok(())
}

/// Checks `plans` against the model's action dim and horizon bound and for finite values.
pub fn validate_plans(plans: &Plans, config: &BundleConfig) -> Result<()> {
    validate_plan_shape(plans.count, plans.horizon, plans.action_dim, config)?;
    let expected = plans.count * plans.horizon * plans.action_dim;
    if plans.values.len() != expected {
        return Err(Error::invalid(
            Rule::ByteLength,
            "plans.values",
            format!(
                "shape [{}, {}, {}] needs {expected} values, got {}",
                plans.count,
                plans.horizon,
                plans.action_dim,
                plans.values.len()
            ),
        ));
    }
    if let Some(i) = plans.values.iter().position(|v| !v.is_finite()) {
        let step = plans.horizon * plans.action_dim;
        return Err(Error::invalid(
            Rule::NotFinite,
            "plans.values",
            format!(
                "value {} at plan {}, step {}, dim {} is not finite",
                plans.values[i],
                i / step,
                (i % step) / plans.action_dim,
                i % plans.action_dim
            ),
        ));
    }
    Ok(())
}

/// Checks that `observation` and each of its history steps have exactly the model's cameras,
/// each with consistent bytes, and that every history action has the model's action dim and
/// finite values.
pub fn validate_observation(observation: &Observation, config: &BundleConfig) -> Result<()> {
    validate_cameras(&observation.cameras, config, "observation")?;
    validate_proprio(&observation.proprio, config, "observation.proprio")?;
    if observation.history.len() > crate::config::MAX_HISTORY {
        return Err(Error::invalid(
            Rule::History,
            "observation.history",
            format!(
                "at most {} steps, got {}",
                crate::config::MAX_HISTORY,
                observation.history.len()
            ),
        ));
    }
    for (k, step) in observation.history.iter().enumerate() {
        let prefix = format!("observation.history[{k}]");
        validate_cameras(&step.cameras, config, &prefix)?;
        validate_proprio(&step.proprio, config, &format!("{prefix}.proprio"))?;
        if step.action.len() != config.action_dim {
            return Err(Error::invalid(
                Rule::History,
                format!("{prefix}.action"),
                format!(
                    "needs the model's action dim {} values, got {}",
                    config.action_dim,
                    step.action.len()
                ),
            ));
        }
        if let Some(i) = step.action.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(
                Rule::NotFinite,
                format!("{prefix}.action"),
                format!("value {} at dim {i} is not finite", step.action[i]),
            ));
        }
    }
    Ok(())
}

/// Checks one step's proprioception: exactly the bundle's values, all finite (none for a
/// bundle of cameras alone).
fn validate_proprio(values: &[f32], config: &BundleConfig, field: &str) -> Result<()> {
    let Some(proprio) = &config.proprio else {
        if values.is_empty() {
            return Ok(());
        }
        return Err(Error::invalid(
            Rule::Proprio,
            field,
            format!(
                "this bundle reads no proprioception (cameras {:?} alone), got {} values",
                config.cameras,
                values.len()
            ),
        ));
    };
    if values.len() != proprio.dim() {
        return Err(Error::invalid(
            Rule::Proprio,
            field,
            format!(
                "needs the bundle's {} values ({}), got {}",
                proprio.dim(),
                proprio.layout(),
                values.len()
            ),
        ));
    }
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(Error::invalid(
            Rule::NotFinite,
            field,
            format!("value {} at index {i} is not finite", values[i]),
        ));
    }
    Ok(())
}

/// Checks one set of camera images against the model's cameras; errors name `prefix.camera`.
fn validate_cameras(cameras: &[CameraImage], config: &BundleConfig, prefix: &str) -> Result<()> {
    for (i, image) in cameras.iter().enumerate() {
        let field = format!("{prefix}.{}", image.name);
        if !config.cameras.contains(&image.name) {
            return Err(Error::invalid(
                Rule::Camera,
                field,
                format!(
                    "unknown camera; the model's cameras are {:?}",
                    config.cameras
                ),
            ));
        }
        if cameras[..i].iter().any(|other| other.name == image.name) {
            return Err(Error::invalid(Rule::Camera, field, "camera given twice"));
        }
        if !sides_within_bounds(image.width as u64, image.height as u64) {
            return Err(Error::invalid(
                Rule::Image,
                field,
                format!(
                    "image size must be in 1..={MAX_IMAGE_SIDE} per side, got {}x{}",
                    image.height, image.width
                ),
            ));
        }
        let expected = image.height * image.width * 3;
        if image.pixels.len() != expected {
            return Err(Error::invalid(
                Rule::ByteLength,
                field,
                format!(
                    "{}x{}x3 needs {expected} bytes, got {}",
                    image.height,
                    image.width,
                    image.pixels.len()
                ),
            ));
        }
    }
    for name in &config.cameras {
        if !cameras.iter().any(|image| &image.name == name) {
            return Err(Error::invalid(
                Rule::Camera,
                format!("{prefix}.{name}"),
                "camera missing from the observation",
            ));
        }
    }
    Ok(())
}
