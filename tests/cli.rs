//! The real `lps` binary: `init` writes a bundle `inspect` can read; damaged bundles are refused
//! with a message naming the file, and the exit status says so.

use std::path::Path;
use std::process::{Command, Output};

fn lps(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lps"))
        .args(args)
        .output()
        .expect("run lps")
}

fn init(dir: &Path) {
    let out = lps(&[
        "init",
        "--preset",
        "tiny",
        "--action-dim",
        "7",
        "--camera",
        "agentview_image",
        "--camera",
        "robot0_eye_in_hand_image",
        "--out",
        dir.to_str().expect("utf-8 path"),
    ]);
    assert!(
        out.status.success(),
        "init failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("UNTRAINED"));
}

#[test]
fn init_then_inspect_prints_config_counts_and_normalization() {
    let dir = tempfile::tempdir().expect("tempdir");
    init(dir.path());
    let out = lps(&["inspect", dir.path().to_str().expect("utf-8")]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    for needle in [
        "UNTRAINED",
        "agentview_image, robot0_eye_in_hand_image",
        "action dim      7",
        "normalization   identity",
        "rssm",
        "value_target",
        "total",
    ] {
        assert!(
            text.contains(needle),
            "inspect output lacks {needle:?}:\n{text}"
        );
    }
}

#[test]
fn inspect_refuses_a_truncated_bundle_and_names_the_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    init(dir.path());
    let weights = dir.path().join("model.safetensors");
    let bytes = std::fs::read(&weights).expect("read");
    std::fs::write(&weights, &bytes[..bytes.len() / 2]).expect("truncate");
    let out = lps(&["inspect", dir.path().to_str().expect("utf-8")]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("model.safetensors") && err.contains("truncated"),
        "{err}"
    );
}

#[test]
fn bench_prints_a_table_with_figures() {
    let out = lps(&[
        "bench",
        "--presets",
        "tiny",
        "--batches",
        "4",
        "--horizon",
        "3",
        "--threads",
        "1",
        "--precisions",
        "f32",
        "--iters",
        "2",
        "--warmup",
        "1",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let row = text
        .lines()
        .find(|l| l.starts_with("| tiny"))
        .unwrap_or_else(|| panic!("no tiny row in:\n{text}"));
    let cells: Vec<&str> = row.split('|').map(str::trim).collect();
    let p50: f64 = cells[7].parse().expect("p50 is a number");
    assert!(p50 > 0.0);
}

#[test]
fn bench_fits_scaling_lines_and_checks_a_bundle_across_devices() {
    let out = lps(&[
        "bench",
        "--presets",
        "tiny",
        "--batches",
        "2,4,8",
        "--horizons",
        "2,3,4",
        "--threads",
        "1",
        "--precisions",
        "f32",
        "--iters",
        "2",
        "--warmup",
        "1",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        text.lines()
            .filter(|l| l.starts_with("| tiny | 0."))
            .count(),
        9,
        "a 3 x 3 grid:\n{text}"
    );
    assert!(
        text.contains("vs B (2..8), H = 3")
            && text.contains("vs H (2..4), B = 8")
            && text.contains("ms per plan"),
        "{text}"
    );

    let dir = tempfile::tempdir().expect("tempdir");
    let bundle = dir.path().join("b");
    let init = lps(&[
        "init",
        "--preset",
        "tiny",
        "--action-dim",
        "7",
        "--camera",
        "cam",
        "--out",
        bundle.to_str().expect("utf-8"),
    ]);
    assert!(init.status.success());
    let check = lps(&[
        "bench",
        "--check-bundle",
        bundle.to_str().expect("utf-8"),
        "--batches",
        "8",
        "--precisions",
        "f32,bf16",
    ]);
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );
    let text = String::from_utf8_lossy(&check.stdout);
    assert!(
        text.contains("check Cpu f32 B=8")
            && text.contains(": ok")
            && text.contains("reported, not gated"),
        "{text}"
    );
    let missing = lps(&[
        "bench",
        "--check-bundle",
        dir.path().join("absent").to_str().expect("utf-8"),
    ]);
    assert!(
        !missing.status.success() && String::from_utf8_lossy(&missing.stderr).contains("absent")
    );
}

/// `lps inspect` of a bundle shipped in `bundles/`; its stdout, after checking it succeeded.
fn inspect_shipped(name: &str) -> String {
    let bundle = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("bundles")
        .join(name);
    let out = lps(&["inspect", bundle.to_str().expect("utf-8 path")]);
    assert!(
        out.status.success(),
        "inspect {name} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// [`inspect_shipped`] of `name`, asserting that it shows every one of `needles`; its stdout.
fn assert_shipped_bundle_shows(name: &str, needles: &[&str]) -> String {
    let stdout = inspect_shipped(name);
    for needle in needles {
        assert!(stdout.contains(needle), "no {needle} in {name}: {stdout}");
    }
    stdout
}

/// The earlier default bundle (bundles/lift-panda-tiny) is a real, trained bundle: it loads
/// strictly, and its training record holds the pretrain, finetune and value phases.
#[test]
fn the_shipped_tiny_bundle_is_trained_and_loads() {
    let stdout = assert_shipped_bundle_shows(
        "lift-panda-tiny",
        &[
            "\"phase\":\"pretrain\"",
            "\"phase\":\"finetune\"",
            "\"phase\":\"value\"",
            "agentview_image, robot0_eye_in_hand_image",
            "action dim      7",
        ],
    );
    assert!(!stdout.contains("UNTRAINED"), "{stdout}");
}

/// `lps gates` on real held-out demos (the shared Panda Lift file) prints every gate as finite
/// numbers, and a missing data file is refused with its name.
#[test]
fn gates_measure_the_shipped_bundle_on_real_demos() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let bundle = root.join("bundles/lift-panda-tiny");
    let data = root.join("../shared/data/robosuite/lift_panda_5.hdf5");
    let out = lps(&[
        "gates",
        "--model",
        bundle.to_str().expect("utf-8"),
        "--data",
        data.to_str().expect("utf-8"),
        "--windows",
        "16",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "gates failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let g: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    for key in [
        "model_mse",
        "copy_last_mse",
        "shuffled_mse",
        "shuffle_ratio",
        "probe_eef_r2",
        "probe_object_r2",
    ] {
        let v = g[key].as_f64().unwrap_or(f64::NAN);
        assert!(v.is_finite(), "{key} = {:?} in {g}", g[key]);
    }
    assert!(
        g["copy_last_mse"].as_f64().unwrap_or(0.0) > 0.0
            && g["shuffle_ratio"].as_f64().unwrap_or(0.0) > 0.5,
        "{g}"
    );
    let missing = lps(&[
        "gates",
        "--model",
        bundle.to_str().expect("utf-8"),
        "--data",
        "/nonexistent/demos.hdf5",
    ]);
    assert!(
        !missing.status.success()
            && String::from_utf8_lossy(&missing.stderr).contains("/nonexistent/demos.hdf5")
    );
}

/// The main job's default bundle (bundles/lift-panda-small) loads strictly and is the one its
/// recipe describes: a `small` world model finetuned from scratch, then the robust value head
/// trained from the one-frame start state, served with the action prior its data bank carries
/// (issue 18, BENCHMARKS.md "an action prior").
#[test]
fn the_main_jobs_small_bundle_is_trained_and_loads() {
    let stdout = assert_shipped_bundle_shows(
        "lift-panda-small",
        &[
            "preset          small",
            "data bank       data_bank.safetensors",
            "action prior    weight 16 ",
            "elite pick      off (the best-scoring plan)",
            "\"phase\":\"finetune\"",
            "\"from\":\"scratch\"",
            "\"phase\":\"value\"",
            "\"robust\":true",
            "\"context\":1",
        ],
    );
    assert!(!stdout.contains("UNTRAINED"), "{stdout}");
}

/// The closed-loop bundle (bundles/lift-panda-small-ol, issue 18's ninth pass and item 6)
/// loads strictly, reads the robot's state, and records the soft imagination its value head
/// was trained with, so `lps serve` imagines that way without being told.
#[test]
fn the_closed_loop_bundle_records_its_imagination_and_loads() {
    assert_shipped_bundle_shows(
        "lift-panda-small-ol",
        &[
            "preset          small",
            "imagination     probs",
            "proprio         robot0_eef_pos:3, robot0_eef_quat:4, robot0_gripper_qpos:2",
            "\"imagined_weight\":1.0",
            "\"phase\":\"value\"",
        ],
    );
    assert!(
        inspect_shipped("lift-panda-small").contains("imagination     mode (unrecorded)"),
        "the default bundle records no imagination"
    );
}

/// The PickPlaceCan bundle (bundles/pickplacecan-panda-small-ol, made by
/// bench/robosuite/task_bundle.sh for the Can closed loop) loads strictly, reads the robot's
/// state, records its soft imagination, and was trained on Can data.
#[test]
fn the_can_bundle_records_its_task_data_and_loads() {
    assert_shipped_bundle_shows(
        "pickplacecan-panda-small-ol",
        &[
            "preset          small",
            "imagination     probs",
            "proprio         robot0_eef_pos:3, robot0_eef_quat:4, robot0_gripper_qpos:2",
            "PickPlaceCan-ol/panda+ro6100.hdf5",
            "\"imagined_weight\":1.0",
            "\"phase\":\"value\"",
        ],
    );
}

#[test]
fn schedule_prints_the_servers_own_halving_rule() {
    let schedule = |plans: usize, horizon: usize, fraction: &str| {
        lps(&[
            "schedule",
            "--plans",
            &plans.to_string(),
            "--horizon",
            &horizon.to_string(),
            &format!("--work-fraction={fraction}"),
        ])
    };
    for (plans, horizon, fraction) in [
        (400, 16, 0.5f32),
        (64, 16, 0.25),
        (16, 8, 0.9),
        (3, 16, 0.1),
    ] {
        let out = schedule(plans, horizon, &fraction.to_string());
        assert!(out.status.success(), "{out:?}");
        let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
        let want = lps::steer::budget::schedule(plans, horizon, f64::from(fraction));
        let got: Vec<(usize, usize)> = json["segments"]
            .as_array()
            .expect("segments")
            .iter()
            .map(|s| {
                (
                    s[0].as_u64().unwrap_or(0) as usize,
                    s[1].as_u64().unwrap_or(0) as usize,
                )
            })
            .collect();
        let want_pairs: Vec<(usize, usize)> = want.iter().map(|s| (s.plans, s.steps)).collect();
        assert_eq!(got, want_pairs, "B={plans} H={horizon} f={fraction}");
        assert_eq!(json["work"], lps::steer::budget::work(&want));
        assert_eq!(json["exact"], plans * horizon);
        assert!(got.len() > 1, "a budget below 1 halves: {got:?}");
        assert_eq!(got.iter().map(|s| s.1).sum::<usize>(), horizon);
    }
    // 0 and 1 are exact, as on the wire.
    for fraction in ["0", "1"] {
        let out = schedule(64, 16, fraction);
        let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
        assert_eq!(
            json["segments"],
            serde_json::json!([[64, 16]]),
            "{fraction}"
        );
    }
    let out = schedule(64, 16, "-0.5");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("work_fraction"),
        "{stderr}"
    );
}
