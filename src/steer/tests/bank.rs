//! The data bank: a plan that ends where the bank's entry does has similarity 1, the others
//! less; the fused rollout's class indices give the same similarities as the op-by-op states;
//! a weight on the similarity moves the choice to the plan that stays with the data; the action
//! prior subtracts its weight times the distance to the nearest recorded action chunk.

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

/// `plans`' mean squared difference per value from the nearest of `bank`'s chunks
/// (`[steps * 7]` each), over the first `steps` steps, written out by hand.
fn nearest_distance(plans: &Plans, bank: &[Vec<f32>], steps: usize) -> Vec<f32> {
    (0..plans.count)
        .map(|i| {
            let plan = &plans.plan(i)[..steps * 7];
            bank.iter()
                .map(|chunk| {
                    plan.iter()
                        .zip(&chunk[..steps * 7])
                        .map(|(a, b)| (a - b) * (a - b))
                        .sum::<f32>()
                        / (steps * 7) as f32
                })
                .fold(f32::INFINITY, f32::min)
        })
        .collect()
}

#[test]
fn the_action_prior_subtracts_the_weighted_distance_to_the_nearest_recorded_chunk() {
    let mut scorer = scorer();
    let observation = observation(4, 24);
    let plans = plans(7, 6, 16);
    let plain = scorer.score(&observation, &plans, false).expect("score");
    // The bank records the chunk of the plan the values rank last, and one unlike any plan.
    let worst = plain
        .scores
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, _)| i)
        .expect("plans");
    assert_ne!(worst, plain.best_index);
    let chunks = vec![plans.plan(worst).to_vec(), vec![0.9f32; 16 * 7]];
    let flat: Vec<f32> = chunks.concat();
    let actions = Tensor::from_slice(&flat).reshape([2, 16, 7]);
    let feats = end_features(&scorer, &observation, &plans);
    scorer.set_data_bank(Some(
        DataBank::from_features(&feats.narrow(0, 0, 2), 16).with_actions(&actions),
    ));
    assert!(scorer.has_action_bank());
    // Weight 0: the prior is off and the scores are the values.
    let off = scorer.score(&observation, &plans, false).expect("score");
    assert_eq!(off.scores, plain.scores);
    // Weight w: each score loses w times its distance, computed here by hand.
    let weight = 0.7;
    scorer.set_action_prior_weight(weight);
    let expected = nearest_distance(&plans, &chunks, 16);
    assert!(expected[worst] < 1e-6, "{expected:?}");
    assert!(
        expected
            .iter()
            .enumerate()
            .all(|(i, d)| i == worst || *d > 0.05),
        "{expected:?}"
    );
    let priced = scorer.score(&observation, &plans, false).expect("score");
    let want: Vec<f32> = plain
        .scores
        .iter()
        .zip(&expected)
        .map(|(s, d)| s - weight * d)
        .collect();
    assert_close(&priced.scores, &want);
    // Shorter plans are compared over their own steps: the worst plan's first 8 steps are
    // still a recorded chunk's.
    let short = Plans {
        count: plans.count,
        horizon: 8,
        action_dim: 7,
        values: (0..plans.count)
            .flat_map(|i| plans.plan(i)[..8 * 7].to_vec())
            .collect(),
    };
    let short_plain = {
        scorer.set_action_prior_weight(0.0);
        scorer.score(&observation, &short, false).expect("score")
    };
    scorer.set_action_prior_weight(weight);
    let short_priced = scorer.score(&observation, &short, false).expect("score");
    let want: Vec<f32> = short_plain
        .scores
        .iter()
        .zip(nearest_distance(&short, &chunks, 8))
        .map(|(s, d)| s - weight * d)
        .collect();
    assert_close(&short_priced.scores, &want);
    // The imagined-frames answer carries the same prior.
    let config = scorer.config().clone();
    let job = ScoreJob::check(&observation, &plans, &config).expect("job");
    assert_close(&framed(&scorer, job).scores, &priced.scores);
    // A large weight: the plan the data recorded wins although the values rank it last, in
    // exact answers and within a budget (the prior counts at every halving).
    scorer.set_action_prior_weight(1e4);
    let steered = scorer.score(&observation, &plans, false).expect("score");
    assert_eq!(steered.best_index, worst);
    let within = budgeted(&scorer, job, 0.4);
    assert!(within.work.is_some());
    assert_eq!(within.best_index, worst);
    // Without the prior, the same budget keeps the values' choice (so the prior is what moved
    // it).
    scorer.set_action_prior_weight(0.0);
    assert_ne!(budgeted(&scorer, job, 0.4).best_index, worst);
}

#[test]
fn a_bank_whose_action_chunks_do_not_fit_the_bundle_is_refused_naming_them() {
    let dir = tempfile::tempdir().expect("tempdir");
    let feat = scorer().config().model.feat_size();
    let write = |actions: Tensor| {
        let mut named = std::collections::BTreeMap::new();
        named.insert(
            "features".to_string(),
            Tensor::ones([3, feat], (Kind::Float, Device::Cpu)),
        );
        named.insert("horizon".to_string(), Tensor::from_slice(&[16f32]));
        named.insert(crate::steer::bank::ACTIONS_TENSOR.to_string(), actions);
        crate::bundle::write_tensors(&dir.path().join(crate::bundle::DATA_BANK_FILE), &named)
            .expect("write");
    };
    // Right: one chunk per entry, the bundle's 7 action values.
    write(Tensor::zeros([3, 16, 7], (Kind::Float, Device::Cpu)));
    let bank = DataBank::load(dir.path(), feat, 7, Device::Cpu)
        .expect("loads")
        .expect("a bank");
    assert!(bank.has_actions());
    // Wrong: 6 action values, or fewer chunks than entries.
    for bad in [[3, 16, 6], [2, 16, 7]] {
        write(Tensor::zeros(bad, (Kind::Float, Device::Cpu)));
        let err = DataBank::load(dir.path(), feat, 7, Device::Cpu).expect_err("refused");
        let text = err.to_string();
        assert!(
            text.contains("`actions` must be") && text.contains("data_bank"),
            "{text}"
        );
    }
}
