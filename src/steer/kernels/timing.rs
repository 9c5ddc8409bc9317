//! A timing harness for tuning the kernels (ignored by default).
use super::math::*;
use super::*;

/// `cargo test --release --lib kernel_timing -- --ignored --nocapture`: each kernel on
/// `paper`-sized rows, for tuning.
#[test]
#[ignore]
fn kernel_timing() {
    let (rows, width, groups, classes) = (6400usize, 512usize, 32usize, 32usize);
    let mut next = crate::api::noise(1);
    let table: Vec<Bf16> = (0..groups * classes * width)
        .map(|_| Bf16::store(next() - 0.5))
        .collect();
    let base: Vec<Bf16> = (0..rows * width)
        .map(|_| Bf16::store(next() - 0.5))
        .collect();
    let index: Vec<i32> = (0..rows * groups)
        .map(|i| {
            ((i % groups) * classes) as i32 + (next() * classes as f32) as i32 % classes as i32
        })
        .collect();
    let norm = Norm {
        gamma: vec![1.0; 3 * width],
        beta: vec![0.0; 3 * width],
        eps: 1e-3,
    };
    let mut out = vec![Bf16::default(); rows * width];
    let time = |label: &str, f: &mut dyn FnMut()| {
        f();
        let t = std::time::Instant::now();
        for _ in 0..5 {
            f();
        }
        eprintln!("{label}: {:.2} ms", t.elapsed().as_secs_f64() * 1e3 / 5.0);
    };
    time("embed_norm_silu 6400x512, 32 groups", &mut || {
        embed_norm_silu::<Bf16, Bf16>(
            rows,
            &base,
            Rows::dense(width),
            &table,
            &index,
            groups,
            &norm,
            &mut out,
            Rows::dense(width),
        )
    });
    time("norm_silu 6400x512", &mut || {
        norm_silu::<Bf16>(rows, &mut out, width, &norm)
    });
    let mut parts: Vec<Bf16> = (0..rows * 3 * width)
        .map(|_| Bf16::store(next() * 4.0 - 2.0))
        .collect();
    let (mut state, mut dense, mut history) = (
        vec![Bf16::default(); rows * width],
        vec![Bf16::default(); rows * width],
        vec![Bf16::default(); rows * width],
    );
    time("gru_update 6400x512", &mut || {
        gru_update::<Bf16, Bf16>(
            rows,
            &mut parts,
            width,
            &norm,
            &mut state,
            Rows::dense(width),
            &mut dense,
            &mut history,
            Rows::dense(width),
        )
    });
    let logits: Vec<Bf16> = (0..rows * groups * classes)
        .map(|_| Bf16::store(next()))
        .collect();
    let (mut idx, mut hist) = (vec![0i32; rows * groups], vec![0i32; rows * groups]);
    time("argmax_groups 6400x32x32", &mut || {
        argmax_groups::<Bf16>(
            rows,
            &logits,
            None,
            groups,
            classes,
            &mut idx,
            &mut hist,
            Rows::dense(groups),
        )
    });
    let bins: Vec<f32> = (0..255).map(|i| -20.0 + 40.0 * i as f32 / 254.0).collect();
    let value_logits: Vec<Bf16> = (0..rows * 255).map(|_| Bf16::store(next())).collect();
    let mut values = vec![0f32; rows];
    time("twohot_mean 6400x255", &mut || {
        twohot_mean::<Bf16>(rows, &value_logits, 255, &bins, &mut values)
    });
    let mut xs: Vec<f32> = (0..rows * width).map(|_| next() * 4.0 - 2.0).collect();
    time("exp 3.3M (dispatched)", &mut || exp_slice(&mut xs));
    time("div 3.3M (dispatched)", &mut || div_slice(&mut xs));
    time("layer_norm 6400x512 (dispatched)", &mut || {
        ln_rows(&mut xs, width, &norm)
    });
}

dispatched! {
    pub fn exp_slice<>(xs: &mut [f32]) => exp_slice_body
}
#[inline(always)]
fn exp_slice_body<M: MulAdd>(xs: &mut [f32]) {
    for x in xs.iter_mut() {
        *x = exp::<M>(*x) * 0.5;
    }
}
dispatched! {
    pub fn div_slice<>(xs: &mut [f32]) => div_slice_body
}
// `dispatched!` hands every body its multiply-add choice; a division has none to make.
#[allow(clippy::extra_unused_type_parameters)]
#[inline(always)]
fn div_slice_body<M: MulAdd>(xs: &mut [f32]) {
    for x in xs.iter_mut() {
        *x = 1.0 / (1.0 + *x);
    }
}
dispatched! {
    pub fn ln_rows<>(xs: &mut [f32], width: usize, norm: &Norm) => ln_rows_body
}
#[inline(always)]
fn ln_rows_body<M: MulAdd>(xs: &mut [f32], width: usize, norm: &Norm) {
    for row in xs.chunks_exact_mut(width) {
        layer_norm::<M>(row, &norm.gamma[..width], &norm.beta[..width], norm.eps);
    }
}
