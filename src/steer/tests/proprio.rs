//! Proprioception: a bundle that reads it scores with it (different robot states give
//! different scores, batched requests score as they do alone, history steps carry it too),
//! and every request that does not fit the bundle's proprioception is refused by name.

use super::*;
use crate::config::{Normalization, Proprio};

/// The tiny bundle of [`scorer`] reading an end-effector position (3) and a gripper (2).
fn proprio_scorer() -> Scorer {
    proprio_scorer_in(Precision::F32)
}

fn proprio_scorer_in(precision: Precision) -> Scorer {
    let mut config = BundleConfig::untrained(
        Preset::Tiny,
        Preset::Tiny.config(),
        CAMERAS.iter().map(|c| c.to_string()).collect(),
        7,
        11,
    );
    let mut proprio = Proprio::new(
        vec!["robot0_eef_pos".into(), "robot0_gripper_qpos".into()],
        vec![3, 2],
    );
    proprio.normalization = Normalization {
        method: "meanstd".into(),
        shift: vec![0.0, 0.0, 1.0, 0.02, -0.02],
        scale: vec![0.1, 0.1, 0.1, 0.01, 0.01],
    };
    config.proprio = Some(proprio);
    Scorer::new(
        Bundle::untrained(config, 11, Device::Cpu).expect("bundle"),
        Device::Cpu,
        precision,
    )
}

fn with_proprio(seed: u64, eef_z: f32) -> Observation {
    Observation {
        proprio: vec![0.05, -0.02, eef_z, 0.03, -0.03],
        ..observation(seed, 16)
    }
}

#[test]
fn the_robot_state_changes_the_scores_and_batches_like_alone() {
    // Soft imagination: a change of the start state moves every score, whereas with the mode it
    // shows only where it flips a class, which for an untrained bundle depends on weights drawn
    // from libtorch's global generator that tests running beside this one also draw from.
    let mut scorer = proprio_scorer();
    scorer.set_imagination(crate::api::Imagination::Probs);
    let (low, high) = (with_proprio(1, 0.9), with_proprio(1, 1.1));
    let all = plans(1, 8, 6);
    let a = scorer.score(&low, &all, false).expect("low");
    let b = scorer.score(&high, &all, false).expect("high");
    assert!(
        a.scores
            .iter()
            .zip(&b.scores)
            .any(|(x, y)| (x - y).abs() > 1e-4),
        "the same frames with the arm 20 cm higher scored the same: proprio is ignored"
    );
    assert_close(
        &scorer.score(&low, &all, false).expect("again").scores,
        &a.scores,
    );
    let config = &scorer.bundle.config;
    let together = scorer
        .score_many(
            &[
                ScoreJob::check(&low, &all, config).expect("valid"),
                ScoreJob::check(&high, &all, config).expect("valid"),
            ],
            false,
        )
        .expect("together");
    assert_close(&together[0].scores, &a.scores);
    assert_close(&together[1].scores, &b.scores);
}

#[test]
fn history_steps_carry_their_own_robot_state() {
    // Soft imagination, for the reason in the test above.
    let mut scorer = proprio_scorer();
    scorer.set_imagination(crate::api::Imagination::Probs);
    let step = |z: f32| HistoryStep {
        cameras: observation(2, 16).cameras,
        action: vec![0.1; 7],
        proprio: vec![0.0, 0.0, z, 0.02, -0.02],
    };
    let mut a = with_proprio(3, 1.0);
    a.history = vec![step(0.9)];
    let mut b = a.clone();
    b.history = vec![step(1.2)];
    let p = plans(3, 2, 4);
    let (start_a, _, _) = scorer.features(&a, &p).expect("a");
    let (start_b, _, _) = scorer.features(&b, &p).expect("b");
    assert!(
        start_a
            .iter()
            .zip(&start_b)
            .any(|(x, y)| (x - y).abs() > 1e-4),
        "the history's proprioception changed nothing"
    );
}

#[test]
fn requests_that_do_not_fit_the_proprioception_are_refused_by_name() {
    let scorer = proprio_scorer();
    let p = plans(4, 2, 4);
    let refused = |obs: &Observation| -> String {
        scorer
            .score(obs, &p, false)
            .expect_err("should be refused")
            .to_string()
    };
    let missing = refused(&observation(4, 16));
    assert!(
        missing.contains("observation.proprio")
            && missing.contains("robot0_eef_pos:3, robot0_gripper_qpos:2")
            && missing.contains("got 0"),
        "{missing}"
    );
    let mut short = with_proprio(4, 1.0);
    short.proprio.pop();
    assert!(refused(&short).contains("got 4"), "{}", refused(&short));
    let mut nan = with_proprio(4, 1.0);
    nan.proprio[2] = f32::NAN;
    let text = refused(&nan);
    assert!(
        text.contains("observation.proprio") && text.contains("index 2"),
        "{text}"
    );
    let mut history = with_proprio(4, 1.0);
    history.history = vec![HistoryStep {
        cameras: observation(5, 16).cameras,
        action: vec![0.0; 7],
        proprio: Vec::new(),
    }];
    let text = refused(&history);
    assert!(text.contains("observation.history[0].proprio"), "{text}");
    // A bundle of cameras alone refuses proprioception rather than ignoring it.
    let plain = super::scorer();
    let text = plain
        .score(&with_proprio(4, 1.0), &p, false)
        .expect_err("no proprio here")
        .to_string();
    assert!(
        text.contains("reads no proprioception") && text.contains("got 5"),
        "{text}"
    );
}

/// bf16 scoring (weights and inputs in bf16) reads the robot state too. Not compared with
/// f32 here: bf16 ranks an untrained model's plans differently (BENCHMARKS.md, "bf16
/// accuracy"), and two untrained bundles do not share weights under parallel tests.
#[test]
fn bf16_scoring_reads_the_robot_state() {
    // Soft imagination, for the reason in the first test.
    let mut scorer = proprio_scorer_in(Precision::Bf16);
    scorer.set_imagination(crate::api::Imagination::Probs);
    let all = plans(6, 8, 6);
    let a = scorer
        .score(&with_proprio(6, 0.9), &all, false)
        .expect("low");
    let b = scorer
        .score(&with_proprio(6, 1.1), &all, false)
        .expect("high");
    assert!(a.scores.iter().all(|v| v.is_finite()));
    assert!(
        a.scores
            .iter()
            .zip(&b.scores)
            .any(|(x, y)| (x - y).abs() > 1e-3),
        "bf16 ignored the robot state"
    );
}
