//! The recurrent state-space model (DreamerV3): a deterministic GRU state h and a stochastic
//! state z of `groups` categoricals with `classes` classes each.
//!
//! * prior ("img step"): `Linear(z, a) LN SiLU -> GRU -> Linear(h) LN SiLU -> logits`
//! * posterior ("obs step"): `Linear([h, embed]) LN SiLU -> logits`
//! * the initial h is learned (`tanh` of a parameter), its z the mode of the prior from it.

use super::dist::{mode_one_hot, straight_through_sample, unimix_probs};
use super::layers::LinearNormAct;
use super::mixed;
use crate::config::ModelConfig;
use tch::Tensor;
use tch::nn::{self, Module};

/// How the stochastic state is drawn from its distribution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Draw {
    /// A straight-through one-hot sample (training).
    Sample,
    /// The most likely class (deterministic imagination for steering).
    Mode,
    /// The unimix class probabilities themselves (deterministic "soft" imagination: keeps
    /// differences smaller than a class flip; BENCHMARKS.md, "Issue 18, fifth pass").
    Probs,
}

impl From<crate::api::Imagination> for Draw {
    fn from(imagination: crate::api::Imagination) -> Self {
        match imagination {
            crate::api::Imagination::Mode => Self::Mode,
            crate::api::Imagination::Probs => Self::Probs,
        }
    }
}

/// One model state.
#[derive(Debug)]
pub struct State {
    /// Deterministic part h, `[N, deter]`.
    pub deter: Tensor,
    /// Stochastic part z as flattened one-hot vectors, `[N, groups * classes]`.
    pub stoch: Tensor,
    /// Raw logits of z's distribution, `[N, groups, classes]`; see [`Rssm::probs`].
    pub logits: Tensor,
}

impl State {
    /// `concat(h, flatten(z))`, the input of every head.
    pub fn feat(&self) -> Tensor {
        Tensor::cat(&[&self.deter, &self.stoch], -1)
    }

    /// The rows selected by `index` (used to fan one observation's state out to its plans).
    pub fn index_select(&self, index: &Tensor) -> State {
        State {
            deter: self.deter.index_select(0, index),
            stoch: self.stoch.index_select(0, index),
            logits: self.logits.index_select(0, index),
        }
    }
}

/// GRU cell with LayerNorm on the gate pre-activations and update-gate bias -1 (NM512 port).
#[derive(Debug)]
struct NormGru {
    linear: nn::Linear,
    norm: nn::LayerNorm,
    size: i64,
    eps: f64,
}

impl NormGru {
    fn new(path: &nn::Path, inputs: i64, size: i64, eps: f64) -> Self {
        let linear = nn::linear(
            path / "linear",
            inputs + size,
            3 * size,
            nn::LinearConfig {
                bias: false,
                ..Default::default()
            },
        );
        let norm = nn::layer_norm(
            path / "norm",
            vec![3 * size],
            nn::LayerNormConfig {
                eps,
                ..Default::default()
            },
        );
        Self {
            linear,
            norm,
            size,
            eps,
        }
    }

    fn forward(&self, input: &Tensor, state: &Tensor) -> Tensor {
        // The gates and the state update stay f32 in mixed precision (the state is carried
        // over the whole sequence).
        let parts = mixed::float(&mixed::layer_norm(
            &self.norm,
            &mixed::linear(&self.linear, &Tensor::cat(&[input, state], -1)),
            self.eps,
        ));
        let gates = parts.split(self.size, -1);
        let reset = gates[0].sigmoid();
        let candidate = (reset * &gates[1]).tanh();
        let update = (&gates[2] - 1.0).sigmoid();
        &update * candidate + (1.0 - &update) * state
    }
}

/// The RSSM.
#[derive(Debug)]
pub struct Rssm {
    img_in: LinearNormAct,
    gru: NormGru,
    img_out: LinearNormAct,
    img_logits: nn::Linear,
    obs_out: LinearNormAct,
    obs_logits: nn::Linear,
    initial_deter: Tensor,
    groups: i64,
    classes: i64,
    unimix: f64,
}

impl Rssm {
    /// An RSSM taking `action_dim` actions and `embed_size` observation embeddings.
    pub fn new(path: &nn::Path, action_dim: i64, embed_size: i64, cfg: &ModelConfig) -> Self {
        let eps = cfg.layer_norm_eps;
        Self {
            img_in: LinearNormAct::new(
                &(path / "img_in"),
                cfg.stoch_flat() + action_dim,
                cfg.hidden,
                eps,
            ),
            gru: NormGru::new(&(path / "gru"), cfg.hidden, cfg.deter, eps),
            img_out: LinearNormAct::new(&(path / "img_out"), cfg.deter, cfg.hidden, eps),
            img_logits: nn::linear(
                path / "img_logits",
                cfg.hidden,
                cfg.stoch_flat(),
                Default::default(),
            ),
            obs_out: LinearNormAct::new(
                &(path / "obs_out"),
                cfg.deter + embed_size,
                cfg.hidden,
                eps,
            ),
            obs_logits: nn::linear(
                path / "obs_logits",
                cfg.hidden,
                cfg.stoch_flat(),
                Default::default(),
            ),
            initial_deter: path.zeros("initial_deter", &[cfg.deter]),
            groups: cfg.stoch_groups,
            classes: cfg.stoch_classes,
            unimix: cfg.unimix,
        }
    }

    /// The unimix probabilities of a state's stochastic part, `[N, groups, classes]`.
    pub fn probs(&self, state: &State) -> Tensor {
        unimix_probs(&state.logits, self.unimix)
    }

    /// Draws z from raw logits `[N, groups * classes]`; returns `(flat one-hot, logits)`.
    /// The mode skips the softmax: unimix is monotonic, so the argmax of the logits is the
    /// argmax of the mixed probabilities.
    fn draw(&self, logits: &Tensor, how: Draw) -> (Tensor, Tensor) {
        let logits = logits.reshape([-1, self.groups, self.classes]);
        let one_hot = match how {
            Draw::Sample => straight_through_sample(&unimix_probs(&logits, self.unimix)),
            Draw::Mode => mode_one_hot(&logits),
            // In the logits' number format, as the one-hot draws are (bf16 serving feeds the
            // stochastic state to bf16 weights).
            Draw::Probs => unimix_probs(&logits, self.unimix).to_kind(logits.kind()),
        };
        (one_hot.flatten(1, -1), logits)
    }

    /// The learned initial state for a batch of `n`: `h = tanh(param)`, z = prior mode from h.
    pub fn initial(&self, n: i64) -> State {
        self.initial_drawn(n, Draw::Mode)
    }

    /// [`Rssm::initial`] with z drawn `how` from the prior of h.
    pub fn initial_drawn(&self, n: i64, how: Draw) -> State {
        let deter = self
            .initial_deter
            .tanh()
            .unsqueeze(0)
            .expand([n, -1], false)
            .contiguous();
        let (stoch, logits) = self.draw(
            &mixed::float(&mixed::linear(
                &self.img_logits,
                &self.img_out.forward(&deter),
            )),
            how,
        );
        State {
            deter,
            stoch,
            logits,
        }
    }

    /// Prior step: the next state from `prev` and `action` `[N, action_dim]`, no observation.
    pub fn img_step(&self, prev: &State, action: &Tensor, how: Draw) -> State {
        let x = self.img_in.forward(&Tensor::cat(
            &[&prev.stoch, &action.to_kind(prev.stoch.kind())],
            -1,
        ));
        let deter = self.gru.forward(&x, &prev.deter);
        let logits = mixed::linear(&self.img_logits, &self.img_out.forward(&deter));
        let (stoch, logits) = self.draw(&mixed::float(&logits), how);
        State {
            deter,
            stoch,
            logits,
        }
    }

    /// Posterior step: the prior from `prev` and `action`, then z corrected by the observation
    /// `embed`. Returns `(posterior, prior)`; both share h.
    pub fn obs_step(
        &self,
        prev: &State,
        action: &Tensor,
        embed: &Tensor,
        how: Draw,
    ) -> (State, State) {
        let prior = self.img_step(prev, action, how);
        (self.posterior(&prior, embed, how), prior)
    }

    /// The posterior given the prior of the same step (whose h it shares) and the observation
    /// `embed`: the second half of [`Rssm::obs_step`].
    pub fn posterior(&self, prior: &State, embed: &Tensor, how: Draw) -> State {
        let x = self
            .obs_out
            .forward(&Tensor::cat(&[&prior.deter, embed], -1));
        let (stoch, logits) = self.draw(&mixed::float(&mixed::linear(&self.obs_logits, &x)), how);
        State {
            deter: prior.deter.shallow_clone(),
            stoch,
            logits,
        }
    }
}
