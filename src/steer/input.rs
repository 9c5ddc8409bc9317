//! Steering inputs as tensors: camera images resized to the model's square input. The plain
//! types and their rules live in `crate::api`; re-exported here for the scorer's callers.

pub use crate::api::rules::{validate_observation, validate_plan_shape, validate_plans};
pub use crate::api::{CameraImage, HistoryStep, Observation, Plans};
use crate::config::BundleConfig;
use crate::error::{Error, Result};
use tch::{Device, Kind, Tensor};

/// One image -> `[1, 3, size, size]` float in [-0.5, 0.5]. An image larger than the model's
/// input on either side is first shrunk in uint8 ([`shrink_image`], as training's frames are);
/// a smaller one is upsampled bilinearly in float.
pub fn image_tensor(image: &CameraImage, size: i64, device: Device) -> Result<Tensor> {
    let shrunk;
    let image = if needs_shrinking(image, size) {
        shrunk = shrink_image(image, size)?;
        &shrunk
    } else {
        image
    };
    let (h, w) = (image.height as i64, image.width as i64);
    let pixels = Tensor::f_from_slice(&image.pixels)?
        .f_reshape([1, h, w, 3])?
        .permute([0, 3, 1, 2])
        .to_device(device);
    let mut x = pixels.to_kind(Kind::Float) / 255.0;
    if h != size || w != size {
        x = x.f_upsample_bilinear2d([size, size], false, None, None)?;
    }
    Ok(x - 0.5)
}

fn needs_shrinking(image: &CameraImage, size: i64) -> bool {
    image.height as i64 > size || image.width as i64 > size
}

/// An image larger than `size` on either side -> `size x size`, antialiased bilinear on the
/// uint8 pixels (libtorch's channels-last uint8 kernel: no float copy of a large frame, ~8x
/// faster than the float path, within one grey level of it). Other images are returned as
/// they are.
pub fn shrink_image(image: &CameraImage, size: i64) -> Result<CameraImage> {
    if !needs_shrinking(image, size) {
        return Ok(image.clone());
    }
    let (h, w) = (image.height as i64, image.width as i64);
    let small = Tensor::f_from_slice(&image.pixels)?
        .f_reshape([1, h, w, 3])?
        .permute([0, 3, 1, 2])
        .f_internal_upsample_bilinear2d_aa([size, size], false, None, None)?
        .permute([0, 2, 3, 1])
        .contiguous();
    Ok(CameraImage {
        name: image.name.clone(),
        height: size as usize,
        width: size as usize,
        pixels: Vec::<u8>::try_from(small.f_view([-1])?)?,
    })
}

/// Shrinks every image of `observation` (current frame and history) that is larger than the
/// model's `size` to it, with [`shrink_image`]: what scoring would do, done ahead (the server
/// calls it while decoding, off the model thread, so a queued job holds model-size frames).
pub fn shrink_observation(observation: &mut Observation, size: usize) -> Result<()> {
    let size = size as i64;
    for image in observation.images_mut() {
        if needs_shrinking(image, size) {
            *image = shrink_image(image, size)?;
        }
    }
    Ok(())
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

/// One step's proprioception (checked by the rules: the bundle's width) -> `[1, P]` in model
/// units; `None` for a bundle of cameras alone.
pub fn proprio_tensor(values: &[f32], config: &BundleConfig) -> Result<Option<Tensor>> {
    let Some(proprio) = &config.proprio else {
        return Ok(None);
    };
    let mut normalized = values.to_vec();
    proprio.normalization.normalize(&mut normalized);
    Ok(Some(
        Tensor::f_from_slice(&normalized)?.f_reshape([1, proprio.dim() as i64])?,
    ))
}

/// Rows of proprioception (one per step) -> `[N, P]` in model units on `device` in `kind`;
/// `None` for a bundle of cameras alone.
pub fn proprio_rows<'a>(
    rows: impl Iterator<Item = &'a [f32]>,
    config: &BundleConfig,
    device: Device,
    kind: Kind,
) -> Result<Option<Tensor>> {
    if config.proprio.is_none() {
        return Ok(None);
    }
    let parts: Vec<Tensor> = rows
        .map(|values| proprio_tensor(values, config))
        .collect::<Result<Vec<_>>>()?
        .into_iter()
        .flatten()
        .collect();
    Ok(Some(Tensor::cat(&parts, 0).to_device(device).to_kind(kind)))
}
