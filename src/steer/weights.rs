//! Plan-value weights: a discount applied backwards from the plan's end, so later imagined
//! states weigh more ("a discounted weighted average ... assigning heavier weights to later
//! states to reduce noise", paper, Sec. "Inference").

/// `w_k = discount^(horizon - k)` for k = 1..=horizon: the last step weighs 1.
pub fn plan_weights(horizon: usize, discount: f64) -> Vec<f32> {
    (1..=horizon)
        .map(|k| discount.powi((horizon - k) as i32) as f32)
        .collect()
}

/// `sum_k w_k v_k / sum_k w_k`.
pub fn weighted_value(values: &[f32], weights: &[f32]) -> f32 {
    let total: f32 = weights.iter().sum();
    values.iter().zip(weights).map(|(v, w)| v * w).sum::<f32>() / total
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn later_steps_weigh_more_and_the_last_weighs_one() {
        let w = plan_weights(4, 0.5);
        assert_eq!(w, vec![0.125, 0.25, 0.5, 1.0]);
        assert_eq!(plan_weights(3, 1.0), vec![1.0; 3]);
        assert_eq!(weighted_value(&[1.0, 1.0, 4.0], &[1.0, 1.0, 2.0]), 2.5);
    }
}
