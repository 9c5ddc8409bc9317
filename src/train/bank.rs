//! The data bank of a bundle (`lps data-bank`, issue 23: knowing when not to steer): the model
//! features of states the world model imagines on its own training data, so the server can say
//! how far a plan's imagined end state lies from anything the data showed.
//!
//! Each entry is a window of the data: the posterior of its first frame (from the learned
//! initial state, as at inference without history), imagined `horizon` steps under the
//! recorded actions, in the mode, as the server imagines; the end state's features `[deter,
//! one-hot stoch]`, L2-normalized. At serving, a plan's similarity to the data is the largest
//! cosine of its imagined end state with the bank (`steer::bank`): the shift penalty of Alg. 1
//! compares `s'` with the data's `s` from the same start, which inference does not have, so the
//! bank stands in for "the data's states".
//!
//! The bank also keeps each entry's recorded action chunk (normalized, `[M, horizon, A]`): the
//! action prior (`steer::bank`) measures how far a plan's actions lie from anything the data
//! did, in action space, where the world model's latent cannot tell a perturbed copy from the
//! demonstration.

use crate::bundle::{self, Bundle};
use crate::data::sampler::Sampler;
use crate::data::source::{self, LoadOptions, SourceSpec};
use crate::data::to_model_pixels;
use crate::model::Draw;
use std::collections::BTreeMap;
use tch::{Device, Kind, Tensor};

pub use crate::bundle::DATA_BANK_FILE as BANK_FILE;
/// Windows encoded per model call.
const CHUNK: usize = 64;

/// What `lps data-bank` needs.
#[derive(Debug, Clone)]
pub struct BankOptions {
    /// The bundle (the bank is written into it).
    pub model: std::path::PathBuf,
    /// The data the world model was trained on.
    pub data: Vec<SourceSpec>,
    /// Entries.
    pub entries: usize,
    /// Imagined steps from each window's first frame (the plans' horizon).
    pub horizon: usize,
    /// Seed of the window draw.
    pub seed: u64,
}

/// Builds the bank of `options.model` and writes it into the bundle; returns its entries.
pub fn build(options: &BankOptions) -> crate::Result<usize> {
    if options.entries == 0 || options.horizon == 0 {
        return Err(crate::Error::usage(
            "--entries, --horizon",
            "must be at least 1",
        ));
    }
    let bundle = Bundle::load(&options.model, Device::Cpu)?;
    let config = &bundle.config;
    let load = LoadOptions::actions_for(config);
    let sources = options
        .data
        .iter()
        .map(|spec| source::load(spec, &load).map(|(s, _)| s))
        .collect::<Result<Vec<_>, _>>()?;
    let sampler = Sampler::new(&sources, options.horizon, options.seed)?;
    let normalization = config.normalization.clone();
    let model = &bundle.model;
    let mut rows = Vec::new();
    let mut chunks = Vec::new();
    for chunk_start in (0..options.entries).step_by(CHUNK) {
        let n = CHUNK.min(options.entries - chunk_start);
        let (mut images, mut actions, mut proprio) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..n {
            let (s, e, start) = sampler.window(0, chunk_start + i);
            let episode = &sources[s].episodes[e];
            images.push(episode.frames.get(start as i64));
            let recorded = episode
                .actions
                .as_ref()
                .ok_or_else(|| crate::Error::missing(&episode.name, "actions"))?;
            actions.push(recorded.narrow(0, start as i64, options.horizon as i64));
            if let Some(values) = &episode.proprio {
                proprio.push(values.get(start as i64));
            }
        }
        let frames = Tensor::stack(&images, 0);
        let cameras: Vec<Tensor> = (0..frames.size()[1])
            .map(|c| to_model_pixels(&frames.select(1, c)))
            .collect();
        let proprio = (!proprio.is_empty()).then(|| {
            let raw = Tensor::stack(&proprio, 0);
            match &config.proprio {
                Some(p) => super::loss::normalize_values(&p.normalization, &raw),
                None => raw,
            }
        });
        let actions = super::loss::normalize_values(&normalization, &Tensor::stack(&actions, 0));
        chunks.push(actions.to_kind(Kind::Float));
        let end = tch::no_grad(|| {
            let embed = model.encoder.forward(&cameras, proprio.as_ref());
            let zeros = Tensor::zeros(
                [n as i64, config.action_dim as i64],
                (Kind::Float, Device::Cpu),
            );
            let start = model
                .rssm
                .obs_step(
                    &model.rssm.initial_drawn(n as i64, Draw::Mode),
                    &zeros,
                    &embed,
                    Draw::Mode,
                )
                .0;
            super::value::imagine_drawn(model, &start, &actions, Draw::Mode)
                .select(1, -1)
                .to_kind(Kind::Float)
        });
        rows.push(end);
    }
    let features = crate::steer::bank::unit_rows(&Tensor::cat(&rows, 0));
    let mut named = BTreeMap::new();
    named.insert("features".to_string(), features);
    named.insert(
        crate::steer::bank::ACTIONS_TENSOR.to_string(),
        Tensor::cat(&chunks, 0),
    );
    named.insert(
        "horizon".to_string(),
        Tensor::from_slice(&[options.horizon as f32]),
    );
    bundle::write_tensors(&options.model.join(BANK_FILE), &named)?;
    Ok(options.entries)
}
