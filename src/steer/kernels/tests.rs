//! The kernels against plain scalar code.
use super::math::*;
use super::*;

#[test]
fn exp_matches_the_standard_library() {
    let mut worst = 0f32;
    let mut x = -80.0f32;
    while x < 80.0 {
        for approx in [exp::<Separate>(x), exp::<Fused>(x)] {
            worst = worst.max(((approx - x.exp()) / x.exp()).abs());
        }
        x += 0.0137;
    }
    assert!(worst < 5e-7, "worst relative error {worst}");
    assert!(exp::<Separate>(f32::NAN).is_nan());
    assert!(
        exp::<Separate>(-1000.0) < 1e-37
            && exp::<Separate>(1000.0) > 1e38
            && exp::<Separate>(1000.0).is_finite()
    );
}

#[test]
fn bf16_round_trips_like_libtorch() {
    let values = [
        0.0f32,
        1.0,
        -2.5,
        1.0 + 1.0 / 256.0,
        1.234_567_8,
        1e-20,
        -7.7e30,
    ];
    let host = tch::Tensor::from_slice(&values).to_kind(tch::Kind::BFloat16);
    let bits: Vec<i16> = Vec::try_from(host.view_dtype(tch::Kind::Int16)).expect("bits");
    for (v, b) in values.iter().zip(bits) {
        assert_eq!(Bf16::store(*v).0, b as u16, "{v}");
        assert_eq!(
            Bf16(b as u16).load(),
            tch::Tensor::from_slice(&[*v])
                .to_kind(tch::Kind::BFloat16)
                .double_value(&[0]) as f32
        );
    }
    assert!(Bf16::store(f32::NAN).load().is_nan());
}

#[test]
fn argmax_takes_the_first_maximum_of_each_group() {
    let logits = [
        1.0f32, 3.0, 3.0, 0.0, /* row 0 group 1 */ -1.0, -2.0, -0.5, -0.5,
    ];
    let mut index = [0i32; 2];
    let mut history = [0i32; 6];
    argmax_groups(
        1,
        &logits,
        None,
        2,
        4,
        &mut index,
        &mut history,
        Rows {
            stride: 6,
            offset: 2,
            width: 2,
        },
    );
    assert_eq!(index, [1, 6]);
    assert_eq!(history, [0, 0, 1, 6, 0, 0]);
}

/// 16-, 32- and 64-class groups take the AVX-512 path where the CPU has it, 80 the portable
/// one: both agree with a plain scan, ties (few distinct values) included.
#[test]
fn both_argmax_paths_agree_with_a_plain_scan() {
    let mut next = crate::api::noise(7);
    for classes in [16usize, 32, 64, 80] {
        let groups = 3;
        let logits: Vec<f32> = (0..2 * groups * classes)
            .map(|_| (next() * 7.0).floor())
            .collect();
        let (mut dispatched, mut portable, mut sink) = (
            vec![0i32; 2 * groups],
            vec![0i32; 2 * groups],
            vec![0i32; 2 * groups],
        );
        // The logits lowered by a shift, and the shift as the bias: the same maxima (exact:
        // small integers).
        let shift: Vec<f32> = (0..groups * classes).map(|i| (i % 3) as f32).collect();
        let shifted: Vec<f32> = logits
            .iter()
            .enumerate()
            .map(|(i, v)| v - shift[i % (groups * classes)])
            .collect();
        argmax_groups(
            2,
            &logits,
            None,
            groups,
            classes,
            &mut dispatched,
            &mut sink,
            Rows::dense(groups),
        );
        argmax_groups_portable(
            2,
            &logits,
            None,
            groups,
            classes,
            &mut portable,
            &mut sink,
            Rows::dense(groups),
        );
        let (mut biased, mut biased_portable) = (vec![0i32; 2 * groups], vec![0i32; 2 * groups]);
        argmax_groups(
            2,
            &shifted,
            Some(&shift),
            groups,
            classes,
            &mut biased,
            &mut sink,
            Rows::dense(groups),
        );
        argmax_groups_portable(
            2,
            &shifted,
            Some(&shift),
            groups,
            classes,
            &mut biased_portable,
            &mut sink,
            Rows::dense(groups),
        );
        let scan: Vec<i32> = logits
            .chunks(classes)
            .enumerate()
            .map(|(i, group)| {
                let best = group.iter().cloned().fold(f32::MIN, f32::max);
                ((i % groups) * classes + group.iter().position(|v| *v == best).unwrap_or(0)) as i32
            })
            .collect();
        assert_eq!(dispatched, scan, "{classes} classes");
        assert_eq!(portable, scan, "{classes} classes");
        assert_eq!(biased, scan, "{classes} classes, bias");
        assert_eq!(biased_portable, scan, "{classes} classes, bias");
    }
}
