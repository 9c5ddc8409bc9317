//! Scoring within a compute budget (successive halving over the horizon) against exact
//! scoring of the same plans: the survivors' scores are exact, the dropped plans' scores are
//! their exact prefix values, and the work done is what the schedule says.

use super::*;
use crate::api::WorkFraction;
use crate::steer::budget;

/// The budgeted output of `plans` at `fraction`, checked against the exact step values.
fn check_against_exact(scorer: &Scorer, obs: &Observation, plans: &Plans, fraction: f32) {
    let config = &scorer.bundle.config;
    let exact = scorer.score(obs, plans, true).expect("exact");
    let exact_steps = exact.step_values.as_deref().expect("step values");
    let budget = WorkFraction::new(fraction)
        .expect("valid")
        .expect("a budget below 1");
    let job = ScoreJob::check(obs, plans, config)
        .expect("valid job")
        .within(Some(budget));
    let got = scorer
        .score_many(&[job], true)
        .expect("budgeted")
        .pop()
        .expect("one output");
    let work = got
        .work
        .as_ref()
        .expect("a budgeted answer reports its work");
    let (b, h) = (plans.count, plans.horizon);
    let schedule = budget::schedule(b, h, f64::from(fraction));
    assert_eq!(
        work.fraction,
        (budget::work(&schedule) as f64 / (b * h) as f64) as f32
    );
    // Within the budget wherever one halving step per horizon step fits it (for 40 x 16 plans,
    // from 14%); below that, the least-work schedule.
    if fraction >= 0.2 {
        assert!(f64::from(work.fraction) <= f64::from(fraction) + 1e-6);
    }
    let survivors: Vec<usize> = (0..b)
        .filter(|&p| work.steps_imagined[p] as usize == h)
        .collect();
    assert_eq!(survivors.len(), schedule.last().expect("segments").plans);
    let w = weights::plan_weights(h, config.plan_discount);
    let got_steps = got.step_values.as_deref().expect("step values");
    for p in 0..b {
        let m = work.steps_imagined[p] as usize;
        let row = &exact_steps[p * h..(p + 1) * h];
        // Imagined steps carry the exact values (continuing from the kept end states), the
        // rest NaN; the score is the weighted value over the imagined prefix.
        assert_close(&got_steps[p * h..p * h + m], &row[..m]);
        assert!(got_steps[p * h + m..(p + 1) * h].iter().all(|v| v.is_nan()));
        let prefix = weights::weighted_value(&row[..m], &w[..m]);
        assert!(
            (got.scores[p] - prefix).abs() <= 1e-4 * (1.0 + prefix.abs()),
            "plan {p}: {} vs prefix {prefix}",
            got.scores[p]
        );
    }
    let best = survivors.iter().copied().fold(survivors[0], |q, p| {
        if exact.scores[p] > exact.scores[q] {
            p
        } else {
            q
        }
    });
    assert_eq!(got.best_index, best);
}

#[test]
fn budgeted_scoring_continues_the_kept_plans_exactly_on_both_rollouts() {
    let mut scorer = scorer();
    let size = scorer.bundle.config.model.image_size as usize;
    let obs = observation(11, size);
    let candidates = plans(11, 40, 16);
    for threads in [1, 3] {
        scorer.set_rollout_threads(threads);
        assert_eq!(scorer.rollout_name(), "fused");
        for fraction in [0.9, 0.5, 0.25, 0.01] {
            check_against_exact(&scorer, &obs, &candidates, fraction);
        }
    }
    scorer.use_reference_rollout();
    for fraction in [0.5, 0.2] {
        check_against_exact(&scorer, &obs, &candidates, fraction);
    }
}

/// Exact and budgeted jobs in one call: each output is what the job gets alone, in order.
#[test]
fn a_batch_mixing_exact_and_budgeted_jobs_answers_each_in_order() {
    let scorer = scorer();
    let config = &scorer.bundle.config;
    let size = config.model.image_size as usize;
    let (obs_a, obs_b) = (observation(21, size), observation(22, size));
    let (plans_a, plans_b) = (plans(21, 24, 16), plans(22, 9, 8));
    let budget = WorkFraction::new(0.5).expect("valid");
    let jobs = [
        ScoreJob::check(&obs_a, &plans_a, config).expect("valid"),
        ScoreJob::check(&obs_b, &plans_b, config)
            .expect("valid")
            .within(budget),
        ScoreJob::check(&obs_b, &plans_b, config).expect("valid"),
    ];
    let together = scorer.score_many(&jobs, false).expect("together");
    for (job, got) in jobs.iter().zip(&together) {
        let alone = scorer
            .score_many(std::slice::from_ref(job), false)
            .expect("alone")
            .pop()
            .expect("one");
        assert_close(&got.scores, &alone.scores);
        assert_eq!(got.best_index, alone.best_index);
        assert_eq!(got.work.is_some(), job.work_fraction().is_some());
    }
}

#[test]
fn budgets_outside_the_range_are_refused_by_rule_and_full_ones_are_exact() {
    for bad in [-0.5, f32::NAN, f32::INFINITY] {
        let err = WorkFraction::new(bad).expect_err("refused");
        assert!(
            err.to_string().contains("work_fraction"),
            "{err} should name the field"
        );
    }
    assert_eq!(WorkFraction::new(0.0).expect("exact"), None);
    assert_eq!(WorkFraction::new(1.0).expect("exact"), None);
    assert_eq!(WorkFraction::new(3.0).expect("exact"), None);
    assert!(WorkFraction::new(0.5).expect("budget").is_some());
}
