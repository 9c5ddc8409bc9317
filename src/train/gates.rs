//! The world-model gates of issue 18, measured on held-out episodes (`lps gates`): does the
//! model imagine outcomes, from the state steering starts from?
//!
//! For windows of `context + horizon` steps: the posterior is filtered over the `context`
//! first frames (1 = the server's one-frame start state), then the model imagines `horizon`
//! steps from the recorded actions alone. Three figures:
//! - open-loop image error (MSE per pixel, frames in [-0.5, 0.5]) against repeating the last
//!   context frame (`copy_last_mse`): a model worth steering with beats the copy;
//! - the same error with the actions of another window (the batch rolled by one) over the error
//!   with the true actions (`shuffle_ratio`; 1.0 = the actions change nothing; goal >= 1.3);
//! - a ridge probe from the imagined features to the logged end-effector and object positions
//!   (`robot0_eef_pos`, the first 3 of `object`), fit on even windows and scored (R^2, the mean
//!   over the 3 coordinates) on odd ones: the imagined state knows where things are.
//!
//! Beside them, the robust value function's shift penalty `(cos(s, s') - 1) / 2` (paper Alg. 1)
//! between the imagined states of the recorded actions and of the same actions plus uniform
//! noise of each amplitude (normalized action units, clamped to [-1, 1]), averaged over steps
//! and windows: it must be negative and grow in size with the perturbation for the penalty to
//! tell the value function anything.

use super::loss::{embed, observe, transition_inputs, Transition};
use crate::bundle;
use crate::data::robomimic::read_low_dim;
use crate::data::sampler::Sampler;
use crate::data::source::{self, LoadOptions, SourceSpec};
use crate::model::{Draw, Init, State, WorldModel};
use std::path::PathBuf;
use tch::{nn, Device, Kind, Tensor};

/// What `gates` measures on.
#[derive(Debug, Clone)]
pub struct GateOptions {
    /// The bundle.
    pub model: PathBuf,
    /// Held-out robomimic episodes (with actions; low-dim observations for the probe).
    pub data: SourceSpec,
    /// Windows to measure on.
    pub windows: usize,
    /// Frames the start state is filtered over (1 = one-frame posterior, as the server does).
    pub context: usize,
    /// Imagined steps (the steering horizon).
    pub horizon: usize,
    /// Window sampling seed.
    pub seed: u64,
    /// Ridge penalty of the probe (on standardized features).
    pub ridge: f64,
}

/// The measured gates.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Gates {
    /// Windows measured.
    pub windows: usize,
    /// See `GateOptions::context`.
    pub context: usize,
    /// See `GateOptions::horizon`.
    pub horizon: usize,
    /// Imagined frames vs the real ones.
    pub model_mse: f64,
    /// The last context frame repeated vs the real ones.
    pub copy_last_mse: f64,
    /// Imagined with another window's actions vs the real frames.
    pub shuffled_mse: f64,
    /// `shuffled_mse / model_mse`.
    pub shuffle_ratio: f64,
    /// Held-out R^2 of the probe to the end-effector position (None: the data has no such key).
    pub probe_eef_r2: Option<f64>,
    /// Held-out R^2 of the probe to the object position.
    pub probe_object_r2: Option<f64>,
    /// `(amplitude, mean shift penalty)` for each perturbation amplitude.
    pub shift_penalty: Vec<(f64, f64)>,
}

/// The perturbation amplitudes of the shift-penalty curve (normalized action units).
pub const PERTURBATIONS: [f64; 5] = [0.05, 0.1, 0.25, 0.5, 1.0];

/// Imagines `horizon` steps from `start` with `inputs` `[B, horizon, A]`; features `[B, H, F]`.
fn imagine(model: &WorldModel, start: &State, inputs: &Tensor) -> Tensor {
    let mut state = State { deter: start.deter.shallow_clone(), stoch: start.stoch.shallow_clone(), logits: start.logits.shallow_clone() };
    let mut feats = Vec::new();
    for k in 0..inputs.size()[1] {
        state = model.rssm.img_step(&state, &inputs.select(1, k), Draw::Mode);
        feats.push(state.feat());
    }
    Tensor::stack(&feats, 1)
}

/// Sum of squared errors of the decoded `feats` `[B, H, F]` against `real` per camera `[B, H, 3, S, S]`.
fn decoded_se(model: &WorldModel, feats: &Tensor, real: &[Tensor]) -> f64 {
    model.decoder.forward(&feats.flatten(0, 1)).iter().zip(real).map(|(pred, real)| (pred.clamp(-0.5, 0.5).reshape(real.size()) - real).square().sum(Kind::Float).double_value(&[])).sum()
}

/// Held-out R^2 (mean over target columns) of a ridge fit of `y` on `x`, fit on `train` rows.
fn ridge_r2(x: &Tensor, y: &Tensor, train: &Tensor, test: &Tensor, ridge: f64) -> f64 {
    let (xt, yt) = (x.index_select(0, train), y.index_select(0, train));
    let mean = xt.mean_dim(0, true, Kind::Float);
    let std = xt.std_dim(0, true, true) + 1e-6;
    let standardize = |m: &Tensor| {
        let z = (m - &mean) / &std;
        Tensor::cat(&[z, Tensor::ones([m.size()[0], 1], (Kind::Float, m.device()))], 1)
    };
    let (a, b) = (standardize(&xt), standardize(&x.index_select(0, test)));
    let f = a.size()[1];
    let gram = a.transpose(0, 1).matmul(&a) + Tensor::eye(f, (Kind::Float, a.device())) * ridge;
    let weights = Tensor::linalg_solve(&gram, &a.transpose(0, 1).matmul(&yt), true);
    let y_test = y.index_select(0, test);
    let residual = (b.matmul(&weights) - &y_test).square().sum_dim_intlist(0, false, Kind::Float);
    let total = (&y_test - y_test.mean_dim(0, true, Kind::Float)).square().sum_dim_intlist(0, false, Kind::Float) + 1e-12;
    let r2: Tensor = (residual / total).neg() + 1.0;
    r2.mean(Kind::Float).double_value(&[])
}

/// Measures the gates of `options.model` on `options.data`.
pub fn gates(options: &GateOptions) -> anyhow::Result<Gates> {
    if options.context < 1 || options.horizon < 1 || options.windows < 4 {
        anyhow::bail!("gates need --context >= 1, --horizon >= 1 and --windows >= 4 (got {}, {}, {})", options.context, options.horizon, options.windows);
    }
    let config = bundle::read_config(&options.model)?;
    let device = Device::Cpu;
    let load = LoadOptions { cameras: config.cameras.clone(), image_size: config.model.image_size, with_actions: true, with_flow: false, flow_cache: PathBuf::new() };
    let (source, _) = source::load(&options.data, &load)?;
    // The probe's targets; a dataset without them still gets the image gates.
    let eef = read_low_dim(&options.data.path, "robot0_eef_pos").ok();
    let object = read_low_dim(&options.data.path, "object").ok();
    let sources = vec![source];
    let (c, h) = (options.context as i64, options.horizon as i64);
    let sampler = Sampler::new(&sources, options.context + options.horizon, options.seed).map_err(anyhow::Error::msg)?;
    let vs = nn::VarStore::new(device);
    let model = WorldModel::new(&vs.root(), &config, Init::Dreamer);
    bundle::load_weights(&options.model.join(bundle::WEIGHTS_FILE), &vs)?;

    tch::manual_seed(options.seed as i64);
    let mut penalty_sums = [0.0f64; PERTURBATIONS.len()];
    let per_batch = 16;
    let (mut model_se, mut copy_se, mut shuffled_se, mut count) = (0.0, 0.0, 0.0, 0.0);
    let (mut feats_all, mut eef_all, mut object_all) = (Vec::new(), Vec::new(), Vec::new());
    let mut done = 0;
    let mut step = 0u64;
    while done < options.windows {
        let n = per_batch.min(options.windows - done);
        let batch = sampler.batch(step, n, device);
        tch::no_grad(|| {
            let inputs = transition_inputs(&model, &batch, Transition::Actions, &config.normalization);
            let (posts, _) = observe(&model, &embed(&model, &batch), &inputs, c, Draw::Mode);
            let start = posts.last().expect("context >= 1");
            let future_inputs = inputs.narrow(1, c - 1, h);
            let real: Vec<Tensor> = batch.images.iter().map(|i| i.narrow(1, c, h)).collect();
            let feats = imagine(&model, start, &future_inputs);
            model_se += decoded_se(&model, &feats, &real);
            // Another window's actions from the same start (n >= 2 windows per batch).
            let shuffled = if n > 1 { future_inputs.roll([1], [0]) } else { future_inputs.flip([1]) };
            shuffled_se += decoded_se(&model, &imagine(&model, start, &shuffled), &real);
            for (cam, r) in batch.images.iter().zip(&real) {
                copy_se += (cam.select(1, c - 1).unsqueeze(1) - r).square().sum(Kind::Float).double_value(&[]);
            }
            count += real.iter().map(|r| r.numel() as f64).sum::<f64>();
            for (sum, amplitude) in penalty_sums.iter_mut().zip(PERTURBATIONS) {
                let noisy = (&future_inputs + (Tensor::rand_like(&future_inputs) * 2.0 - 1.0) * amplitude).clamp(-1.0, 1.0);
                let cos = Tensor::cosine_similarity(&feats, &imagine(&model, start, &noisy), -1, 1e-8);
                *sum += ((cos - 1.0) / 2.0).sum(Kind::Float).double_value(&[]);
            }
            feats_all.push(feats.flatten(0, 1));
        });
        for i in 0..n {
            let (_, e, first) = sampler.window(step, i);
            let at = |list: &Option<Vec<Tensor>>| list.as_ref().and_then(|l| l.get(e)).map(|t| t.narrow(0, first as i64 + c, h).narrow(1, 0, 3));
            if let Some(p) = at(&eef) {
                eef_all.push(p);
            }
            if let Some(p) = at(&object) {
                object_all.push(p);
            }
        }
        done += n;
        step += 1;
    }
    let x = Tensor::cat(&feats_all, 0);
    let rows = x.size()[0];
    // Whole windows on one side of the split: even windows fit, odd ones test.
    let window_of = Tensor::arange(rows, (Kind::Int64, device)).divide_scalar_mode(h, "floor");
    let train = window_of.remainder(2).eq(0).nonzero().squeeze_dim(1);
    let test = window_of.remainder(2).eq(1).nonzero().squeeze_dim(1);
    let probe = |targets: &[Tensor]| (targets.len() as i64 * h == rows).then(|| ridge_r2(&x, &Tensor::cat(targets, 0), &train, &test, options.ridge));
    let model_mse = model_se / count;
    let shuffled_mse = shuffled_se / count;
    Ok(Gates {
        windows: options.windows,
        context: options.context,
        horizon: options.horizon,
        model_mse,
        copy_last_mse: copy_se / count,
        shuffled_mse,
        shuffle_ratio: shuffled_mse / model_mse.max(1e-12),
        probe_eef_r2: probe(&eef_all),
        probe_object_r2: probe(&object_all),
        shift_penalty: PERTURBATIONS.iter().zip(penalty_sums).map(|(a, sum)| (*a, sum / rows as f64)).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn split(rows: i64) -> (Tensor, Tensor) {
        let index = Tensor::arange(rows, (Kind::Int64, Device::Cpu));
        (index.remainder(2).eq(0).nonzero().squeeze_dim(1), index.remainder(2).eq(1).nonzero().squeeze_dim(1))
    }

    #[test]
    fn the_probe_recovers_a_linear_target_and_not_noise() {
        tch::manual_seed(3);
        let x = Tensor::randn([400, 12], (Kind::Float, Device::Cpu));
        let w = Tensor::randn([12, 3], (Kind::Float, Device::Cpu));
        let (train, test) = split(400);
        let linear = x.matmul(&w) + 0.5;
        assert!(ridge_r2(&x, &linear, &train, &test, 1e-3) > 0.99);
        let noise = Tensor::randn([400, 3], (Kind::Float, Device::Cpu));
        assert!(ridge_r2(&x, &noise, &train, &test, 1e-3) < 0.1);
    }
}
