//! The fused rollout against the op-by-op one, and bf16 scores against f32.

use super::*;
use crate::steer::agreement::spearman;

/// A measurement, not a gate (run it with `cargo test --release --lib measure_bf16 -- --ignored
/// --nocapture`): how bf16 scoring ranks plans against f32 on an untrained `small` model. The
/// bounds are what bf16 serving should meet before it becomes a default; on 2026-12-13 it did
/// not (mean Spearman 0.48; the bf16 pick within 1% of the f32 best in 1 of 12 requests), so
/// serving defaults to f32 and there is no automatic bf16.
#[test]
#[ignore = "measurement; see BENCHMARKS.md"]
fn measure_bf16_agreement_with_f32() {
    let config = BundleConfig::untrained(
        Preset::Small,
        Preset::Small.config(),
        CAMERAS.iter().map(|c| c.to_string()).collect(),
        7,
        21,
    );
    let f32_scorer = Scorer::new(
        Bundle::untrained(config.clone(), 21, Device::Cpu).expect("bundle"),
        Device::Cpu,
        Precision::F32,
    );
    let mut bf16_bundle = Bundle::untrained(config, 21, Device::Cpu).expect("bundle");
    for (name, tensor) in bf16_bundle.vs.variables() {
        tch::no_grad(|| {
            tensor
                .shallow_clone()
                .copy_(&f32_scorer.bundle().vs.variables()[&name])
        });
    }
    bf16_bundle.vs.set_kind(tch::Kind::Float);
    let bf16_scorer = Scorer::new(bf16_bundle, Device::Cpu, Precision::Bf16);
    let (mut rho, mut good) = (0.0, 0);
    let requests = 12;
    for r in 0..requests {
        let obs = observation(100 + r, 64);
        let candidates = plans(100 + r, 64, 16);
        let a = f32_scorer
            .score(&obs, &candidates, false)
            .expect("f32")
            .scores;
        let b = bf16_scorer.score(&obs, &candidates, false).expect("bf16");
        rho += spearman(&a, &b.scores);
        let (lo, hi) = a
            .iter()
            .fold((f32::MAX, f32::MIN), |(l, h), v| (l.min(*v), h.max(*v)));
        good += usize::from(hi - a[b.best_index] <= 0.01 * (hi - lo));
    }
    let rho = rho / requests as f64;
    eprintln!(
        "bf16 vs f32 over {requests} requests x 64 plans: mean Spearman {rho:.4}, chosen plan within 1% of the f32 best in {good}/{requests}"
    );
    assert!(rho >= 0.9, "mean Spearman {rho}");
    assert!(good as f64 >= 0.9 * requests as f64, "{good} of {requests}");
}

/// The fused CPU rollout computes what the op-by-op model code computes: every imagined
/// state's value, for two observations with different horizons in one call, within the
/// tolerance above (f32; only summation order differs).
#[test]
fn the_fused_rollout_matches_the_op_by_op_one() {
    for preset in [Preset::Tiny, Preset::Small] {
        let config = BundleConfig::untrained(
            preset,
            preset.config(),
            CAMERAS.iter().map(|c| c.to_string()).collect(),
            7,
            5,
        );
        let size = config.model.image_size as usize;
        // One scorer for both (weight init draws from libtorch's global RNG, which tests running
        // beside this one also draw from).
        let mut scorer = Scorer::new(
            Bundle::untrained(config, 5, Device::Cpu).expect("bundle"),
            Device::Cpu,
            Precision::F32,
        );
        let (obs_a, obs_b) = (observation(3, size), observation(4, size));
        let (plans_a, plans_b) = (plans(3, 48, 16), plans(4, 17, 5));
        let jobs = [
            ScoreJob::check(&obs_a, &plans_a, &scorer.bundle.config).expect("valid job"),
            ScoreJob::check(&obs_b, &plans_b, &scorer.bundle.config).expect("valid job"),
        ];
        assert_eq!(scorer.rollout_name(), "fused");
        let got = scorer.score_many(&jobs, true).expect("fused");
        // Split over 3 threads (65 plans: blocks of 22, 22, 21): the same values.
        scorer.set_rollout_threads(3);
        let split = scorer.score_many(&jobs, true).expect("fused on 3 threads");
        for (a, b) in got.iter().zip(&split) {
            assert_close(
                a.step_values.as_deref().expect("steps"),
                b.step_values.as_deref().expect("steps"),
            );
        }
        scorer.use_reference_rollout();
        assert_eq!(scorer.rollout_name(), "reference");
        scorer.use_fused_rollout();
        assert_eq!(scorer.rollout_name(), "fused");
        scorer.use_reference_rollout();
        let want = scorer.score_many(&jobs, true).expect("reference");
        for (g, w) in got.iter().zip(&want) {
            assert_close(
                g.step_values.as_deref().expect("steps"),
                w.step_values.as_deref().expect("steps"),
            );
            assert_close(&g.scores, &w.scores);
            assert_eq!(g.best_index, w.best_index, "{}", preset.name());
        }
    }
}

/// Every compiled kernel width this CPU runs (plain, AVX2, AVX-512) gives the op-by-op
/// rollout's values in f32 (other tests may run meanwhile at a capped width: their
/// results are the same maths).
#[test]
fn every_kernel_width_matches_the_op_by_op_rollout() {
    use crate::steer::kernels::simd::{self, Simd};
    let _restore = simd::Uncapped::hold();
    let config = BundleConfig::untrained(
        Preset::Small,
        Preset::Small.config(),
        CAMERAS.iter().map(|c| c.to_string()).collect(),
        7,
        9,
    );
    let size = config.model.image_size as usize;
    let mut scorer = Scorer::new(
        Bundle::untrained(config, 9, Device::Cpu).expect("bundle"),
        Device::Cpu,
        Precision::F32,
    );
    let obs = observation(9, size);
    let candidates = plans(9, 20, 16);
    let job = [ScoreJob::check(&obs, &candidates, &scorer.bundle.config).expect("valid job")];
    scorer.use_reference_rollout();
    let want = scorer.score_many(&job, true).expect("reference");
    scorer.use_fused_rollout();
    let widths: Vec<Simd> = [Simd::Plain, Simd::Avx2, Simd::Avx512]
        .into_iter()
        .filter(|w| *w <= Simd::detected())
        .collect();
    for width in widths {
        simd::cap(width);
        assert_eq!(simd::active(), width);
        let got = scorer.score_many(&job, true).expect("fused");
        assert_close(
            got[0].step_values.as_deref().expect("steps"),
            want[0].step_values.as_deref().expect("steps"),
        );
        assert_eq!(got[0].best_index, want[0].best_index, "{}", width.name());
    }
}
