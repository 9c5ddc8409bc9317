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
use super::kernels::{self, Bf16, Element, Norm, Rows};
use crate::config::ModelConfig;
use crate::error::{Error, Result};
use std::cell::RefCell;
use std::collections::HashMap;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::{Arc, mpsc};
use tch::{Device, Kind, Tensor};

/// Sizes and the plain (thread-shareable) parameters.
#[derive(Debug)]
struct Plain {
    kind: Kind,
    groups: usize,
    classes: usize,
    hidden: usize,
    deter: usize,
    units: usize,
    action_dim: usize,
    in_norm: Norm,
    gru_norm: Norm,
    out_norm: Norm,
    /// The value head's first layer norm, then one per further hidden layer.
    value_norms: Vec<Norm>,
    bins: Vec<f32>,
}

/// The per-step weights packed for [`super::brgemm`] (bf16 on a CPU where libtorch can pack
/// them): plain data, shared by every rollout thread.
#[derive(Debug)]
struct Packed {
    gru: PackedWeight,
    out: PackedWeight,
    logits: PackedWeight,
    /// `img_logits`' bias (its serving-precision values) in f32: the packed product has no
    /// bias, so the argmax adds it.
    logits_bias: Vec<f32>,
}

/// The tensors of the rollout (libtorch tensors are `Send`, not `Sync`: each worker thread
/// gets its own shallow copy).
#[derive(Debug)]
struct Weights {
    /// `img_in`'s columns for the one-hot stochastic state, transposed: `[S, hidden]`.
    in_table: Tensor,
    /// `img_in`'s columns for the action, transposed: `[A, hidden]` f32.
    in_action_t: Tensor,
    /// The GRU weight transposed: `[hidden + deter, 3 deter]`.
    gru_t: Tensor,
    out_t: Tensor,
    logits_t: Tensor,
    logits_bias: Tensor,
    /// The value head's first layer split: deter columns `[deter, units]` (a GEMM) and the
    /// one-hot columns as a table `[S, units]`.
    value_deter_t: Tensor,
    value_table: Tensor,
    /// The value head's further hidden layers, transposed `[units, units]`.
    value_layers_t: Vec<Tensor>,
    value_out_t: Tensor,
    value_out_bias: Tensor,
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

/// The elements of a tensor that is contiguous on the CPU with `T`'s element size (checked:
/// anything else panics rather than reads out of bounds).
fn elements<T: Element>(t: &Tensor) -> &[T] {
    assert!(
        t.is_contiguous()
            && t.device() == Device::Cpu
            && t.kind().elt_size_in_bytes() == std::mem::size_of::<T>(),
        "elements: the tensor must be contiguous on the CPU with the element size asked for"
    );
    // SAFETY: checked above: `numel` elements of T's size, contiguous, in memory `t` keeps
    // alive for the borrow; nothing writes to it while the slice lives (see `elements_mut`).
    unsafe { std::slice::from_raw_parts(t.data_ptr() as *const T, t.numel()) }
}

/// Like [`elements`], for writing.
///
/// # Safety
///
/// No other slice of `t`'s storage (from this function or from [`elements`]) may be alive
/// while the returned one is, and nothing else may read or write that storage meanwhile: the
/// caller writes through this slice alone. The layout is checked as in [`elements`].
#[allow(clippy::mut_from_ref)]
unsafe fn elements_mut<T: Element>(t: &Tensor) -> &mut [T] {
    assert!(
        t.is_contiguous()
            && t.device() == Device::Cpu
            && t.kind().elt_size_in_bytes() == std::mem::size_of::<T>(),
        "elements_mut: the tensor must be contiguous on the CPU with the element size asked for"
    );
    // SAFETY: the layout is checked above; exclusivity is the caller's contract.
    unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut T, t.numel()) }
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
        let (done, results) = mpsc::channel::<(usize, Result<Vec<f32>>)>();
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
        let mut blocks: Vec<Option<Vec<f32>>> = vec![None; starts.len()];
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
        Ok(blocks.into_iter().flatten().flatten().collect())
    }
}

/// Columns a product's output is padded to: a multiple of 16 (libtorch's bf16 `mm` took
/// 0.97 ms for `[3200, 512] x [512, 255]` and 0.67-0.75 ms with 256 columns, PyTorch 2.13, one
/// thread, this AMX VM).
const PADDED_MULTIPLE: usize = 16;

/// `t` (`[K, N]`) with zero columns appended up to the next multiple of [`PADDED_MULTIPLE`].
fn padded_columns(t: &Tensor) -> Tensor {
    let n = t.size()[1] as usize;
    let extra = (n.next_multiple_of(PADDED_MULTIPLE) - n) as i64;
    if extra == 0 {
        return t.shallow_clone();
    }
    Tensor::cat(
        &[
            t.shallow_clone(),
            Tensor::zeros([t.size()[0], extra], (t.kind(), t.device())),
        ],
        1,
    )
    .contiguous()
}

/// The three per-step weights packed, if the CPU and their shapes allow (all or none).
fn pack(w: &Weights) -> Result<Option<Packed>> {
    let one = |t: &Tensor| -> Result<Option<PackedWeight>> {
        let (k, n) = match t.size().as_slice() {
            [k, n] => (*k as usize, *n as usize),
            other => {
                return Err(Error::internal(
                    "bundle",
                    format!("a rollout weight has shape {other:?}, not [K, N]"),
                ));
            }
        };
        PackedWeight::new(elements::<Bf16>(t), k, n)
    };
    Ok(match (one(&w.gru_t)?, one(&w.out_t)?, one(&w.logits_t)?) {
        (Some(gru), Some(out), Some(logits)) => Some(Packed {
            gru,
            out,
            logits,
            logits_bias: to_f32_vec(&w.logits_bias)?,
        }),
        _ => None,
    })
}

fn imagine_block(
    p: &Plain,
    w: &Weights,
    packed: Option<&Packed>,
    deter: &Tensor,
    index: &[i32],
    actions: &Tensor,
) -> Result<Vec<f32>> {
    match (p.kind, packed) {
        (Kind::BFloat16, Some(_)) => imagine_as::<Bf16, f32>(p, w, packed, deter, index, actions),
        (Kind::BFloat16, None) => imagine_as::<Bf16, Bf16>(p, w, None, deter, index, actions),
        _ => imagine_as::<f32, f32>(p, w, None, deter, index, actions),
    }
}

/// libtorch's kind for an element type.
fn kind_of<E: Element>() -> Kind {
    if std::mem::size_of::<E>() == 2 {
        Kind::BFloat16
    } else {
        Kind::Float
    }
}

/// `out = a W (+ bias)` for one per-step product: the packed weight where there is one (then
/// `a` is bf16, `out` f32, and `bias` is left to the caller), else libtorch's `mm` or `addmm`
/// into `out` (same kind as `a`).
fn product(
    a: &Tensor,
    packed: Option<&PackedWeight>,
    weight_t: &Tensor,
    bias: Option<&Tensor>,
    out: &Tensor,
) -> Result<()> {
    match (packed, bias) {
        (Some(weight), _) => {
            let (rows, k) = (a.size()[0] as usize, a.size()[1] as usize);
            // SAFETY: `out` is the caller's scratch output, distinct from `a` (every call site
            // passes two different tensors) and not otherwise borrowed during the product.
            let out = unsafe { elements_mut::<f32>(out) };
            weight.product(elements::<Bf16>(a), rows, k, out, weight.n())
        }
        (None, Some(bias)) => bias
            .f_addmm_out(out, a, weight_t)
            .map(|_| ())
            .map_err(Into::into),
        (None, None) => a.f_mm_out(out, weight_t).map(|_| ()).map_err(Into::into),
    }
}

/// The rollout of one block of `N` plans (inputs as [`FastRollout::imagine`], contiguous), in
/// serving precision `T`, with the per-step products' outputs in `P` (f32 from packed
/// products, else `T`).
fn imagine_as<T: Element, P: Element>(
    p: &Plain,
    w: &Weights,
    packed: Option<&Packed>,
    deter: &Tensor,
    index: &[i32],
    actions: &Tensor,
) -> Result<Vec<f32>> {
    let (n, h) = (actions.size()[0] as usize, actions.size()[1] as usize);
    let (g, hid, d, u) = (p.groups, p.hidden, p.deter, p.units);
    let options = (p.kind, Device::Cpu);
    let product_options = (kind_of::<P>(), Device::Cpu);
    // The action part of img_in for every step at once: [N * H, hidden] f32.
    let action_in = actions
        .reshape([(n * h) as i64, p.action_dim as i64])
        .f_mm(&w.in_action_t)?
        .contiguous();
    // SAFETY (every `elements_mut` below): the tensors written are the scratch buffers
    // allocated here for this call (and `hidden`/`next`, made here too); each appears once per
    // kernel call, never beside an `elements` slice of itself, and libtorch does not touch them
    // while a kernel runs (the GEMMs that read or write them run between kernel calls).
    // [x, h], the GRU input, and h alone (dense) for the img_out GEMM.
    let gru_in = Tensor::f_empty([n as i64, (hid + d) as i64], options)?;
    let state = Tensor::f_empty([n as i64, d as i64], options)?;
    let deter_history = Tensor::f_empty([(n * h) as i64, d as i64], options)?;
    let parts = Tensor::f_empty([n as i64, 3 * d as i64], product_options)?;
    let out_sums = Tensor::f_empty([n as i64, hid as i64], product_options)?;
    let out = Tensor::f_empty([n as i64, hid as i64], options)?;
    let logits = Tensor::f_empty([n as i64, (g * p.classes) as i64], product_options)?;
    let mut index = index.to_vec();
    let mut index_history = vec![0i32; n * h * g];
    let gru_h = Rows {
        stride: hid + d,
        offset: hid,
        width: d,
    };
    {
        let (src, dst) = (elements::<T>(deter), unsafe { elements_mut::<T>(&gru_in) });
        for r in 0..n {
            dst[r * gru_h.stride + gru_h.offset..][..d].copy_from_slice(&src[r * d..][..d]);
        }
    }
    let in_table = elements::<T>(&w.in_table);
    // libtorch adds img_logits' bias in its product; the packed one leaves it to the argmax.
    let logits_bias = packed.map(|q| q.logits_bias.as_slice());
    for k in 0..h {
        kernels::embed_norm_silu::<f32, T>(
            n,
            elements(&action_in),
            Rows {
                stride: h * hid,
                offset: k * hid,
                width: hid,
            },
            in_table,
            &index,
            g,
            &p.in_norm,
            unsafe { elements_mut(&gru_in) },
            Rows {
                stride: hid + d,
                offset: 0,
                width: hid,
            },
        );
        product(&gru_in, packed.map(|q| &q.gru), &w.gru_t, None, &parts)?;
        kernels::gru_update::<P, T>(
            n,
            unsafe { elements_mut(&parts) },
            d,
            &p.gru_norm,
            unsafe { elements_mut(&gru_in) },
            gru_h,
            unsafe { elements_mut(&state) },
            unsafe { elements_mut(&deter_history) },
            Rows {
                stride: h * d,
                offset: k * d,
                width: d,
            },
        );
        product(&state, packed.map(|q| &q.out), &w.out_t, None, &out_sums)?;
        kernels::norm_silu_into::<P, T>(
            n,
            unsafe { elements_mut(&out_sums) },
            hid,
            &p.out_norm,
            unsafe { elements_mut(&out) },
        );
        product(
            &out,
            packed.map(|q| &q.logits),
            &w.logits_t,
            Some(&w.logits_bias),
            &logits,
        )?;
        kernels::argmax_groups::<P>(
            n,
            elements(&logits),
            logits_bias,
            g,
            p.classes,
            &mut index,
            &mut index_history,
            Rows {
                stride: h * g,
                offset: k * g,
                width: g,
            },
        );
    }
    // The value head over all N x H states.
    let rows = n * h;
    let deter_part = deter_history.f_mm(&w.value_deter_t)?.contiguous();
    let mut hidden = Tensor::f_empty([rows as i64, u as i64], options)?;
    kernels::embed_norm_silu::<T, T>(
        rows,
        elements(&deter_part),
        Rows::dense(u),
        elements(&w.value_table),
        &index_history,
        g,
        &p.value_norms[0],
        unsafe { elements_mut(&hidden) },
        Rows::dense(u),
    );
    for (layer, norm) in w.value_layers_t.iter().zip(&p.value_norms[1..]) {
        let next = hidden.f_mm(layer)?.contiguous();
        kernels::norm_silu::<T>(rows, unsafe { elements_mut(&next) }, u, norm);
        hidden = next;
    }
    let value_logits = w
        .value_out_bias
        .f_addmm(&hidden, &w.value_out_t)?
        .contiguous();
    let mut values = vec![0f32; rows];
    // The output's columns are padded (see `padded_columns`); the kernel reads the first
    // `bins` of each row.
    kernels::twohot_mean::<T>(
        rows,
        elements(&value_logits),
        value_logits.size()[1] as usize,
        &p.bins,
        &mut values,
    );
    Ok(values)
}
