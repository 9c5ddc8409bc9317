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

#[test]
fn proprioception_is_optional_and_checked() {
    let mut config = BundleConfig::untrained(
        Preset::Tiny,
        Preset::Tiny.config(),
        vec!["agentview_image".into()],
        7,
        1,
    );
    // A config.json written before the field reads as cameras alone.
    let mut json = serde_json::to_value(&config).expect("json");
    assert!(json.get("proprio").is_none(), "no key written when absent");
    json.as_object_mut().expect("object").remove("proprio");
    let read: BundleConfig = serde_json::from_value(json).expect("old config");
    assert_eq!(read.proprio, None);
    assert_eq!(read.proprio_dim(), 0);

    config.proprio = Some(Proprio::new(
        vec!["robot0_eef_pos".into(), "robot0_gripper_qpos".into()],
        vec![3, 2],
    ));
    config.validate().expect("valid proprio");
    assert_eq!(config.proprio_dim(), 5);
    let mut bad = config.clone();
    bad.proprio.as_mut().expect("set").dims = vec![3];
    assert!(
        bad.validate()
            .expect_err("mismatch")
            .contains("2 keys and 1 dims")
    );
    let mut bad = config.clone();
    bad.proprio.as_mut().expect("set").keys[1] = "robot0_eef_pos".into();
    assert!(bad.validate().expect_err("repeat").contains("repeated"));
    let mut bad = config.clone();
    bad.proprio.as_mut().expect("set").normalization.scale[4] = 0.0;
    assert!(bad.validate().expect_err("scale").contains("scale[4]"));
}

#[test]
fn reconstruction_targets_are_optional_named_and_apart_from_proprio() {
    let mut config = BundleConfig::untrained(
        Preset::Tiny,
        Preset::Tiny.config(),
        vec!["agentview_image".into()],
        7,
        1,
    );
    let json = serde_json::to_value(&config).expect("json");
    assert!(json.get("targets").is_none(), "no key written when absent");
    let read: BundleConfig = serde_json::from_value(json).expect("old config");
    assert_eq!(read.targets, None);
    assert_eq!(read.targets_dim(), 0);

    config.proprio = Some(Proprio::new(vec!["robot0_eef_pos".into()], vec![3]));
    config.targets = Some(Proprio::new(vec!["object".into()], vec![14]));
    config.validate().expect("valid targets");
    assert_eq!(config.targets_dim(), 14);
    assert_eq!(config.proprio_dim(), 3, "targets are not inputs");
    let text = serde_json::to_string(&config).expect("json");
    let back: BundleConfig = serde_json::from_str(&text).expect("round trip");
    assert_eq!(back.targets, config.targets);

    let mut bad = config.clone();
    bad.targets.as_mut().expect("set").dims = vec![0];
    let error = bad.validate().expect_err("zero dim");
    assert!(error.starts_with("targets:"), "{error}");
    let mut bad = config.clone();
    bad.targets = Some(Proprio::new(vec!["robot0_eef_pos".into()], vec![3]));
    let error = bad.validate().expect_err("overlap");
    assert!(error.contains("also proprio"), "{error}");
}

#[test]
fn proprioception_statistics_are_mean_and_floored_spread() {
    // Two rows of (x, constant): mean (2, 5), spread (1, floored to 0.5).
    let n = Proprio::mean_std(2, &[1.0, 5.0, 3.0, 5.0], 0.5);
    assert_eq!(n.method, "meanstd");
    assert_eq!(n.shift, vec![2.0, 5.0]);
    assert!(
        (n.scale[0] - 1.0).abs() < 1e-6 && n.scale[1] == 0.5,
        "{:?}",
        n.scale
    );
}

#[test]
fn recorded_serving_choices_are_checked_and_named() {
    let mut cfg =
        BundleConfig::untrained(Preset::Tiny, Preset::Tiny.config(), vec!["a".into()], 3, 0);
    cfg.consensus_weight = Some(-1.0);
    assert!(cfg.validate().unwrap_err().contains("consensus_weight"));
    cfg.consensus_weight = Some(128.0);
    cfg.elite = Some(0);
    assert!(
        cfg.validate()
            .unwrap_err()
            .contains("elite must be at least 1")
    );
    cfg.elite = Some(8);
    cfg.validate().expect("valid");
    // A config.json written before the field reads as the argmax (no elite).
    let mut json = serde_json::to_value(&cfg).expect("json");
    json.as_object_mut().expect("object").remove("elite");
    let read: BundleConfig = serde_json::from_value(json).expect("old config");
    assert_eq!(read.elite, None);
}
