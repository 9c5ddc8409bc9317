//! Which imagination a scorer starts with: the one the bundle's value head was trained with
//! (its config's `imagination`), the mode when the bundle records none, and an explicit
//! choice over either.

use super::*;
use crate::api::Imagination;

fn scorer_of(recorded: Option<Imagination>) -> Scorer {
    let mut config = BundleConfig::untrained(
        Preset::Tiny,
        Preset::Tiny.config(),
        CAMERAS.iter().map(|c| c.to_string()).collect(),
        7,
        5,
    );
    config.imagination = recorded;
    Scorer::new(
        Bundle::untrained(config, 5, Device::Cpu).expect("bundle"),
        Device::Cpu,
        Precision::F32,
    )
}

#[test]
fn a_scorer_imagines_as_its_bundle_was_trained_to() {
    let unrecorded = scorer_of(None);
    assert_eq!(unrecorded.imagination(), Imagination::Mode);
    assert_eq!(unrecorded.rollout_name(), "fused");
    let probs = scorer_of(Some(Imagination::Probs));
    assert_eq!(probs.imagination(), Imagination::Probs);
    assert_eq!(probs.rollout_name(), "reference");
    // It scores as the same weights switched to probs explicitly do, and not as the mode does
    // (one scorer throughout: untrained weights come from libtorch's global generator, which
    // tests running beside this one draw from too).
    let mut probs = probs;
    let (obs, all) = (observation(3, 16), plans(3, 6, 5));
    let recorded = probs.score(&obs, &all, false).expect("recorded").scores;
    probs.set_imagination(Imagination::Mode);
    let mode = probs.score(&obs, &all, false).expect("mode").scores;
    probs.set_imagination(Imagination::Probs);
    assert_close(
        &recorded,
        &probs.score(&obs, &all, false).expect("probs").scores,
    );
    assert!(
        recorded
            .iter()
            .zip(&mode)
            .any(|(a, b)| (a - b).abs() > 1e-5),
        "{recorded:?} {mode:?}"
    );
    // An explicit choice wins over the record.
    let mut chosen = scorer_of(Some(Imagination::Probs));
    chosen.set_imagination(Imagination::Mode);
    assert_eq!(
        (chosen.imagination(), chosen.rollout_name()),
        (Imagination::Mode, "fused")
    );
}

#[test]
fn the_record_round_trips_and_old_configs_read_as_unrecorded() {
    let mut config = scorer_of(None).config().clone();
    config.imagination = Some(Imagination::Probs);
    let text = serde_json::to_string(&config).expect("json");
    assert!(text.contains("\"imagination\":\"probs\""), "{text}");
    let back: BundleConfig = serde_json::from_str(&text).expect("parse");
    assert_eq!(back.imagination, Some(Imagination::Probs));
    config.imagination = None;
    let old = serde_json::to_string(&config).expect("json");
    assert!(!old.contains("imagination"), "{old}");
    let back: BundleConfig = serde_json::from_str(&old).expect("parse");
    assert_eq!(back.imagination, None);
}
