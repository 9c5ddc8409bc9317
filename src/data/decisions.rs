//! The decision log's files (issue 23): what `lps serve --decision-log DIR` writes and
//! `lps train-value --decisions DIR` reads back, so the value function can be finetuned on what
//! happened in deployment.
//!
//! ```text
//! DIR/decisions-<first id>.hdf5     a segment of logged decisions (written as `.partial`,
//!                                   renamed once closed: a crash loses only the open segment)
//!   decisions/<id>/<camera>         uint8 [H, W, 3]     the request's current frame, as the
//!                                                       model saw it (after shrinking)
//!   decisions/<id>/proprio          float32 [P]         its proprioception (bundles with it)
//!   decisions/<id>/plans            float32 [B, h, A]   the candidates, raw units, as sent
//!   decisions/<id>/scores           float32 [B]         the scores the server returned
//!   attributes of decisions/<id>:   chosen (u32), margin, relative_margin (f32),
//!                                   fallback (u8), unix_time_s (f64)
//! DIR/outcomes.jsonl                {"decision": id, "reward": r, "executed": k|null}, one
//!                                   line per ReportOutcome, appended as reported
//! ```

use super::DataError;
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The outcomes file's name inside a decision-log folder.
pub const OUTCOMES_FILE: &str = "outcomes.jsonl";
/// The group of the decisions inside a segment.
const GROUP: &str = "decisions";

/// One camera's frame of a decision, RGB, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The camera's name.
    pub camera: String,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// `height * width * 3` bytes.
    pub pixels: Vec<u8>,
}

/// One logged decision.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// Its id (what the answer's `decision_id` said).
    pub id: u64,
    /// The current frame, one per camera.
    pub frames: Vec<Frame>,
    /// Proprioception, raw units (empty for a bundle of cameras alone).
    pub proprio: Vec<f32>,
    /// Candidates B.
    pub count: usize,
    /// Plan horizon h.
    pub horizon: usize,
    /// Action dim A.
    pub action_dim: usize,
    /// `[B, h, A]` raw units.
    pub plans: Vec<f32>,
    /// One score per plan.
    pub scores: Vec<f32>,
    /// The chosen plan.
    pub chosen: usize,
    /// Best minus median score.
    pub margin: f32,
    /// `margin / (best - worst)`.
    pub relative_margin: f32,
    /// Whether the answer said `fallback`.
    pub fallback: bool,
    /// When it was answered, seconds since the Unix epoch.
    pub unix_time_s: f64,
}

impl Decision {
    /// Plan `index`, `[h, A]`.
    pub fn plan(&self, index: usize) -> &[f32] {
        let n = self.horizon * self.action_dim;
        &self.plans[index * n..(index + 1) * n]
    }
}

/// What came of a decision, as the client reported it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Outcome {
    /// The decision's id.
    pub decision: u64,
    /// The reward after the executed chunk.
    pub reward: f32,
    /// The plan executed, when not the chosen one.
    pub executed: Option<u32>,
}

/// An open segment: decisions are appended until [`Segment::finish`] renames it into place.
pub struct Segment {
    file: hdf5::File,
    partial: PathBuf,
    done: PathBuf,
    /// Decisions written so far.
    pub written: usize,
}

fn write_error(path: &Path, key: &str, e: impl std::fmt::Display) -> DataError {
    DataError::new(
        path.display().to_string(),
        key,
        format!("cannot write: {e}"),
    )
}

impl Segment {
    /// Creates `dir/decisions-<first_id>.hdf5.partial`.
    pub fn create(dir: &Path, first_id: u64) -> Result<Self, DataError> {
        let done = dir.join(format!("decisions-{first_id:020}.hdf5"));
        let partial = done.with_extension("hdf5.partial");
        let file = hdf5::File::create(&partial).map_err(|e| write_error(&partial, "/", e))?;
        file.create_group(GROUP)
            .map_err(|e| write_error(&partial, GROUP, e))?;
        Ok(Self {
            file,
            partial,
            done,
            written: 0,
        })
    }

    /// Appends one decision.
    pub fn append(&mut self, d: &Decision) -> Result<(), DataError> {
        let key = format!("{GROUP}/{}", d.id);
        let err = |e: hdf5::Error| write_error(&self.partial, &key, e);
        let group = self.file.create_group(&key).map_err(err)?;
        for frame in &d.frames {
            group
                .new_dataset::<u8>()
                .shape([frame.height, frame.width, 3])
                .create(frame.camera.as_str())
                .and_then(|ds| ds.write_raw(&frame.pixels))
                .map_err(err)?;
        }
        if !d.proprio.is_empty() {
            group
                .new_dataset::<f32>()
                .shape([d.proprio.len()])
                .create("proprio")
                .and_then(|ds| ds.write_raw(&d.proprio))
                .map_err(err)?;
        }
        group
            .new_dataset::<f32>()
            .shape([d.count, d.horizon, d.action_dim])
            .create("plans")
            .and_then(|ds| ds.write_raw(&d.plans))
            .map_err(err)?;
        group
            .new_dataset::<f32>()
            .shape([d.scores.len()])
            .create("scores")
            .and_then(|ds| ds.write_raw(&d.scores))
            .map_err(err)?;
        write_attr(&group, "chosen", d.chosen as u32).map_err(err)?;
        write_attr(&group, "margin", d.margin).map_err(err)?;
        write_attr(&group, "relative_margin", d.relative_margin).map_err(err)?;
        write_attr(&group, "fallback", u8::from(d.fallback)).map_err(err)?;
        write_attr(&group, "unix_time_s", d.unix_time_s).map_err(err)?;
        self.written += 1;
        Ok(())
    }

    /// Closes the file and renames it into place; returns its final path.
    pub fn finish(self) -> Result<PathBuf, DataError> {
        let Segment {
            file,
            partial,
            done,
            ..
        } = self;
        file.close().map_err(|e| write_error(&partial, "/", e))?;
        std::fs::rename(&partial, &done).map_err(|e| write_error(&done, "/", e))?;
        Ok(done)
    }
}

/// Writes the scalar attribute `name` of `group`.
fn write_attr<T: hdf5::H5Type>(group: &hdf5::Group, name: &str, value: T) -> hdf5::Result<()> {
    group.new_attr::<T>().create(name)?.write_scalar(&value)
}

/// Reads the scalar attribute `name` of `group`, naming it in the error.
fn read_attr<T: hdf5::H5Type>(group: &hdf5::Group, name: &str) -> Result<T, String> {
    group
        .attr(name)
        .and_then(|a| a.read_scalar::<T>())
        .map_err(|e| format!("attribute {name}: {e}"))
}

/// Appends `outcome` as one line to `file` (the outcomes file) and flushes it.
pub fn append_outcome(file: &mut std::fs::File, outcome: &Outcome) -> std::io::Result<()> {
    let mut line = serde_json::to_vec(outcome).map_err(std::io::Error::other)?;
    line.push(b'\n');
    file.write_all(&line)?;
    file.flush()
}

/// Every closed segment's decisions (by id) and every reported outcome (the last report of a
/// decision wins) of the decision-log folder `dir`.
pub fn read_dir(dir: &Path) -> Result<(Vec<Decision>, HashMap<u64, Outcome>), DataError> {
    let name = dir.display().to_string();
    let entries = std::fs::read_dir(dir)
        .map_err(|e| DataError::new(&name, ".", format!("cannot list the decision log: {e}")))?;
    let mut segments: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("decisions-") && n.ends_with(".hdf5"))
        })
        .collect();
    segments.sort();
    let mut decisions = Vec::new();
    for path in &segments {
        read_segment(path, &mut decisions)?;
    }
    decisions.sort_by_key(|d| d.id);
    let mut outcomes = HashMap::new();
    let outcomes_path = dir.join(OUTCOMES_FILE);
    if outcomes_path.exists() {
        let text = std::fs::read_to_string(&outcomes_path).map_err(|e| {
            DataError::new(
                outcomes_path.display().to_string(),
                ".",
                format!("cannot read: {e}"),
            )
        })?;
        for (line_no, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let outcome: Outcome = serde_json::from_str(line).map_err(|e| {
                DataError::new(
                    outcomes_path.display().to_string(),
                    format!("line {}", line_no + 1),
                    format!("not an outcome ({{\"decision\", \"reward\", \"executed\"}}): {e}"),
                )
            })?;
            outcomes.insert(outcome.decision, outcome);
        }
    }
    Ok((decisions, outcomes))
}

fn read_segment(path: &Path, out: &mut Vec<Decision>) -> Result<(), DataError> {
    let file_name = path.display().to_string();
    let file = hdf5::File::open(path)
        .map_err(|e| DataError::new(&file_name, "/", format!("cannot open as HDF5: {e}")))?;
    let group = file
        .group(GROUP)
        .map_err(|_| DataError::new(&file_name, GROUP, "missing group"))?;
    let names = group
        .member_names()
        .map_err(|e| DataError::new(&file_name, GROUP, e.to_string()))?;
    for id_text in names {
        let key = format!("{GROUP}/{id_text}");
        let bad = |reason: String| DataError::new(&file_name, &key, reason);
        let id: u64 = id_text
            .parse()
            .map_err(|_| bad("a decision's name must be its numeric id".into()))?;
        let g = group
            .group(&id_text)
            .map_err(|e| bad(format!("not a group: {e}")))?;
        let plans_ds = g
            .dataset("plans")
            .map_err(|_| bad("missing plans [B, h, A]".into()))?;
        let shape = plans_ds.shape();
        let [count, horizon, action_dim] = shape[..] else {
            return Err(bad(format!("plans must be [B, h, A], got {shape:?}")));
        };
        let plans: Vec<f32> = plans_ds
            .read_raw()
            .map_err(|e| bad(format!("plans: {e}")))?;
        let scores: Vec<f32> = g
            .dataset("scores")
            .and_then(|d| d.read_raw())
            .map_err(|e| bad(format!("scores: {e}")))?;
        if scores.len() != count || count == 0 {
            return Err(bad(format!(
                "{} scores for {count} plans (need one per plan, at least one)",
                scores.len()
            )));
        }
        let chosen = read_attr::<u32>(&g, "chosen").map_err(&bad)? as usize;
        if chosen >= count {
            return Err(bad(format!("chosen {chosen} is not one of {count} plans")));
        }
        let proprio = if g.link_exists("proprio") {
            g.dataset("proprio")
                .and_then(|d| d.read_raw())
                .map_err(|e| bad(format!("proprio: {e}")))?
        } else {
            Vec::new()
        };
        let mut frames = Vec::new();
        let members = g.member_names().map_err(|e| bad(e.to_string()))?;
        for camera in members
            .iter()
            .filter(|m| !["plans", "scores", "proprio"].contains(&m.as_str()))
        {
            let ds = g
                .dataset(camera)
                .map_err(|e| bad(format!("{camera}: {e}")))?;
            let shape = ds.shape();
            let [height, width, 3] = shape[..] else {
                return Err(bad(format!("{camera} must be [H, W, 3], got {shape:?}")));
            };
            frames.push(Frame {
                camera: camera.clone(),
                height,
                width,
                pixels: ds.read_raw().map_err(|e| bad(format!("{camera}: {e}")))?,
            });
        }
        out.push(Decision {
            id,
            frames,
            proprio,
            count,
            horizon,
            action_dim,
            plans,
            scores,
            chosen,
            margin: read_attr(&g, "margin").map_err(&bad)?,
            relative_margin: read_attr(&g, "relative_margin").map_err(&bad)?,
            fallback: read_attr::<u8>(&g, "fallback").map_err(&bad)? != 0,
            unix_time_s: read_attr(&g, "unix_time_s").map_err(&bad)?,
        });
    }
    Ok(())
}
