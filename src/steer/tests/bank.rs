//! The data bank: a plan that ends where the bank's entry does has similarity 1, the others
//! less; the fused rollout's class indices give the same similarities as the op-by-op states;
//! a weight on the similarity moves the choice to the plan that stays with the data.

use super::*;
use crate::steer::bank::DataBank;

/// Each plan's imagined end-state features, from the op-by-op rollout.
fn end_features(scorer: &Scorer, observation: &Observation, plans: &Plans) -> Tensor {
    let config = scorer.config().clone();
    let job = ScoreJob::check(observation, plans, &config).expect("job");
    let prepared = scorer.prepare_for(&[job], false).expect("prepared");
    let (_, end) = scorer
        .roll(prepared.start, &prepared.actions)
        .expect("roll");
    let Frontier::Ops(state) = end else {
        panic!("the op-by-op rollout ends in a model state")
    };
    state.feat().to_kind(Kind::Float)
}

#[test]
fn the_plan_that_ends_in_the_bank_is_most_similar_and_a_weight_chooses_it() {
    let mut scorer = scorer();
    let observation = observation(3, 24);
    let plans = plans(5, 6, 16);
    let plain = scorer.score(&observation, &plans, false).expect("score");
    assert!(plain.similarity.is_none(), "no bank, no similarity");
    // The bank holds the end state of the plan the values rank last.
    let worst = plain
        .scores
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, _)| i)
        .expect("plans");
    assert_ne!(worst, plain.best_index);
    let feats = end_features(&scorer, &observation, &plans);
    scorer.set_data_bank(Some(DataBank::from_features(
        &feats.narrow(0, worst as i64, 1),
        16,
    )));
    let fused = scorer.score(&observation, &plans, false).expect("score");
    let similarity = fused.similarity.clone().expect("similarity with a bank");
    assert!((similarity[worst] - 1.0).abs() < 1e-4, "{similarity:?}");
    for (i, s) in similarity.iter().enumerate() {
        if i != worst {
            assert!(*s < similarity[worst] - 1e-4, "plan {i}: {similarity:?}");
        }
    }
    // Weight 0: the scores are the values, whatever the bank says.
    assert_eq!(fused.scores, plain.scores);
    // The op-by-op rollout's states give the same similarities as the fused class indices.
    scorer.use_reference_rollout();
    let reference = scorer.score(&observation, &plans, false).expect("score");
    for (a, b) in similarity
        .iter()
        .zip(reference.similarity.expect("similarity"))
    {
        assert!((a - b).abs() < 1e-4, "fused {a} vs op-by-op {b}");
    }
    scorer.use_fused_rollout();
    // A large weight: the plan that stays with the data wins.
    scorer.set_similarity_weight(1e4);
    let steered = scorer.score(&observation, &plans, false).expect("score");
    assert_eq!(steered.best_index, worst);
}
