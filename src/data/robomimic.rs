//! Reader for robomimic-layout HDF5 files: `data/demo_N/obs/<camera>` (`[T, H, W, 3]` uint8),
//! `data/demo_N/actions` (`[T, A]` float), `rewards` and `dones` (`[T]`), optionally
//! precomputed flow `data/demo_N/obs/<camera>_flow` (`[T - 1, H, W, 2]` float32, pixels,
//! (dx, dy) from frame t to t + 1; what GMFlow/RAFT exports give).
//!
//! Every failure names the file, the key, and what was expected.

use super::{DataError, Episode, resize_flow, resize_frames};
use hdf5::types::{FloatSize, IntSize, TypeDescriptor};
use std::path::Path;
use tch::{Kind, Tensor};

/// What to read.
#[derive(Debug, Clone)]
pub struct ReadOptions {
    /// Camera keys under `obs/`, in model order.
    pub cameras: Vec<String>,
    /// Square size frames are resized to.
    pub image_size: i64,
    /// Read `actions`, `rewards` and `dones` (finetuning) or ignore them (pretraining).
    pub with_actions: bool,
    /// Low-dimensional keys under `obs/` with their widths, concatenated into
    /// [`Episode::proprio`] (empty: none).
    pub proprio: Vec<(String, usize)>,
    /// Low-dimensional keys under `obs/` concatenated into [`Episode::targets`], the
    /// training-only reconstruction targets (empty: none).
    pub targets: Vec<(String, usize)>,
}

fn numbered(name: &str) -> Option<u64> {
    name.strip_prefix("demo_").and_then(|n| n.parse().ok())
}

struct Reader<'a> {
    file: &'a str,
    group: hdf5::Group,
    prefix: String,
}

impl Reader<'_> {
    fn err(&self, key: &str, reason: impl Into<String>) -> DataError {
        DataError::new(self.file, format!("{}/{key}", self.prefix), reason)
    }

    fn dataset(&self, key: &str) -> Result<hdf5::Dataset, DataError> {
        if !self.group.link_exists(key) {
            return Err(self.err(key, "missing key"));
        }
        self.group
            .dataset(key)
            .map_err(|e| self.err(key, format!("not a readable dataset: {e}")))
    }

    fn descriptor(&self, key: &str, ds: &hdf5::Dataset) -> Result<TypeDescriptor, DataError> {
        ds.dtype()
            .and_then(|t| t.to_descriptor())
            .map_err(|e| self.err(key, format!("unreadable dtype: {e}")))
    }

    /// A uint8 dataset of rank 4 with 3 channels.
    fn frames(&self, key: &str) -> Result<(Vec<u8>, Vec<usize>), DataError> {
        let ds = self.dataset(key)?;
        let shape = ds.shape();
        if shape.len() != 4 || shape[3] != 3 {
            return Err(self.err(
                key,
                format!("expected [T, H, W, 3] uint8 frames, got shape {shape:?}"),
            ));
        }
        if shape[0] == 0 {
            return Err(self.err(key, "empty episode (T = 0)"));
        }
        match self.descriptor(key, &ds)? {
            TypeDescriptor::Unsigned(IntSize::U1) => {}
            other => return Err(self.err(key, format!("expected uint8 frames, got {other:?}"))),
        }
        let data = ds.read_raw::<u8>().map_err(|e| {
            self.err(
                key,
                format!("cannot read (truncated or corrupt file?): {e}"),
            )
        })?;
        Ok((data, shape))
    }

    /// A float dataset, converted to f32, whose shape must satisfy `check`.
    fn floats(
        &self,
        key: &str,
        expect: &str,
        check: impl Fn(&[usize]) -> bool,
    ) -> Result<(Vec<f32>, Vec<usize>), DataError> {
        if !self.group.link_exists(key) {
            return Err(self.err(key, format!("missing key (expected {expect})")));
        }
        let ds = self.dataset(key)?;
        let shape = ds.shape();
        if !check(&shape) {
            return Err(self.err(key, format!("expected {expect}, got shape {shape:?}")));
        }
        let read_err = |e: hdf5::Error| {
            self.err(
                key,
                format!("cannot read (truncated or corrupt file?): {e}"),
            )
        };
        let values = match self.descriptor(key, &ds)? {
            TypeDescriptor::Float(FloatSize::U8) => ds
                .read_raw::<f64>()
                .map_err(read_err)?
                .into_iter()
                .map(|v| v as f32)
                .collect(),
            TypeDescriptor::Float(FloatSize::U4) => ds.read_raw::<f32>().map_err(read_err)?,
            TypeDescriptor::Integer(_) | TypeDescriptor::Unsigned(_) | TypeDescriptor::Boolean => {
                ds.read_raw::<i64>()
                    .map_err(read_err)?
                    .into_iter()
                    .map(|v| v as f32)
                    .collect()
            }
            other => return Err(self.err(key, format!("expected a float dataset, got {other:?}"))),
        };
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(self.err(
                key,
                format!("value {} at flat index {i} is not finite", values[i]),
            ));
        }
        Ok((values, shape))
    }
}

/// Reads every `data/demo_N` episode of `path`, in demo-number order.
pub fn read(path: &Path, options: &ReadOptions) -> Result<Vec<Episode>, DataError> {
    let file_name = path.display().to_string();
    each_demo(path, &file_name, |reader, demo| {
        read_episode(reader, demo, options)
    })
}

/// Calls `f` on every `data/demo_N` group of `path`, in demo-number order; fails on a file
/// that is not HDF5, has no `data` group or no `demo_N` episodes.
fn each_demo<T>(
    path: &Path,
    file_name: &str,
    mut f: impl FnMut(&Reader<'_>, &str) -> Result<T, DataError>,
) -> Result<Vec<T>, DataError> {
    let file = hdf5::File::open(path).map_err(|e| {
        DataError::new(
            file_name,
            "/",
            format!("cannot open as HDF5 (missing, truncated or not HDF5?): {e}"),
        )
    })?;
    let data = file.group("data").map_err(|_| {
        DataError::new(
            file_name,
            "data",
            "missing group (robomimic files keep episodes under data/demo_N)",
        )
    })?;
    let mut demos: Vec<(u64, String)> = data
        .member_names()
        .map_err(|e| DataError::new(file_name, "data", e.to_string()))?
        .into_iter()
        .filter_map(|n| numbered(&n).map(|i| (i, n)))
        .collect();
    demos.sort();
    if demos.is_empty() {
        return Err(DataError::new(file_name, "data", "no demo_N episodes"));
    }
    let mut out = Vec::with_capacity(demos.len());
    for (_, demo) in demos {
        let group = data
            .group(&demo)
            .map_err(|e| DataError::new(file_name, format!("data/{demo}"), e.to_string()))?;
        let reader = Reader {
            file: file_name,
            group,
            prefix: format!("data/{demo}"),
        };
        out.push(f(&reader, &demo)?);
    }
    Ok(out)
}

/// Reads one low-dimensional observation `data/demo_N/obs/<key>` (`[T, D]` float, e.g.
/// `robot0_eef_pos` or robomimic's `object`) of every episode, in demo-number order (the order
/// of `read`), as `[T, D]` f32 tensors.
pub fn read_low_dim(path: &Path, key: &str) -> Result<Vec<Tensor>, DataError> {
    let file_name = path.display().to_string();
    each_demo(path, &file_name, |reader, _| {
        let (values, shape) = reader.floats(&format!("obs/{key}"), "[T, D] floats", |s| {
            s.len() == 2 && s[0] > 0 && s[1] > 0
        })?;
        Ok(Tensor::from_slice(&values).reshape([shape[0] as i64, shape[1] as i64]))
    })
}

fn read_episode(
    reader: &Reader<'_>,
    demo: &str,
    options: &ReadOptions,
) -> Result<Episode, DataError> {
    let mut cameras = Vec::new();
    let mut flows = Vec::new();
    let mut steps: Option<(usize, String)> = None;
    for camera in &options.cameras {
        let key = format!("obs/{camera}");
        let (pixels, shape) = reader.frames(&key)?;
        if let Some((t, first)) = &steps {
            if *t != shape[0] {
                return Err(
                    reader.err(&key, format!("has {} frames but {first} has {t}", shape[0]))
                );
            }
        } else {
            steps = Some((shape[0], key.clone()));
        }
        let dims: Vec<i64> = shape.iter().map(|&d| d as i64).collect();
        let frames = Tensor::from_slice(&pixels).reshape(dims.as_slice());
        cameras.push(resize_frames(&frames, options.image_size));
        let flow_key = format!("obs/{camera}_flow");
        if reader.group.link_exists(&flow_key) {
            let (h, w) = (shape[1], shape[2]);
            let t = shape[0];
            let (values, _) = reader.floats(
                &flow_key,
                &format!("[{}, {h}, {w}, 2] float32 flow", t - 1),
                |s| s == [t - 1, h, w, 2],
            )?;
            let flow = Tensor::from_slice(&values)
                .reshape([t as i64 - 1, h as i64, w as i64, 2])
                .permute([0, 3, 1, 2]);
            flows.push(resize_flow(&flow, options.image_size));
        }
    }
    let (t, _) = steps.ok_or_else(|| reader.err("obs", "no cameras requested"))?;
    let frames = Tensor::stack(&cameras, 1);
    let flow = if flows.len() == options.cameras.len() {
        Some(Tensor::cat(&flows, 1))
    } else {
        None
    };
    let proprio = low_dim(reader, t, &options.proprio, "the bundle's proprio")?;
    let targets = low_dim(reader, t, &options.targets, "the bundle's targets")?;
    let (mut actions, mut rewards, mut dones) = (None, None, None);
    if options.with_actions {
        let (a, shape) = reader.floats("actions", &format!("[{t}, A] float actions"), |s| {
            s.len() == 2 && s[0] == t && s[1] > 0
        })?;
        actions = Some(Tensor::from_slice(&a).reshape([t as i64, shape[1] as i64]));
        let (r, _) = reader.floats("rewards", &format!("[{t}] rewards"), |s| s == [t])?;
        rewards = Some(Tensor::from_slice(&r));
        let (d, _) = reader.floats("dones", &format!("[{t}] dones"), |s| s == [t])?;
        dones = Some(Tensor::from_slice(&d));
    }
    Ok(Episode {
        name: format!("{}:{demo}", reader.file),
        frames,
        proprio,
        targets,
        actions,
        rewards,
        dones,
        flow: flow.map(|f| f.to_kind(Kind::Float)),
    })
}

/// The `[T, sum of dims]` concatenation of `keys` (`obs/<key>`, `[T, dim]` each), or `None`
/// when no key is asked for; `role` names them in errors.
fn low_dim(
    reader: &Reader,
    t: usize,
    keys: &[(String, usize)],
    role: &str,
) -> Result<Option<Tensor>, DataError> {
    if keys.is_empty() {
        return Ok(None);
    }
    let mut parts = Vec::with_capacity(keys.len());
    for (key, dim) in keys {
        let (values, _) = reader.floats(
            &format!("obs/{key}"),
            &format!("[{t}, {dim}] floats ({role})"),
            |s| s == [t, *dim],
        )?;
        parts.push(Tensor::from_slice(&values).reshape([t as i64, *dim as i64]));
    }
    Ok(Some(Tensor::cat(&parts, 1)))
}
