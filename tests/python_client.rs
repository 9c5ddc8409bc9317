//! A Python grpcio client (the venv `scripts/setup.sh` makes) against the real binary: it
//! gets the same scores as the Rust client for the same request.

mod common;

use common::{CAMERAS, Server};
use lps::wire::proto;
use std::process::Command;

#[tokio::test]
async fn python_grpcio_steer_matches_the_rust_client() {
    let python = std::env::var("LPS_PYTHON").unwrap_or_else(|_| "python3".into());
    let server = Server::start(&[]);
    server.wait_serving().await;
    let out = server.dir.path().join("python");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/python/steer_client.py");
    let addr = server.grpc.trim_start_matches("http://");
    let run = Command::new(&python)
        .arg(script)
        .arg(addr)
        .arg(&out)
        .output()
        .expect("run python");
    assert!(
        run.status.success(),
        "python client failed:\n{}\n{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    let result: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("result.json")).expect("result"))
            .expect("json");
    assert!(
        result["invalid_message"]
            .as_str()
            .unwrap_or("")
            .contains("action dim 7, got 3")
    );

    let shape: Vec<usize> = result["shape"]
        .as_array()
        .expect("shape")
        .iter()
        .map(|v| v.as_u64().expect("dim") as usize)
        .collect();
    let plans = std::fs::read(out.join("plans.f32")).expect("plans");
    let observation = proto::Observation {
        images: CAMERAS
            .iter()
            .map(|camera| proto::CameraImage {
                camera: camera.to_string(),
                image: Some(proto::camera_image::Image::Raw(proto::RawImage {
                    height: 20,
                    width: 20,
                    pixels: std::fs::read(out.join(format!("{camera}.u8"))).expect("image"),
                })),
            })
            .collect(),
        history: Vec::new(),
        proprio: Vec::new(),
    };
    let tensor = proto::Tensor {
        shape: shape.iter().map(|&d| d as i64).collect(),
        dtype: proto::DType::DtypeFloat32 as i32,
        data: plans,
    };
    let mut client = server.client().await;
    let rust = client
        .score(proto::ScoreRequest {
            work_fraction: 0.0,
            compute_budget_ms: 0.0,
            observation: Some(observation),
            plans: Some(tensor),
            return_step_values: false,
        })
        .await
        .expect("score")
        .into_inner();
    let python_scores: Vec<f32> = result["scores"]
        .as_array()
        .expect("scores")
        .iter()
        .map(|v| v.as_f64().expect("score") as f32)
        .collect();
    assert_eq!(python_scores.len(), 32);
    assert_eq!(
        rust.scores, python_scores,
        "same request, same server: identical scores"
    );
    assert_eq!(
        rust.best_index as u64,
        result["best_index"].as_u64().expect("best")
    );
}
