//! The edge: proto messages -> validated `api` values, each failure an INVALID_ARGUMENT that
//! names the field, the rule and the value received. Semantic rules (action dim, horizon,
//! finite values, cameras) are `api::rules`, the checks the library applies too, so the server
//! and the library cannot disagree.

use super::engine::Job;
use super::proto;
use crate::api::rules::{Rule, validate_plan_shape};
use crate::api::{
    Asks, BudgetMs, CameraImage, Checked, HistoryStep, Observation, Plans, WorkFraction,
};
use crate::config::BundleConfig;
use tonic::Status;

/// Request bounds beyond the model's own.
#[derive(Debug, Clone)]
pub struct Limits {
    /// Most plans one request may carry.
    pub max_plans_per_request: usize,
    /// Honour the `lps-inject-fault` request metadata (fault drills only).
    pub allow_fault_injection: bool,
    /// Most pixels over all of one request's images (current frame and history).
    pub max_request_pixels: u64,
}

/// The default of [`Limits::max_request_pixels`]: two cameras at the largest side.
pub const DEFAULT_MAX_REQUEST_PIXELS: u64 = 2 * (MAX_IMAGE_SIDE as u64) * (MAX_IMAGE_SIDE as u64);

pub use crate::api::rules::{MAX_IMAGE_SIDE, sides_within_bounds};

/// The metadata key that carries the broken rule's name with an INVALID_ARGUMENT (clients
/// read it; the service counts it in `lps_invalid_requests_total{rule}`).
pub const RULE_METADATA: &str = "lps-rule";

/// INVALID_ARGUMENT with `message`, the rule's name in [`RULE_METADATA`].
pub fn invalid_status(rule: Rule, message: String) -> Status {
    let mut status = Status::invalid_argument(message);
    status.metadata_mut().insert(
        RULE_METADATA,
        tonic::metadata::MetadataValue::from_static(rule.name()),
    );
    status
}

fn invalid(rule: Rule, field: &str, reason: impl std::fmt::Display) -> Status {
    invalid_status(rule, format!("invalid {field}: {reason}"))
}

/// A library validation error as a status (its rule kept); anything else is a server fault.
fn from_rule_error(e: crate::Error) -> Status {
    match e {
        crate::Error::InvalidInput { rule, .. } => invalid_status(rule, e.to_string()),
        other => Status::internal(other.to_string()),
    }
}

/// A packed float32 `[B, H, A]` tensor -> plans: the shape against the model and the limits
/// before any byte is read (the values are checked with the rest in [`job`]).
fn plans(
    tensor: Option<&proto::Tensor>,
    config: &BundleConfig,
    limits: &Limits,
) -> Result<Plans, Status> {
    let tensor = tensor.ok_or_else(|| {
        invalid(
            Rule::Missing,
            "plans",
            "missing; send a [B, H, A] float32 tensor",
        )
    })?;
    let [b, h, a] = tensor.shape.as_slice() else {
        return Err(invalid(
            Rule::Shape,
            "plans.shape",
            format!("must be [B, H, A], got {:?}", tensor.shape),
        ));
    };
    if let Some(d) = [b, h, a].iter().find(|&&&d| d < 0) {
        return Err(invalid(
            Rule::Shape,
            "plans.shape",
            format!("sizes must be >= 0, got {d}"),
        ));
    }
    let (b, h, a) = (*b as usize, *h as usize, *a as usize);
    if b > limits.max_plans_per_request {
        return Err(invalid(
            Rule::TooManyPlans,
            "plans.shape",
            format!(
                "B = {b} exceeds the maximum of {} plans per request",
                limits.max_plans_per_request
            ),
        ));
    }
    if tensor.dtype != proto::DType::DtypeFloat32 as i32 {
        let name = proto::DType::try_from(tensor.dtype)
            .map(|d| d.as_str_name().to_string())
            .unwrap_or_else(|_| tensor.dtype.to_string());
        return Err(invalid(
            Rule::Dtype,
            "plans.dtype",
            format!("must be DTYPE_FLOAT32, got {name}"),
        ));
    }
    // The shape before the bytes, so a wrong action dim is reported as such.
    validate_plan_shape(b, h, a, config).map_err(from_rule_error)?;
    let expected = b * h * a * 4;
    if tensor.data.len() != expected {
        return Err(invalid(
            Rule::ByteLength,
            "plans.data",
            format!(
                "shape [{b}, {h}, {a}] float32 needs {expected} bytes, got {}",
                tensor.data.len()
            ),
        ));
    }
    let values = tensor
        .data
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    Ok(Plans {
        count: b,
        horizon: h,
        action_dim: a,
        values,
    })
}

/// One camera image of the current frame (encoded PNG/JPEG or raw HxWx3) -> RGB bytes.
fn image(message: &proto::CameraImage) -> Result<CameraImage, Status> {
    image_at("observation", message)
}

/// Refuses a request whose images declare more pixels in all (current frame and history, from
/// their headers, before any decoding) than `limits` allow: INVALID_ARGUMENT, rule
/// `too_many_pixels`.
pub fn check_declared_pixels(pixels: u64, limits: &Limits) -> Result<(), Status> {
    if pixels <= limits.max_request_pixels {
        return Ok(());
    }
    Err(invalid_status(
        Rule::TooManyPixels,
        format!(
            "invalid observation: its images declare {pixels} pixels in all (current frame and history), more than the {} allowed per request",
            limits.max_request_pixels
        ),
    ))
}

/// One camera image -> RGB bytes; errors name `prefix.camera`.
fn image_at(prefix: &str, message: &proto::CameraImage) -> Result<CameraImage, Status> {
    let field = format!("{prefix}.{}", message.camera);
    match &message.image {
        None => Err(invalid(
            Rule::Missing,
            &field,
            "no image: set `encoded` (PNG/JPEG bytes) or `raw`",
        )),
        Some(proto::camera_image::Image::Encoded(bytes)) => {
            let rgb =
                decode_bounded(bytes).map_err(|reason| invalid(Rule::Image, &field, reason))?;
            Ok(CameraImage {
                name: message.camera.clone(),
                height: rgb.height() as usize,
                width: rgb.width() as usize,
                pixels: rgb.into_raw(),
            })
        }
        Some(proto::camera_image::Image::Raw(raw)) => {
            if !sides_within_bounds(raw.width.into(), raw.height.into()) {
                return Err(invalid(
                    Rule::Image,
                    &field,
                    format!(
                        "raw image {}x{} is outside 1..={MAX_IMAGE_SIDE} per side",
                        raw.height, raw.width
                    ),
                ));
            }
            let (h, w) = (raw.height as usize, raw.width as usize);
            if raw.pixels.len() != h * w * 3 {
                return Err(invalid(
                    Rule::ByteLength,
                    &field,
                    format!(
                        "raw image {h}x{w}x3 needs {} bytes, got {}",
                        h * w * 3,
                        raw.pixels.len()
                    ),
                ));
            }
            Ok(CameraImage {
                name: message.camera.clone(),
                height: h,
                width: w,
                pixels: raw.pixels.clone(),
            })
        }
    }
}

/// Decodes PNG/JPEG bytes to RGB, reading the declared size from the header first: an image
/// that declares more than [`MAX_IMAGE_SIDE`] per side is refused before any pixel buffer is
/// allocated (a few hundred bytes can declare gigapixels), and the decoder itself runs under
/// allocation limits too.
fn decode_bounded(bytes: &[u8]) -> Result<image::RgbImage, String> {
    let corrupt = |e: image::ImageError| {
        format!(
            "corrupt or unsupported image bytes ({} bytes): {e}",
            bytes.len()
        )
    };
    let reader = || {
        image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| format!("unreadable image bytes: {e}"))
    };
    let (w, h) = reader()?.into_dimensions().map_err(corrupt)?;
    if !sides_within_bounds(w.into(), h.into()) {
        return Err(format!(
            "the image declares {w}x{h} pixels; each side must be in 1..={MAX_IMAGE_SIDE}"
        ));
    }
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_IMAGE_SIDE);
    limits.max_image_height = Some(MAX_IMAGE_SIDE);
    limits.max_alloc = Some(u64::from(MAX_IMAGE_SIDE) * u64::from(MAX_IMAGE_SIDE) * 8);
    let mut decoder = reader()?;
    decoder.limits(limits);
    Ok(decoder.decode().map_err(corrupt)?.to_rgb8())
}

/// An observation message -> decoded images (camera names and history length checked before
/// any image is decoded; the rest in [`job`]).
fn observation(
    message: Option<&proto::Observation>,
    config: &BundleConfig,
) -> Result<Observation, Status> {
    let message = message.ok_or_else(|| {
        invalid(
            Rule::Missing,
            "observation",
            format!("missing; send one image per camera {:?}", config.cameras),
        )
    })?;
    // Names first, so an unknown camera is reported before its bytes are decoded.
    for image in &message.images {
        if !config.cameras.contains(&image.camera) {
            return Err(invalid(
                Rule::Camera,
                &format!("observation.{}", image.camera),
                format!(
                    "unknown camera; the model's cameras are {:?}",
                    config.cameras
                ),
            ));
        }
    }
    if message.history.len() > crate::config::MAX_HISTORY {
        return Err(invalid(
            Rule::History,
            "observation.history",
            format!(
                "at most {} steps, got {}",
                crate::config::MAX_HISTORY,
                message.history.len()
            ),
        ));
    }
    for (k, step) in message.history.iter().enumerate() {
        if let Some(unknown) = step
            .images
            .iter()
            .find(|i| !config.cameras.contains(&i.camera))
        {
            return Err(invalid(
                Rule::Camera,
                &format!("observation.history[{k}].{}", unknown.camera),
                format!(
                    "unknown camera; the model's cameras are {:?}",
                    config.cameras
                ),
            ));
        }
    }
    let cameras = message
        .images
        .iter()
        .map(image)
        .collect::<Result<Vec<_>, _>>()?;
    let history = message
        .history
        .iter()
        .enumerate()
        .map(|(k, step)| {
            let prefix = format!("observation.history[{k}]");
            let cameras = step
                .images
                .iter()
                .map(|m| image_at(&prefix, m))
                .collect::<Result<Vec<_>, _>>()?;
            Ok(HistoryStep {
                cameras,
                action: step.action.clone(),
                proprio: step.proprio.clone(),
            })
        })
        .collect::<Result<Vec<_>, Status>>()?;
    Ok(Observation {
        cameras,
        history,
        proprio: message.proprio.clone(),
    })
}

/// A request's `work_fraction` -> its compute budget (`None`: exact); INVALID_ARGUMENT with
/// rule `work_fraction` for a negative or non-finite one.
pub fn work_fraction(fraction: f32) -> Result<Option<WorkFraction>, Status> {
    WorkFraction::new(fraction).map_err(from_rule_error)
}

/// A request's `compute_budget_ms` (beside its `work_fraction`) -> its budget in milliseconds
/// (`None`: none); INVALID_ARGUMENT with rule `compute_budget_ms` for a negative or non-finite
/// one, or one sent together with a work fraction.
pub fn budget_ms(ms: f32, work_fraction: f32) -> Result<Option<BudgetMs>, Status> {
    BudgetMs::new(ms, work_fraction).map_err(from_rule_error)
}

/// A Score or Steer request's parts -> a job for the engine: decoded, then checked against
/// the model's input rules once ([`Checked::new`]), which the backend trusts; asking `asks`
/// of the scorer.
pub fn job(
    observation_msg: Option<&proto::Observation>,
    plans_msg: Option<&proto::Tensor>,
    step_values: bool,
    asks: Asks,
    config: &BundleConfig,
    limits: &Limits,
) -> Result<Job, Status> {
    let plans = plans(plans_msg, config, limits)?;
    let observation = observation(observation_msg, config)?;
    Ok(Job {
        input: Checked::new(observation, plans, config)
            .map_err(from_rule_error)?
            .asking(asks),
        step_values,
        budget_ms: None,
        inject_fault: false,
        charge: None,
    })
}

#[cfg(test)]
mod tests;
