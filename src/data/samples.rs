//! The policy-samples file of value training (Alg. 1 line 4: `a' ~ pi(x_t)`), written by the
//! user's policy (the Python client has a helper):
//!
//! ```text
//! samples/demo_N   float32 or float64 [T, K, h, A]   K plans of horizon h from the policy at
//!                                                    each of demo_N's T observations, in raw
//!                                                    action units (the dataset's units)
//! ```
//! Attribute-free; `demo_N` names must be those of the dataset `E`, `T` its number of steps.
//! Validated against E with errors naming the file, the key and the mismatch.

use super::DataError;
use super::Episode;
use hdf5::types::{FloatSize, TypeDescriptor};
use std::path::Path;
use tch::Tensor;

/// Per episode of E (in E's order), its policy plans `[T, K, h, A]` float32.
#[derive(Debug)]
pub struct PolicySamples {
    /// One tensor per episode.
    pub plans: Vec<Tensor>,
    /// Plans per observation, K.
    pub per_step: usize,
    /// Plan horizon, h.
    pub horizon: usize,
}

/// Reads `path` and checks it against `episodes` (E, read in demo order) and `action_dim`.
pub fn read(
    path: &Path,
    episodes: &[Episode],
    action_dim: usize,
) -> Result<PolicySamples, DataError> {
    let name = path.display().to_string();
    let file = hdf5::File::open(path).map_err(|e| {
        DataError::new(
            &name,
            "/",
            format!("cannot open as HDF5 (missing, truncated or not HDF5?): {e}"),
        )
    })?;
    let group = file.group("samples").map_err(|_| {
        DataError::new(
            &name,
            "samples",
            "missing group (samples/demo_N: [T, K, h, A])",
        )
    })?;
    let mut plans = Vec::with_capacity(episodes.len());
    let mut dims: Option<(usize, usize)> = None;
    for episode in episodes {
        let demo = episode
            .name
            .rsplit(':')
            .next()
            .unwrap_or(&episode.name)
            .to_string();
        let key = format!("samples/{demo}");
        if !group.link_exists(&demo) {
            return Err(DataError::new(
                &name,
                key,
                "missing: every demo of the dataset needs policy samples",
            ));
        }
        let ds = group
            .dataset(&demo)
            .map_err(|e| DataError::new(&name, &key, e.to_string()))?;
        let shape = ds.shape();
        let t = episode.len();
        if shape.len() != 4
            || shape[0] != t
            || shape[1] == 0
            || shape[2] == 0
            || shape[3] != action_dim
        {
            return Err(DataError::new(
                &name,
                &key,
                format!(
                    "expected [{t}, K, h, {action_dim}] (T of the dataset's {demo}, the model's action dim), got {shape:?}"
                ),
            ));
        }
        if let Some((k, h)) = dims
            && (k, h) != (shape[1], shape[2])
        {
            return Err(DataError::new(
                &name,
                &key,
                format!(
                    "K x h = {} x {} differs from the first demo's {k} x {h}",
                    shape[1], shape[2]
                ),
            ));
        }
        dims = Some((shape[1], shape[2]));
        let read_err = |e: hdf5::Error| {
            DataError::new(
                &name,
                &key,
                format!("cannot read (truncated or corrupt?): {e}"),
            )
        };
        let values: Vec<f32> = match ds
            .dtype()
            .and_then(|d| d.to_descriptor())
            .map_err(|e| DataError::new(&name, &key, e.to_string()))?
        {
            TypeDescriptor::Float(FloatSize::U4) => ds.read_raw::<f32>().map_err(read_err)?,
            TypeDescriptor::Float(FloatSize::U8) => ds
                .read_raw::<f64>()
                .map_err(read_err)?
                .into_iter()
                .map(|v| v as f32)
                .collect(),
            other => {
                return Err(DataError::new(
                    &name,
                    &key,
                    format!("expected float plans, got {other:?}"),
                ));
            }
        };
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(DataError::new(
                &name,
                &key,
                format!("value at flat index {i} is not finite"),
            ));
        }
        let dims_i: Vec<i64> = shape.iter().map(|&d| d as i64).collect();
        plans.push(Tensor::from_slice(&values).reshape(dims_i.as_slice()));
    }
    let (per_step, horizon) = dims.unwrap_or((0, 0));
    Ok(PolicySamples {
        plans,
        per_step,
        horizon,
    })
}
