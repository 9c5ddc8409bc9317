//! What a training run starts from: its data sources (checked against the model), the
//! normalization statistics a first finetuning computes from them, and a `--from` bundle's
//! config with the reconstruction targets it grows.

use crate::config::{ActionNormalization, BundleConfig, Normalization};
use crate::data::source::{self, LoadOptions, Source, SourceSpec};
use std::path::Path;

/// The sources `specs`, read as `config`'s model needs them: for finetuning (`finetune`)
/// with actions, proprioception and targets, every episode's action width checked; for
/// pretraining with optical flow (computed once into `flow_cache`).
pub(super) fn load_sources(
    specs: &[SourceSpec],
    finetune: bool,
    flow_cache: &Path,
    config: &BundleConfig,
) -> crate::Result<Vec<Source>> {
    let load = LoadOptions {
        cameras: config.cameras.clone(),
        image_size: config.model.image_size,
        with_actions: finetune,
        with_flow: !finetune,
        flow_cache: flow_cache.to_path_buf(),
        // Pretraining video has no proprioception: its encoder reads zeros (the mean).
        proprio: if finetune {
            source::proprio_keys(config)
        } else {
            Vec::new()
        },
        targets: if finetune {
            source::target_keys(config)
        } else {
            Vec::new()
        },
    };
    let mut sources = Vec::new();
    for spec in specs {
        let (source, computed) = source::load(spec, &load)?;
        if computed > 0 {
            eprintln!(
                "computed optical flow for {computed} episodes of {} (cached in {})",
                spec.path.display(),
                flow_cache.display()
            );
        }
        if finetune {
            for episode in &source.episodes {
                let dim = episode
                    .actions
                    .as_ref()
                    .map(|a| a.size()[1] as usize)
                    .unwrap_or(0);
                if dim != config.action_dim {
                    return Err(crate::Error::data(
                        &episode.name,
                        "actions",
                        format!(
                            "{dim} dims, the model's action dim is {}",
                            config.action_dim
                        ),
                    ));
                }
            }
        }
        sources.push(source);
    }
    Ok(sources)
}

/// Min/max normalization statistics of every action in the finetuning data.
pub(super) fn action_statistics(sources: &[Source], dim: usize) -> ActionNormalization {
    let mut low = vec![f32::INFINITY; dim];
    let mut high = vec![f32::NEG_INFINITY; dim];
    for episode in sources.iter().flat_map(|s| &s.episodes) {
        if let Some(actions) = &episode.actions {
            let lo: Vec<f32> = actions.amin(0, false).try_into().unwrap_or_default();
            let hi: Vec<f32> = actions.amax(0, false).try_into().unwrap_or_default();
            for d in 0..dim.min(lo.len()) {
                low[d] = low[d].min(lo[d]);
                high[d] = high[d].max(hi[d]);
            }
        }
    }
    ActionNormalization::min_max(&low, &high)
}

/// Mean/std statistics of every step's low-dimensional values that `of` gives per episode in
/// the finetuning data (the proprioception, or the reconstruction targets), with a floor of
/// 1e-3 raw units on the spread: a quaternion component or a gripper at rest barely moves.
pub(super) fn low_dim_statistics(
    sources: &[Source],
    dim: usize,
    of: impl Fn(&crate::data::Episode) -> Option<&tch::Tensor>,
) -> Normalization {
    let mut values = Vec::new();
    for episode in sources.iter().flat_map(|s| &s.episodes) {
        if let Some(p) = of(episode) {
            values.extend(Vec::<f32>::try_from(p.contiguous().view([-1])).unwrap_or_default());
        }
    }
    crate::config::Proprio::mean_std(dim, &values, 1e-3)
}

/// Where a bundle's reconstruction-targets decoder lives: the one part a `--from` start may
/// add to the bundle's model (fresh weights, learned from the first step).
pub(super) const TARGETS_DECODER: &str = "decoder.targets.";

/// Gives `config` (the `--from` bundle `dir`'s) the reconstruction targets asked for: the
/// bundle's own when it has the same, these when it has none; a bundle with other targets is
/// refused (its decoder learned those).
pub(super) fn grow_targets(
    config: &mut BundleConfig,
    targets: Option<&crate::config::Proprio>,
    dir: &std::path::Path,
) -> crate::Result<()> {
    let Some(targets) = targets else {
        return Ok(());
    };
    let usage = |reason: String| crate::Error::Usage {
        what: "--target".into(),
        reason,
    };
    match &config.targets {
        None => {
            config.targets = Some(targets.clone());
            config
                .validate()
                .map_err(|reason| usage(format!("with the bundle {}: {reason}", dir.display())))
        }
        Some(own) if own.keys == targets.keys && own.dims == targets.dims => Ok(()),
        Some(own) => Err(usage(format!(
            "the bundle {} reconstructs targets {}; --target asks for {}",
            dir.display(),
            own.layout(),
            targets.layout()
        ))),
    }
}
