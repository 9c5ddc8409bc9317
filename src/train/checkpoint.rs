//! Checkpoints of a training run (`OUT/checkpoint`): the weights and optimizer state of one
//! step, and `state.json`, written last and atomically, naming the step whose files are
//! complete. Shared by the world-model loop and value training.

use super::optim::Adam;
use crate::bundle;
use std::path::{Path, PathBuf};
use tch::{Device, nn};

/// `r`, its error naming `path`.
pub(crate) fn io<T>(path: &Path, r: std::io::Result<T>) -> crate::Result<T> {
    r.map_err(|e| crate::Error::io(path, e))
}

/// Where a run under `out` keeps its checkpoint.
pub(crate) fn checkpoint_dir(out: &Path) -> PathBuf {
    out.join("checkpoint")
}

/// `checkpoint/state.json`: the step whose files are complete, and the phase that wrote them.
#[derive(serde::Serialize, serde::Deserialize)]
pub(crate) struct CheckpointState {
    pub(crate) step: u64,
    pub(crate) phase: String,
}

/// The checkpoint's `state.json` under `out`, when `resume` is asked for and there is one.
pub(crate) fn resume_state(out: &Path, resume: bool) -> crate::Result<Option<CheckpointState>> {
    let path = checkpoint_dir(out).join("state.json");
    if !(resume && path.exists()) {
        return Ok(None);
    }
    let bytes = io(&path, std::fs::read(&path))?;
    serde_json::from_slice(&bytes).map(Some).map_err(|e| {
        crate::Error::data(
            path.display().to_string(),
            ".",
            format!("not a checkpoint state: {e}"),
        )
    })
}

/// Our own JSON: serializing it cannot fail short of a bug.
pub(crate) fn to_json(value: &impl serde::Serialize) -> crate::Result<Vec<u8>> {
    serde_json::to_vec_pretty(value).map_err(|e| crate::Error::internal("JSON", e.to_string()))
}

/// Writes the weights and optimizer state of `step`, then `state.json` naming it (atomically),
/// then removes older steps' files.
pub(crate) fn save_checkpoint(
    out: &Path,
    step: u64,
    vs: &nn::VarStore,
    adam: &Adam,
    phase: &str,
) -> crate::Result<()> {
    let dir = checkpoint_dir(out);
    io(&dir, std::fs::create_dir_all(&dir))?;
    bundle::write_tensors(
        &dir.join(format!("model-{step:08}.safetensors")),
        &vs.variables().into_iter().collect(),
    )?;
    bundle::write_tensors(
        &dir.join(format!("optimizer-{step:08}.safetensors")),
        &adam.state(),
    )?;
    let state = to_json(&CheckpointState {
        step,
        phase: phase.to_string(),
    })?;
    let tmp = dir.join("state.json.tmp");
    io(&tmp, std::fs::write(&tmp, state))?;
    io(&dir, std::fs::rename(&tmp, dir.join("state.json")))?;
    for entry in io(&dir, std::fs::read_dir(&dir))?.flatten() {
        let name = entry.file_name().to_string_lossy().to_string();
        let stale = (name.starts_with("model-") || name.starts_with("optimizer-"))
            && !name.contains(&format!("{step:08}"));
        if stale {
            let _ = std::fs::remove_file(entry.path());
        }
    }
    Ok(())
}

/// Restores the weights and optimizer state that `save_checkpoint` wrote for `step`.
pub(crate) fn restore_checkpoint(
    out: &Path,
    step: u64,
    vs: &nn::VarStore,
    adam: &mut Adam,
    device: Device,
) -> crate::Result<()> {
    let dir = checkpoint_dir(out);
    bundle::load_weights(&dir.join(format!("model-{step:08}.safetensors")), vs)?;
    adam.restore(
        bundle::read_tensors(&dir.join(format!("optimizer-{step:08}.safetensors")))?,
        step,
        device,
    );
    Ok(())
}
