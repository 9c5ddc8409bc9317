//! Data sources named on the command line (`PATH[:WEIGHT]`), loaded into episodes with optical
//! flow attached: from the dataset when it carries flow, else from the flow cache, else
//! computed by `flow::estimate` and cached, so training never recomputes it.

use super::DataError;
use super::robomimic::{self, ReadOptions};
use super::{Episode, frames};
use crate::flow;
use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};
use tch::{Kind, Tensor};

/// One source of episodes with its sampling weight.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceSpec {
    /// A robomimic `.hdf5` file or a folder of episode folders.
    pub path: PathBuf,
    /// Relative sampling weight (default 1).
    pub weight: f64,
}

impl std::str::FromStr for SourceSpec {
    type Err = String;

    /// `PATH` or `PATH:WEIGHT`.
    fn from_str(text: &str) -> Result<Self, String> {
        if let Some((path, weight)) = text.rsplit_once(':')
            && let Ok(weight) = weight.parse::<f64>()
        {
            if !(weight.is_finite() && weight > 0.0) {
                return Err(format!(
                    "weight of {path} must be a positive number, got {weight}"
                ));
            }
            return Ok(Self {
                path: path.into(),
                weight,
            });
        }
        Ok(Self {
            path: text.into(),
            weight: 1.0,
        })
    }
}

/// Loaded episodes of one source.
#[derive(Debug)]
pub struct Source {
    /// What was asked for.
    pub spec: SourceSpec,
    /// Its episodes.
    pub episodes: Vec<Episode>,
}

/// What loading needs.
#[derive(Debug, Clone)]
pub struct LoadOptions {
    /// Model cameras.
    pub cameras: Vec<String>,
    /// Model image size.
    pub image_size: i64,
    /// Read actions/rewards/dones (finetuning).
    pub with_actions: bool,
    /// Attach optical flow (pretraining).
    pub with_flow: bool,
    /// Where computed flow is cached.
    pub flow_cache: PathBuf,
    /// Proprioception keys and widths to read (robomimic files only; empty: none).
    pub proprio: Vec<(String, usize)>,
    /// Training-only reconstruction target keys and widths (robomimic files only; empty:
    /// none).
    pub targets: Vec<(String, usize)>,
}

impl LoadOptions {
    /// A bundle's cameras and image size with actions, rewards and dones and no flow: what value
    /// training, the gates and the value preview read.
    pub fn actions_for(config: &crate::config::BundleConfig) -> Self {
        Self {
            cameras: config.cameras.clone(),
            image_size: config.model.image_size,
            with_actions: true,
            with_flow: false,
            flow_cache: PathBuf::new(),
            proprio: proprio_keys(config),
            targets: Vec::new(),
        }
    }
}

/// The default flow cache folder (`$LPS_DEPS` or `~/.cache/lps`, then `flow/`).
/// The proprioception keys and widths of `config` (empty for a bundle of cameras alone).
pub fn proprio_keys(config: &crate::config::BundleConfig) -> Vec<(String, usize)> {
    key_widths(config.proprio.as_ref())
}

/// The training-only reconstruction target keys and widths of `config` (empty without
/// targets).
pub fn target_keys(config: &crate::config::BundleConfig) -> Vec<(String, usize)> {
    key_widths(config.targets.as_ref())
}

fn key_widths(values: Option<&crate::config::Proprio>) -> Vec<(String, usize)> {
    values.map_or_else(Vec::new, |p| {
        p.keys.iter().cloned().zip(p.dims.iter().copied()).collect()
    })
}

pub fn default_flow_cache() -> PathBuf {
    let base = std::env::var_os("LPS_DEPS")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(std::env::var_os("HOME").unwrap_or_default()).join(".cache/lps")
        });
    base.join("flow")
}

fn cache_path(spec_path: &Path, options: &LoadOptions) -> Result<PathBuf, DataError> {
    let name = spec_path.display().to_string();
    let meta = std::fs::metadata(spec_path)
        .map_err(|e| DataError::new(&name, ".", format!("cannot stat: {e}")))?;
    let mut hasher = std::collections::hash_map::DefaultHasher::new();
    std::fs::canonicalize(spec_path)
        .unwrap_or_else(|_| spec_path.to_path_buf())
        .hash(&mut hasher);
    meta.len().hash(&mut hasher);
    meta.modified().ok().hash(&mut hasher);
    options.cameras.hash(&mut hasher);
    options.image_size.hash(&mut hasher);
    flow::ESTIMATOR_VERSION.hash(&mut hasher);
    let stem = spec_path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("data");
    Ok(options
        .flow_cache
        .join(format!("{stem}-{:016x}.safetensors", hasher.finish())))
}

/// Loads one source's episodes; attaches flow when asked (dataset flow, else cache, else
/// estimated now and cached). Returns how many episodes' flow had to be computed.
pub fn load(spec: &SourceSpec, options: &LoadOptions) -> Result<(Source, usize), DataError> {
    let path = &spec.path;
    let mut episodes = if path.is_dir() {
        if options.with_actions || !options.proprio.is_empty() || !options.targets.is_empty() {
            return Err(DataError::new(
                path.display().to_string(),
                ".",
                "a frame folder has no actions or proprioception; finetuning needs a robomimic HDF5 file",
            ));
        }
        frames::read(path, &options.cameras, options.image_size)?
    } else {
        robomimic::read(
            path,
            &ReadOptions {
                cameras: options.cameras.clone(),
                image_size: options.image_size,
                with_actions: options.with_actions,
                proprio: options.proprio.clone(),
                targets: options.targets.clone(),
            },
        )?
    };
    let mut computed = 0;
    if options.with_flow && episodes.iter().any(|e| e.flow.is_none()) {
        let cache = cache_path(path, options)?;
        let cached = std::fs::read(&cache).ok();
        let named = cached
            .as_deref()
            .and_then(|bytes| safetensors::SafeTensors::deserialize(bytes).ok());
        for (i, episode) in episodes.iter_mut().enumerate() {
            if episode.flow.is_some() {
                continue;
            }
            let key = format!("episode_{i}");
            let from_cache = named
                .as_ref()
                .and_then(|file| file.tensor(&key).ok())
                .and_then(|view| {
                    let shape: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
                    Tensor::f_from_data_size(view.data(), &shape, Kind::Float).ok()
                });
            let expected = [
                episode.len() as i64 - 1,
                2 * options.cameras.len() as i64,
                options.image_size,
                options.image_size,
            ];
            episode.flow = match from_cache {
                Some(flow) if flow.size() == expected => Some(flow),
                _ => {
                    computed += 1;
                    Some(flow::episode_flow(&episode.frames))
                }
            };
        }
        if computed > 0 {
            write_cache(&cache, &episodes).map_err(|e| {
                DataError::new(
                    cache.display().to_string(),
                    ".",
                    format!("cannot write the flow cache: {e}"),
                )
            })?;
        }
    }
    Ok((
        Source {
            spec: spec.clone(),
            episodes,
        },
        computed,
    ))
}

fn write_cache(path: &Path, episodes: &[Episode]) -> std::io::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let mut tensors = std::collections::BTreeMap::new();
    for (i, episode) in episodes.iter().enumerate() {
        if let Some(flow) = &episode.flow {
            tensors.insert(format!("episode_{i}"), flow.shallow_clone());
        }
    }
    crate::bundle::write_tensors(path, &tensors).map_err(|e| std::io::Error::other(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn source_specs_parse_paths_and_weights() {
        assert_eq!(
            "a/b.hdf5".parse::<SourceSpec>(),
            Ok(SourceSpec {
                path: "a/b.hdf5".into(),
                weight: 1.0
            })
        );
        assert_eq!(
            "a/b.hdf5:2.5".parse::<SourceSpec>(),
            Ok(SourceSpec {
                path: "a/b.hdf5".into(),
                weight: 2.5
            })
        );
        assert!(
            "a/b.hdf5:-1"
                .parse::<SourceSpec>()
                .unwrap_err()
                .contains("positive")
        );
    }

    #[test]
    fn resized_flow_is_rescaled_to_the_new_pixels() {
        let flow = Tensor::ones([1, 2, 8, 16], (Kind::Float, tch::Device::Cpu));
        let small = crate::data::resize_flow(&flow, 4);
        assert_eq!(small.size(), vec![1, 2, 4, 4]);
        assert!((small.get(0).get(0).mean(Kind::Float).double_value(&[]) - 0.25).abs() < 1e-6);
        assert!((small.get(0).get(1).mean(Kind::Float).double_value(&[]) - 0.5).abs() < 1e-6);
    }
}
