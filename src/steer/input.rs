//! Plain-Rust inputs of steering, their validation, and their conversion to tensors.
//!
//! Every check happens before any tensor is built, and each failure names the field, the rule
//! and the value received.

use crate::config::BundleConfig;
use crate::error::{Error, Result};
use tch::{Device, Kind, Tensor};

/// One camera's image: `height x width x 3` RGB bytes, row-major. Any size: it is resized to
/// the model's square input.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraImage {
    /// The camera name, one of the model's (e.g. `agentview_image`).
    pub name: String,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// `height * width * 3` bytes.
    pub pixels: Vec<u8>,
}

/// The robot's current observation: one image per model camera (order does not matter), and
/// optionally the steps just before it.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Observation {
    /// The images, one per camera.
    pub cameras: Vec<CameraImage>,
    /// Recent steps, oldest first, ending with the step just before `cameras`; the start state
    /// of imagination is filtered over them (empty: the current frame alone).
    pub history: Vec<HistoryStep>,
}

impl Observation {
    /// The current frame alone, no history.
    pub fn current(cameras: Vec<CameraImage>) -> Self {
        Self {
            cameras,
            history: Vec::new(),
        }
    }
}

/// One earlier step: an image per model camera and the action then executed (raw units).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct HistoryStep {
    /// The images, one per camera.
    pub cameras: Vec<CameraImage>,
    /// The executed action, `action_dim` values in the policy's raw units.
    pub action: Vec<f32>,
}

/// B candidate plans of H actions of A dims in the policy's raw action units, row-major
/// `[B, H, A]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Plans {
    /// B, the number of plans.
    pub count: usize,
    /// H, actions per plan.
    pub horizon: usize,
    /// A, values per action.
    pub action_dim: usize,
    /// `count * horizon * action_dim` values.
    pub values: Vec<f32>,
}

impl Plans {
    /// The values of plan `index` (`horizon * action_dim` of them).
    pub fn plan(&self, index: usize) -> &[f32] {
        let len = self.horizon * self.action_dim;
        &self.values[index * len..(index + 1) * len]
    }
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
            "plans.shape",
            "B (the number of plans) must be at least 1, got 0",
        ));
    }
    if horizon == 0 || horizon > config.max_horizon {
        return Err(Error::invalid(
            "plans.shape",
            format!("H must be in 1..={}, got {horizon}", config.max_horizon),
        ));
    }
    if action_dim != config.action_dim {
        return Err(Error::invalid(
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
    if observation.history.len() > crate::config::MAX_HISTORY {
        return Err(Error::invalid(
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
        if step.action.len() != config.action_dim {
            return Err(Error::invalid(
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
                format!("{prefix}.action"),
                format!("value {} at dim {i} is not finite", step.action[i]),
            ));
        }
    }
    Ok(())
}

/// Checks one set of camera images against the model's cameras; errors name `prefix.camera`.
fn validate_cameras(cameras: &[CameraImage], config: &BundleConfig, prefix: &str) -> Result<()> {
    for (i, image) in cameras.iter().enumerate() {
        let field = format!("{prefix}.{}", image.name);
        if !config.cameras.contains(&image.name) {
            return Err(Error::invalid(
                field,
                format!(
                    "unknown camera; the model's cameras are {:?}",
                    config.cameras
                ),
            ));
        }
        if cameras[..i].iter().any(|other| other.name == image.name) {
            return Err(Error::invalid(field, "camera given twice"));
        }
        if image.height == 0 || image.width == 0 || image.height > 4096 || image.width > 4096 {
            return Err(Error::invalid(
                field,
                format!(
                    "image size must be in 1..=4096 per side, got {}x{}",
                    image.height, image.width
                ),
            ));
        }
        let expected = image.height * image.width * 3;
        if image.pixels.len() != expected {
            return Err(Error::invalid(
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
                format!("{prefix}.{name}"),
                "camera missing from the observation",
            ));
        }
    }
    Ok(())
}

/// One image -> `[1, 3, size, size]` float in [-0.5, 0.5] (bilinear, antialiased when shrinking).
pub fn image_tensor(image: &CameraImage, size: i64, device: Device) -> Result<Tensor> {
    let (h, w) = (image.height as i64, image.width as i64);
    let pixels = Tensor::f_from_slice(&image.pixels)?
        .f_reshape([1, h, w, 3])?
        .permute([0, 3, 1, 2])
        .to_device(device);
    let mut x = pixels.to_kind(Kind::Float) / 255.0;
    if h != size || w != size {
        x = if h > size || w > size {
            x.f_internal_upsample_bilinear2d_aa([size, size], false, None, None)?
        } else {
            x.f_upsample_bilinear2d([size, size], false, None, None)?
        };
    }
    Ok(x - 0.5)
}

/// The model's cameras of one observation's current frame, each `[1, 3, S, S]`, in the model's
/// camera order.
pub fn observation_tensors(
    observation: &Observation,
    config: &BundleConfig,
    device: Device,
) -> Result<Vec<Tensor>> {
    camera_tensors(&observation.cameras, config, device)
}

/// The model's cameras of one set of images, each `[1, 3, S, S]`, in the model's camera order.
pub fn camera_tensors(
    cameras: &[CameraImage],
    config: &BundleConfig,
    device: Device,
) -> Result<Vec<Tensor>> {
    config
        .cameras
        .iter()
        .map(|name| {
            let image = cameras
                .iter()
                .find(|image| &image.name == name)
                .ok_or_else(|| {
                    Error::invalid(
                        format!("observation.{name}"),
                        "camera missing from the observation",
                    )
                })?;
            image_tensor(image, config.model.image_size, device)
        })
        .collect()
}
