//! The training windows of value training: the dataset's frames, actions, rewards and the
//! policy's plans for each sampled window, and the start state imagination begins from.

use super::{Plans, ValueOptions};
use crate::data::sampler::{Sampler, SplitMix};
use crate::data::source::Source;
use crate::data::to_model_pixels;
use crate::model::{Draw, State, WorldModel};
use tch::{Device, Kind, Tensor};

pub struct Windows {
    /// Per camera, `[B, context, 3, S, S]`: the frames the start state is filtered over, the
    /// last one the frame the plans start from.
    pub images: Vec<Tensor>,
    /// `[B, context - 1, A]` normalized: the actions executed between those frames.
    pub context_actions: Tensor,
    /// `[B, context, P]` normalized proprioception at those frames (bundles with it).
    pub proprio: Option<Tensor>,
    pub actions: Tensor,
    pub plans: Tensor,
    pub rewards: Tensor,
    /// `[B, h]`: the recorded return-to-go of each step of the window (with
    /// `DataReturns::Episode`; else empty).
    pub episode_returns: Tensor,
}

/// The start state of each window: the posterior filtered over its context frames and actions
/// (`context = 1`: the learned initial state corrected by the one frame, as at inference
/// without history).
pub fn start_state(
    model: &WorldModel,
    w: &Windows,
    action_dim: usize,
    device: Device,
    how: Draw,
) -> State {
    let (b, c) = (w.images[0].size()[0], w.images[0].size()[1]);
    let flat: Vec<Tensor> = w.images.iter().map(|i| i.flatten(0, 1)).collect();
    let proprio = w.proprio.as_ref().map(|p| p.flatten(0, 1));
    let embed = model
        .encoder
        .forward(&flat, proprio.as_ref())
        .reshape([b, c, -1]);
    let mut action = Tensor::zeros([b, action_dim as i64], (Kind::Float, device));
    let mut state = model.rssm.initial_drawn(b, how);
    for t in 0..c {
        if t > 0 {
            action = w.context_actions.select(1, t - 1);
        }
        state = model
            .rssm
            .obs_step(&state, &action, &embed.select(1, t), how)
            .0;
    }
    state
}

#[allow(clippy::too_many_arguments)]
pub fn windows(
    sampler: &Sampler<'_>,
    sources: &[Source],
    to_go: &[Tensor],
    policy: &mut Plans,
    step: u64,
    options: &ValueOptions,
    cameras: &[String],
    action_dim: usize,
    normalize: &dyn Fn(&Tensor) -> Tensor,
    proprio: Option<&crate::config::Proprio>,
) -> crate::Result<Windows> {
    let h = options.horizon as i64;
    let context = options.context as i64;
    let mut images: Vec<Vec<Tensor>> = Vec::new();
    let mut proprio_rows = Vec::new();
    let (mut context_actions, mut actions, mut plans, mut rewards, mut episode_returns) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in 0..options.batch {
        // A window of context - 1 + h steps: the context frames, then the imagined steps from
        // the last of them.
        let (s, e, first) = sampler.window(step, i);
        let start = first + options.context - 1;
        let episode = &sources[s].episodes[e];
        let frames = episode.frames.narrow(0, first as i64, context);
        let frame = episode.frames.get(start as i64);
        if images.is_empty() {
            images = (0..frame.size()[0]).map(|_| Vec::new()).collect();
        }
        for (c, list) in images.iter_mut().enumerate() {
            list.push(frames.select(1, c as i64));
        }
        let ep_actions = episode
            .actions
            .as_ref()
            .ok_or_else(|| crate::Error::missing(&episode.name, "actions"))?;
        context_actions.push(ep_actions.narrow(0, first as i64, context - 1));
        if proprio.is_some() {
            let values = episode
                .proprio
                .as_ref()
                .ok_or_else(|| crate::Error::missing(&episode.name, "proprioception"))?;
            proprio_rows.push(values.narrow(0, first as i64, context));
        }
        actions.push(ep_actions.narrow(0, start as i64, h));
        rewards.push(
            episode
                .rewards
                .as_ref()
                .ok_or_else(|| crate::Error::missing(&episode.name, "rewards"))?
                .narrow(0, start as i64, h),
        );
        if let Some(returns) = to_go.get(e) {
            episode_returns.push(returns.narrow(0, start as i64, h));
        }
        plans.push(match policy {
            Plans::File(file) => {
                let k = SplitMix::new(options.seed ^ 0x5eed, step.wrapping_mul(1 << 20) + i as u64)
                    .below(file.plans[e].size()[1] as usize);
                file.plans[e]
                    .get(start as i64)
                    .get(k as i64)
                    .narrow(0, 0, h)
            }
            Plans::Live(live) => live.sample(&frame, cameras, options.horizon, action_dim)?,
        });
    }
    let stack = |v: &[Tensor]| Tensor::stack(v, 0).to_device(options.device);
    Ok(Windows {
        images: images
            .iter()
            .map(|list| to_model_pixels(&stack(list)))
            .collect(),
        context_actions: normalize(&stack(&context_actions)),
        proprio: proprio
            .map(|p| crate::train::loss::normalize_values(&p.normalization, &stack(&proprio_rows))),
        actions: normalize(&stack(&actions)),
        plans: normalize(&stack(&plans)),
        rewards: stack(&rewards),
        episode_returns: if episode_returns.is_empty() {
            Tensor::zeros([0], (Kind::Float, options.device))
        } else {
            stack(&episode_returns)
        },
    })
}
