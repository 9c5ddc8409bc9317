//! The scorer as a server runs it: the device and number format chosen, loading a bundle onto
//! them, the plain-type summary, the [`crate::api::Backend`] implementation and the fault drill.

use super::{DeviceChoice, ModelSummary, Precision, ScoreJob, ScoreOutput, Scorer, dtype};
use crate::bundle::Bundle;
use crate::error::{Error, Result};
use tch::{Device, Kind, Tensor};

impl Precision {
    /// The libtorch kind of weights and activations.
    pub fn kind(self) -> Kind {
        match self {
            Precision::F32 => Kind::Float,
            Precision::Bf16 => Kind::BFloat16,
        }
    }
}

impl DeviceChoice {
    /// The libtorch device this choice means on this machine.
    pub fn resolve(self) -> Result<Device> {
        match self {
            DeviceChoice::Cpu => Ok(Device::Cpu),
            DeviceChoice::Auto => Ok(Device::cuda_if_available()),
            DeviceChoice::Cuda if tch::Cuda::is_available() => Ok(Device::Cuda(0)),
            DeviceChoice::Cuda => Err(Error::Unsupported {
                what: "--device cuda".into(),
                reason: "no CUDA device is visible (is this a CPU build of libtorch?)".into(),
            }),
        }
    }
}

impl Scorer {
    /// Loads the bundle in `dir` onto the chosen device, with `threads` libtorch threads on
    /// the calling thread (the thread that will own the scorer).
    pub fn load(
        dir: &std::path::Path,
        device: DeviceChoice,
        precision: Precision,
        threads: i32,
    ) -> Result<Self> {
        let device = device.resolve()?;
        if threads > 0 {
            tch::set_num_threads(threads);
        }
        let bundle = Bundle::load(dir, device)?;
        let bank = super::bank::DataBank::load(
            dir,
            bundle.config.model.feat_size(),
            bundle.config.action_dim as i64,
            device,
        )?;
        let mut scorer = Self::new(bundle, device, precision);
        scorer.set_data_bank(bank);
        let rollout_threads = if threads > 0 {
            threads as usize
        } else {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        };
        scorer.set_rollout_threads(rollout_threads);
        Ok(scorer)
    }

    /// Like [`Scorer::load`], with the precision chosen for the resolved device by `dtype`;
    /// also returns the reason for the choice.
    pub fn load_with_dtype(
        dir: &std::path::Path,
        device: DeviceChoice,
        dtype: dtype::DtypeChoice,
        threads: i32,
    ) -> Result<(Self, String)> {
        let resolved = device.resolve()?;
        let (precision, reason) = dtype.resolve(resolved);
        Ok((Self::load(dir, device, precision, threads)?, reason))
    }

    /// The plain-type summary a server reports.
    pub fn summary(&self) -> ModelSummary {
        let (_, parameters) = crate::model::parameter_counts(&self.bundle.vs);
        let device = match self.device {
            Device::Cuda(i) => format!("cuda:{i}"),
            _ => "cpu".to_string(),
        };
        ModelSummary {
            config: self.bundle.config.clone(),
            parameters,
            precision: self.precision,
            device,
            imagination: self.imagination().name(),
        }
    }
}

impl Scorer {
    /// Loads the bundle as `lps serve` runs it (the backend the server's engine owns), logging
    /// the number format and rollout chosen and why.
    pub fn load_for_serving(options: &crate::api::LoadOptions) -> Result<Self> {
        // The loader's errors name the bundle's file and what is wrong with it.
        let (mut scorer, reason) = Self::load_with_dtype(
            &options.model_dir,
            options.device,
            options.dtype,
            options.threads,
        )?;
        if let Some(imagination) = options.imagination {
            scorer.set_imagination(imagination);
        }
        if options.similarity_weight != 0.0 && !scorer.has_data_bank() {
            return Err(Error::usage(
                format!("--similarity-weight {}", options.similarity_weight),
                format!(
                    "needs the bundle's data bank ({}; made by `lps data-bank`)",
                    options
                        .model_dir
                        .join(crate::bundle::DATA_BANK_FILE)
                        .display()
                ),
            ));
        }
        scorer.set_similarity_weight(options.similarity_weight);
        let action_prior_weight = served_weight(
            "--action-prior-weight",
            options.action_prior_weight,
            scorer.config().action_prior_weight,
        )?;
        if action_prior_weight != 0.0 && !scorer.has_action_bank() {
            return Err(Error::usage(
                format!(
                    "--action-prior-weight {action_prior_weight} (or the bundle's `action_prior_weight`)"
                ),
                format!(
                    "needs a data bank with recorded action chunks ({}; made by `lps data-bank`)",
                    options
                        .model_dir
                        .join(crate::bundle::DATA_BANK_FILE)
                        .display()
                ),
            ));
        }
        scorer.set_action_prior_weight(action_prior_weight);
        let consensus_weight = served_weight(
            "--consensus-weight",
            options.consensus_weight,
            scorer.config().consensus_weight,
        )?;
        scorer.set_consensus_weight(consensus_weight);
        let elite = options.elite.or(scorer.config().elite).unwrap_or(1);
        if elite == 0 {
            return Err(Error::usage(
                "--elite",
                "must be at least 1 (1: the best-scoring plan), got 0",
            ));
        }
        scorer.set_elite(elite);
        tracing::info!(
            data_bank = scorer.has_data_bank(),
            similarity_weight = options.similarity_weight,
            action_prior_weight,
            consensus_weight,
            elite,
            "similarity to the data; the answer's plan: the most typical of the `elite` best"
        );
        tracing::info!(precision = scorer.summary().precision.name(), reason = %reason, "number format chosen");
        tracing::info!(
            rollout = scorer.rollout_name(),
            rollout_threads = scorer.rollout_threads(),
            packed_products = scorer.packed_products(),
            kernels = super::kernels::simd::active().name(),
            imagination = scorer.imagination().name(),
            imagination_from = if options.imagination.is_some() {
                "--imagine"
            } else {
                "the bundle's record"
            },
            "rollout chosen (fused: CPU kernels between single-threaded GEMMs, plans split over the threads; packed: bf16 per-step products on weights packed once)"
        );
        Ok(scorer)
    }
}

impl crate::api::Backend for Scorer {
    fn summary(&self) -> ModelSummary {
        Scorer::summary(self)
    }

    fn score_many(
        &self,
        jobs: &[ScoreJob<'_>],
        with_step_values: bool,
    ) -> Result<Vec<ScoreOutput>> {
        Scorer::score_many(self, jobs, with_step_values)
    }

    fn provoke_fault(&self) -> Result<()> {
        provoke_libtorch_error()
    }

    fn shrinker(&self) -> Option<crate::api::Shrink> {
        Some(super::input::shrink_observation)
    }
}

/// Fails with a genuine libtorch error (a view to an impossible shape): the server's fault
/// drills use it to exercise the model-failure path exactly as a device or kernel error would.
pub fn provoke_libtorch_error() -> Result<()> {
    let _view = Tensor::zeros([2], (Kind::Float, Device::Cpu)).f_view([3])?;
    Ok(())
}

/// A prior's weight as served: the flag's `given` value, else the bundle's `recorded` one, else
/// 0 (off); refused, naming `flag`, unless it is a finite number >= 0.
fn served_weight(flag: &str, given: Option<f32>, recorded: Option<f32>) -> Result<f32> {
    let weight = given.or(recorded).unwrap_or(0.0);
    if !(weight.is_finite() && weight >= 0.0) {
        return Err(Error::usage(
            flag,
            format!("must be a finite number >= 0, got {weight}"),
        ));
    }
    Ok(weight)
}
