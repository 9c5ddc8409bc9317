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
