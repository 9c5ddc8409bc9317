//! What the world model imagines a plan leads to, as pictures: every imagined state of a job's
//! plans decoded by the world model's image decoder (the `Imagine` RPC, `lps imagine`).

use super::Scorer;
use super::frontier::Frontier;
use crate::api::{ImaginedFrames, ScoreJob, ScoreOutput, argmax};
use crate::error::{Error, Result};
use crate::model::inference;
use tch::{Device, Kind};

impl Scorer {
    /// Scores `job` exactly on the op-by-op rollout (which keeps every imagined state) and
    /// decodes each imagined state into every camera's frame.
    pub(super) fn imagine_frames(
        &self,
        job: &ScoreJob<'_>,
        with_step_values: bool,
    ) -> Result<ScoreOutput> {
        let model = &self.bundle.model;
        let config = &self.bundle.config;
        let (b, h) = (job.plans().count, job.plans().horizon);
        let (values, images, priors) = inference(|| -> Result<_> {
            let prepared = self.prepare_for(std::slice::from_ref(job), false)?;
            let priors = self.priors(std::slice::from_ref(job), &prepared.actions)?;
            let Frontier::Ops(state) = prepared.start else {
                return Err(Error::internal(
                    "scorer",
                    "the op-by-op start state was not made",
                ));
            };
            let (values, feats, _) = self.roll_ops(state, &prepared.actions);
            let images = model.decoder.forward(&feats.flatten(0, 1));
            Ok((values, images, priors))
        })?;
        let values: Vec<f32> = Vec::try_from(values.to_device(Device::Cpu).flatten(0, -1))?;
        let w = super::weights::plan_weights(h, config.plan_discount);
        let scores: Vec<f32> = (0..b)
            .map(|p| {
                super::weights::weighted_value(&values[p * h..(p + 1) * h], &w) - priors.penalty[p]
            })
            .collect();
        if let Some(i) = scores.iter().position(|s| !s.is_finite()) {
            return Err(Error::Torch(tch::TchError::Kind(format!(
                "the model produced a non-finite score for plan {i}"
            ))));
        }
        let size = config.model.image_size as usize;
        let frames = config
            .cameras
            .iter()
            .zip(images)
            .map(|(camera, image)| {
                // [B * H, 3, S, S] in [-0.5, 0.5] -> [B * H, S, S, 3] bytes.
                let bytes = ((image.to_kind(Kind::Float).to_device(Device::Cpu) + 0.5) * 255.0)
                    .round()
                    .clamp(0.0, 255.0)
                    .to_kind(Kind::Uint8)
                    .permute([0, 2, 3, 1])
                    .contiguous();
                let len = b * h * size * size * 3;
                let mut pixels = vec![0u8; len];
                bytes.f_copy_data(&mut pixels, len)?;
                Ok(ImaginedFrames {
                    camera: camera.clone(),
                    size,
                    pixels,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(ScoreOutput {
            best_index: argmax(&scores),
            scores,
            step_values: with_step_values.then_some(values),
            work: None,
            frames: Some(frames),
            similarity: None,
            action_distance: priors.distance,
        })
    }
}
