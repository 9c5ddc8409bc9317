//! Scoring tests on an untrained `tiny` bundle with two cameras and random (non-zero) heads.
//!
//! Tolerance: batched and one-at-a-time scores differ only by float summation order inside
//! libtorch's GEMMs; we require |a - b| <= 1e-5 + 1e-4 |b|.

use super::*;
use crate::bundle::Bundle;
use crate::config::{ActionNormalization, BundleConfig, Preset};
use crate::steer::input::HistoryStep;

const CAMERAS: [&str; 2] = ["agentview_image", "robot0_eye_in_hand_image"];

fn scorer() -> Scorer {
    let config = BundleConfig::untrained(
        Preset::Tiny,
        Preset::Tiny.config(),
        CAMERAS.iter().map(|c| c.to_string()).collect(),
        7,
        11,
    );
    Scorer::new(
        Bundle::untrained(config, 11, Device::Cpu).expect("bundle"),
        Device::Cpu,
        Precision::F32,
    )
}

/// Deterministic pseudo-random numbers (xorshift), so tests need no RNG crate.
struct Noise(u64);

impl Noise {
    fn next(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn observation(seed: u64, size: usize) -> Observation {
    let mut noise = Noise(seed * 7919 + 1);
    Observation {
        cameras: CAMERAS
            .iter()
            .map(|name| CameraImage {
                name: name.to_string(),
                height: size,
                width: size,
                pixels: (0..size * size * 3)
                    .map(|_| (noise.next() * 255.0) as u8)
                    .collect(),
            })
            .collect(),
        history: Vec::new(),
    }
}

fn plans(seed: u64, count: usize, horizon: usize) -> Plans {
    let mut noise = Noise(seed * 104729 + 3);
    Plans {
        count,
        horizon,
        action_dim: 7,
        values: (0..count * horizon * 7)
            .map(|_| noise.next() * 2.0 - 1.0)
            .collect(),
    }
}

fn assert_close(a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= 1e-5 + 1e-4 * y.abs(),
            "element {i}: {x} vs {y}"
        );
    }
}

#[test]
fn the_best_index_is_the_argmax_and_scores_differ() {
    let scorer = scorer();
    let out = scorer
        .score(&observation(1, 16), &plans(1, 64, 16), false)
        .expect("score");
    assert_eq!(out.scores.len(), 64);
    let max = out.scores.iter().cloned().fold(f32::MIN, f32::max);
    assert_eq!(out.scores[out.best_index], max);
    let min = out.scores.iter().cloned().fold(f32::MAX, f32::min);
    assert!(
        max > min,
        "an untrained random model should still tell plans apart"
    );
}

#[test]
fn a_batch_scores_like_its_plans_one_at_a_time() {
    let scorer = scorer();
    let obs = observation(2, 16);
    let all = plans(2, 12, 8);
    let batched = scorer.score(&obs, &all, true).expect("batched");
    let single: Vec<f32> = (0..all.count)
        .map(|i| {
            let one = Plans {
                count: 1,
                horizon: all.horizon,
                action_dim: 7,
                values: all.plan(i).to_vec(),
            };
            scorer.score(&obs, &one, false).expect("single").scores[0]
        })
        .collect();
    assert_close(&batched.scores, &single);
}

#[test]
fn two_observations_together_score_like_each_alone() {
    let scorer = scorer();
    let (obs_a, obs_b) = (observation(3, 16), observation(4, 16));
    let (plans_a, plans_b) = (plans(3, 5, 16), plans(4, 9, 6));
    let together = scorer
        .score_many(
            &[
                ScoreJob {
                    observation: &obs_a,
                    plans: &plans_a,
                },
                ScoreJob {
                    observation: &obs_b,
                    plans: &plans_b,
                },
            ],
            true,
        )
        .expect("together");
    let alone_a = scorer.score(&obs_a, &plans_a, true).expect("a");
    let alone_b = scorer.score(&obs_b, &plans_b, true).expect("b");
    assert_close(&together[0].scores, &alone_a.scores);
    assert_close(&together[1].scores, &alone_b.scores);
    assert_close(
        together[1].step_values.as_deref().unwrap_or(&[]),
        alone_b.step_values.as_deref().unwrap_or(&[1.0]),
    );
    assert_eq!(together[0].best_index, alone_a.best_index);
    assert_eq!(together[1].best_index, alone_b.best_index);
}

#[test]
fn scores_are_the_weighted_average_of_the_step_values() {
    let scorer = scorer();
    let out = scorer
        .score(&observation(5, 16), &plans(5, 3, 4), true)
        .expect("score");
    let steps = out.step_values.expect("step values");
    assert_eq!(steps.len(), 12);
    let w = weights::plan_weights(4, scorer.config().plan_discount);
    for plan in 0..3 {
        let expect = weights::weighted_value(&steps[plan * 4..plan * 4 + 4], &w);
        assert!((out.scores[plan] - expect).abs() < 1e-6);
    }
}

#[test]
fn one_plan_of_one_step_and_images_of_any_size_work() {
    let scorer = scorer();
    let out = scorer
        .score(&observation(6, 84), &plans(6, 1, 1), true)
        .expect("B = H = 1");
    assert_eq!(out.scores.len(), 1);
    assert_eq!(out.best_index, 0);
    assert_eq!(out.step_values.map(|v| v.len()), Some(1));
    let small = scorer
        .score(&observation(6, 9), &plans(6, 2, 3), false)
        .expect("upsampled image");
    assert_eq!(small.scores.len(), 2);
}

#[test]
fn normalization_is_applied_to_raw_plans() {
    // With a normalization that halves the actions, raw plans `x` score exactly like `x / 2`
    // under the identity normalization.
    let mut scorer = scorer();
    let obs = observation(7, 16);
    let raw = plans(7, 6, 5);
    let mut halved = raw.clone();
    halved.values.iter_mut().for_each(|v| *v /= 2.0);
    let identity = scorer.score(&obs, &halved, false).expect("identity");
    scorer.bundle.config.normalization = ActionNormalization {
        method: "test".into(),
        shift: vec![0.0; 7],
        scale: vec![2.0; 7],
    };
    let halving = scorer.score(&obs, &raw, false).expect("halving");
    assert_close(&halving.scores, &identity.scores);
    let unscaled = scorer
        .score(&obs, &halved, false)
        .expect("halving, halved input");
    assert!(
        unscaled.scores != identity.scores,
        "the normalization must change what the model sees"
    );
}

#[test]
fn bad_requests_are_refused_with_the_field_and_the_value() {
    let scorer = scorer();
    let obs = observation(8, 16);
    let check = |obs: &Observation, plans: &Plans, needle: &str| {
        let msg = scorer
            .score(obs, plans, false)
            .expect_err("must fail")
            .to_string();
        assert!(msg.contains(needle), "{msg:?} should mention {needle:?}");
    };
    let mut wrong_dim = plans(8, 2, 4);
    wrong_dim.action_dim = 6;
    wrong_dim.values.truncate(2 * 4 * 6);
    check(&obs, &wrong_dim, "action dim 7, got 6");
    let mut nan = plans(8, 2, 4);
    nan.values[9] = f32::NAN;
    check(&obs, &nan, "plan 0, step 1, dim 2 is not finite");
    let mut short = plans(8, 2, 4);
    short.values.pop();
    check(&obs, &short, "needs 56 values, got 55");
    check(&obs, &plans(8, 1, 65), "H must be in 1..=64, got 65");
    let mut missing = obs.clone();
    missing.cameras.pop();
    check(
        &missing,
        &plans(8, 1, 2),
        "robot0_eye_in_hand_image: camera missing",
    );
    let mut bad_pixels = obs.clone();
    bad_pixels.cameras[0].pixels.pop();
    check(&bad_pixels, &plans(8, 1, 2), "needs 768 bytes, got 767");
    let mut unknown = obs.clone();
    unknown.cameras[1].name = "sideview".into();
    check(
        &unknown,
        &plans(8, 1, 2),
        "observation.sideview: unknown camera",
    );
}

#[test]
fn flops_per_step_count_the_prior_and_the_value_head() {
    let cfg = Preset::Paper.config();
    let per_step = rollout_flops_per_step(&cfg, 7);
    // NM512 sizes: 2.89M MACs in the prior + 1.18M in the value head = 8.13 MFLOP per step,
    // i.e. 52 GFLOP for 400 plans x 16 steps (issue 10 quotes ~52).
    assert!((7.0e6..9.0e6).contains(&per_step), "{per_step}");
}

use super::agreement::spearman;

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
            ScoreJob {
                observation: &obs_a,
                plans: &plans_a,
            },
            ScoreJob {
                observation: &obs_b,
                plans: &plans_b,
            },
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

fn with_history(seed: u64, steps: usize) -> Observation {
    let mut obs = observation(seed, 16);
    let mut noise = Noise(seed * 613 + 5);
    obs.history = (0..steps)
        .map(|k| HistoryStep {
            cameras: observation(seed * 100 + k as u64, 16).cameras,
            action: (0..7).map(|_| noise.next() * 2.0 - 1.0).collect(),
        })
        .collect();
    obs
}

/// The start state of a request with history is the posterior filtered over its frames and
/// actions: computed here step by step with the model's own obs_step, it matches the scorer's,
/// and it differs from the one-frame start (the history is not ignored).
#[test]
fn history_filters_the_start_state_over_frames_and_actions() {
    let scorer = scorer();
    let obs = with_history(7, 3);
    let (start, _, f) = scorer
        .features(&obs, &plans(7, 2, 4))
        .expect("features with history");
    let config = scorer.config();
    let model = &scorer.bundle().model;
    let expect = tch::no_grad(|| {
        let embed = |cams: &[CameraImage]| {
            model
                .encoder
                .forward(&input::camera_tensors(cams, config, Device::Cpu).expect("tensors"))
        };
        let mut state = model.rssm.initial(1);
        let mut action = Tensor::zeros([1, 7], (Kind::Float, Device::Cpu));
        for step in &obs.history {
            state = model
                .rssm
                .obs_step(&state, &action, &embed(&step.cameras), Draw::Mode)
                .0;
            action = Tensor::from_slice(&step.action).reshape([1, 7]);
        }
        model
            .rssm
            .obs_step(&state, &action, &embed(&obs.cameras), Draw::Mode)
            .0
            .feat()
    });
    let expect: Vec<f32> = Vec::try_from(expect.flatten(0, -1)).expect("vec");
    assert_eq!(start.len(), f);
    assert_close(&start, &expect);
    let (alone, _, _) = scorer
        .features(&Observation::current(obs.cameras.clone()), &plans(7, 2, 4))
        .expect("features");
    assert!(
        alone.iter().zip(&start).any(|(a, b)| (a - b).abs() > 1e-3),
        "history changed nothing"
    );
    // Jobs with and without history batch together and score as they do alone.
    let plain = observation(8, 16);
    let (pa, pb) = (plans(8, 4, 6), plans(9, 3, 6));
    let together = scorer
        .score_many(
            &[
                ScoreJob {
                    observation: &obs,
                    plans: &pa,
                },
                ScoreJob {
                    observation: &plain,
                    plans: &pb,
                },
            ],
            false,
        )
        .expect("together");
    assert_close(
        &together[0].scores,
        &scorer.score(&obs, &pa, false).expect("a").scores,
    );
    assert_close(
        &together[1].scores,
        &scorer.score(&plain, &pb, false).expect("b").scores,
    );
}

#[test]
fn bad_history_is_refused_naming_the_step_and_field() {
    let scorer = scorer();
    let mut obs = with_history(9, 2);
    obs.history[1].action.pop();
    let err = scorer
        .score(&obs, &plans(9, 2, 4), false)
        .expect_err("short action");
    assert!(
        err.to_string().contains("observation.history[1].action") && err.to_string().contains("7"),
        "{err}"
    );
    let mut obs = with_history(9, 2);
    obs.history[0].action[3] = f32::NAN;
    assert!(
        scorer
            .score(&obs, &plans(9, 2, 4), false)
            .expect_err("NaN")
            .to_string()
            .contains("observation.history[0].action")
    );
    let mut obs = with_history(9, 2);
    obs.history[0].cameras.pop();
    let err = scorer
        .score(&obs, &plans(9, 2, 4), false)
        .expect_err("camera missing");
    assert!(
        err.to_string()
            .contains("observation.history[0].robot0_eye_in_hand_image"),
        "{err}"
    );
    let obs = with_history(9, crate::config::MAX_HISTORY + 1);
    assert!(
        scorer
            .score(&obs, &plans(9, 2, 4), false)
            .expect_err("too long")
            .to_string()
            .contains("at most 64")
    );
}
