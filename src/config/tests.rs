//! Presets and config validation.

use super::*;

#[test]
fn presets_are_valid() {
    for preset in [Preset::Tiny, Preset::Small, Preset::Paper] {
        if let Err(e) = preset.config().validate() {
            panic!("{}: {e}", preset.name());
        }
    }
}

#[test]
fn encoder_resolutions_follow_the_halving_rule() {
    let mut cfg = Preset::Paper.config();
    assert_eq!(cfg.encoder_resolutions(), vec![64, 32, 16, 8, 4]);
    cfg.image_size = 84;
    assert_eq!(cfg.encoder_resolutions(), vec![84, 42, 21, 10, 5]);
}

#[test]
fn normalization_round_trips() {
    let norm = ActionNormalization::min_max(&[-2.0, 0.0, 5.0], &[2.0, 10.0, 5.0]);
    let raw = vec![-2.0, 0.0, 5.0, 1.5, 10.0, 5.0, 0.3, 7.25, 5.0];
    let mut values = raw.clone();
    norm.normalize(&mut values);
    assert_eq!(&values[..3], &[-1.0, -1.0, 0.0]);
    assert_eq!(&values[3..6], &[0.75, 1.0, 0.0]);
    norm.denormalize(&mut values);
    for (a, b) in raw.iter().zip(&values) {
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
}

#[test]
fn validate_names_the_bad_field() {
    let mut cfg =
        BundleConfig::untrained(Preset::Tiny, Preset::Tiny.config(), vec!["a".into()], 3, 0);
    cfg.validate().expect("valid");
    cfg.normalization.scale[1] = 0.0;
    assert!(cfg.validate().unwrap_err().contains("scale[1]"));
    cfg.normalization = ActionNormalization::identity(2);
    assert!(cfg.validate().unwrap_err().contains("action_dim is 3"));
}
