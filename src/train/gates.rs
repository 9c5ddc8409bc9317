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
//!   (`robot0_eef_pos`, the first 3 of `object`), fit on other episodes (`probe_data`, or the
//!   even-numbered episodes of the data) and scored (R^2, the mean over the 3 coordinates) on
//!   held-out ones, so no episode is on both sides: the imagined state knows where things are.
//!
//! Beside them, the robust value function's shift penalty `(cos(s, s') - 1) / 2` (paper Alg. 1)
//! between the imagined states of the recorded actions and of the same actions plus uniform
//! noise of each amplitude (normalized action units, clamped to [-1, 1]), averaged over steps
//! and windows: it must be negative and grow in size with the perturbation for the penalty to
//! tell the value function anything.

use super::loss::{Transition, embed, observe, transition_inputs};
use super::value::imagine;
use crate::bundle;
use crate::data::robomimic::read_low_dim;
use crate::data::sampler::Sampler;
use crate::data::source::{self, LoadOptions, SourceSpec};
use crate::model::{Draw, Init, WorldModel};
use std::path::PathBuf;
use tch::{Device, Kind, Tensor, nn};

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
    /// Ridge penalty of the probe (on standardized features; the intercept is not penalised).
    pub ridge: f64,
    /// Episodes to fit the probe on (e.g. the training demos); None: the even-numbered
    /// episodes of `data`, scored on the odd-numbered ones.
    pub probe_data: Option<SourceSpec>,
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

/// Sum of squared errors of the decoded `feats` `[B, H, F]` against `real` per camera `[B, H, 3, S, S]`.
fn decoded_se(model: &WorldModel, feats: &Tensor, real: &[Tensor]) -> f64 {
    model
        .decoder
        .forward(&feats.flatten(0, 1))
        .iter()
        .zip(real)
        .map(|(pred, real)| {
            (pred.clamp(-0.5, 0.5).reshape(real.size()) - real)
                .square()
                .sum(Kind::Float)
                .double_value(&[])
        })
        .sum()
}

/// Held-out R^2 (mean over target columns) of a ridge fit of `y_fit` on `x_fit`, scored on
/// `(x_test, y_test)`: standardized features, centred targets, the intercept (the fit mean) not
/// penalised.
fn ridge_r2(x_fit: &Tensor, y_fit: &Tensor, x_test: &Tensor, y_test: &Tensor, ridge: f64) -> f64 {
    let mean = x_fit.mean_dim(0, true, Kind::Float);
    let std = x_fit.std_dim(0, true, true) + 1e-6;
    let y_mean = y_fit.mean_dim(0, true, Kind::Float);
    let a = (x_fit - &mean) / &std;
    let b = (x_test - &mean) / &std;
    let f = a.size()[1];
    let gram = a.transpose(0, 1).matmul(&a) + Tensor::eye(f, (Kind::Float, a.device())) * ridge;
    let weights = Tensor::linalg_solve(&gram, &a.transpose(0, 1).matmul(&(y_fit - &y_mean)), true);
    let residual = (b.matmul(&weights) + &y_mean - y_test)
        .square()
        .sum_dim_intlist(0, false, Kind::Float);
    let total = (y_test - y_test.mean_dim(0, true, Kind::Float))
        .square()
        .sum_dim_intlist(0, false, Kind::Float)
        + 1e-12;
    let r2: Tensor = (residual / total).neg() + 1.0;
    r2.mean(Kind::Float).double_value(&[])
}

/// What one pass over a dataset's windows measured.
struct Measured {
    model_se: f64,
    copy_se: f64,
    shuffled_se: f64,
    count: f64,
    penalty_sums: [f64; PERTURBATIONS.len()],
    /// Imagined features, `[windows * horizon, F]`.
    feats: Tensor,
    /// The logged positions at the imagined steps, `[windows * horizon, 3]`, when the data has them.
    eef: Option<Tensor>,
    object: Option<Tensor>,
    /// The episode of each row.
    episodes: Tensor,
}

/// Imagines `windows` windows of `spec` and measures the gates' raw sums there.
fn measure(
    model: &WorldModel,
    config: &crate::config::BundleConfig,
    spec: &SourceSpec,
    options: &GateOptions,
) -> crate::Result<Measured> {
    let device = Device::Cpu;
    let (source, _) = source::load(spec, &LoadOptions::actions_for(config))?;
    // The probe's targets; a dataset without them still gets the image gates.
    let eef = read_low_dim(&spec.path, "robot0_eef_pos").ok();
    let object = read_low_dim(&spec.path, "object").ok();
    let sources = vec![source];
    let (c, h) = (options.context as i64, options.horizon as i64);
    let sampler = Sampler::new(&sources, options.context + options.horizon, options.seed)?;
    tch::manual_seed(options.seed as i64);
    let (mut model_se, mut copy_se, mut shuffled_se, mut count) = (0.0, 0.0, 0.0, 0.0);
    let mut penalty_sums = [0.0; PERTURBATIONS.len()];
    let per_batch = 16;
    let (mut feats_all, mut eef_all, mut object_all) = (Vec::new(), Vec::new(), Vec::new());
    let mut episode_of_window: Vec<i64> = Vec::new();
    let mut done = 0;
    let mut step = 0u64;
    while done < options.windows {
        let n = per_batch.min(options.windows - done);
        let batch = sampler.batch(step, n, device);
        tch::no_grad(|| {
            let inputs =
                transition_inputs(model, &batch, Transition::Actions, &config.normalization);
            let (posts, _) = observe(
                model,
                &embed(model, &batch, config.proprio.as_ref()),
                &inputs,
                c,
                Draw::Mode,
            );
            let start = posts.last().expect("context >= 1");
            let future_inputs = inputs.narrow(1, c - 1, h);
            let real: Vec<Tensor> = batch.images.iter().map(|i| i.narrow(1, c, h)).collect();
            let feats = imagine(model, start, &future_inputs);
            model_se += decoded_se(model, &feats, &real);
            // Another window's actions from the same start (n >= 2 windows per batch).
            let shuffled = if n > 1 {
                future_inputs.roll([1], [0])
            } else {
                future_inputs.flip([1])
            };
            shuffled_se += decoded_se(model, &imagine(model, start, &shuffled), &real);
            for (cam, r) in batch.images.iter().zip(&real) {
                copy_se += (cam.select(1, c - 1).unsqueeze(1) - r)
                    .square()
                    .sum(Kind::Float)
                    .double_value(&[]);
            }
            count += real.iter().map(|r| r.numel() as f64).sum::<f64>();
            for (sum, amplitude) in penalty_sums.iter_mut().zip(PERTURBATIONS) {
                let noisy = (&future_inputs
                    + (Tensor::rand_like(&future_inputs) * 2.0 - 1.0) * amplitude)
                    .clamp(-1.0, 1.0);
                let cos =
                    Tensor::cosine_similarity(&feats, &imagine(model, start, &noisy), -1, 1e-8);
                *sum += ((cos - 1.0) / 2.0).sum(Kind::Float).double_value(&[]);
            }
            feats_all.push(feats.flatten(0, 1));
        });
        for i in 0..n {
            let (_, e, first) = sampler.window(step, i);
            episode_of_window.push(e as i64);
            let at = |list: &Option<Vec<Tensor>>| {
                list.as_ref()
                    .and_then(|l| l.get(e))
                    .map(|t| t.narrow(0, first as i64 + c, h).narrow(1, 0, 3))
            };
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
    Ok(Measured {
        model_se,
        copy_se,
        shuffled_se,
        count,
        penalty_sums,
        feats: Tensor::cat(&feats_all, 0),
        eef: (eef_all.len() == done).then(|| Tensor::cat(&eef_all, 0)),
        object: (object_all.len() == done).then(|| Tensor::cat(&object_all, 0)),
        episodes: Tensor::from_slice(&episode_of_window).repeat_interleave_self_int(h, 0, None),
    })
}

/// Measures the gates of `options.model` on `options.data`.
pub fn gates(options: &GateOptions) -> crate::Result<Gates> {
    if options.context < 1 || options.horizon < 1 || options.windows < 4 {
        return Err(crate::Error::usage(
            "--context, --horizon, --windows",
            format!(
                "gates need --context >= 1, --horizon >= 1 and --windows >= 4 (got {}, {}, {})",
                options.context, options.horizon, options.windows
            ),
        ));
    }
    let config = bundle::read_config(&options.model)?;
    let vs = nn::VarStore::new(Device::Cpu);
    let model = WorldModel::new(&vs.root(), &config, Init::Dreamer);
    bundle::load_weights(&options.model.join(bundle::WEIGHTS_FILE), &vs)?;
    let data = measure(&model, &config, &options.data, options)?;
    // The probe: fit on `probe_data` (all of it) and score on all of `data`, or, without it,
    // fit on the even-numbered episodes of `data` and score on the odd-numbered ones.
    let fit_data = match &options.probe_data {
        Some(spec) => Some(measure(&model, &config, spec, options)?),
        None => None,
    };
    let split =
        |m: &Measured, parity: i64| m.episodes.remainder(2).eq(parity).nonzero().squeeze_dim(1);
    let probe = |target: fn(&Measured) -> &Option<Tensor>| -> crate::Result<Option<f64>> {
        let Some(y) = target(&data) else {
            return Ok(None);
        };
        match &fit_data {
            Some(fit) => Ok(target(fit)
                .as_ref()
                .map(|y_fit| ridge_r2(&fit.feats, y_fit, &data.feats, y, options.ridge))),
            None => {
                let (train, test) = (split(&data, 0), split(&data, 1));
                if train.size()[0] == 0 || test.size()[0] == 0 {
                    return Err(crate::Error::usage(
                        options.data.path.display().to_string(),
                        "the probe needs windows from even- and odd-numbered episodes (or --probe-data)",
                    ));
                }
                Ok(Some(ridge_r2(
                    &data.feats.index_select(0, &train),
                    &y.index_select(0, &train),
                    &data.feats.index_select(0, &test),
                    &y.index_select(0, &test),
                    options.ridge,
                )))
            }
        }
    };
    let model_mse = data.model_se / data.count;
    let shuffled_mse = data.shuffled_se / data.count;
    let rows = data.feats.size()[0] as f64;
    Ok(Gates {
        windows: options.windows,
        context: options.context,
        horizon: options.horizon,
        model_mse,
        copy_last_mse: data.copy_se / data.count,
        shuffled_mse,
        shuffle_ratio: shuffled_mse / model_mse.max(1e-12),
        probe_eef_r2: probe(|m| &m.eef)?,
        probe_object_r2: probe(|m| &m.object)?,
        shift_penalty: PERTURBATIONS
            .iter()
            .zip(data.penalty_sums)
            .map(|(a, sum)| (*a, sum / rows))
            .collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn split(rows: i64) -> (Tensor, Tensor) {
        let index = Tensor::arange(rows, (Kind::Int64, Device::Cpu));
        (
            index.remainder(2).eq(0).nonzero().squeeze_dim(1),
            index.remainder(2).eq(1).nonzero().squeeze_dim(1),
        )
    }

    #[test]
    fn the_probe_recovers_a_linear_target_and_not_noise() {
        tch::manual_seed(3);
        let x = Tensor::randn([400, 12], (Kind::Float, Device::Cpu));
        let w = Tensor::randn([12, 3], (Kind::Float, Device::Cpu));
        let (train, test) = split(400);
        let linear = x.matmul(&w) + 0.5;
        let fit = |y: &Tensor| {
            ridge_r2(
                &x.index_select(0, &train),
                &y.index_select(0, &train),
                &x.index_select(0, &test),
                &y.index_select(0, &test),
                1e-3,
            )
        };
        assert!(fit(&linear) > 0.99);
        let noise = Tensor::randn([400, 3], (Kind::Float, Device::Cpu));
        assert!(fit(&noise) < 0.1);
        // The penalty shrinks the slopes, never the intercept: a large offset stays exact.
        let offset = x.matmul(&w) + 100.0;
        let r2 = ridge_r2(
            &x.index_select(0, &train),
            &offset.index_select(0, &train),
            &x.index_select(0, &test),
            &offset.index_select(0, &test),
            10.0,
        );
        assert!(r2 > 0.95, "{r2}");
    }
}
