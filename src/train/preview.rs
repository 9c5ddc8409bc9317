//! `lps value-preview`: how a value head sees the data. Draws one PNG:
//! * top: V along each demo of E (green: posterior states filtered with the recorded actions)
//!   and along perturbed rollouts from the same first frame (red: the recorded actions plus
//!   uniform noise of `perturb`, imagined with the prior);
//! * bottom: a histogram (blue bars) of plan scores for candidates at every 4th state: the
//!   policy's plans from a samples file when given, else perturbed copies of the recorded plan.
//!
//! No text is drawn (no font is shipped); the numbers are in the returned summary.

use super::plot::line;
use crate::bundle::Bundle;
use crate::data::source::{self, LoadOptions, SourceSpec};
use crate::model::{Draw, State};
use crate::steer::{Observation, Plans, Precision, Scorer};
use std::path::Path;
use tch::{Device, Kind, Tensor};

/// The figures behind the picture.
#[derive(Debug, Clone)]
pub struct PreviewSummary {
    /// Mean V over the demos' states.
    pub mean_value_demos: f64,
    /// Mean V over the perturbed rollouts' states.
    pub mean_value_perturbed: f64,
    /// Scores in the histogram.
    pub scores: Vec<f32>,
}

fn observation(frame: &Tensor, cameras: &[String]) -> Observation {
    Observation::current(crate::data::frame_images(frame, cameras))
}

/// Builds the preview of `model` on `data` and writes it to `out`.
pub fn preview(
    model: &Path,
    data: &SourceSpec,
    samples: Option<&Path>,
    out: &Path,
    perturb: f32,
) -> crate::Result<PreviewSummary> {
    let bundle = Bundle::load(model, Device::Cpu)?;
    let config = bundle.config.clone();
    let (source, _) = source::load(data, &LoadOptions::actions_for(&config))?;
    let policy = samples
        .map(|p| crate::data::samples::read(p, &source.episodes, config.action_dim))
        .transpose()?;
    let scale = Tensor::from_slice(&config.normalization.scale);
    tch::manual_seed(0);
    let (mut demo_curves, mut perturbed_curves) = (Vec::new(), Vec::new());
    tch::no_grad(|| {
        let m = &bundle.model;
        for episode in source.episodes.iter().take(8) {
            let Some(actions) = episode.actions.as_ref() else {
                continue;
            };
            let normalized = super::loss::normalize_values(&config.normalization, actions);
            let t = episode.len() as i64;
            let images: Vec<Tensor> = (0..config.cameras.len() as i64)
                .map(|c| crate::data::to_model_pixels(&episode.frames.select(1, c)))
                .collect();
            let proprio =
                config
                    .proprio
                    .as_ref()
                    .zip(episode.proprio.as_ref())
                    .map(|(proprio, values)| {
                        super::loss::normalize_values(&proprio.normalization, values)
                    });
            let embed = m.encoder.forward(&images, proprio.as_ref());
            let mut state = m.rssm.initial(1);
            let mut demo = Vec::new();
            let mut first: Option<State> = None;
            for k in 0..t {
                let action = if k == 0 {
                    normalized.get(0).zeros_like()
                } else {
                    normalized.get(k - 1)
                };
                let (post, _) = m.rssm.obs_step(
                    &state,
                    &action.unsqueeze(0),
                    &embed.get(k).unsqueeze(0),
                    Draw::Mode,
                );
                demo.push(m.value.mean(&post.feat()).double_value(&[0]) as f32);
                if first.is_none() {
                    first = Some(State {
                        deter: post.deter.shallow_clone(),
                        stoch: post.stoch.shallow_clone(),
                        logits: post.logits.shallow_clone(),
                    });
                }
                state = post;
            }
            let mut imagined =
                first.ok_or_else(|| crate::Error::missing(&episode.name, "frames"))?;
            let mut perturbed = vec![demo[0]];
            for k in 0..t - 1 {
                let noise = (Tensor::rand_like(&normalized.get(k)) * 2.0 - 1.0) * perturb as f64;
                imagined = m.rssm.img_step(
                    &imagined,
                    &(normalized.get(k) + noise).unsqueeze(0),
                    Draw::Mode,
                );
                perturbed.push(m.value.mean(&imagined.feat()).double_value(&[0]) as f32);
            }
            demo_curves.push(demo);
            perturbed_curves.push(perturbed);
        }
        Ok::<(), crate::Error>(())
    })?;

    let horizon = config
        .horizon
        .min(policy.as_ref().map(|p| p.horizon).unwrap_or(config.horizon));
    let scorer = Scorer::new(
        Bundle::load(model, Device::Cpu)?,
        Device::Cpu,
        Precision::F32,
    );
    let mut scores = Vec::new();
    for (e, episode) in source.episodes.iter().enumerate().take(8) {
        let Some(actions) = episode.actions.as_ref() else {
            continue;
        };
        let t = episode.len();
        for start in (0..t.saturating_sub(horizon)).step_by(4) {
            let candidates: Tensor = match &policy {
                Some(p) => p.plans[e].get(start as i64).narrow(1, 0, horizon as i64),
                None => {
                    let plan = actions.narrow(0, start as i64, horizon as i64);
                    let noise = (Tensor::rand(
                        [8, horizon as i64, config.action_dim as i64],
                        (Kind::Float, Device::Cpu),
                    ) * 2.0
                        - 1.0)
                        * (perturb as f64)
                        * &scale;
                    plan.unsqueeze(0) + noise
                }
            };
            let count = candidates.size()[0] as usize;
            let values: Vec<f32> = candidates.contiguous().view([-1]).try_into()?;
            let obs = observation(&episode.frames.get(start as i64), &config.cameras);
            scores.extend(
                scorer
                    .score(
                        &obs,
                        &Plans {
                            count,
                            horizon,
                            action_dim: config.action_dim,
                            values,
                        },
                        false,
                    )?
                    .scores,
            );
        }
    }

    let (w, top, bottom) = (800u32, 300u32, 200u32);
    let mut canvas = image::RgbImage::from_pixel(w, top + bottom, image::Rgb([255, 255, 255]));
    let all: Vec<f32> = demo_curves
        .iter()
        .chain(&perturbed_curves)
        .flatten()
        .copied()
        .collect();
    let (lo, hi) = all
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
    let span = (hi - lo).max(1e-6);
    let longest = demo_curves.iter().map(Vec::len).max().unwrap_or(2).max(2);
    let to_points = |curve: &[f32]| -> Vec<(f32, f32)> {
        curve
            .iter()
            .enumerate()
            .map(|(i, v)| {
                (
                    10.0 + i as f32 * (w as f32 - 20.0) / (longest - 1) as f32,
                    10.0 + (hi - v) / span * (top as f32 - 20.0),
                )
            })
            .collect()
    };
    for curve in &perturbed_curves {
        line(&mut canvas, &to_points(curve), [220, 40, 40]);
    }
    for curve in &demo_curves {
        line(&mut canvas, &to_points(curve), [30, 160, 60]);
    }
    line(
        &mut canvas,
        &[(0.0, top as f32), (w as f32, top as f32)],
        [0, 0, 0],
    );
    if !scores.is_empty() {
        let (slo, shi) = scores
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
        let bins = 40usize;
        let mut counts = vec![0usize; bins];
        for s in &scores {
            let i = (((s - slo) / (shi - slo).max(1e-6)) * (bins as f32 - 1.0)) as usize;
            counts[i.min(bins - 1)] += 1;
        }
        let peak = counts.iter().copied().max().unwrap_or(1).max(1);
        let bar = w / bins as u32;
        for (i, c) in counts.iter().enumerate() {
            let height = (*c as f32 / peak as f32 * (bottom as f32 - 20.0)) as u32;
            for x in i as u32 * bar + 1..(i as u32 + 1) * bar {
                for y in 0..height {
                    canvas.put_pixel(x, top + bottom - 1 - y, image::Rgb([40, 80, 200]));
                }
            }
        }
    }
    canvas
        .save(out)
        .map_err(|e| crate::Error::unwritable(out, e))?;
    let mean = |curves: &[Vec<f32>]| {
        let v: Vec<f32> = curves.iter().flatten().copied().collect();
        v.iter().map(|x| *x as f64).sum::<f64>() / v.len().max(1) as f64
    };
    Ok(PreviewSummary {
        mean_value_demos: mean(&demo_curves),
        mean_value_perturbed: mean(&perturbed_curves),
        scores,
    })
}
