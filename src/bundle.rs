//! Model bundles: a directory holding `config.json` (human-readable sizes, cameras,
//! normalization, training record) and `model.safetensors` (every weight, fp32).
//!
//! Loading refuses anything that does not match exactly: a missing or unparsable config, a
//! truncated weights file, a missing, extra, mis-shaped, mis-typed or non-finite tensor. The
//! error names the file and the tensor. Writes are atomic (temporary file + rename), so a
//! crash mid-save never leaves a half-written bundle behind.

use crate::config::BundleConfig;
use crate::error::{Error, Result};
use crate::model::{Init, WorldModel};
use safetensors::{Dtype, SafeTensors, View};
use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::path::{Path, PathBuf};
use tch::{Device, Kind, Tensor, nn};

/// File name of the config inside a bundle directory.
pub const CONFIG_FILE: &str = "config.json";
/// File name of the weights inside a bundle directory.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// The optional data bank (`lps data-bank`): `features` `[M, feat]` L2-normalized imagined end
/// states of the training data, `horizon` `[1]` the steps they were imagined over.
pub const DATA_BANK_FILE: &str = "data_bank.safetensors";

/// A loaded (or freshly initialised) model with its config and the store owning its weights.
#[derive(Debug)]
pub struct Bundle {
    /// The bundle's config.
    pub config: BundleConfig,
    /// Owns every tensor of `model`.
    pub vs: nn::VarStore,
    /// The model built from `config`, its weights in `vs`.
    pub model: WorldModel,
}

impl Bundle {
    /// A bundle with fresh random weights drawn from `seed` (see [`Init::Random`]).
    pub fn untrained(config: BundleConfig, seed: u64, device: Device) -> Result<Self> {
        config.validate().map_err(|reason| Error::Config {
            path: PathBuf::from("<new bundle>"),
            reason,
        })?;
        tch::manual_seed(seed as i64);
        let vs = nn::VarStore::new(device);
        let model = WorldModel::new(&vs.root(), &config, Init::Random);
        crate::model::sync_value_target(&vs);
        Ok(Self { config, vs, model })
    }

    /// Reads and checks a bundle directory; weights go to `device`.
    pub fn load(dir: &Path, device: Device) -> Result<Self> {
        let config = read_config(dir)?;
        let vs = nn::VarStore::new(device);
        let model = WorldModel::new(&vs.root(), &config, Init::Random);
        load_weights(&dir.join(WEIGHTS_FILE), &vs)?;
        Ok(Self { config, vs, model })
    }

    /// Writes `config.json` and `model.safetensors` into `dir` (created if needed).
    pub fn save(&self, dir: &Path) -> Result<()> {
        fs::create_dir_all(dir).map_err(|source| Error::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        let config = serde_json::to_vec_pretty(&self.config).map_err(|e| Error::Config {
            path: dir.join(CONFIG_FILE),
            reason: e.to_string(),
        })?;
        write_weights(&dir.join(WEIGHTS_FILE), &self.vs)?;
        write_atomic(&dir.join(CONFIG_FILE), &config)
    }
}

/// Rewrites `dir/config.json` with `config` (validated first), atomically.
pub fn write_config(dir: &Path, config: &BundleConfig) -> Result<()> {
    let path = dir.join(CONFIG_FILE);
    config.validate().map_err(|reason| Error::Config {
        path: path.clone(),
        reason,
    })?;
    let bytes = serde_json::to_vec_pretty(config).map_err(|e| Error::Config {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    write_atomic(&path, &bytes)
}

/// Reads and validates `dir/config.json`.
pub fn read_config(dir: &Path) -> Result<BundleConfig> {
    let path = dir.join(CONFIG_FILE);
    let text = fs::read(&path).map_err(|source| Error::Io {
        path: path.clone(),
        source,
    })?;
    parse_config(&text, &path)
}

/// Parses and validates config.json bytes (`path` only names them in errors). The fuzz
/// target `bundle_config` drives this with arbitrary bytes.
pub fn parse_config(bytes: &[u8], path: &Path) -> Result<BundleConfig> {
    let config: BundleConfig = serde_json::from_slice(bytes).map_err(|e| Error::Config {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    config.validate().map_err(|reason| Error::Config {
        path: path.to_path_buf(),
        reason,
    })?;
    Ok(config)
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    fs::write(&tmp, bytes).map_err(|source| Error::Io {
        path: tmp.clone(),
        source,
    })?;
    fs::rename(&tmp, path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// One fp32 tensor's bytes, in the form the safetensors writer takes.
struct RawTensor {
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

impl View for RawTensor {
    fn dtype(&self) -> Dtype {
        Dtype::F32
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.bytes)
    }
    fn data_len(&self) -> usize {
        self.bytes.len()
    }
}

/// Writes named tensors (any float kind, any device; stored as fp32) to a safetensors file,
/// atomically.
pub fn write_tensors(path: &Path, named: &BTreeMap<String, Tensor>) -> Result<()> {
    let mut tensors = BTreeMap::new();
    for (name, tensor) in named {
        let cpu = tensor
            .to_device(Device::Cpu)
            .to_kind(Kind::Float)
            .contiguous();
        let numel = cpu.numel();
        let mut values = vec![0f32; numel];
        cpu.f_copy_data(&mut values, numel)?;
        let bytes = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let shape = cpu.size().iter().map(|&d| d as usize).collect();
        tensors.insert(name.clone(), RawTensor { shape, bytes });
    }
    let metadata = HashMap::from([(
        "format".to_string(),
        format!("lps-{}", crate::config::FORMAT_VERSION),
    )]);
    let bytes = safetensors::serialize(tensors, Some(metadata)).map_err(|e| Error::Weights {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    write_atomic(path, &bytes)
}

/// Reads every fp32 tensor of a safetensors file (CPU), refusing truncated files.
pub fn read_tensors(path: &Path) -> Result<BTreeMap<String, Tensor>> {
    let bytes = fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let file = SafeTensors::deserialize(&bytes).map_err(|e| Error::Weights {
        path: path.to_path_buf(),
        reason: format!("not a complete safetensors file ({e}); truncated or corrupt?"),
    })?;
    let mut out = BTreeMap::new();
    for (name, view) in file.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(Error::Weights {
                path: path.to_path_buf(),
                reason: format!("tensor {name:?} is {:?}, expected F32", view.dtype()),
            });
        }
        let shape: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
        out.insert(
            name,
            Tensor::f_from_data_size(view.data(), &shape, Kind::Float)?,
        );
    }
    Ok(out)
}

fn write_weights(path: &Path, vs: &nn::VarStore) -> Result<()> {
    write_tensors(path, &vs.variables().into_iter().collect())
}

/// Fills every variable of `vs` from the safetensors file at `path`, after checking that the
/// file holds exactly those tensors with the same shapes, as finite fp32.
pub fn load_weights(path: &Path, vs: &nn::VarStore) -> Result<()> {
    load_weights_growing(path, vs, &[])
}

/// [`load_weights`], except that variables under a `fresh` prefix (e.g. `decoder.targets.`,
/// a part the file's model did not have) may be absent from the file: those keep the values
/// `vs` was built with. Every tensor the file has must still match.
pub fn load_weights_growing(path: &Path, vs: &nn::VarStore, fresh: &[&str]) -> Result<()> {
    let weights_error = |reason: String| Error::Weights {
        path: path.to_path_buf(),
        reason,
    };
    let bytes = fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let file = SafeTensors::deserialize(&bytes).map_err(|e| {
        weights_error(format!(
            "not a complete safetensors file ({e}); truncated or corrupt?"
        ))
    })?;
    let mut expected = vs.variables();
    for name in file.names() {
        if !expected.contains_key(name) {
            return Err(weights_error(format!(
                "tensor {name:?} is not part of the model its config describes"
            )));
        }
    }
    let mut names: Vec<String> = expected.keys().cloned().collect();
    names.sort();
    for name in names {
        let Some(target) = expected.remove(&name) else {
            continue;
        };
        let view = match file.tensor(&name) {
            Ok(view) => view,
            Err(_) if fresh.iter().any(|prefix| name.starts_with(prefix)) => continue,
            Err(_) => return Err(weights_error(format!("tensor {name:?} is missing"))),
        };
        let want: Vec<usize> = target.size().iter().map(|&d| d as usize).collect();
        if view.shape() != want.as_slice() {
            return Err(weights_error(format!(
                "tensor {name:?} has shape {:?}, the config needs {want:?}",
                view.shape()
            )));
        }
        if view.dtype() != Dtype::F32 {
            return Err(weights_error(format!(
                "tensor {name:?} is {:?}, expected F32",
                view.dtype()
            )));
        }
        let shape: Vec<i64> = want.iter().map(|&d| d as i64).collect();
        let source = Tensor::f_from_data_size(view.data(), &shape, Kind::Float)?;
        if source.isfinite().logical_not().any().int64_value(&[]) != 0 {
            return Err(weights_error(format!(
                "tensor {name:?} holds NaN or infinite values"
            )));
        }
        let mut target = target;
        tch::no_grad(|| target.f_copy_(&source))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Preset;

    fn tiny() -> Bundle {
        let config = BundleConfig::untrained(
            Preset::Tiny,
            Preset::Tiny.config(),
            vec!["agentview_image".into()],
            3,
            7,
        );
        Bundle::untrained(config, 7, Device::Cpu).expect("tiny bundle")
    }

    fn message(result: Result<Bundle>) -> String {
        result.expect_err("load must fail").to_string()
    }

    #[test]
    fn save_then_load_gives_identical_weights() {
        let dir = tempfile::tempdir().expect("tempdir");
        let bundle = tiny();
        bundle.save(dir.path()).expect("save");
        let loaded = Bundle::load(dir.path(), Device::Cpu).expect("load");
        assert_eq!(loaded.config, bundle.config);
        let original = bundle.vs.variables();
        for (name, tensor) in loaded.vs.variables() {
            let diff = (&tensor - &original[&name]).abs().max().double_value(&[]);
            assert_eq!(diff, 0.0, "{name}");
        }
    }

    #[test]
    fn a_truncated_weights_file_is_refused_naming_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        tiny().save(dir.path()).expect("save");
        let path = dir.path().join(WEIGHTS_FILE);
        let bytes = fs::read(&path).expect("read");
        fs::write(&path, &bytes[..bytes.len() - 100]).expect("truncate");
        let msg = message(Bundle::load(dir.path(), Device::Cpu));
        assert!(
            msg.contains("model.safetensors") && msg.contains("truncated"),
            "{msg}"
        );
    }

    #[test]
    fn a_config_that_disagrees_with_the_weights_names_the_tensor() {
        let dir = tempfile::tempdir().expect("tempdir");
        tiny().save(dir.path()).expect("save");
        let mut config = read_config(dir.path()).expect("config");
        config.action_dim = 4;
        config.normalization = crate::config::ActionNormalization::identity(4);
        fs::write(
            dir.path().join(CONFIG_FILE),
            serde_json::to_vec(&config).expect("json"),
        )
        .expect("write");
        let msg = message(Bundle::load(dir.path(), Device::Cpu));
        assert!(
            msg.contains("rssm.img_in.linear.weight") || msg.contains("flow_encoder.out"),
            "{msg}"
        );
        assert!(msg.contains("shape"), "{msg}");
    }

    #[test]
    fn a_missing_file_or_a_broken_config_is_named() {
        let dir = tempfile::tempdir().expect("tempdir");
        let msg = message(Bundle::load(dir.path(), Device::Cpu));
        assert!(msg.contains("config.json"), "{msg}");
        tiny().save(dir.path()).expect("save");
        fs::remove_file(dir.path().join(WEIGHTS_FILE)).expect("rm");
        let msg = message(Bundle::load(dir.path(), Device::Cpu));
        assert!(msg.contains("model.safetensors"), "{msg}");
        fs::write(dir.path().join(CONFIG_FILE), b"{\"format_version\": 1,").expect("write");
        let msg = message(Bundle::load(dir.path(), Device::Cpu));
        assert!(
            msg.contains("config.json") && msg.contains("invalid model config"),
            "{msg}"
        );
    }

    #[test]
    fn missing_extra_and_non_finite_tensors_are_named() {
        let dir = tempfile::tempdir().expect("tempdir");
        let bundle = tiny();
        bundle.save(dir.path()).expect("save");
        let path = dir.path().join(WEIGHTS_FILE);
        let bytes = fs::read(&path).expect("read");
        let file = SafeTensors::deserialize(&bytes).expect("parse");
        let rewrite = |skip: Option<&str>, extra: bool, poison: Option<&str>| {
            let mut tensors: BTreeMap<String, RawTensor> = BTreeMap::new();
            for (name, view) in file.tensors() {
                if Some(name.as_str()) == skip {
                    continue;
                }
                let mut data = view.data().to_vec();
                if Some(name.as_str()) == poison {
                    data[..4].copy_from_slice(&f32::NAN.to_le_bytes());
                }
                tensors.insert(
                    name,
                    RawTensor {
                        shape: view.shape().to_vec(),
                        bytes: data,
                    },
                );
            }
            if extra {
                tensors.insert(
                    "actor.weight".into(),
                    RawTensor {
                        shape: vec![1],
                        bytes: vec![0; 4],
                    },
                );
            }
            fs::write(
                &path,
                safetensors::serialize(tensors, None).expect("serialize"),
            )
            .expect("write");
        };
        rewrite(Some("value.out.bias"), false, None);
        let msg = message(Bundle::load(dir.path(), Device::Cpu));
        assert!(msg.contains("\"value.out.bias\" is missing"), "{msg}");
        rewrite(None, true, None);
        let msg = message(Bundle::load(dir.path(), Device::Cpu));
        assert!(msg.contains("actor.weight"), "{msg}");
        rewrite(None, false, Some("rssm.gru.linear.weight"));
        let msg = message(Bundle::load(dir.path(), Device::Cpu));
        assert!(
            msg.contains("rssm.gru.linear.weight") && msg.contains("NaN"),
            "{msg}"
        );
    }
}
