//! What the model thread's calls cost, learned from its own exact batches, so that a request's
//! compute budget in milliseconds (`compute_budget_ms`) can be turned into the work fraction
//! that successive halving honours.
//!
//! The model is `seconds = fixed + per_step * plan_steps` (encoding the observation and the
//! call's set-up, then every imagined plan-step), fitted by least squares with exponential
//! forgetting over the recent exact batches. While the batches seen all had about the same
//! size, the fixed part cannot be told apart and the cost runs through the origin: that
//! overestimates the per-step cost of larger calls, so budgets come out conservative until
//! other sizes have been seen. A budgeted call does the same plan-steps in segments, which costs
//! more per step than one exact call; the ratio of what budgeted calls took to what the fit
//! predicted for them is kept too (forgotten the same way) and scales their predictions.

/// Weight kept by past observations at each new one (an effective memory of ~20 batches).
const FORGET: f64 = 0.95;

/// Relative spread of the plan-step counts below which the fit does not trust an intercept.
const MIN_RELATIVE_SPREAD: f64 = 0.05;

/// The smallest fraction asked for when the budget does not even cover the fixed cost: the
/// schedule then does the least work it can.
const FLOOR_FRACTION: f64 = 1e-6;

/// The bounds of the budgeted calls' overrun ratio (a few odd calls cannot make it absurd).
const OVERRUN_RANGE: (f64, f64) = (0.5, 4.0);

/// Weighted sums of the recent (plan-steps, seconds) observations of exact calls, and of the
/// budgeted calls' (taken, predicted) seconds.
#[derive(Debug, Clone, Default)]
pub struct CostModel {
    weight: f64,
    x: f64,
    y: f64,
    xx: f64,
    xy: f64,
    taken: f64,
    predicted: f64,
}

/// A fitted cost: `fixed + per_step * plan_steps` seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cost {
    /// Seconds every call pays.
    pub fixed: f64,
    /// Seconds per imagined plan-step.
    pub per_step: f64,
}

impl Cost {
    /// Predicted seconds of a call that imagines `plan_steps` plan-steps.
    pub fn seconds(&self, plan_steps: f64) -> f64 {
        self.fixed + self.per_step * plan_steps
    }

    /// The work fraction of an exact rollout of `plan_steps` that fits `budget_s` seconds:
    /// `None` when the exact rollout fits (score exactly), else a fraction in (0, 1).
    pub fn fraction_within(&self, budget_s: f64, plan_steps: f64) -> Option<f64> {
        if self.seconds(plan_steps) <= budget_s {
            return None;
        }
        let fraction =
            (budget_s - self.fixed) / (self.per_step * plan_steps).max(f64::MIN_POSITIVE);
        Some(fraction.clamp(FLOOR_FRACTION, 1.0 - f64::EPSILON))
    }
}

impl CostModel {
    /// Records that a call imagining `plan_steps` plan-steps took `seconds`.
    pub fn observe(&mut self, plan_steps: usize, seconds: f64) {
        if plan_steps == 0 || !seconds.is_finite() || seconds <= 0.0 {
            return;
        }
        let x = plan_steps as f64;
        self.weight = self.weight * FORGET + 1.0;
        self.x = self.x * FORGET + x;
        self.y = self.y * FORGET + seconds;
        self.xx = self.xx * FORGET + x * x;
        self.xy = self.xy * FORGET + x * seconds;
    }

    /// Records that a budgeted call predicted to take `predicted` seconds (by the exact fit,
    /// unscaled) took `seconds`.
    pub fn observe_budgeted(&mut self, predicted: f64, seconds: f64) {
        if !(predicted.is_finite() && predicted > 0.0 && seconds.is_finite() && seconds > 0.0) {
            return;
        }
        self.taken = self.taken * FORGET + seconds;
        self.predicted = self.predicted * FORGET + predicted;
    }

    /// How much longer budgeted calls take than the exact fit predicts (1 before any was seen).
    pub fn overrun(&self) -> f64 {
        if self.predicted <= 0.0 {
            return 1.0;
        }
        (self.taken / self.predicted).clamp(OVERRUN_RANGE.0, OVERRUN_RANGE.1)
    }

    /// The current fit, `None` before the first observation.
    pub fn cost(&self) -> Option<Cost> {
        if self.weight <= 0.0 || self.xx <= 0.0 {
            return None;
        }
        let through_origin = Cost {
            fixed: 0.0,
            per_step: self.xy / self.xx,
        };
        let (mean_x, mean_y) = (self.x / self.weight, self.y / self.weight);
        let variance = self.xx / self.weight - mean_x * mean_x;
        if variance <= (MIN_RELATIVE_SPREAD * mean_x).powi(2) {
            return Some(through_origin);
        }
        let per_step = (self.xy / self.weight - mean_x * mean_y) / variance;
        let fixed = mean_y - per_step * mean_x;
        if per_step > 0.0 && fixed >= 0.0 {
            Some(Cost { fixed, per_step })
        } else {
            Some(through_origin)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fit_recovers_a_fixed_and_a_per_step_cost() {
        let mut model = CostModel::default();
        assert!(model.cost().is_none());
        for &steps in [1000usize, 6400, 2000, 6400, 500, 4000]
            .iter()
            .cycle()
            .take(30)
        {
            model.observe(steps, 0.004 + 2e-5 * steps as f64);
        }
        let cost = model.cost().expect("fitted");
        assert!((cost.fixed - 0.004).abs() < 1e-9, "{cost:?}");
        assert!((cost.per_step - 2e-5).abs() < 1e-12, "{cost:?}");
    }

    #[test]
    fn one_call_size_runs_through_the_origin_and_overestimates_larger_calls() {
        let mut model = CostModel::default();
        for _ in 0..5 {
            model.observe(256, 0.004 + 2e-5 * 256.0);
        }
        let cost = model.cost().expect("fitted");
        assert_eq!(cost.fixed, 0.0);
        assert!(cost.seconds(6400.0) > 0.004 + 2e-5 * 6400.0, "{cost:?}");
    }

    #[test]
    fn recent_calls_outweigh_old_ones() {
        let mut model = CostModel::default();
        for i in 0..200 {
            model.observe(1000 + (i % 5) * 1000, 1e-5 * (1000 + (i % 5) * 1000) as f64);
        }
        // The machine got twice as slow.
        for i in 0..200 {
            model.observe(1000 + (i % 5) * 1000, 2e-5 * (1000 + (i % 5) * 1000) as f64);
        }
        let cost = model.cost().expect("fitted");
        assert!((cost.per_step - 2e-5).abs() < 1e-7, "{cost:?}");
    }

    #[test]
    fn budgets_map_to_fractions_that_fit() {
        let cost = Cost {
            fixed: 0.01,
            per_step: 1e-5,
        };
        // Exact work: 6400 plan-steps = 0.074 s.
        assert_eq!(cost.fraction_within(0.1, 6400.0), None);
        let half = cost.fraction_within(0.042, 6400.0).expect("budgeted");
        assert!((half - 0.5).abs() < 1e-9, "{half}");
        assert!((cost.seconds(half * 6400.0) - 0.042).abs() < 1e-12);
        // Not even the fixed cost: the least work.
        assert_eq!(cost.fraction_within(0.005, 6400.0), Some(FLOOR_FRACTION));
    }

    #[test]
    fn budgeted_calls_learn_their_overrun_within_bounds() {
        let mut model = CostModel::default();
        assert_eq!(model.overrun(), 1.0);
        for _ in 0..100 {
            model.observe_budgeted(0.010, 0.012);
        }
        assert!((model.overrun() - 1.2).abs() < 1e-9, "{}", model.overrun());
        for _ in 0..100 {
            model.observe_budgeted(0.010, 1.0);
        }
        assert_eq!(model.overrun(), OVERRUN_RANGE.1);
        model.observe_budgeted(f64::NAN, 1.0);
        model.observe_budgeted(0.0, 1.0);
        assert_eq!(model.overrun(), OVERRUN_RANGE.1);
    }

    #[test]
    fn nonsense_observations_are_ignored() {
        let mut model = CostModel::default();
        model.observe(0, 1.0);
        model.observe(100, f64::NAN);
        model.observe(100, -1.0);
        assert!(model.cost().is_none());
    }
}
