//! The consensus prior: each score loses its weight times the plan's distance to the mean of
//! its own request's plans, in exact answers, imagined-frames answers and within a budget, and
//! never across the requests a batch shares.

use super::*;

/// Each plan's mean squared difference per action value from the plans' mean, by hand.
fn distance_to_mean(plans: &Plans) -> Vec<f32> {
    let values = plans.horizon * plans.action_dim;
    let mean: Vec<f32> = (0..values)
        .map(|k| (0..plans.count).map(|i| plans.plan(i)[k]).sum::<f32>() / plans.count as f32)
        .collect();
    (0..plans.count)
        .map(|i| {
            let plan = plans.plan(i);
            (0..values)
                .map(|k| (plan[k] - mean[k]).powi(2))
                .sum::<f32>()
                / values as f32
        })
        .collect()
}

/// Random plans with plan `typical` replaced by the mean of the others: the plans' mean is
/// then that plan, whose distance to it is 0.
pub(super) fn plans_around(seed: u64, count: usize, typical: usize) -> Plans {
    let mut plans = plans(seed, count, 16);
    let values = 16 * 7;
    for k in 0..values {
        let others: f32 = (0..count)
            .filter(|&i| i != typical)
            .map(|i| plans.values[i * values + k])
            .sum();
        plans.values[typical * values + k] = others / (count - 1) as f32;
    }
    plans
}

#[test]
fn the_consensus_prior_subtracts_the_weighted_distance_to_the_mean_of_the_requests_plans() {
    let mut scorer = scorer();
    let observation = observation(5, 24);
    // The typical plan, rebuilt as the others' mean, must not be the one the values choose,
    // or the test would show nothing: the first such rebuild (the weights are random).
    let (typical, plans, plain) = (0..6)
        .map(|t| {
            let plans = plans_around(9, 6, t);
            let plain = scorer.score(&observation, &plans, false).expect("score");
            (t, plans, plain)
        })
        .find(|(t, _, plain)| plain.best_index != *t)
        .expect("some typical plan the values do not choose");
    let expected = distance_to_mean(&plans);
    assert!(expected[typical] < 1e-6, "{expected:?}");
    assert!(
        expected
            .iter()
            .enumerate()
            .all(|(i, d)| i == typical || *d > 0.05),
        "{expected:?}"
    );
    // Weight w: each score loses w times its distance; the answer reports no bank distance.
    let weight = 0.8;
    scorer.set_consensus_weight(weight);
    let priced = scorer.score(&observation, &plans, false).expect("score");
    let want: Vec<f32> = plain
        .scores
        .iter()
        .zip(&expected)
        .map(|(s, d)| s - weight * d)
        .collect();
    assert_close(&priced.scores, &want);
    assert!(priced.action_distance.is_none());
    // The imagined-frames answer carries the same prior.
    let config = scorer.config().clone();
    let job = ScoreJob::check(&observation, &plans, &config).expect("job");
    assert_close(&framed(&scorer, job).scores, &priced.scores);
    // A large weight: the typical plan wins, exactly and within a budget.
    scorer.set_consensus_weight(1e4);
    assert_eq!(
        scorer
            .score(&observation, &plans, false)
            .expect("score")
            .best_index,
        typical
    );
    assert_eq!(budgeted(&scorer, job, 0.4).best_index, typical);
}

#[test]
fn each_request_of_a_batch_is_its_own_consensus() {
    let mut scorer = scorer();
    scorer.set_consensus_weight(0.8);
    let (first_obs, second_obs) = (observation(6, 24), observation(7, 24));
    // The second request's plans sit far from the first's: one mean over both would move
    // every score of the first.
    let first = plans_around(11, 5, 2);
    let mut second = plans(12, 7, 16);
    for v in &mut second.values {
        *v = 0.9 + 0.1 * *v;
    }
    let config = scorer.config().clone();
    let alone = scorer.score(&first_obs, &first, false).expect("score");
    let jobs = [
        ScoreJob::check(&first_obs, &first, &config).expect("job"),
        ScoreJob::check(&second_obs, &second, &config).expect("job"),
    ];
    let batched = scorer.score_many(&jobs, false).expect("batched");
    assert_close(&batched[0].scores, &alone.scores);
    let second_alone = scorer.score(&second_obs, &second, false).expect("score");
    assert_close(&batched[1].scores, &second_alone.scores);
}
