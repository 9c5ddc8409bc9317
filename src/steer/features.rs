//! Diagnostics of the scorer: the model-state features behind a score.

use super::{Observation, Plans, Scorer, input};
use crate::error::Result;
use crate::model::inference;
use tch::{Device, Kind, Tensor};

impl Scorer {
    /// Diagnostics: the model-state feature of the observation's posterior, and of the state
    /// each plan's imagination ends in; `(observation [F], ends [B * F], F)`.
    pub fn features(
        &self,
        observation: &Observation,
        plans: &Plans,
    ) -> Result<(Vec<f32>, Vec<f32>, usize)> {
        let config = &self.bundle.config;
        input::validate_observation(observation, config)?;
        input::validate_plans(plans, config)?;
        let model = &self.bundle.model;
        let kind = self.precision.kind();
        inference(|| {
            let cameras: Vec<Tensor> =
                input::observation_tensors(observation, config, self.device)?
                    .into_iter()
                    .map(|t| t.to_kind(kind))
                    .collect();
            let proprio = input::proprio_rows(
                std::iter::once(observation.proprio.as_slice()),
                config,
                self.device,
                kind,
            )?;
            let embed = model.encoder.forward(&cameras, proprio.as_ref());
            let post = self.start_states(&[observation], &embed)?;
            let mut raw = plans.values.clone();
            config.normalization.normalize(&mut raw);
            let actions = Tensor::f_from_slice(&raw)?
                .f_reshape([
                    plans.count as i64,
                    plans.horizon as i64,
                    plans.action_dim as i64,
                ])?
                .to_device(self.device)
                .to_kind(kind);
            let owner = Tensor::zeros([plans.count as i64], (Kind::Int64, self.device));
            let mut state = post.index_select(&owner);
            for k in 0..plans.horizon as i64 {
                state = model
                    .rssm
                    .img_step(&state, &actions.select(1, k), self.imagination);
            }
            let to_vec = |t: Tensor| -> Result<Vec<f32>> {
                let t = t.to_kind(Kind::Float).to_device(Device::Cpu).contiguous();
                let mut out = vec![0f32; t.numel()];
                t.f_copy_data(&mut out, t.numel())?;
                Ok(out)
            };
            let f = config.model.feat_size() as usize;
            Ok((to_vec(post.feat())?, to_vec(state.feat())?, f))
        })
    }
}
