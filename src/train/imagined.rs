//! The imagination objective (beyond DreamerV3; BENCHMARKS.md "Issue 18, ninth pass"): the
//! prior rolled open loop under the recorded actions must predict what the data shows later.
//!
//! DreamerV3 trains its decoders on posterior states only; the prior learns just to match the
//! posterior one step ahead (the KL terms). Steering instead reads heads from states the prior
//! reaches after many steps of a plan, from a start state corrected by one frame. On this
//! project's small models that prior moved with the actions at the scale of the task but not at
//! the millimetres that separate one state's candidate plans (within-state end-effector R^2
//! 0.03-0.39 against 0.79 from the actions alone, fourth and sixth passes). This term asks for
//! exactly what steering uses: from the one-frame start state of every frame `s` of a window
//! (the learned initial state, the zero action, the posterior of frame `s`: the start of a
//! request without history), the prior runs `k = 1..K` steps under the recorded actions, and
//! at each step its proprioception decoder must give the proprioception of frame `s + k`, its
//! targets decoder that frame's reconstruction targets (bundles with them: the object, so the
//! prior must move the object as the plan would) and its reward head that frame's reward. Images are not decoded (the expensive part, and not
//! what ranks plans).
//!
//! The open-loop states are drawn with the class probabilities ([`Draw::Probs`]): smooth in the
//! weights and the actions, and the imagination that ranked best when served (fifth pass).

use crate::data::sampler::Batch;
use crate::model::{Draw, ProprioDecoder, State, WorldModel};
use tch::{Kind, Tensor};

/// The weights of the world-model objective's optional parts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossWeights {
    /// Weight of the proprioception reconstruction (squared error summed over its normalized
    /// values) beside the images' (summed over pixels); bundles with proprioception only.
    pub proprio: f64,
    /// Weight of the reconstruction targets' squared error (summed over their normalized
    /// values), in the reconstruction and in the imagination objective; bundles with
    /// [`crate::config::BundleConfig::targets`] only.
    pub targets: f64,
    /// Weight of the imagination objective (0: off, DreamerV3's objective alone).
    pub imagined: f64,
    /// Open-loop steps of the imagination objective (at most the window length minus one).
    pub imagined_horizon: usize,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            proprio: 1.0,
            targets: 1.0,
            imagined: 0.0,
            imagined_horizon: 16,
        }
    }
}

/// The imagination objective's parts, each a mean over starts and steps.
pub struct Imagined {
    /// Squared error of the decoded proprioception, summed over its normalized values
    /// (zero when the bundle or the batch has none).
    pub proprio: Tensor,
    /// The same for the reconstruction targets.
    pub targets: Tensor,
    /// Two-hot reward loss on labelled frames.
    pub reward: Tensor,
}

/// The open-loop rollouts of every window's first `L - K` frames, `K` steps each, under the
/// actions `inputs` `[B, L - 1, A]` (input `t` drives frame `t` to `t + 1`); `embed` `[B, L, E]`
/// are the frames' embeddings, `proprio` `[B, L, P]` their normalized proprioception and
/// `targets` `[B, L, G]` their normalized reconstruction targets. `K` is `horizon` clamped to
/// `L - 1`.
pub fn imagined_loss(
    model: &WorldModel,
    batch: &Batch,
    embed: &Tensor,
    inputs: &Tensor,
    proprio: Option<&Tensor>,
    targets: Option<&Tensor>,
    horizon: usize,
) -> Imagined {
    let (b, l) = (embed.size()[0], embed.size()[1]);
    let k_max = (horizon as i64).clamp(1, l - 1);
    let starts = l - k_max;
    let n = b * starts;
    let rows = |t: &Tensor, from: i64| {
        let width = t.size()[2..].to_vec();
        let mut shape = vec![n];
        shape.extend(width);
        t.narrow(1, from, starts).reshape(shape)
    };
    let zero = Tensor::zeros([n, inputs.size()[2]], (Kind::Float, embed.device()));
    let initial = model.rssm.initial_drawn(n, Draw::Sample);
    let mut state: State = model
        .rssm
        .obs_step(&initial, &zero, &rows(embed, 0), Draw::Sample)
        .0;
    let device = embed.device();
    let mut proprio_sum = Tensor::zeros([], (Kind::Float, device));
    let mut targets_sum = Tensor::zeros([], (Kind::Float, device));
    let mut reward_sum = Tensor::zeros([], (Kind::Float, device));
    for k in 1..=k_max {
        state = model
            .rssm
            .img_step(&state, &rows(inputs, k - 1), Draw::Probs);
        let feat = state.feat();
        if let (Some(decoder), Some(target)) = (&model.proprio_decoder, proprio) {
            proprio_sum += squared_error(decoder, &feat, &rows(target, k));
        }
        if let (Some(decoder), Some(target)) = (&model.target_decoder, targets) {
            targets_sum += squared_error(decoder, &feat, &rows(target, k));
        }
        let mask = batch.labelled.narrow(1, k, starts).reshape([n]);
        let labelled = mask.sum(Kind::Float).clamp_min(1.0);
        let rewards = batch.rewards.narrow(1, k, starts).reshape([n]);
        reward_sum += (model
            .reward
            .twohot
            .loss(&model.reward.logits(&feat), &rewards)
            * &mask)
            .sum(Kind::Float)
            / labelled;
    }
    Imagined {
        proprio: proprio_sum / k_max as f64,
        targets: targets_sum / k_max as f64,
        reward: reward_sum / k_max as f64,
    }
}

/// The squared error of `decoder`'s values from `feat` `[N, F]` against `target` `[N, D]`,
/// summed over the values and averaged over the rows.
pub fn squared_error(decoder: &ProprioDecoder, feat: &Tensor, target: &Tensor) -> Tensor {
    (decoder.forward(feat) - target)
        .square()
        .sum_dim_intlist([1].as_slice(), false, Kind::Float)
        .mean(Kind::Float)
}
