//! The elite pick: the answer's plan is the one nearest the mean of the K best-scoring plans,
//! in exact, imagined-frames and budgeted answers, with the scores left as they were.

use super::consensus::plans_around;
use super::*;

/// Of `rows`, the plan nearest (squared distance) the mean of those rows' values, by hand
/// (the untrained bundle's normalization is the identity).
fn nearest_to_mean(plans: &Plans, rows: &[usize]) -> usize {
    let values = plans.horizon * plans.action_dim;
    let mean: Vec<f32> = (0..values)
        .map(|k| rows.iter().map(|&i| plans.plan(i)[k]).sum::<f32>() / rows.len() as f32)
        .collect();
    let distance = |i: usize| -> f32 {
        (0..values)
            .map(|k| (plans.plan(i)[k] - mean[k]).powi(2))
            .sum()
    };
    *rows
        .iter()
        .min_by(|&&a, &&b| distance(a).total_cmp(&distance(b)))
        .expect("some rows")
}

/// The `k` best of `scores`, best first.
fn best(scores: &[f32], k: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    order.truncate(k);
    order
}

#[test]
fn an_elite_of_every_plan_answers_the_typical_plan_and_leaves_the_scores() {
    let mut scorer = scorer();
    let observation = observation(5, 24);
    // A plan rebuilt as the others' mean that the values do not choose, so the pick must move.
    let (typical, plans, plain) = (9..49)
        .flat_map(|seed| (0..6).map(move |t| (seed, t)))
        .map(|(seed, t)| {
            let plans = plans_around(seed, 6, t);
            let plain = scorer.score(&observation, &plans, false).expect("score");
            (t, plans, plain)
        })
        .find(|(t, _, plain)| plain.best_index != *t)
        .expect("some typical plan the values do not choose");
    scorer.set_elite(6);
    let picked = scorer.score(&observation, &plans, false).expect("score");
    assert_eq!(picked.best_index, typical);
    assert_close(&picked.scores, &plain.scores);
    let config = scorer.config().clone();
    let job = ScoreJob::check(&observation, &plans, &config).expect("job");
    assert_eq!(framed(&scorer, job).best_index, typical);
    // Back to an elite of one: the argmax again.
    scorer.set_elite(1);
    let again = scorer.score(&observation, &plans, false).expect("score");
    assert_eq!(again.best_index, plain.best_index);
}

#[test]
fn the_pick_is_the_typical_plan_of_the_best_not_of_every_plan() {
    let mut scorer = scorer();
    let observation = observation(8, 24);
    // Plans whose elite pick is neither the argmax nor every plan's consensus, or the case
    // would show nothing: the first such seed (the untrained weights vary with test order).
    let (plans, plain, want) = (21..61)
        .map(|seed| {
            let plans = plans(seed, 12, 16);
            let plain = scorer.score(&observation, &plans, false).expect("score");
            let want = nearest_to_mean(&plans, &best(&plain.scores, 4));
            (plans, plain, want)
        })
        .find(|(plans, plain, want)| {
            *want != plain.best_index
                && *want != nearest_to_mean(plans, &(0..12).collect::<Vec<_>>())
        })
        .expect("plans whose elite pick is neither extreme");
    scorer.set_elite(4);
    let picked = scorer.score(&observation, &plans, false).expect("score");
    assert_eq!(picked.best_index, want);
    assert_close(&picked.scores, &plain.scores);
}

#[test]
fn within_a_budget_only_plans_imagined_to_the_end_count_and_win() {
    let mut scorer = scorer();
    let observation = observation(3, 24);
    let config = scorer.config().clone();
    // Plans whose survivors' typical plan is not the best survivor, or the case would show
    // nothing: the first such seed.
    let (plans, plain, want) = (17..57)
        .map(|seed| {
            let plans = plans(seed, 16, 16);
            let job = ScoreJob::check(&observation, &plans, &config).expect("job");
            let plain = budgeted(&scorer, job, 0.8);
            let work = plain.work.as_ref().expect("work");
            let survivors: Vec<usize> = (0..16)
                .filter(|&p| work.steps_imagined[p] as usize == 16)
                .collect();
            assert!(survivors.len() > 1 && survivors.len() < 16, "{survivors:?}");
            let want = nearest_to_mean(&plans, &survivors);
            (plans, plain, want)
        })
        .find(|(_, plain, want)| *want != plain.best_index)
        .expect("plans whose survivors' typical plan is not the best one");
    scorer.set_elite(16);
    let job = ScoreJob::check(&observation, &plans, &config).expect("job");
    let picked = budgeted(&scorer, job, 0.8);
    assert_eq!(picked.best_index, want);
    assert_close(&picked.scores, &plain.scores);
}
