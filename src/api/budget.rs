//! Steering within a work budget (issue 23): successive halving over the horizon. Every plan
//! is imagined for the first segment of the horizon; the better half by its score so far goes
//! on to the next segment, and so on, until the survivors reach the full horizon. The work is
//! counted in imagined plan-steps: exact scoring of `B` plans of horizon `H` is `B * H`.

/// One segment of a budgeted rollout: the `plans` still kept are imagined `steps` further.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Segment {
    /// Plans imagined in this segment.
    pub plans: usize,
    /// Horizon steps the segment covers.
    pub steps: usize,
}

/// Imagined plan-steps of a schedule.
pub fn work(schedule: &[Segment]) -> usize {
    schedule.iter().map(|s| s.plans * s.steps).sum()
}

/// `segments` near-equal parts of `horizon` (the later ones one step longer where it does not
/// divide), keeping half of the plans (rounded up) after each.
fn halving(plans: usize, horizon: usize, segments: usize) -> Vec<Segment> {
    let (base, longer) = (horizon / segments, horizon % segments);
    let mut kept = plans;
    (0..segments)
        .map(|i| {
            let segment = Segment {
                plans: kept,
                steps: base + usize::from(i >= segments - longer),
            };
            kept = kept.div_ceil(2);
            segment
        })
        .collect()
}

/// The schedule for `plans` plans of `horizon` steps within `fraction` of the exact work: the
/// fewest halving segments whose work fits. A fraction of 1 or more is the exact rollout (one
/// segment); where even one segment per step does not fit, that least-work schedule is
/// returned (the response reports the work it did).
pub fn schedule(plans: usize, horizon: usize, fraction: f64) -> Vec<Segment> {
    let exact = plans * horizon;
    let allowed = fraction * exact as f64;
    let mut least = vec![Segment {
        plans,
        steps: horizon,
    }];
    if plans <= 1 || horizon <= 1 || fraction >= 1.0 {
        return least;
    }
    for segments in 2..=horizon {
        let candidate = halving(plans, horizon, segments);
        let fits = work(&candidate) as f64 <= allowed;
        if work(&candidate) < work(&least) {
            least = candidate;
        }
        if fits {
            break;
        }
    }
    least
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_whole_budget_is_the_exact_rollout() {
        assert_eq!(
            schedule(64, 16, 1.0),
            vec![Segment {
                plans: 64,
                steps: 16
            }]
        );
        assert_eq!(work(&schedule(1, 16, 0.1)), 16);
    }

    #[test]
    fn half_the_work_halves_the_plans_over_three_segments() {
        // Two segments cost 64*8 + 32*8 = 768 of 1024 (75%); three cost 64*5 + 32*5 + 16*6 =
        // 576 (56%); four cost 64*4 + 32*4 + 16*4 + 8*4 = 480 (47%): the first that fits.
        let s = schedule(64, 16, 0.5);
        assert_eq!(s.len(), 4);
        assert_eq!(s.iter().map(|x| x.steps).sum::<usize>(), 16);
        assert_eq!(
            s.iter().map(|x| x.plans).collect::<Vec<_>>(),
            vec![64, 32, 16, 8]
        );
        assert_eq!(work(&s), 480);
        assert_eq!(work(&schedule(64, 16, 0.6)), 576);
    }

    #[test]
    fn an_impossible_budget_gets_the_least_work() {
        let s = schedule(64, 16, 0.01);
        assert_eq!(s.iter().map(|x| x.steps).sum::<usize>(), 16);
        assert_eq!(s.last().map(|x| x.plans), Some(1));
        // One step for each halving down to one plan, which goes on alone: 64 + 32 + 16 + 8 +
        // 4 + 2 + 1 * 10; no schedule of halving segments does less.
        assert_eq!(work(&s), 136);
        assert!((2..=16).all(|k| work(&halving(64, 16, k)) >= 136));
    }

    #[test]
    fn uneven_horizons_put_the_longer_segments_last() {
        let s = halving(10, 7, 3);
        assert_eq!(
            s.iter().map(|x| (x.plans, x.steps)).collect::<Vec<_>>(),
            vec![(10, 2), (5, 2), (3, 3)]
        );
    }
}
