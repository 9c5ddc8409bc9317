//! The CPU rollout shaped for big matrix products (issue 10): the same imagination and value
//! head as [`crate::model::Rssm::img_step`] in mode plus [`crate::model::TwoHotHead::mean`],
//! arranged so that libtorch runs only GEMMs and [`super::kernels`] does everything between
//! them in one pass per row.
//!
//! What differs from the op-by-op path, all exact rewrites of the same maths:
//! * the stochastic state is kept as its `groups` class indices, so its one-hot products (the
//!   prior's input layer and the value head's first layer) are sums of `groups` weight rows
//!   instead of `[N, groups * classes]` GEMMs (a quarter of the `paper` preset's FLOPs);
//! * the action part of the prior's input layer is one GEMM for all H steps before the loop;
//! * `[x, h]`, the GRU input, lives in one preallocated buffer the kernels write into, so no
//!   step concatenates or allocates; every step's `h` and indices go straight into `[N, H, ..]`
//!   histories;
//! * the value head runs once over all `N x H` states after the recurrence;
//! * with several threads, the plans are split into one contiguous block per thread and each
//!   thread runs the whole rollout of its block with single-threaded GEMMs: no OpenMP team,
//!   hence no spin-waiting between the many small per-step GEMMs, and no synchronisation
//!   until the end.
//!
//! GEMMs and the one-hot tables are in the serving precision (the tables hold the same values
//! as the weights they come from); the action projection and every sum inside the kernels are
//! f32. In bf16, where libtorch can pack bf16 weights, the three per-step GEMMs run on weights
//! packed once ([`super::brgemm`]) and return f32 sums, which the kernels read as they are
//! (libtorch's bf16 `mm` would round them to bf16 and repack its weight on every call). Only
//! for CPU tensors: on a GPU the op-by-op path is used.

use super::brgemm::PackedWeight;
use super::kernels::Norm;
use crate::config::ModelConfig;
use crate::error::{Error, Result};
use std::cell::RefCell;
use std::collections::HashMap;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::{Arc, mpsc};
use tch::{Device, Kind, Tensor};

/// What one rollout imagined: every state's value and where each plan ended (the state a
/// further rollout of the same plans continues from; [`FastRollout::imagine_from`]).
#[derive(Debug)]
pub struct Imagined {
    /// The value of every imagined state, row-major `[N, H]`.
    pub values: Vec<f32>,
    /// The last deterministic state, `[N, deter]` in the serving precision.
    pub deter: Tensor,
    /// The last stochastic classes, `[N, groups]` flat indices (as `imagine` takes them).
    pub index: Vec<i32>,
}

/// Sizes and the plain (thread-shareable) parameters.
#[derive(Debug)]
struct Plain {
    pub(super) kind: Kind,
    pub(super) groups: usize,
    pub(super) classes: usize,
    pub(super) hidden: usize,
    pub(super) deter: usize,
    pub(super) units: usize,
    pub(super) action_dim: usize,
    pub(super) in_norm: Norm,
    pub(super) gru_norm: Norm,
    pub(super) out_norm: Norm,
    /// The value head's first layer norm, then one per further hidden layer.
    pub(super) value_norms: Vec<Norm>,
    pub(super) bins: Vec<f32>,
}

/// The per-step weights packed for [`super::brgemm`] (bf16 on a CPU where libtorch can pack
/// them): plain data, shared by every rollout thread.
#[derive(Debug)]
struct Packed {
    pub(super) gru: PackedWeight,
    pub(super) out: PackedWeight,
    pub(super) logits: PackedWeight,
    /// `img_logits`' bias (its serving-precision values) in f32: the packed product has no
    /// bias, so the argmax adds it.
    pub(super) logits_bias: Vec<f32>,
}

/// The tensors of the rollout (libtorch tensors are `Send`, not `Sync`: each worker thread
/// gets its own shallow copy).
#[derive(Debug)]
struct Weights {
    /// `img_in`'s columns for the one-hot stochastic state, transposed: `[S, hidden]`.
    pub(super) in_table: Tensor,
    /// `img_in`'s columns for the action, transposed: `[A, hidden]` f32.
    pub(super) in_action_t: Tensor,
    /// The GRU weight transposed: `[hidden + deter, 3 deter]`.
    pub(super) gru_t: Tensor,
    pub(super) out_t: Tensor,
    pub(super) logits_t: Tensor,
    pub(super) logits_bias: Tensor,
    /// The value head's first layer split: deter columns `[deter, units]` (a GEMM) and the
    /// one-hot columns as a table `[S, units]`.
    pub(super) value_deter_t: Tensor,
    pub(super) value_table: Tensor,
    /// The value head's further hidden layers, transposed `[units, units]`.
    pub(super) value_layers_t: Vec<Tensor>,
    pub(super) value_out_t: Tensor,
    pub(super) value_out_bias: Tensor,
}

impl Weights {
    fn shallow_clone(&self) -> Self {
        Self {
            in_table: self.in_table.shallow_clone(),
            in_action_t: self.in_action_t.shallow_clone(),
            gru_t: self.gru_t.shallow_clone(),
            out_t: self.out_t.shallow_clone(),
            logits_t: self.logits_t.shallow_clone(),
            logits_bias: self.logits_bias.shallow_clone(),
            value_deter_t: self.value_deter_t.shallow_clone(),
            value_table: self.value_table.shallow_clone(),
            value_layers_t: self
                .value_layers_t
                .iter()
                .map(Tensor::shallow_clone)
                .collect(),
            value_out_t: self.value_out_t.shallow_clone(),
            value_out_bias: self.value_out_bias.shallow_clone(),
        }
    }
}

/// A unit of work for a rollout thread.
type Task = Box<dyn FnOnce() + Send>;

/// Persistent rollout threads, each with libtorch set to one intra-op thread once (setting it
/// per call, on fresh threads, cost more than the work for small models).
#[derive(Debug)]
struct Pool {
    senders: Vec<mpsc::Sender<Task>>,
}

impl Pool {
    fn new(threads: usize) -> Result<Self> {
        let mut senders = Vec::with_capacity(threads);
        for i in 0..threads {
            let (sender, receiver) = mpsc::channel::<Task>();
            std::thread::Builder::new()
                .name(format!("lps-rollout-{i}"))
                .spawn(move || {
                    // OpenMP's thread count is per thread: this one runs its GEMMs alone.
                    tch::set_num_threads(1);
                    // A panicking task must not end the thread (its caller sees the lost
                    // result as an error and the next call finds the thread alive).
                    while let Ok(task) = receiver.recv() {
                        let _ = catch_unwind(AssertUnwindSafe(task));
                    }
                })
                .map_err(|e| {
                    Error::internal("rollout", format!("cannot start a rollout thread: {e}"))
                })?;
            senders.push(sender);
        }
        Ok(Self { senders })
    }
}

/// The weights of the rollout, rearranged once when a bundle is loaded for serving, and the
/// threads it runs on when asked for more than one.
#[derive(Debug)]
pub struct FastRollout {
    plain: Arc<Plain>,
    weights: Weights,
    /// The per-step products packed once; `None` in f32, or where the CPU or the shapes do
    /// not allow it (then those products are libtorch `mm`s).
    packed: Option<Arc<Packed>>,
    /// Started on the first call with several threads; dropped (threads end) with the rollout.
    pool: RefCell<Option<Pool>>,
}

fn weight(vars: &HashMap<String, Tensor>, name: &str) -> Result<Tensor> {
    vars.get(name).map(|t| t.detach()).ok_or_else(|| {
        Error::internal(
            "bundle",
            format!("the rollout needs tensor {name}, which the model does not have"),
        )
    })
}

fn to_f32_vec(t: &Tensor) -> Result<Vec<f32>> {
    let t = t.to_kind(Kind::Float).to_device(Device::Cpu).contiguous();
    let mut out = vec![0f32; t.numel()];
    t.f_copy_data(&mut out, t.numel())?;
    Ok(out)
}

fn norm(vars: &HashMap<String, Tensor>, prefix: &str, eps: f64) -> Result<Norm> {
    Ok(Norm {
        gamma: to_f32_vec(&weight(vars, &format!("{prefix}.norm.weight"))?)?,
        beta: to_f32_vec(&weight(vars, &format!("{prefix}.norm.bias"))?)?,
        eps: eps as f32,
    })
}

impl FastRollout {
    /// Rearranges the weights of a loaded model (already cast to `kind`, on the CPU).
    pub fn new(
        vars: &HashMap<String, Tensor>,
        cfg: &ModelConfig,
        action_dim: usize,
        kind: Kind,
    ) -> Result<Self> {
        if !matches!(kind, Kind::Float | Kind::BFloat16) {
            return Err(Error::internal(
                "dtype",
                format!("the CPU rollout runs in f32 or bf16, not {kind:?}"),
            ));
        }
        let (groups, classes, deter) = (
            cfg.stoch_groups as usize,
            cfg.stoch_classes as usize,
            cfg.deter,
        );
        let stoch = cfg.stoch_flat();
        let eps = cfg.layer_norm_eps;
        let transposed = |t: &Tensor| t.to_kind(kind).tr().contiguous();
        let img_in = weight(vars, "rssm.img_in.linear.weight")?; // [hidden, S + A]
        let value0 = weight(vars, "value.layer0.linear.weight")?; // [units, deter + S]
        let mut value_norms = vec![norm(vars, "value.layer0", eps)?];
        let mut value_layers_t = Vec::new();
        for i in 1..cfg.mlp_layers {
            value_layers_t.push(transposed(&weight(
                vars,
                &format!("value.layer{i}.linear.weight"),
            )?));
            value_norms.push(norm(vars, &format!("value.layer{i}"), eps)?);
        }
        let (range, count) = (cfg.twohot_range as f32, cfg.twohot_bins as usize);
        let plain = Plain {
            kind,
            groups,
            classes,
            hidden: cfg.hidden as usize,
            deter: deter as usize,
            units: cfg.mlp_units as usize,
            action_dim,
            in_norm: norm(vars, "rssm.img_in", eps)?,
            gru_norm: norm(vars, "rssm.gru", eps)?,
            out_norm: norm(vars, "rssm.img_out", eps)?,
            value_norms,
            bins: (0..count)
                .map(|i| -range + 2.0 * range * i as f32 / (count - 1) as f32)
                .collect(),
        };
        let weights = Weights {
            in_table: transposed(&img_in.narrow(1, 0, stoch)),
            in_action_t: img_in
                .narrow(1, stoch, action_dim as i64)
                .tr()
                .to_kind(Kind::Float)
                .contiguous(),
            gru_t: transposed(&weight(vars, "rssm.gru.linear.weight")?),
            out_t: transposed(&weight(vars, "rssm.img_out.linear.weight")?),
            logits_t: transposed(&weight(vars, "rssm.img_logits.weight")?),
            logits_bias: weight(vars, "rssm.img_logits.bias")?
                .to_kind(kind)
                .contiguous(),
            value_deter_t: transposed(&value0.narrow(1, 0, deter)),
            value_table: transposed(&value0.narrow(1, deter, stoch)),
            value_layers_t,
            value_out_t: padded_columns(&transposed(&weight(vars, "value.out.weight")?)),
            value_out_bias: padded_columns(
                &weight(vars, "value.out.bias")?.to_kind(kind).unsqueeze(0),
            )
            .squeeze_dim(0),
        };
        let packed = if kind == Kind::BFloat16 {
            pack(&weights)?.map(Arc::new)
        } else {
            None
        };
        Ok(Self {
            plain: Arc::new(plain),
            weights,
            packed,
            pool: RefCell::new(None),
        })
    }

    /// Whether the per-step products run on weights packed once ([`super::brgemm`]) rather
    /// than as libtorch `mm`s.
    pub fn packed(&self) -> bool {
        self.packed.is_some()
    }

    /// The value of every imagined state, row-major `[N, H]`, for `N` plans starting from
    /// `deter` (`[N, deter]`) and the stochastic classes `index` (`[N, groups]` flat indices)
    /// under `actions` (normalized, `[N, H, A]` f32), split over `threads` threads.
    pub fn imagine(
        &self,
        deter: &Tensor,
        index: &[i32],
        actions: &Tensor,
        threads: usize,
    ) -> Result<Vec<f32>> {
        self.imagine_from(deter, index, actions, threads)
            .map(|imagined| imagined.values)
    }

    /// [`Self::imagine`], also returning where each plan ended.
    pub fn imagine_from(
        &self,
        deter: &Tensor,
        index: &[i32],
        actions: &Tensor,
        threads: usize,
    ) -> Result<Imagined> {
        let p = &self.plain;
        let (n, _) = match actions.size().as_slice() {
            [n, h, a] if *a as usize == p.action_dim => (*n as usize, *h as usize),
            other => {
                return Err(Error::internal(
                    "plans",
                    format!(
                        "the rollout wants actions [N, H, {}], got {other:?}",
                        p.action_dim
                    ),
                ));
            }
        };
        if index.len() != n * p.groups || deter.size() != [n as i64, p.deter as i64] {
            return Err(Error::internal(
                "plans",
                format!(
                    "the rollout wants {n} start states, got deter {:?} and {} indices",
                    deter.size(),
                    index.len()
                ),
            ));
        }
        let deter = deter.to_kind(p.kind);
        let actions = actions.to_kind(Kind::Float);
        let threads = threads.clamp(1, n.max(1));
        if threads == 1 {
            return imagine_block(
                p,
                &self.weights,
                self.packed.as_deref(),
                &deter.contiguous(),
                index,
                &actions.contiguous(),
            );
        }
        let block = n.div_ceil(threads);
        let starts: Vec<usize> = (0..n).step_by(block).collect();
        let mut pool = self.pool.borrow_mut();
        if pool.as_ref().is_none_or(|p| p.senders.len() < starts.len()) {
            *pool = Some(Pool::new(starts.len())?);
        }
        let senders = pool.as_ref().map(|p| p.senders.clone()).unwrap_or_default();
        let (done, results) = mpsc::channel::<(usize, Result<Imagined>)>();
        for (i, (&start, sender)) in starts.iter().zip(&senders).enumerate() {
            let len = block.min(n - start);
            // Each task owns its inputs and weight handles (tensors are Send, not Sync).
            let (plain, weights, packed, done) = (
                Arc::clone(&self.plain),
                self.weights.shallow_clone(),
                self.packed.clone(),
                done.clone(),
            );
            let deter = deter.narrow(0, start as i64, len as i64).contiguous();
            let actions = actions.narrow(0, start as i64, len as i64).contiguous();
            let index = index[start * p.groups..(start + len) * p.groups].to_vec();
            let task: Task = Box::new(move || {
                let result = tch::no_grad(|| {
                    imagine_block(
                        &plain,
                        &weights,
                        packed.as_deref(),
                        &deter,
                        &index,
                        &actions,
                    )
                });
                let _ = done.send((i, result));
            });
            if sender.send(task).is_err() {
                *pool = None;
                return Err(Error::internal(
                    "rollout",
                    "a rollout thread has stopped; it is restarted on the next call",
                ));
            }
        }
        drop(done);
        let mut blocks: Vec<Option<Imagined>> = (0..starts.len()).map(|_| None).collect();
        for _ in 0..starts.len() {
            match results.recv() {
                Ok((i, result)) => blocks[i] = Some(result?),
                Err(_) => {
                    *pool = None;
                    return Err(Error::internal(
                        "rollout",
                        "a rollout thread stopped mid-call; it is restarted on the next call",
                    ));
                }
            }
        }
        let blocks: Vec<Imagined> = blocks.into_iter().flatten().collect();
        let deters: Vec<&Tensor> = blocks.iter().map(|b| &b.deter).collect();
        Ok(Imagined {
            deter: Tensor::f_cat(&deters, 0)?,
            index: blocks
                .iter()
                .flat_map(|b| b.index.iter().copied())
                .collect(),
            values: blocks.into_iter().flat_map(|b| b.values).collect(),
        })
    }
}

mod block;
mod packing;

use block::imagine_block;
use packing::{pack, padded_columns};
