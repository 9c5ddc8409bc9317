//! Where imagination stands for each plan of a batch, between the segments of a rollout: what
//! a budgeted rollout ([`super::budget`]) carries from one segment to the next.

use crate::error::Result;
use crate::model::State;
use tch::{Device, Tensor};

/// Each plan's current imagined state, in the form its rollout takes it.
#[derive(Debug)]
pub(super) enum Frontier {
    /// The fused CPU rollout's: the deterministic state `[N, deter]` (serving precision) and
    /// the stochastic classes as `[N, groups]` flat indices.
    Fused { deter: Tensor, index: Vec<i32> },
    /// The op-by-op rollout's model state.
    Ops(State),
}

/// Every plan of a batch ready to imagine.
#[derive(Debug)]
pub(super) struct Prepared {
    /// Where each plan starts: its observation's filtered state.
    pub start: Frontier,
    /// The plans' normalized actions, `[N, max H, A]` f32, padded to the longest horizon.
    pub actions: Tensor,
}

impl Frontier {
    /// The plans at `rows`, in that order (`groups`: stochastic groups per state).
    pub fn select(&self, rows: &[usize], groups: usize, device: Device) -> Result<Self> {
        let picked: Vec<i64> = rows.iter().map(|&r| r as i64).collect();
        let picked = Tensor::f_from_slice(&picked)?.to_device(device);
        Ok(match self {
            Frontier::Fused { deter, index } => Frontier::Fused {
                deter: deter.index_select(0, &picked).contiguous(),
                index: rows
                    .iter()
                    .flat_map(|&r| index[r * groups..(r + 1) * groups].iter().copied())
                    .collect(),
            },
            Frontier::Ops(state) => Frontier::Ops(state.index_select(&picked)),
        })
    }
}
