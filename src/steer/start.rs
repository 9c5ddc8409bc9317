//! Where imagination starts: each observation's filtered state (the current frame's posterior
//! given the prior its history leads to), fanned out to its plans, and the plans normalized
//! and padded into one batch ([`Prepared`]) for the fused or the op-by-op rollout.

use super::*;

impl Scorer {
    /// The state imagination starts from for each observation, in order: the posterior of the
    /// current frame (`embed` `[J, E]`) given the prior its history leads to, or the learned
    /// initial state's first prior when it has none (one batched call when no job has history).
    pub(super) fn start_states(
        &self,
        observations: &[&Observation],
        embed: &Tensor,
    ) -> Result<State> {
        let model = &self.bundle.model;
        let first = &self.first_prior;
        if observations.iter().all(|o| o.history.is_empty()) {
            let j = observations.len() as i64;
            let prior = State {
                deter: first.deter.expand([j, -1], false),
                stoch: first.stoch.expand([j, -1], false),
                logits: first.logits.expand([j, -1, -1], false),
            };
            return Ok(model.rssm.posterior(&prior, embed, self.imagination));
        }
        let mut rows = Vec::with_capacity(observations.len());
        for (i, observation) in observations.iter().enumerate() {
            let prior = self.history_prior(observation)?;
            rows.push(model.rssm.posterior(
                &prior,
                &embed.narrow(0, i as i64, 1),
                self.imagination,
            ));
        }
        let cat = |part: fn(&State) -> &Tensor| {
            Tensor::cat(&rows.iter().map(part).collect::<Vec<_>>(), 0)
        };
        Ok(State {
            deter: cat(|s| &s.deter),
            stoch: cat(|s| &s.stoch),
            logits: cat(|s| &s.logits),
        })
    }

    /// The prior of the current step after filtering over `observation.history` (each frame
    /// corrects the state, each executed action advances it); the first prior when empty.
    fn history_prior(&self, observation: &Observation) -> Result<State> {
        let config = &self.bundle.config;
        let model = &self.bundle.model;
        let kind = self.precision.kind();
        let first = &self.first_prior;
        let mut prior = State {
            deter: first.deter.shallow_clone(),
            stoch: first.stoch.shallow_clone(),
            logits: first.logits.shallow_clone(),
        };
        if observation.history.is_empty() {
            return Ok(prior);
        }
        // Every history frame through the encoder in one call.
        let per_step: Vec<Vec<Tensor>> = observation
            .history
            .iter()
            .map(|step| input::camera_tensors(&step.cameras, config, Device::Cpu))
            .collect::<Result<_>>()?;
        let cameras: Vec<Tensor> = (0..config.cameras.len())
            .map(|c| {
                Tensor::cat(&per_step.iter().map(|t| &t[c]).collect::<Vec<_>>(), 0)
                    .to_device(self.device)
                    .to_kind(kind)
            })
            .collect();
        let proprio = input::proprio_rows(
            observation
                .history
                .iter()
                .map(|step| step.proprio.as_slice()),
            config,
            self.device,
            kind,
        )?;
        let embeds = model.encoder.forward(&cameras, proprio.as_ref());
        for (k, step) in observation.history.iter().enumerate() {
            let post =
                model
                    .rssm
                    .posterior(&prior, &embeds.narrow(0, k as i64, 1), self.imagination);
            let mut action = step.action.clone();
            config.normalization.normalize(&mut action);
            let action = Tensor::f_from_slice(&action)?
                .f_reshape([1, config.action_dim as i64])?
                .to_device(self.device)
                .to_kind(kind);
            prior = model.rssm.img_step(&post, &action, self.imagination);
        }
        Ok(prior)
    }

    /// Every plan of `jobs` ready to imagine: where it starts (its observation's filtered
    /// state, fanned out) and its normalized actions padded to the longest horizon.
    pub(super) fn prepare(&self, jobs: &[ScoreJob<'_>]) -> Result<Prepared> {
        self.prepare_for(jobs, self.fused.is_some())
    }

    /// [`Self::prepare`] for the fused rollout (`fused`) or the op-by-op one.
    pub(super) fn prepare_for(&self, jobs: &[ScoreJob<'_>], fused: bool) -> Result<Prepared> {
        let config = &self.bundle.config;
        let model = &self.bundle.model;
        let a = config.action_dim;
        let max_h = jobs.iter().map(|j| j.plans().horizon).max().unwrap_or(1);
        let total: usize = jobs.iter().map(|j| j.plans().count).sum();

        // Observations: per camera, [J, 3, S, S], converted on the host and copied to the
        // device once per batch and camera (pinned memory on a GPU, so the copy is DMA).
        let per_job: Vec<Vec<Tensor>> = jobs
            .iter()
            .map(|j| input::observation_tensors(j.observation(), config, Device::Cpu))
            .collect::<Result<_>>()?;
        let kind = self.precision.kind();
        let cameras: Vec<Tensor> = (0..config.cameras.len())
            .map(|c| {
                to_device_once(
                    Tensor::cat(&per_job.iter().map(|t| &t[c]).collect::<Vec<_>>(), 0),
                    self.device,
                )
                .to_kind(kind)
            })
            .collect();
        let proprio = input::proprio_rows(
            jobs.iter().map(|job| job.observation().proprio.as_slice()),
            config,
            self.device,
            kind,
        )?;
        let embed = model.encoder.forward(&cameras, proprio.as_ref());
        let observations: Vec<&Observation> = jobs.iter().map(|job| job.observation()).collect();
        let posterior = self.start_states(&observations, &embed)?;

        // Plans: normalized, padded to max_h, [N, max_h, A]; owner[i] = job of plan i.
        let mut actions = vec![0f32; total * max_h * a];
        let mut owner = Vec::with_capacity(total);
        let mut row = 0;
        for (j, job) in jobs.iter().enumerate() {
            let p = job.plans();
            for plan in 0..p.count {
                let dst = &mut actions[(row + plan) * max_h * a..][..p.horizon * a];
                dst.copy_from_slice(p.plan(plan));
                config.normalization.normalize(dst);
                owner.push(j as i64);
            }
            row += p.count;
        }
        let actions = to_device_once(
            Tensor::f_from_slice(&actions)?.f_reshape([total as i64, max_h as i64, a as i64])?,
            self.device,
        );
        let owner_index = owner;
        let owner = to_device_once(Tensor::f_from_slice(&owner_index)?, self.device);

        let start = if fused {
            // Start states as the fused rollout wants them: h per plan, z as class indices.
            let (groups, classes) = (config.model.stoch_groups, config.model.stoch_classes);
            let classes_of_job = posterior
                .stoch
                .view([jobs.len() as i64, groups, classes])
                .argmax(-1, false)
                + Tensor::arange(groups, (Kind::Int64, self.device)) * classes;
            let per_job: Vec<i64> =
                Vec::try_from(classes_of_job.to_kind(Kind::Int64).flatten(0, -1))?;
            let g = groups as usize;
            let index: Vec<i32> = owner_index
                .iter()
                .flat_map(|&j| {
                    per_job[j as usize * g..(j as usize + 1) * g]
                        .iter()
                        .map(|&c| c as i32)
                })
                .collect();
            Frontier::Fused {
                deter: posterior.deter.index_select(0, &owner),
                index,
            }
        } else {
            Frontier::Ops(posterior.index_select(&owner))
        };
        Ok(Prepared { start, actions })
    }
}

/// A host tensor on `device`: unchanged on the CPU; on a GPU staged in pinned memory and
/// copied without blocking (the next kernel on the stream waits for it).
pub(super) fn to_device_once(host: Tensor, device: Device) -> Tensor {
    if device.is_cuda() {
        let kind = host.kind();
        match host.f_pin_memory(device) {
            Ok(pinned) => pinned.to_device_(device, kind, true, false),
            Err(_) => host.to_device(device),
        }
    } else {
        host
    }
}
