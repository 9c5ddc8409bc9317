//! Value training on a decision log (`lps train-value --decisions DIR`, issue 23): what the
//! server decided in deployment and what came of it, read back as Alg. 1's inputs.
//!
//! Each logged decision with a reported outcome is one window: its frame is `x_t`, the plan the
//! robot executed (the chosen one, or the `executed` one the client reported) is the data's
//! `a_{t:t+h}`, the reward arrives at the window's last step (`r_{t+h-1}`, the chunk's outcome;
//! zero before it), and the decision's candidates are the policy's plans `a'`. Only the
//! decision's own frame is known (the robot's frames between decisions never reach the
//! server), so every window starts at that frame: `--context` must be 1, and the horizon at
//! most the logged plans'. Decisions without an outcome, or with plans shorter than the
//! horizon, are skipped and counted.

use crate::config::BundleConfig;
use crate::data::decisions::{self, Decision};
use crate::data::samples::PolicySamples;
use crate::data::source::{Source, SourceSpec};
use crate::data::{Episode, resize_frames};
use std::path::Path;
use tch::{Kind, Tensor};

/// A decision log as value-training data.
pub struct DecisionData {
    /// One episode of `horizon` steps per usable decision (its frame repeated as a view: only
    /// the first is ever read).
    pub source: Source,
    /// The decisions' candidates, per episode `[horizon, B, horizon, A]` (a view of `[B, h, A]`).
    pub samples: PolicySamples,
    /// Decisions used.
    pub used: usize,
    /// Decisions skipped for want of a reported outcome.
    pub without_outcome: usize,
    /// Decisions skipped because their plans are shorter than the horizon.
    pub too_short: usize,
}

/// A decision log's record `key` is unusable for training.
fn logged_badly(dir: &Path, key: impl Into<String>, reason: impl Into<String>) -> crate::Error {
    crate::Error::data(dir.display().to_string(), key, reason)
}

/// Reads the decision log `dir` for training `config`'s value head over `horizon` steps.
pub fn load(dir: &Path, config: &BundleConfig, horizon: usize) -> crate::Result<DecisionData> {
    let (logged, outcomes) = decisions::read_dir(dir)?;
    let total = logged.len();
    let (mut episodes, mut plans) = (Vec::new(), Vec::new());
    let (mut without_outcome, mut too_short) = (0, 0);
    for decision in &logged {
        let Some(outcome) = outcomes.get(&decision.id) else {
            without_outcome += 1;
            continue;
        };
        if decision.horizon < horizon {
            too_short += 1;
            continue;
        }
        let executed = outcome.executed.map_or(decision.chosen, |k| k as usize);
        if executed >= decision.count {
            return Err(logged_badly(
                dir,
                format!("decision {}", decision.id),
                format!(
                    "executed plan {executed} is not one of its {} plans",
                    decision.count
                ),
            ));
        }
        let (episode, candidates) =
            as_window(dir, decision, executed, outcome.reward, config, horizon)?;
        episodes.push(episode);
        plans.push(candidates);
    }
    if episodes.is_empty() {
        return Err(logged_badly(
            dir,
            ".",
            format!(
                "no usable decision: {total} logged, {without_outcome} without a reported outcome \
                 (ReportOutcome), {too_short} with plans shorter than --horizon {horizon}"
            ),
        ));
    }
    let per_step = plans
        .iter()
        .map(|p| p.size()[1] as usize)
        .min()
        .unwrap_or(1);
    Ok(DecisionData {
        used: episodes.len(),
        source: Source {
            spec: SourceSpec {
                path: dir.to_path_buf(),
                weight: 1.0,
            },
            episodes,
        },
        samples: PolicySamples {
            plans,
            per_step,
            horizon,
        },
        without_outcome,
        too_short,
    })
}

/// One decision as an episode of `horizon` steps and its candidates.
fn as_window(
    dir: &Path,
    d: &Decision,
    executed: usize,
    reward: f32,
    config: &BundleConfig,
    horizon: usize,
) -> crate::Result<(Episode, Tensor)> {
    let name = format!("{}:decision_{}", dir.display(), d.id);
    let bad = |reason: String| logged_badly(dir, format!("decision {}", d.id), reason);
    if d.action_dim != config.action_dim {
        return Err(bad(format!(
            "plans have action dim {}, the bundle's is {}",
            d.action_dim, config.action_dim
        )));
    }
    let size = config.model.image_size;
    let mut cameras = Vec::with_capacity(config.cameras.len());
    for camera in &config.cameras {
        let frame = d
            .frames
            .iter()
            .find(|f| &f.camera == camera)
            .ok_or_else(|| bad(format!("no frame of the bundle's camera {camera}")))?;
        let hwc = Tensor::from_slice(&frame.pixels).reshape([
            1,
            frame.height as i64,
            frame.width as i64,
            3,
        ]);
        cameras.push(resize_frames(&hwc, size));
    }
    let t = horizon as i64;
    // [1, C, 3, S, S], seen as T steps without a copy.
    let frames = Tensor::stack(&cameras, 1).expand([t, -1, -1, -1, -1], false);
    let proprio = match &config.proprio {
        None => None,
        Some(p) => {
            let width: usize = p.dims.iter().sum();
            if d.proprio.len() != width {
                return Err(bad(format!(
                    "{} proprioception values, the bundle reads {width}",
                    d.proprio.len()
                )));
            }
            Some(
                Tensor::from_slice(&d.proprio)
                    .reshape([1, width as i64])
                    .expand([t, -1], false),
            )
        }
    };
    let (b, h, a) = (d.count as i64, d.horizon as i64, d.action_dim as i64);
    let actions = Tensor::from_slice(d.plan(executed))
        .reshape([h, a])
        .narrow(0, 0, t);
    let mut rewards = vec![0f32; horizon];
    let mut dones = vec![0f32; horizon];
    rewards[horizon - 1] = reward;
    dones[horizon - 1] = 1.0;
    let candidates = Tensor::from_slice(&d.plans)
        .reshape([1, b, h, a])
        .narrow(2, 0, t)
        .expand([t, -1, -1, -1], false);
    Ok((
        Episode {
            name,
            frames,
            actions: Some(actions.to_kind(Kind::Float)),
            proprio,
            targets: None,
            rewards: Some(Tensor::from_slice(&rewards)),
            dones: Some(Tensor::from_slice(&dones)),
            flow: None,
        },
        candidates,
    ))
}
