//! Action-free video: a folder per episode of numbered PNG/JPEG frames (e.g. human play).
//!
//! Layout: `ROOT/<episode>/<camera>/<N>.png` with one sub-folder per model camera, or
//! `ROOT/<episode>/<N>.png` when the model has a single camera. Frames are ordered by the
//! number in their file name; all frames of an episode must have the same size.

use super::{DataError, Episode, resize_frames};
use std::path::{Path, PathBuf};
use tch::Tensor;

fn frame_number(path: &Path) -> Option<u64> {
    let ext = path.extension()?.to_str()?.to_ascii_lowercase();
    if !matches!(ext.as_str(), "png" | "jpg" | "jpeg") {
        return None;
    }
    let stem = path.file_stem()?.to_str()?;
    let digits: String = stem.chars().filter(|c| c.is_ascii_digit()).collect();
    digits.parse().ok()
}

fn sorted_frames(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    let entries = std::fs::read_dir(dir).map_err(|e| {
        DataError::new(
            dir.display().to_string(),
            ".",
            format!("cannot list frames: {e}"),
        )
    })?;
    let mut frames: Vec<(u64, PathBuf)> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter_map(|p| frame_number(&p).map(|n| (n, p)))
        .collect();
    frames.sort();
    Ok(frames.into_iter().map(|(_, p)| p).collect())
}

fn read_camera(dir: &Path, image_size: i64) -> Result<Tensor, DataError> {
    let paths = sorted_frames(dir)?;
    if paths.is_empty() {
        return Err(DataError::new(
            dir.display().to_string(),
            ".",
            "empty episode: no numbered .png/.jpg frames",
        ));
    }
    let mut pixels = Vec::new();
    let mut size: Option<(u32, u32, PathBuf)> = None;
    for path in &paths {
        let image = image::open(path)
            .map_err(|e| {
                DataError::new(
                    path.display().to_string(),
                    "image",
                    format!("corrupt or unsupported image: {e}"),
                )
            })?
            .to_rgb8();
        match &size {
            Some((w, h, first)) if (*w, *h) != image.dimensions() => {
                return Err(DataError::new(
                    path.display().to_string(),
                    "image",
                    format!(
                        "is {}x{} but {} is {w}x{h}: frames of one episode must have one size",
                        image.width(),
                        image.height(),
                        first.display()
                    ),
                ));
            }
            None => size = Some((image.width(), image.height(), path.clone())),
            _ => {}
        }
        pixels.extend_from_slice(image.as_raw());
    }
    let (w, h, _) = size.unwrap_or((0, 0, PathBuf::new()));
    let frames = Tensor::from_slice(&pixels).reshape([paths.len() as i64, h as i64, w as i64, 3]);
    Ok(resize_frames(&frames, image_size))
}

/// Reads every episode folder under `root` (sorted by name).
pub fn read(root: &Path, cameras: &[String], image_size: i64) -> Result<Vec<Episode>, DataError> {
    let root_name = root.display().to_string();
    let entries = std::fs::read_dir(root)
        .map_err(|e| DataError::new(&root_name, ".", format!("cannot list episodes: {e}")))?;
    let mut dirs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    if dirs.is_empty() {
        return Err(DataError::new(&root_name, ".", "no episode folders"));
    }
    let mut episodes = Vec::new();
    for dir in dirs {
        let per_camera: Vec<Tensor> = if cameras.len() == 1 && !dir.join(&cameras[0]).is_dir() {
            vec![read_camera(&dir, image_size)?]
        } else {
            cameras
                .iter()
                .map(|camera| {
                    let sub = dir.join(camera);
                    if !sub.is_dir() {
                        return Err(DataError::new(
                            dir.display().to_string(),
                            camera.clone(),
                            "missing camera folder (one sub-folder per model camera)",
                        ));
                    }
                    read_camera(&sub, image_size)
                })
                .collect::<Result<_, _>>()?
        };
        let t = per_camera[0].size()[0];
        if let Some(bad) = per_camera.iter().position(|c| c.size()[0] != t) {
            return Err(DataError::new(
                dir.display().to_string(),
                cameras[bad].clone(),
                format!(
                    "has {} frames, the first camera {t}",
                    per_camera[bad].size()[0]
                ),
            ));
        }
        episodes.push(Episode {
            name: dir.display().to_string(),
            frames: Tensor::stack(&per_camera, 1),
            actions: None,
            proprio: None,
            targets: None,
            rewards: None,
            dones: None,
            flow: None,
        });
    }
    Ok(episodes)
}
