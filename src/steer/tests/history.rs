//! Start states filtered over history frames and actions, and bad history refused.

use super::*;

fn with_history(seed: u64, steps: usize) -> Observation {
    let mut obs = observation(seed, 16);
    let mut noise = Noise(seed * 613 + 5);
    obs.history = (0..steps)
        .map(|k| HistoryStep {
            cameras: observation(seed * 100 + k as u64, 16).cameras,
            action: (0..7).map(|_| noise.next() * 2.0 - 1.0).collect(),
            proprio: Vec::new(),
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
            model.encoder.forward(
                &input::camera_tensors(cams, config, Device::Cpu).expect("tensors"),
                None,
            )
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
                ScoreJob::check(&obs, &pa, &scorer.bundle.config).expect("valid job"),
                ScoreJob::check(&plain, &pb, &scorer.bundle.config).expect("valid job"),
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

/// `Imagination::Probs` reads every stochastic state as its class probabilities: the start state
/// matches one computed with the model's own steps drawn `Draw::Probs`, the scores differ from
/// the mode's, the op-by-op rollout runs, and switching back restores the fused mode scores.
#[test]
fn soft_imagination_reads_the_class_probabilities() {
    let mut scorer = scorer();
    let obs = observation(12, 16);
    let p = plans(12, 6, 5);
    let mode = scorer.score(&obs, &p, false).expect("mode").scores;
    assert_eq!(scorer.rollout_name(), "fused");
    scorer.set_imagination(crate::api::Imagination::Probs);
    assert_eq!(scorer.rollout_name(), "reference");
    let (start, _, _) = scorer.features(&obs, &p).expect("features");
    let config = scorer.config().clone();
    let model = &scorer.bundle().model;
    let expect = tch::no_grad(|| {
        let rssm = &model.rssm;
        let zero = Tensor::zeros([1, 7], (Kind::Float, Device::Cpu));
        let first = rssm.img_step(&rssm.initial_drawn(1, Draw::Probs), &zero, Draw::Probs);
        let embed = model.encoder.forward(
            &input::camera_tensors(&obs.cameras, &config, Device::Cpu).expect("tensors"),
            None,
        );
        rssm.posterior(&first, &embed, Draw::Probs).feat()
    });
    let expect: Vec<f32> = Vec::try_from(expect.flatten(0, -1)).expect("vec");
    assert_close(&start, &expect);
    let soft = scorer.score(&obs, &p, false).expect("probs").scores;
    assert!(
        soft.iter().zip(&mode).any(|(a, b)| (a - b).abs() > 1e-4),
        "probabilities scored like the mode"
    );
    scorer.set_imagination(crate::api::Imagination::Mode);
    assert_eq!(scorer.rollout_name(), "fused");
    assert_close(
        &scorer.score(&obs, &p, false).expect("mode again").scores,
        &mode,
    );
}
