//! `lps data-bank` against the real binary and server: the bank is built from a real HDF5
//! dataset, answers then carry the chosen plan's similarity to the data, every plan below
//! `--fallback-similarity-below` marks the answer `fallback`, the action prior's weight is
//! recorded in the bundle and served, and a similarity weight or action prior without a bank is
//! refused at start.

mod common;

use common::{CAMERAS, Server, lps, observation, plans};
use lps::wire::proto;
use std::path::Path;

/// Three episodes of 20 steps for the test cameras with 7-dim actions; returns each episode's
/// recorded actions (`[20 * 7]`).
fn write_data(path: &Path) -> Vec<Vec<f32>> {
    let mut recorded = Vec::new();
    let file = hdf5::File::create(path).expect("create");
    let data = file.create_group("data").expect("data");
    let mut noise = common::Noise(5);
    for e in 0..3 {
        let demo = data.create_group(&format!("demo_{e}")).expect("demo");
        let obs = demo.create_group("obs").expect("obs");
        for camera in CAMERAS {
            let pixels: Vec<u8> = (0..20 * 16 * 16 * 3)
                .map(|_| (noise.next() * 255.0) as u8)
                .collect();
            obs.new_dataset::<u8>()
                .shape([20, 16, 16, 3])
                .create(camera)
                .and_then(|d| d.write_raw(&pixels))
                .expect("frames");
        }
        let actions: Vec<f32> = (0..20 * 7).map(|_| noise.next() * 2.0 - 1.0).collect();
        demo.new_dataset::<f32>()
            .shape([20, 7])
            .create("actions")
            .and_then(|d| d.write_raw(&actions))
            .expect("actions");
        recorded.push(actions);
        for name in ["rewards", "dones"] {
            demo.new_dataset::<f32>()
                .shape([20])
                .create(name)
                .and_then(|d| d.write_raw(&[0f32; 20]))
                .expect(name);
        }
    }
    drop(data);
    file.close().expect("close");
    recorded
}

#[tokio::test]
async fn answers_carry_the_similarity_to_the_data_and_fall_back_off_distribution() {
    let scratch = tempfile::tempdir().expect("tempdir");
    let data = scratch.path().join("data.hdf5");
    let recorded = write_data(&data);
    let data_arg = data.to_str().expect("utf-8").to_string();
    let server = Server::start_prepared(
        |bundle| {
            common::init_bundle(bundle, "tiny");
            let bundle = bundle.to_str().expect("utf-8");
            let out = lps(&[
                "data-bank",
                "--model",
                bundle,
                "--data",
                &data_arg,
                // 200 draws of the 15 windows: every window is in the bank (each is missed with
                // probability (14/15)^200, below 1e-5).
                "--entries",
                "200",
                "--horizon",
                "16",
                "--action-prior-weight",
                "0.5",
            ]);
            assert!(out.contains("wrote 200 imagined states"), "{out}");
            // The weight is recorded in the bundle, so `lps serve` runs the prior unasked.
            let config = lps::bundle::read_config(std::path::Path::new(bundle)).expect("config");
            assert_eq!(config.action_prior_weight, Some(0.5));
        },
        // Every cosine is at most 1: with this threshold every answer falls back.
        &[
            "--fallback-similarity-below",
            "1.01",
            "--similarity-weight",
            "0.5",
        ],
    );
    server.wait_serving().await;
    let mut client = server.client().await;
    let (tensor, _) = plans(2, 8, 16);
    let answer = client
        .steer(proto::SteerRequest {
            work_fraction: 0.0,
            compute_budget_ms: 0.0,
            observation: Some(observation(2, 16)),
            plans: Some(tensor.clone()),
        })
        .await
        .expect("steer")
        .into_inner();
    let confidence = answer.confidence.expect("confidence");
    let similarity = confidence
        .data_similarity
        .expect("a bundle with a bank reports it");
    assert!((-1.0..=1.0 + 1e-5).contains(&similarity), "{similarity}");
    assert!(confidence.fallback, "every plan is below 1.01");
    // The action prior is on (the bundle's 0.5): random plans lie away from every recorded chunk.
    let distance = confidence
        .action_distance
        .expect("the action prior reports the chosen plan's distance");
    assert!(distance.is_finite() && distance > 0.01, "{distance}");
    // One random plan, then the 15 recorded chunks: the distance reported is the chosen plan's
    // (0 for a recorded chunk; the random plan's is far from 0).
    let (random, random_values) = plans(3, 1, 16);
    assert_eq!(random.shape, vec![1, 16, 7]);
    let mut mixed = random_values;
    for actions in &recorded {
        for start in 0..5 {
            mixed.extend_from_slice(&actions[start * 7..(start + 16) * 7]);
        }
    }
    let replayed = client
        .steer(proto::SteerRequest {
            work_fraction: 0.0,
            compute_budget_ms: 0.0,
            observation: Some(observation(2, 16)),
            plans: Some(lps::wire::pack(&[16, 16, 7], &mixed)),
        })
        .await
        .expect("steer")
        .into_inner();
    let distance = replayed
        .confidence
        .expect("confidence")
        .action_distance
        .expect("distance");
    if replayed.best_index == 0 {
        assert!(
            distance > 0.01,
            "the random plan chosen at distance {distance}"
        );
    } else {
        assert!(
            distance.abs() < 1e-5,
            "recorded chunk {} chosen at distance {distance}",
            replayed.best_index
        );
    }
    // A budgeted answer is not exact: no similarity.
    let budgeted = client
        .steer(proto::SteerRequest {
            work_fraction: 0.5,
            compute_budget_ms: 0.0,
            observation: Some(observation(2, 16)),
            plans: Some(tensor),
        })
        .await
        .expect("steer")
        .into_inner();
    let budgeted = budgeted.confidence.expect("confidence");
    assert_eq!(budgeted.data_similarity, None);
    // The prior still counts in a budgeted answer, and its distance is reported.
    assert!(budgeted.action_distance.is_some_and(|d| d > 0.01));

    // No bank: a similarity weight is refused at start, naming the command that makes one.
    let bundle = scratch.path().join("plain");
    common::init_bundle(&bundle, "tiny");
    let stderr = refused_serve(&bundle, "--similarity-weight=1");
    assert!(stderr.contains("lps data-bank"), "{stderr}");
    // The action prior without a bank, and a negative weight, are refused at start too.
    for (weight, says) in [("1", "lps data-bank"), ("-1", "finite number >= 0")] {
        let stderr = refused_serve(&bundle, &format!("--action-prior-weight={weight}"));
        assert!(
            stderr.contains("--action-prior-weight") && stderr.contains(says),
            "{stderr}"
        );
    }
    // The consensus prior needs no bank, but a weight that is not a finite number >= 0 is
    // refused at start, named.
    for weight in ["-1", "NaN"] {
        let stderr = refused_serve(&bundle, &format!("--consensus-weight={weight}"));
        assert!(
            stderr.contains("--consensus-weight") && stderr.contains("finite number >= 0"),
            "{stderr}"
        );
    }
    // An elite of 0 plans is refused at start, named.
    let stderr = refused_serve(&bundle, "--elite=0");
    assert!(
        stderr.contains("--elite") && stderr.contains("at least 1"),
        "{stderr}"
    );
}

/// `lps serve` of `bundle` with `flag`, which must refuse to start: its stderr.
fn refused_serve(bundle: &Path, flag: &str) -> String {
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_lps"))
        .args([
            "serve",
            "--addr",
            "127.0.0.1:0",
            "--metrics-addr",
            "127.0.0.1:0",
            "--model",
        ])
        .arg(bundle)
        .arg(flag)
        .output()
        .expect("run lps");
    assert!(!output.status.success(), "{flag} was not refused");
    String::from_utf8_lossy(&output.stderr).into_owned()
}
