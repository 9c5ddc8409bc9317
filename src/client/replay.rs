//! Steer requests made from a recorded robomimic dataset, for the main job's demo loop: each
//! request carries a real observation (the model's cameras at step t of a demo) and B plans of
//! which one is the action chunk the demonstrator actually executed from t, and the others are
//! that chunk perturbed by growing amounts. A model trained on such demos should rank the
//! demonstrated chunk near the top; an untrained one ranks it anywhere.

use crate::api::CameraImage;
use crate::data::robomimic::{self, ReadOptions};
use crate::wire::proto;
use crate::wire::{pack, raw_image};
use std::path::Path;

/// One demo, ready to serve observations from.
struct Demo {
    name: String,
    /// Per step, the model's cameras at its image size (HxWx3).
    frames: Vec<Vec<CameraImage>>,
    /// `[T, A]` raw actions, row-major.
    actions: Vec<f32>,
    /// `[T, P]` raw proprioception, row-major (empty for a bundle of cameras alone).
    proprio: Vec<f32>,
}

/// The demos of one dataset, resized to a model's image size.
pub struct DemoObservations {
    demos: Vec<Demo>,
    action_dim: usize,
    shift: Vec<f32>,
    scale: Vec<f32>,
}

/// A request and what is known about it.
pub struct DemoRequest {
    /// The request to send.
    pub request: proto::SteerRequest,
    /// Index of the demonstrated chunk among the plans.
    pub demonstrated: usize,
    /// `demo_N t=K`, for printing.
    pub label: String,
    /// The demo's name in the dataset (`demo_N`).
    pub demo: String,
    /// The demo's time step the observation is from.
    pub t: usize,
    /// The plans as sent, `[plans, horizon, action_dim]` raw actions, row-major.
    pub plans: Vec<f32>,
}

/// One answered demo request as sent and scored, for replaying its plans elsewhere (the
/// simulator's outcome of each plan from the same recorded state: `lps client --record`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct ReplayRecord {
    /// The demo loop step.
    pub step: usize,
    /// The demo's name in the dataset.
    pub demo: String,
    /// The demo's time step the observation is from.
    pub t: usize,
    /// Index of the demonstrated chunk among the plans.
    pub demonstrated: usize,
    /// `[plans, horizon, action_dim]`.
    pub shape: [usize; 3],
    /// The plans as sent (raw actions), row-major.
    pub plans: Vec<f32>,
    /// The server's score of each plan.
    pub scores: Vec<f32>,
}

impl Demo {
    /// The proprioception of step `t` (empty when the demos carry none).
    fn proprio_at(&self, t: usize) -> Vec<f32> {
        let width = self.proprio.len() / self.frames.len().max(1);
        self.proprio[t * width..(t + 1) * width].to_vec()
    }
}

impl DemoObservations {
    /// Reads every demo of `path` with `info`'s cameras, image size and action dim.
    pub fn load(path: &Path, info: &proto::ModelInfo) -> crate::Result<Self> {
        let file = path.display().to_string();
        let bad = |episode: &str, reason: String| crate::Error::data(&file, episode, reason);
        let options = ReadOptions {
            cameras: info.cameras.clone(),
            image_size: info.image_size as i64,
            with_actions: true,
            proprio: info
                .proprio
                .iter()
                .map(|p| (p.key.clone(), p.dim as usize))
                .collect(),
            targets: Vec::new(),
        };
        let episodes = robomimic::read(path, &options)?;
        let action_dim = info.action_dim as usize;
        let mut demos = Vec::with_capacity(episodes.len());
        for episode in episodes {
            let Some(actions) = &episode.actions else {
                return Err(crate::Error::missing(&episode.name, "actions"));
            };
            let dims = actions.size();
            if dims.len() != 2 || dims[1] as usize != action_dim {
                return Err(bad(
                    &episode.name,
                    format!("actions have shape {dims:?}, the model wants [T, {action_dim}]"),
                ));
            }
            let actions =
                Vec::<f32>::try_from(actions.to_kind(tch::Kind::Float).contiguous().view([-1]))
                    .map_err(|e| bad(&episode.name, format!("actions: {e}")))?;
            let frames = (0..episode.len() as i64)
                .map(|t| crate::data::frame_images(&episode.frames.get(t), &info.cameras))
                .collect();
            let proprio = match &episode.proprio {
                Some(values) => Vec::<f32>::try_from(values.contiguous().view([-1]))
                    .map_err(|e| bad(&episode.name, format!("proprio: {e}")))?,
                None => Vec::new(),
            };
            demos.push(Demo {
                name: episode.name.clone(),
                frames,
                actions,
                proprio,
            });
        }
        let (shift, scale) = crate::wire::normalization(info);
        Ok(Self {
            demos,
            action_dim,
            shift,
            scale,
        })
    }

    /// The demo and time step of demo loop step `step`.
    fn locate(&self, step: usize) -> (&Demo, usize) {
        let demo = &self.demos[step % self.demos.len()];
        let t = (step / self.demos.len() * 7 + step * 3) % demo.frames.len();
        (demo, t)
    }

    /// The frames the demonstrator's cameras saw after each of the `horizon` steps of
    /// [`Self::request`]`(step, ..)`'s demonstrated chunk (the last frame repeated past the
    /// demo's end): what the world model should imagine for that chunk.
    pub fn future_frames(&self, step: usize, horizon: usize) -> Vec<Vec<CameraImage>> {
        let (demo, t) = self.locate(step);
        (1..=horizon)
            .map(|k| demo.frames[(t + k).min(demo.frames.len() - 1)].clone())
            .collect()
    }

    /// Number of demos read.
    pub fn len(&self) -> usize {
        self.demos.len()
    }

    /// Whether no demo was read.
    pub fn is_empty(&self) -> bool {
        self.demos.is_empty()
    }

    /// The request for demo loop step `step`: demo `step % demos`, a time step that moves
    /// through the demo, `plans` plans of `horizon` steps. Plan `demonstrated` is the recorded
    /// chunk (padded with its last action past the demo's end); plan j of the others is that
    /// chunk plus uniform noise of amplitude growing from 5% to 100% of the model's
    /// normalization range, clamped to it.
    pub fn request(&self, step: usize, plans: usize, horizon: usize) -> DemoRequest {
        let (demo, t) = self.locate(step);
        let steps = demo.frames.len();
        let a = self.action_dim;
        let chunk: Vec<f32> = (0..horizon)
            .flat_map(|k| {
                let row = (t + k).min(steps - 1);
                demo.actions[row * a..(row + 1) * a].to_vec()
            })
            .collect();
        let mut next = crate::api::noise(step as u64 + 17);
        let demonstrated = (step * 37 + 5) % plans.max(1);
        let mut values = Vec::with_capacity(plans * horizon * a);
        for j in 0..plans {
            if j == demonstrated {
                values.extend_from_slice(&chunk);
                continue;
            }
            let amplitude = 0.05 + 0.95 * j as f32 / plans.max(2) as f32;
            for (i, v) in chunk.iter().enumerate() {
                let (shift, scale) = (self.shift[i % a], self.scale[i % a]);
                let perturbed = v + (next() * 2.0 - 1.0) * amplitude * scale;
                values.push(perturbed.clamp(shift - scale, shift + scale));
            }
        }
        let images = demo.frames[t].iter().cloned().map(raw_image).collect();
        let name = demo
            .name
            .rsplit(':')
            .next()
            .unwrap_or(&demo.name)
            .to_string();
        DemoRequest {
            request: proto::SteerRequest {
                work_fraction: 0.0,
                compute_budget_ms: 0.0,
                observation: Some(proto::Observation {
                    images,
                    history: Vec::new(),
                    proprio: demo.proprio_at(t),
                }),
                plans: Some(pack(&[plans, horizon, a], &values)),
            },
            demonstrated,
            label: format!("{name} t={t}"),
            demo: name,
            t,
            plans: values,
        }
    }
}

/// Rank (0 = best) of plan `index` among `scores`, ties sharing the mean of their ranks (so a
/// model that scores every plan alike ranks it in the middle, not first); `None` when the reply
/// holds no score for it.
pub fn rank_of(scores: &[f32], index: usize) -> Option<f64> {
    let own = *scores.get(index)?;
    let better = scores.iter().filter(|s| **s > own).count();
    let tied_others = scores.iter().filter(|s| **s == own).count() - 1;
    Some(better as f64 + tied_others as f64 / 2.0)
}

#[cfg(test)]
mod tests {
    use super::rank_of;

    #[test]
    fn ranks_count_strictly_better_scores() {
        assert_eq!(rank_of(&[0.1, 0.5, 0.3], 2), Some(1.0));
        assert_eq!(rank_of(&[0.5, 0.5, 0.3], 1), Some(0.5));
        assert_eq!(rank_of(&[0.2; 5], 4), Some(2.0));
        assert_eq!(rank_of(&[0.1], 3), None);
    }
}
