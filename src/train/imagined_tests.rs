//! The imagination objective (`imagined`) teaches the prior what it should: on an integrator
//! whose frames carry nothing, the open loop then follows the actions, and reads them.

use super::imagined::*;
use crate::config::{BundleConfig, Normalization, Preset, Proprio};
use crate::data::sampler::Batch;
use crate::model::Init;
use crate::model::WorldModel;
use crate::train::loss::{Transition, transition_inputs, world_model_loss};
use crate::train::optim::Adam;
use std::collections::BTreeMap;
use tch::{Device, nn};
use tch::{Kind, Tensor};

const L: i64 = 12;
const HORIZON: usize = 8;

fn config() -> BundleConfig {
    let mut sizes = Preset::Tiny.config();
    sizes.image_size = 16;
    let mut config = BundleConfig::untrained(Preset::Tiny, sizes, vec!["cam".into()], 2, 0);
    config.proprio = Some(Proprio::new(vec!["pos".into()], vec![2]));
    config.normalization = Normalization::identity(2);
    config
}

/// Windows whose frames say nothing (one grey image) and whose proprioception integrates
/// the actions: `pos_t = pos_0 + 0.5 sum_{j < t} a_j`. Only a prior that moves with the
/// actions can predict a later frame's position from the first one.
fn batch(b: i64, seed: i64) -> Batch {
    tch::manual_seed(seed);
    let opts = (Kind::Float, Device::Cpu);
    let actions = Tensor::rand([b, L, 2], opts) * 2.0 - 1.0;
    let start = Tensor::randn([b, 1, 2], opts);
    let steps = (actions.narrow(1, 0, L - 1) * 0.5).cumsum(1, Kind::Float);
    let proprio = Tensor::cat(&[start.shallow_clone(), &start + steps], 1);
    Batch {
        images: vec![Tensor::zeros([b, L, 3, 16, 16], opts)],
        actions: Some(actions),
        proprio: Some(proprio),
        targets: None,
        flow: None,
        rewards: Tensor::zeros([b, L], opts),
        continues: Tensor::ones([b, L], opts),
        labelled: Tensor::ones([b, L], opts),
    }
}

fn open_loop_error(model: &WorldModel, config: &BundleConfig, batch: &Batch) -> f64 {
    tch::no_grad(|| {
        let inputs = transition_inputs(model, batch, Transition::Actions, &config.normalization);
        let proprio = crate::train::loss::normalized_proprio(batch, config.proprio.as_ref());
        let embed = crate::train::loss::embed(model, batch, config.proprio.as_ref());
        imagined_loss(
            model,
            batch,
            &embed,
            &inputs,
            proprio.as_ref(),
            None,
            HORIZON,
        )
        .proprio
        .double_value(&[])
    })
}

/// Trains a fresh tiny model (same initial weights for every `weights`) for `steps`, step `i` on
/// `batches(16, 100 + i)`.
fn train(
    config: &BundleConfig,
    weights: LossWeights,
    steps: i64,
    batches: fn(i64, i64) -> Batch,
) -> WorldModel {
    tch::manual_seed(11);
    let vs = nn::VarStore::new(Device::Cpu);
    let model = WorldModel::new(&vs.root(), config, Init::Dreamer);
    let params: BTreeMap<String, Tensor> = vs
        .variables()
        .into_iter()
        .filter(|(name, _)| !name.starts_with("value"))
        .collect();
    let mut adam = Adam::new(3e-3, 1000.0);
    for step in 0..steps {
        let losses = world_model_loss(
            &model,
            &batches(16, 100 + step),
            Transition::Actions,
            config,
            &weights,
        );
        losses.total.backward();
        adam.step(&params);
    }
    model
}

#[test]
fn the_objective_teaches_the_prior_to_move_with_the_actions() {
    let config = config();
    let off = LossWeights {
        proprio: 10.0,
        targets: 0.0,
        imagined: 0.0,
        imagined_horizon: HORIZON,
    };
    let on = LossWeights {
        imagined: 1.0,
        ..off
    };
    let (plain, taught) = (
        train(&config, off, 300, batch),
        train(&config, on, 300, batch),
    );
    let held_out = batch(64, 7);
    let (plain_error, taught_error) = (
        open_loop_error(&plain, &config, &held_out),
        open_loop_error(&taught, &config, &held_out),
    );
    // Measured: 0.75 with the objective, 1.26 without (predicting no motion at all costs
    // about 0.75 more than knowing the start: the actions' spread summed over the steps).
    assert!(
        taught_error < 0.8 * plain_error,
        "open-loop error {taught_error} with the objective, {plain_error} without"
    );
    // It reads the actions: the same starts under another window's actions do worse
    // (measured 1.87 against 0.75).
    let mut shuffled = batch(64, 7);
    shuffled.actions = shuffled.actions.map(|a| a.roll([1], [0]));
    let shuffled_error = open_loop_error(&taught, &config, &shuffled);
    assert!(
        shuffled_error > 1.8 * taught_error,
        "shuffled actions {shuffled_error}, recorded {taught_error}"
    );
}

/// [`config`] with a reconstruction target `object` the model never reads: on [`batch`] it is
/// the position mirrored, `-pos`.
fn config_with_target() -> BundleConfig {
    let mut config = config();
    config.targets = Some(Proprio::new(vec!["object".into()], vec![2]));
    config
}

fn batch_with_target(b: i64, seed: i64) -> Batch {
    let mut batch = batch(b, seed);
    batch.targets = batch.proprio.as_ref().map(|p| -p);
    batch
}

#[test]
fn reconstruction_targets_are_learned_in_imagination_but_never_read() {
    let config = config_with_target();
    // The encoder reads the cameras and the proprioception only.
    let parameters = |config: &BundleConfig| {
        let vs = nn::VarStore::new(Device::Cpu);
        let _ = WorldModel::new(&vs.root(), config, Init::Dreamer);
        crate::model::parameter_counts(&vs).0
    };
    let (with, without) = (parameters(&config), parameters(&self::config()));
    assert_eq!(with["encoder"], without["encoder"]);
    assert!(with["decoder"] > without["decoder"], "a targets decoder");

    let off = LossWeights {
        proprio: 10.0,
        targets: 0.0,
        imagined: 1.0,
        imagined_horizon: HORIZON,
    };
    let on = LossWeights {
        targets: 10.0,
        ..off
    };
    let held_out = batch_with_target(64, 7);
    let imagined_targets = |model: &WorldModel| {
        tch::no_grad(|| {
            let inputs =
                transition_inputs(model, &held_out, Transition::Actions, &config.normalization);
            let embed = crate::train::loss::embed(model, &held_out, config.proprio.as_ref());
            imagined_loss(
                model,
                &held_out,
                &embed,
                &inputs,
                None,
                held_out.targets.as_ref(),
                HORIZON,
            )
            .targets
            .double_value(&[])
        })
    };
    let (untaught, taught) = (
        imagined_targets(&train(&config, off, 150, batch_with_target)),
        imagined_targets(&train(&config, on, 150, batch_with_target)),
    );
    assert!(
        taught < 0.5 * untaught,
        "open-loop target error {taught} with the target loss, {untaught} without"
    );
}
