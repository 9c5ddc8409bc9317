//! The DreamerV3 world-model objective (SPEC "World model"): reconstruction (MSE summed over
//! pixels), reward (two-hot, symlog) and continue (Bernoulli) where the source has them, and
//! KL balancing with free bits: `0.5 max(1, KL(sg(post) || prior)) + 0.1 max(1, KL(post ||
//! sg(prior)))`; optionally the imagination objective of [`super::imagined`].

use super::imagined::{LossWeights, imagined_loss, squared_error};
use super::profile::Phases;
use crate::config::{BundleConfig, Normalization, Proprio};
use crate::data::sampler::Batch;
use crate::model::dist::categorical_kl;
use crate::model::{Draw, ProprioDecoder, State, WorldModel};
use tch::{Kind, Tensor};

/// What drives the transitions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transition {
    /// Pretraining: the flow encoder's output on the flow between frames.
    Flow,
    /// Finetuning: the robot's normalized actions.
    Actions,
}

/// The loss and its parts.
#[derive(Debug)]
pub struct Losses {
    /// The total to minimise.
    pub total: Tensor,
    /// Named scalar parts (for logs).
    pub parts: Vec<(&'static str, f64)>,
}

/// Raw values `[.., D]` (actions, or proprioception) -> model units, `(raw - shift) / scale`
/// on the values' device (the tensor twin of `Normalization::normalize`).
pub fn normalize_values(normalization: &Normalization, actions: &Tensor) -> Tensor {
    let shift = Tensor::from_slice(&normalization.shift).to_device(actions.device());
    let scale = Tensor::from_slice(&normalization.scale).to_device(actions.device());
    (actions - shift) / scale
}

/// Per-step transition inputs `[B, L - 1, A]`: input t drives the step from frame t to t + 1.
pub fn transition_inputs(
    model: &WorldModel,
    batch: &Batch,
    transition: Transition,
    normalization: &Normalization,
) -> Tensor {
    match transition {
        Transition::Flow => {
            let flow = batch
                .flow
                .as_ref()
                .expect("pretraining batches carry flow (checked when loading)");
            let (b, steps) = (flow.size()[0], flow.size()[1]);
            let flat = flow.flatten(0, 1);
            model.flow_encoder.forward(&flat).reshape([b, steps, -1])
        }
        Transition::Actions => {
            let actions = batch
                .actions
                .as_ref()
                .expect("finetuning batches carry actions (checked when loading)");
            let (b, l) = (actions.size()[0], actions.size()[1]);
            normalize_values(normalization, actions)
                .narrow(1, 0, l - 1)
                .reshape([b, l - 1, -1])
        }
    }
}

/// Embeddings `[B, L, E]` of every frame of the batch (with its proprioception, normalized by
/// `proprio`, where the bundle and the batch have it).
pub fn embed(model: &WorldModel, batch: &Batch, proprio: Option<&Proprio>) -> Tensor {
    let (b, l) = (batch.images[0].size()[0], batch.images[0].size()[1]);
    let flat: Vec<Tensor> = batch.images.iter().map(|i| i.flatten(0, 1)).collect();
    let values = normalized_proprio(batch, proprio).map(|p| p.flatten(0, 1));
    model
        .encoder
        .forward(&flat, values.as_ref())
        .reshape([b, l, -1])
}

/// The batch's proprioception `[B, L, P]` in model units, when the bundle reads it and the
/// batch carries it.
pub fn normalized_proprio(batch: &Batch, proprio: Option<&Proprio>) -> Option<Tensor> {
    Some(normalize_values(
        &proprio?.normalization,
        batch.proprio.as_ref()?,
    ))
}

/// The batch's reconstruction targets `[B, L, G]` in model units, when the bundle has them
/// and the batch carries them.
pub fn normalized_targets(batch: &Batch, targets: Option<&Proprio>) -> Option<Tensor> {
    Some(normalize_values(
        &targets?.normalization,
        batch.targets.as_ref()?,
    ))
}

/// Runs the posterior over `steps` frames: `(posteriors, priors)` per step.
pub fn observe(
    model: &WorldModel,
    embed: &Tensor,
    inputs: &Tensor,
    steps: i64,
    draw: Draw,
) -> (Vec<State>, Vec<State>) {
    let b = embed.size()[0];
    let mut state = model.rssm.initial(b);
    let zero = Tensor::zeros([b, inputs.size()[2]], (Kind::Float, embed.device()));
    let (mut posts, mut priors) = (Vec::new(), Vec::new());
    for t in 0..steps {
        let action = if t == 0 {
            zero.shallow_clone()
        } else {
            inputs.select(1, t - 1)
        };
        let (post, prior) = model
            .rssm
            .obs_step(&state, &action, &embed.select(1, t), draw);
        state = State {
            deter: post.deter.shallow_clone(),
            stoch: post.stoch.shallow_clone(),
            logits: post.logits.shallow_clone(),
        };
        posts.push(post);
        priors.push(prior);
    }
    (posts, priors)
}

/// The world-model loss on one batch.
pub fn world_model_loss(
    model: &WorldModel,
    batch: &Batch,
    transition: Transition,
    config: &BundleConfig,
    weights: &LossWeights,
) -> Losses {
    world_model_loss_profiled(
        model,
        batch,
        transition,
        config,
        weights,
        &mut Phases::off(),
    )
}

/// [`world_model_loss`], charging its phases to `phases`: `transition` (flow encoder or
/// action normalization), `encoder`, `observe` (the posterior scan), `decoder` (with the
/// reconstruction loss) and `heads_kl` (reward, continue, KL). Where the bundle and the batch
/// have proprioception, its reconstruction (squared error summed over the normalized values)
/// is added to the image reconstruction with weight `weights.proprio`, and so is that of the
/// bundle's reconstruction targets with weight `weights.targets`. With `weights.imagined > 0`
/// the imagination objective (its proprioception and target parts weighted by
/// `weights.proprio` and `weights.targets` too) is added with that weight, charged to
/// `imagined`.
pub fn world_model_loss_profiled(
    model: &WorldModel,
    batch: &Batch,
    transition: Transition,
    config: &BundleConfig,
    weights: &LossWeights,
    phases: &mut Phases,
) -> Losses {
    let l = batch.images[0].size()[1];
    let inputs = transition_inputs(model, batch, transition, &config.normalization);
    phases.mark("transition");
    let proprio = normalized_proprio(batch, config.proprio.as_ref());
    let targets = normalized_targets(batch, config.targets.as_ref());
    let embedded = embed(model, batch, config.proprio.as_ref());
    phases.mark("encoder");
    let (posts, priors) = observe(model, &embedded, &inputs, l, Draw::Sample);
    let feat = Tensor::stack(&posts.iter().map(State::feat).collect::<Vec<_>>(), 1);
    let flat = feat.flatten(0, 1);
    phases.mark("observe");

    let recon = model.decoder.forward(&flat);
    let rec = recon
        .iter()
        .zip(&batch.images)
        .map(|(pred, target)| {
            (pred - target.flatten(0, 1))
                .square()
                .sum_dim_intlist([1, 2, 3].as_slice(), false, Kind::Float)
                .mean(Kind::Float)
        })
        .fold(Tensor::zeros([], (Kind::Float, feat.device())), |acc, x| {
            acc + x
        });
    let low_dim =
        |decoder: &Option<ProprioDecoder>, target: &Option<Tensor>| match (decoder, target) {
            (Some(decoder), Some(target)) => squared_error(decoder, &flat, &target.flatten(0, 1)),
            _ => Tensor::zeros([], (Kind::Float, feat.device())),
        };
    let proprio_rec = low_dim(&model.proprio_decoder, &proprio);
    let targets_rec = low_dim(&model.target_decoder, &targets);
    let has_targets = model.target_decoder.is_some() && targets.is_some();
    phases.mark("decoder");

    let mask = batch.labelled.flatten(0, 1);
    let labelled = mask.sum(Kind::Float).clamp_min(1.0);
    let reward = (model
        .reward
        .twohot
        .loss(&model.reward.logits(&flat), &batch.rewards.flatten(0, 1))
        * &mask)
        .sum(Kind::Float)
        / &labelled;
    let cont = (model
        .cont
        .logits(&flat)
        .binary_cross_entropy_with_logits::<Tensor>(
            &batch.continues.flatten(0, 1),
            None,
            None,
            tch::Reduction::None,
        )
        * &mask)
        .sum(Kind::Float)
        / &labelled;

    let probs = |states: &[State]| {
        Tensor::stack(
            &states
                .iter()
                .map(|s| model.rssm.probs(s))
                .collect::<Vec<_>>(),
            1,
        )
    };
    let (post, prior) = (probs(&posts), probs(&priors));
    let dyn_kl = categorical_kl(&post.detach(), &prior)
        .clamp_min(1.0)
        .mean(Kind::Float);
    let rep_kl = categorical_kl(&post, &prior.detach())
        .clamp_min(1.0)
        .mean(Kind::Float);
    let mut total = &rec
        + &proprio_rec * weights.proprio
        + &targets_rec * weights.targets
        + &reward
        + &cont
        + &dyn_kl * 0.5
        + &rep_kl * 0.1;
    phases.mark("heads_kl");
    let value = |t: &Tensor| t.double_value(&[]);
    let mut imagined_parts = Vec::new();
    if weights.imagined > 0.0 {
        let imagined = imagined_loss(
            model,
            batch,
            &embedded,
            &inputs,
            proprio.as_ref(),
            targets.as_ref(),
            weights.imagined_horizon,
        );
        total += (&imagined.proprio * weights.proprio
            + &imagined.targets * weights.targets
            + &imagined.reward)
            * weights.imagined;
        imagined_parts = vec![
            ("imagined_proprio", value(&imagined.proprio)),
            ("imagined_reward", value(&imagined.reward)),
        ];
        if has_targets {
            imagined_parts.push(("imagined_targets", value(&imagined.targets)));
        }
        phases.mark("imagined");
    }
    Losses {
        parts: vec![
            ("loss", value(&total)),
            ("rec", value(&rec)),
            ("proprio", value(&proprio_rec)),
            ("reward", value(&reward)),
            ("cont", value(&cont)),
            ("kl_dyn", value(&dyn_kl)),
            ("kl_rep", value(&rep_kl)),
        ]
        .into_iter()
        .chain(has_targets.then(|| ("targets", value(&targets_rec))))
        .chain(imagined_parts)
        .collect(),
        total,
    }
}
