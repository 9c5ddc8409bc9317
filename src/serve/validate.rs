//! The edge: proto messages -> validated plain values, each failure an INVALID_ARGUMENT that
//! names the field, the rule and the value received. Semantic rules (action dim, horizon,
//! finite values, cameras) are the library's own `steer::input` checks, so the server and the
//! library cannot disagree.

use super::engine::Job;
use super::proto;
use crate::config::BundleConfig;
use crate::steer::input::{validate_observation, validate_plan_shape, validate_plans};
use crate::steer::{CameraImage, Observation, Plans};
use tonic::Status;

/// Request bounds beyond the model's own.
#[derive(Debug, Clone)]
pub struct Limits {
    /// Most plans one request may carry.
    pub max_plans_per_request: usize,
}

fn invalid(field: &str, reason: impl std::fmt::Display) -> Status {
    Status::invalid_argument(format!("invalid {field}: {reason}"))
}

/// A packed float32 `[B, H, A]` tensor -> plans, checked against the model and the limits.
pub fn plans(tensor: Option<&proto::Tensor>, config: &BundleConfig, limits: &Limits) -> Result<Plans, Status> {
    let tensor = tensor.ok_or_else(|| invalid("plans", "missing; send a [B, H, A] float32 tensor"))?;
    let [b, h, a] = tensor.shape.as_slice() else {
        return Err(invalid("plans.shape", format!("must be [B, H, A], got {:?}", tensor.shape)));
    };
    if let Some(d) = [b, h, a].iter().find(|&&&d| d < 0) {
        return Err(invalid("plans.shape", format!("sizes must be >= 0, got {d}")));
    }
    let (b, h, a) = (*b as usize, *h as usize, *a as usize);
    if b > limits.max_plans_per_request {
        return Err(invalid("plans.shape", format!("B = {b} exceeds the maximum of {} plans per request", limits.max_plans_per_request)));
    }
    if tensor.dtype != proto::DType::DtypeFloat32 as i32 {
        let name = proto::DType::try_from(tensor.dtype).map(|d| d.as_str_name().to_string()).unwrap_or_else(|_| tensor.dtype.to_string());
        return Err(invalid("plans.dtype", format!("must be DTYPE_FLOAT32, got {name}")));
    }
    // The shape before the bytes, so a wrong action dim is reported as such.
    validate_plan_shape(b, h, a, config).map_err(|e| Status::invalid_argument(e.to_string()))?;
    let expected = b * h * a * 4;
    if tensor.data.len() != expected {
        return Err(invalid("plans.data", format!("shape [{b}, {h}, {a}] float32 needs {expected} bytes, got {}", tensor.data.len())));
    }
    let values = tensor.data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    let plans = Plans { count: b, horizon: h, action_dim: a, values };
    validate_plans(&plans, config).map_err(|e| Status::invalid_argument(e.to_string()))?;
    Ok(plans)
}

/// One camera image (encoded PNG/JPEG or raw HxWx3) -> RGB bytes.
fn image(message: &proto::CameraImage) -> Result<CameraImage, Status> {
    let field = format!("observation.{}", message.camera);
    match &message.image {
        None => Err(invalid(&field, "no image: set `encoded` (PNG/JPEG bytes) or `raw`")),
        Some(proto::camera_image::Image::Encoded(bytes)) => {
            let decoded = image::load_from_memory(bytes).map_err(|e| invalid(&field, format!("corrupt or unsupported image bytes ({} bytes): {e}", bytes.len())))?;
            let rgb = decoded.to_rgb8();
            Ok(CameraImage { name: message.camera.clone(), height: rgb.height() as usize, width: rgb.width() as usize, pixels: rgb.into_raw() })
        }
        Some(proto::camera_image::Image::Raw(raw)) => {
            let (h, w) = (raw.height as usize, raw.width as usize);
            if raw.pixels.len() != h * w * 3 {
                return Err(invalid(&field, format!("raw image {h}x{w}x3 needs {} bytes, got {}", h * w * 3, raw.pixels.len())));
            }
            Ok(CameraImage { name: message.camera.clone(), height: h, width: w, pixels: raw.pixels.clone() })
        }
    }
}

/// An observation message -> validated images for every model camera.
pub fn observation(message: Option<&proto::Observation>, config: &BundleConfig) -> Result<Observation, Status> {
    let message = message.ok_or_else(|| invalid("observation", format!("missing; send one image per camera {:?}", config.cameras)))?;
    // Names first, so an unknown camera is reported before its bytes are decoded.
    for image in &message.images {
        if !config.cameras.contains(&image.camera) {
            return Err(invalid(&format!("observation.{}", image.camera), format!("unknown camera; the model's cameras are {:?}", config.cameras)));
        }
    }
    let cameras = message.images.iter().map(image).collect::<Result<Vec<_>, _>>()?;
    let observation = Observation { cameras };
    validate_observation(&observation, config).map_err(|e| Status::invalid_argument(e.to_string()))?;
    Ok(observation)
}

/// A Score or Steer request's parts -> a job for the engine.
pub fn job(observation_msg: Option<&proto::Observation>, plans_msg: Option<&proto::Tensor>, step_values: bool, config: &BundleConfig, limits: &Limits) -> Result<Job, Status> {
    let plans = plans(plans_msg, config, limits)?;
    let observation = observation(observation_msg, config)?;
    Ok(Job { observation, plans, step_values })
}

/// Packs `values` as a float32 tensor message of `shape`.
pub fn pack(shape: &[usize], values: &[f32]) -> proto::Tensor {
    proto::Tensor {
        shape: shape.iter().map(|&d| d as i64).collect(),
        dtype: proto::DType::DtypeFloat32 as i32,
        data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
    }
}
