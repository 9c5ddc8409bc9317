//! How clearly a request's scores single out the chosen plan (issue 23: knowing when not to
//! steer). Returned with every Score and Steer answer and exported as a histogram.
//!
//! * `margin`: the best score minus the median score, in score units (value units of the
//!   bundle: comparable across requests to one bundle, not across bundles).
//! * `relative_margin`: `margin / (best - worst)`, in [0, 1]; 0 when every plan scores the same.
//!   Near 0 the best plan is barely above the typical one; near 1 it stands alone.
//! * `fallback`: `relative_margin < fallback_below` (the server's `--fallback-below`, default 0:
//!   never). A client may then execute the base policy's own first sample instead of lps's
//!   choice (`SteeredPolicy(..., fallback=True)` in the Python client).

/// The confidence of one request's choice.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Confidence {
    /// Best minus median score.
    pub margin: f32,
    /// `margin / (best - worst)`, 0 when the scores are all equal.
    pub relative_margin: f32,
    /// `relative_margin` is below the fallback threshold.
    pub fallback: bool,
}

/// The confidence of `scores` (one per plan, at least one, all finite) with fallback below
/// `fallback_below`. The median of an even count is the mean of the two middle scores.
pub fn confidence(scores: &[f32], fallback_below: f32) -> Confidence {
    let mut sorted = scores.to_vec();
    sorted.sort_by(f32::total_cmp);
    let (Some(&worst), Some(&best)) = (sorted.first(), sorted.last()) else {
        return Confidence {
            margin: 0.0,
            relative_margin: 0.0,
            fallback: fallback_below > 0.0,
        };
    };
    let n = sorted.len();
    let median = if n % 2 == 1 {
        sorted[n / 2]
    } else {
        (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0
    };
    let margin = best - median;
    let spread = best - worst;
    let relative_margin = if spread > 0.0 {
        (margin / spread).clamp(0.0, 1.0)
    } else {
        0.0
    };
    Confidence {
        margin,
        relative_margin,
        fallback: relative_margin < fallback_below,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lone_best_plan_has_a_large_relative_margin() {
        let c = confidence(&[0.0, 0.1, 0.0, 1.0, 0.1], 0.2);
        assert!((c.margin - 0.9).abs() < 1e-6, "{c:?}");
        assert!((c.relative_margin - 0.9).abs() < 1e-6, "{c:?}");
        assert!(!c.fallback);
    }

    #[test]
    fn a_best_plan_barely_above_the_median_falls_back() {
        // Sorted 0, 0.9, 0.95, 1.0: median 0.925, margin 0.075, spread 1.
        let c = confidence(&[0.95, 0.0, 1.0, 0.9], 0.2);
        assert!((c.margin - 0.075).abs() < 1e-6, "{c:?}");
        assert!((c.relative_margin - 0.075).abs() < 1e-6, "{c:?}");
        assert!(c.fallback);
        assert!(!confidence(&[0.95, 0.0, 1.0, 0.9], 0.05).fallback);
    }

    #[test]
    fn equal_scores_have_no_margin_and_fall_back_only_with_a_threshold() {
        let c = confidence(&[2.0; 6], 0.1);
        assert_eq!((c.margin, c.relative_margin, c.fallback), (0.0, 0.0, true));
        assert!(!confidence(&[2.0; 6], 0.0).fallback, "threshold 0: never");
        assert!(!confidence(&[3.0], 0.0).fallback);
    }
}
