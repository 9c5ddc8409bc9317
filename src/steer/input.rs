//! Steering inputs as tensors: camera images resized to the model's square input. The plain
//! types and their rules live in `crate::api`; re-exported here for the scorer's callers.

pub use crate::api::rules::{validate_observation, validate_plan_shape, validate_plans};
pub use crate::api::{CameraImage, HistoryStep, Observation, Plans};
use crate::config::BundleConfig;
use crate::error::{Error, Result};
use tch::{Device, Kind, Tensor};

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
                        crate::api::rules::Rule::Camera,
                        format!("observation.{name}"),
                        "camera missing from the observation",
                    )
                })?;
            image_tensor(image, config.model.image_size, device)
        })
        .collect()
}
