//! The decision log against the real server: every answered Score and Steer is written with
//! what the client was told, ReportOutcome adds what came of it (bad reports refused by name),
//! the segments close at SIGTERM, and `lps train-value --decisions` trains from the folder.

mod common;

use common::{CAMERAS, Server, observation, plans};
use lps::data::decisions;
use lps::wire::proto;
use std::time::Duration;
use tonic::Code;

fn steer(seed: u64, b: usize) -> (proto::SteerRequest, Vec<f32>) {
    let (tensor, values) = plans(seed, b, 16);
    (
        proto::SteerRequest {
            work_fraction: 0.0,
            compute_budget_ms: 0.0,
            observation: Some(observation(seed, 24)),
            plans: Some(tensor),
        },
        values,
    )
}

/// `lps train-value` of `bundle` on the decision log `log` into `out`, with `extra` flags.
fn train_value(
    bundle: &std::path::Path,
    log: &std::path::Path,
    out: &std::path::Path,
    extra: &[&str],
) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_lps"))
        .args(["train-value", "--model"])
        .arg(bundle)
        .arg("--decisions")
        .arg(log)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .expect("run lps")
}

fn rule(status: &tonic::Status) -> String {
    status
        .metadata()
        .get("lps-rule")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string()
}

// Multi-threaded: the dropped client's connection closes while this thread waits for the exit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn decisions_and_outcomes_are_logged_as_answered_and_train_the_value_head() {
    let logs = tempfile::tempdir().expect("tempdir");
    let log_dir = logs.path().join("decisions");
    let log_arg = log_dir.to_str().expect("utf-8");
    let mut server = Server::start(&["--decision-log", log_arg, "--decision-log-segment", "2"]);
    server.wait_serving().await;
    let mut client = server.client().await;

    // Three Steers with distinct plans and counts, and one Score.
    let mut answered = Vec::new();
    for (seed, b) in [(1, 5), (2, 7), (3, 6)] {
        let (request, values) = steer(seed, b);
        let answer = client.steer(request).await.expect("steer").into_inner();
        assert_ne!(
            answer.decision_id, 0,
            "a logging server names each decision"
        );
        answered.push((
            answer.decision_id,
            answer.best_index as usize,
            answer.scores,
            values,
        ));
    }
    let (tensor, score_values) = plans(4, 4, 16);
    let score = client
        .score(proto::ScoreRequest {
            work_fraction: 0.0,
            compute_budget_ms: 0.0,
            observation: Some(observation(4, 24)),
            plans: Some(tensor),
            return_step_values: false,
        })
        .await
        .expect("score")
        .into_inner();
    answered.push((
        score.decision_id,
        score.best_index as usize,
        score.scores,
        score_values,
    ));
    let mut ids: Vec<u64> = answered.iter().map(|a| a.0).collect();
    ids.dedup();
    assert_eq!(ids.len(), 4, "distinct ids: {ids:?}");

    // Outcomes: the first decision succeeded as chosen; the robot fell back to plan 0 on the
    // second and failed.
    client
        .report_outcome(proto::OutcomeReport {
            decision_id: answered[0].0,
            reward: 1.0,
            executed_index: None,
        })
        .await
        .expect("outcome 1");
    client
        .report_outcome(proto::OutcomeReport {
            decision_id: answered[1].0,
            reward: 0.0,
            executed_index: Some(0),
        })
        .await
        .expect("outcome 2");
    for (report, want) in [
        (
            proto::OutcomeReport {
                decision_id: answered[3].0 + 1000,
                reward: 1.0,
                executed_index: None,
            },
            "unknown_decision",
        ),
        (
            proto::OutcomeReport {
                decision_id: answered[2].0,
                reward: f32::NAN,
                executed_index: None,
            },
            "outcome",
        ),
        (
            proto::OutcomeReport {
                decision_id: answered[2].0,
                reward: 1.0,
                executed_index: Some(6),
            },
            "outcome",
        ),
    ] {
        let status = client.report_outcome(report).await.expect_err("refused");
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
        assert_eq!(rule(&status), want, "{status:?}");
    }
    let text = server.scrape();
    assert!(text.contains("lps_outcomes_reported_total 2"), "{text}");
    assert!(
        text.contains("lps_decisions_dropped_total{reason=\"queue_full\"} 0"),
        "{text}"
    );

    drop(client);
    server.terminate();
    // From here on: reading HDF5 and spawning `lps`, one test at a time (see training_lock).
    let _serial = common::training_lock();
    assert!(server.wait_exit(Duration::from_secs(30)).success());

    // Two segments of two (renamed into place, none left partial), every field as answered.
    let mut names: Vec<String> = std::fs::read_dir(&log_dir)
        .expect("log dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names.len(), 3, "{names:?}");
    assert!(names.iter().all(|n| !n.ends_with(".partial")), "{names:?}");
    let (logged, outcomes) = decisions::read_dir(&log_dir).expect("read the log");
    assert_eq!(logged.len(), 4);
    for (d, (id, best, scores, values)) in logged.iter().zip(&answered) {
        assert_eq!(d.id, *id);
        assert_eq!(d.chosen, *best);
        assert_eq!(&d.scores, scores);
        assert_eq!(&d.plans, values);
        assert_eq!((d.horizon, d.action_dim), (16, 7));
        let cameras: Vec<&str> = d.frames.iter().map(|f| f.camera.as_str()).collect();
        assert_eq!(cameras.len(), CAMERAS.len());
        assert!(CAMERAS.iter().all(|c| cameras.contains(c)), "{cameras:?}");
        // As the model saw them: shrunk to the tiny preset's 16 px.
        assert!(d.frames.iter().all(|f| (f.height, f.width) == (16, 16)));
    }
    assert_eq!(outcomes.len(), 2);
    assert_eq!(outcomes[&answered[0].0].reward, 1.0);
    assert_eq!(outcomes[&answered[1].0].executed, Some(0));

    // The log trains the value head: two usable decisions, two without outcomes skipped.
    let bundle = server.dir.path().join("bundle");
    let out = logs.path().join("value");
    let output = train_value(
        &bundle,
        &log_dir,
        &out,
        &["--steps", "3", "--batch", "2", "--horizon", "8"],
    );
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert!(
        stderr.contains("2 decisions used, 2 without an outcome"),
        "{stderr}"
    );
    let record = std::fs::read_to_string(out.join("config.json")).expect("config");
    assert!(record.contains("decisions:"), "{record}");

    // --context above 1 cannot be served by a log that keeps one frame per decision.
    let refused = logs.path().join("refused");
    let output = train_value(
        &bundle,
        &log_dir,
        &refused,
        &["--steps", "1", "--context", "2"],
    );
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("--context 2 with --decisions"));
}

#[tokio::test]
async fn a_server_without_a_decision_log_refuses_outcomes_and_names_no_decisions() {
    let server = Server::start(&[]);
    server.wait_serving().await;
    let mut client = server.client().await;
    let (request, _) = steer(5, 3);
    let answer = client.steer(request).await.expect("steer").into_inner();
    assert_eq!(answer.decision_id, 0);
    let status = client
        .report_outcome(proto::OutcomeReport {
            decision_id: 1,
            reward: 1.0,
            executed_index: None,
        })
        .await
        .expect_err("refused");
    assert_eq!(status.code(), Code::FailedPrecondition, "{status:?}");
    assert!(status.message().contains("--decision-log"), "{status:?}");
}
