//! What `GetModelInfo` answers: the served bundle's contract (action dim, horizons, cameras,
//! normalization, proprioception) and the server's own limits, so a client can shape its
//! requests without reading the bundle.

use super::ServeOptions;
use super::engine::Engine;
use super::proto;

/// The `ModelInfo` of the engine's model as served under `options`.
pub(super) fn model_info(engine: &Engine, options: &ServeOptions) -> proto::ModelInfo {
    let summary = engine.summary();
    let c = &summary.config;
    proto::ModelInfo {
        action_dim: c.action_dim as u32,
        horizon: c.horizon as u32,
        max_horizon: c.max_horizon as u32,
        cameras: c.cameras.clone(),
        image_size: c.model.image_size as u32,
        max_plans_per_request: options.max_plans_per_request as u32,
        normalization: Some(proto::Normalization {
            method: c.normalization.method.clone(),
            shift: c.normalization.shift.clone(),
            scale: c.normalization.scale.clone(),
        }),
        preset: c.preset.name().to_string(),
        parameter_count: summary.parameters as u64,
        bundle_format_version: c.format_version,
        trained: c.is_trained(),
        training: match &c.training {
            crate::config::Training::Trained { phases } => {
                serde_json::to_string(phases).unwrap_or_default()
            }
            crate::config::Training::Untrained { .. } => String::new(),
        },
        plan_discount: c.plan_discount,
        precision: summary.precision.name().to_string(),
        device: summary.device.clone(),
        max_message_bytes: options.max_message_bytes as u64,
        context: c.context as u32,
        max_request_pixels: options.max_request_pixels,
        memory_budget_bytes: options.memory_budget_bytes,
        proprio: c.proprio.as_ref().map_or_else(Vec::new, |p| {
            p.keys
                .iter()
                .zip(&p.dims)
                .map(|(key, dim)| proto::ProprioKey {
                    key: key.clone(),
                    dim: *dim as u32,
                })
                .collect()
        }),
        imagination: summary.imagination.to_string(),
        proprio_normalization: c.proprio.as_ref().map(|p| proto::Normalization {
            method: p.normalization.method.clone(),
            shift: p.normalization.shift.clone(),
            scale: p.normalization.scale.clone(),
        }),
    }
}
