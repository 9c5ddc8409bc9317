//! Scoring tests on an untrained `tiny` bundle with two cameras and random (non-zero) heads.
//!
//! Tolerance: batched and one-at-a-time scores differ only by float summation order inside
//! libtorch's GEMMs; we require |a - b| <= 1e-5 + 1e-4 |b|.

use super::*;
use crate::bundle::Bundle;
use crate::config::{ActionNormalization, BundleConfig, Preset};
use crate::steer::input::HistoryStep;

pub(super) const CAMERAS: [&str; 2] = ["agentview_image", "robot0_eye_in_hand_image"];

pub(super) fn scorer() -> Scorer {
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
pub(super) struct Noise(u64);

impl Noise {
    fn next(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

pub(super) fn observation(seed: u64, size: usize) -> Observation {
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
        proprio: Vec::new(),
    }
}

pub(super) fn plans(seed: u64, count: usize, horizon: usize) -> Plans {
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

/// `job` answered with its imagined frames, alone.
pub(super) fn framed(scorer: &Scorer, job: ScoreJob<'_>) -> ScoreOutput {
    scorer
        .score_many(&[job.with_frames()], false)
        .expect("frames")
        .pop()
        .expect("one output")
}

/// `job` answered within a budget of `fraction` (below 1) of its full work, alone.
pub(super) fn budgeted(scorer: &Scorer, job: ScoreJob<'_>, fraction: f32) -> ScoreOutput {
    let budget = crate::api::WorkFraction::new(fraction)
        .expect("valid")
        .expect("a budget below 1");
    scorer
        .score_many(&[job.within(Some(budget))], false)
        .expect("budgeted")
        .pop()
        .expect("one output")
}

pub(super) fn assert_close(a: &[f32], b: &[f32]) {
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
                ScoreJob::check(&obs_a, &plans_a, &scorer.bundle.config).expect("valid job"),
                ScoreJob::check(&obs_b, &plans_b, &scorer.bundle.config).expect("valid job"),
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

mod bank;
mod budget;
mod consensus;
mod elite;
mod history;
mod imagination;
mod proprio;
mod rollouts;
