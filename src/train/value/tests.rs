//! Tests of the parent module.

use super::*;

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
