//! The targets of value training: lambda-returns over an imagined window, the recorded
//! episodes' returns-to-go, and the imagination both are computed on.

use crate::model::{Draw, State, WorldModel};
use tch::{Kind, Tensor};

/// `G_t = r_t + gamma G_{t+1}`: the discounted return-to-go of each step of `rewards` `[T]`.
/// After the last step the episode either ends (`G_T = 0`) or, with `absorbing`, stays where it
/// ended, its last reward earned forever (`G_T = r_{T-1} / (1 - gamma)`): what a success that
/// holds (a lifted cube) is worth, however soon the recording stopped after it.
pub fn returns_to_go(
    rewards: &Tensor,
    gamma: f64,
    absorbing: bool,
) -> Result<Tensor, tch::TchError> {
    let values = Vec::<f64>::try_from(rewards.to_kind(Kind::Double).flatten(0, -1))?;
    let mut out = vec![0.0f32; values.len()];
    let mut next = match values.last() {
        Some(last) if absorbing && gamma < 1.0 => last / (1.0 - gamma),
        _ => 0.0,
    };
    for t in (0..values.len()).rev() {
        next = values[t] + gamma * next;
        out[t] = next as f32;
    }
    Ok(Tensor::from_slice(&out))
}

/// `R_k = r_k + gamma ((1 - lambda) v_{k+1} + lambda R_{k+1})`, `R_{h-1} = v_{h-1}`; returns the
/// targets of states `0..h-1`, `[B, h - 1]`.
pub fn lambda_returns(rewards: &Tensor, values: &Tensor, gamma: f64, lambda: f64) -> Tensor {
    let h = rewards.size()[1];
    let mut next = values.select(1, h - 1);
    let mut out = Vec::with_capacity(h as usize - 1);
    for k in (0..h - 1).rev() {
        let r = rewards.select(1, k)
            + (values.select(1, k + 1) * (1.0 - lambda) + &next * lambda) * gamma;
        out.push(r.shallow_clone());
        next = r;
    }
    out.reverse();
    Tensor::stack(&out, 1)
}

/// Rolls `state` through `actions` `[B, h, A]` (normalized) with the prior, each step's
/// stochastic state its mode; features `[B, h, F]`.
pub fn imagine(model: &WorldModel, start: &State, actions: &Tensor) -> Tensor {
    imagine_drawn(model, start, actions, Draw::Mode)
}

/// [`imagine`] with each step's stochastic state drawn `how` (`Draw::Probs`: the soft
/// imagination of `lps serve --imagine probs`).
pub fn imagine_drawn(model: &WorldModel, start: &State, actions: &Tensor, how: Draw) -> Tensor {
    let mut state = State {
        deter: start.deter.shallow_clone(),
        stoch: start.stoch.shallow_clone(),
        logits: start.logits.shallow_clone(),
    };
    let mut feats = Vec::new();
    for k in 0..actions.size()[1] {
        state = model.rssm.img_step(&state, &actions.select(1, k), how);
        feats.push(state.feat());
    }
    Tensor::stack(&feats, 1)
}
