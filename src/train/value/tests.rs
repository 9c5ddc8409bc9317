//! Tests of the parent module.

use super::*;
use crate::model::Draw;

fn floats(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.to_kind(Kind::Float).flatten(0, -1)).expect("floats")
}

#[test]
fn returns_to_go_discount_the_rest_of_the_episode_and_stop_at_its_end() {
    let g =
        returns_to_go(&Tensor::from_slice(&[0.0f32, 0.0, 1.0, 1.0]), 0.5, false).expect("returns");
    assert_eq!(floats(&g), vec![0.375, 0.75, 1.5, 1.0]);
    let failed = returns_to_go(&Tensor::from_slice(&[0.0f32; 5]), 0.9, true).expect("returns");
    assert_eq!(
        floats(&failed),
        vec![0.0; 5],
        "a failed episode has no future reward at any step"
    );
}

#[test]
fn lambda_returns_with_lambda_one_are_the_discounted_rewards_plus_the_bootstrap() {
    let rewards = Tensor::from_slice(&[1.0f32, 0.0, 2.0]).reshape([1, 3]);
    let values = Tensor::from_slice(&[9.0f32, 9.0, 4.0]).reshape([1, 3]);
    // R_1 = r_1 + g v_2 = 0 + 0.5 * 4 = 2; R_0 = r_0 + g R_1 = 1 + 1 = 2.
    assert_eq!(
        floats(&lambda_returns(&rewards, &values, 0.5, 1.0)),
        vec![2.0, 2.0]
    );
    // lambda 0: one-step targets r_k + g v_{k+1}.
    assert_eq!(
        floats(&lambda_returns(&rewards, &values, 0.5, 0.0)),
        vec![5.5, 2.0]
    );
}

/// Soft imagination (`Draw::Probs`) gives every imagined step's stochastic part as
/// probabilities (each group sums to 1, no class is certain); the mode gives one-hot groups.
#[test]
fn soft_imagination_imagines_probabilities_and_the_mode_one_hot_classes() {
    let config = crate::config::BundleConfig::untrained(
        crate::config::Preset::Tiny,
        crate::config::Preset::Tiny.config(),
        vec!["cam".into()],
        2,
        3,
    );
    let vs = tch::nn::VarStore::new(Device::Cpu);
    let model = WorldModel::new(&vs.root(), &config, crate::model::Init::Random);
    let actions = Tensor::rand([3, 4, 2], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
    let (deter, groups, classes) = (
        config.model.deter,
        config.model.stoch_groups,
        config.model.stoch_classes,
    );
    for (how, one_hot) in [(Draw::Mode, true), (Draw::Probs, false)] {
        let feats = tch::no_grad(|| {
            imagine_drawn(&model, &model.rssm.initial_drawn(3, how), &actions, how)
        });
        let stoch = feats
            .narrow(-1, deter, groups * classes)
            .reshape([3, 4, groups, classes]);
        let sums = floats(&stoch.sum_dim_intlist([-1].as_slice(), false, Kind::Float));
        assert!(sums.iter().all(|s| (s - 1.0).abs() < 1e-4), "{sums:?}");
        let max = floats(&stoch.amax([-1].as_slice(), false));
        assert_eq!(
            max.iter().all(|m| (m - 1.0).abs() < 1e-6),
            one_hot,
            "{how:?}: {max:?}"
        );
    }
}

/// A logged decision becomes one window: the plan the robot executed (not the chosen one, when
/// the client says so) as the data's actions, the reported reward at the window's last step,
/// its frame resized to the model's, and every candidate as a policy plan.
#[test]
fn a_decision_with_an_outcome_is_a_window_of_its_executed_plan_and_reward() {
    use crate::data::decisions::{self, Decision, Frame, Outcome, Segment};
    let config = crate::config::BundleConfig::untrained(
        crate::config::Preset::Tiny,
        crate::config::Preset::Tiny.config(),
        vec!["cam".into()],
        2,
        3,
    );
    let dir = tempfile::tempdir().expect("tempdir");
    // Three distinct plans of h = 4, A = 2: plan k's values are 10 k + t.
    let plans: Vec<f32> = (0..3)
        .flat_map(|k| (0..4).flat_map(move |t| [10.0 * k as f32 + t as f32; 2]))
        .collect();
    let decision = |id: u64| Decision {
        id,
        frames: vec![Frame {
            camera: "cam".into(),
            height: 32,
            width: 32,
            pixels: vec![200; 32 * 32 * 3],
        }],
        proprio: Vec::new(),
        count: 3,
        horizon: 4,
        action_dim: 2,
        plans: plans.clone(),
        scores: vec![0.1, 0.9, 0.5],
        chosen: 1,
        margin: 0.4,
        relative_margin: 0.5,
        fallback: false,
        unix_time_s: 1.0,
    };
    let mut segment = Segment::create(dir.path(), 7).expect("segment");
    for id in [7, 8] {
        segment.append(&decision(id)).expect("append");
    }
    segment.finish().expect("finish");
    let mut outcomes =
        std::fs::File::create(dir.path().join(decisions::OUTCOMES_FILE)).expect("outcomes");
    decisions::append_outcome(
        &mut outcomes,
        &Outcome {
            decision: 7,
            reward: 1.0,
            executed: Some(2),
        },
    )
    .expect("outcome");
    let data = from_decisions::load(dir.path(), &config, 3).expect("load");
    assert_eq!((data.used, data.without_outcome, data.too_short), (1, 1, 0));
    let episode = &data.source.episodes[0];
    let size = config.model.image_size;
    assert_eq!(episode.frames.size(), vec![3, 1, 3, size, size]);
    let actions = floats(episode.actions.as_ref().expect("actions"));
    assert_eq!(
        actions,
        vec![20.0, 20.0, 21.0, 21.0, 22.0, 22.0],
        "plan 2, the executed one"
    );
    assert_eq!(
        floats(episode.rewards.as_ref().expect("rewards")),
        vec![0.0, 0.0, 1.0]
    );
    assert_eq!(data.samples.plans[0].size(), vec![3, 3, 3, 2]);
    assert_eq!(
        floats(&data.samples.plans[0].get(0).get(1).get(0)),
        vec![10.0, 10.0]
    );
    // No outcome at all: refused by name.
    std::fs::remove_file(dir.path().join(decisions::OUTCOMES_FILE)).expect("rm");
    let error = from_decisions::load(dir.path(), &config, 3)
        .err()
        .expect("refused")
        .to_string();
    assert!(error.contains("2 without a reported outcome"), "{error}");
    // Plans shorter than the horizon are skipped and counted.
    decisions::append_outcome(
        &mut std::fs::File::create(dir.path().join(decisions::OUTCOMES_FILE)).expect("outcomes"),
        &Outcome {
            decision: 8,
            reward: 0.0,
            executed: None,
        },
    )
    .expect("outcome");
    let error = from_decisions::load(dir.path(), &config, 5)
        .err()
        .expect("refused")
        .to_string();
    assert!(
        error.contains("1 with plans shorter than --horizon 5"),
        "{error}"
    );
}
