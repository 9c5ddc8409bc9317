//! One block of plans through the fused rollout: the per-step products and the row kernels
//! between them, over scratch tensors written through checked element slices.

use super::super::brgemm::PackedWeight;
use super::super::kernels::{self, Bf16, Element, Rows};
use super::{Imagined, Packed, Plain, Weights};
use crate::error::Result;
use tch::{Device, Kind, Tensor};

/// Panics unless `t` is contiguous on the CPU with `T`'s element size: what viewing its storage
/// as `[T]` needs (`what` names the caller in the message).
fn assert_layout<T: Element>(t: &Tensor, what: &str) {
    assert!(
        t.is_contiguous()
            && t.device() == Device::Cpu
            && t.kind().elt_size_in_bytes() == std::mem::size_of::<T>(),
        "{what}: the tensor must be contiguous on the CPU with the element size asked for"
    );
}

/// The elements of a tensor that is contiguous on the CPU with `T`'s element size (checked:
/// anything else panics rather than reads out of bounds).
pub(super) fn elements<T: Element>(t: &Tensor) -> &[T] {
    assert_layout::<T>(t, "elements");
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
    assert_layout::<T>(t, "elements_mut");
    // SAFETY: the layout is checked above; exclusivity is the caller's contract.
    unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut T, t.numel()) }
}

pub(super) fn imagine_block(
    p: &Plain,
    w: &Weights,
    packed: Option<&Packed>,
    deter: &Tensor,
    index: &[i32],
    actions: &Tensor,
) -> Result<Imagined> {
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
) -> Result<Imagined> {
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
    // `state` and `index` hold the last step's deterministic state and classes.
    Ok(Imagined {
        values,
        deter: state,
        index,
    })
}
