//! The real server over a real channel: every RPC, every bad input, health, metrics, SIGTERM.

mod common;

use common::{CAMERAS, Server, observation, plans, unpack};
use lps::wire::proto;
use std::time::Duration;
use tonic::Code;

fn score_request(obs: &proto::Observation, tensor: &proto::Tensor) -> proto::ScoreRequest {
    proto::ScoreRequest {
        work_fraction: 0.0,
        compute_budget_ms: 0.0,
        observation: Some(obs.clone()),
        plans: Some(tensor.clone()),
        return_step_values: true,
    }
}

#[tokio::test]
async fn every_rpc_answers_and_steer_agrees_with_score() {
    let server = Server::start(&[]);
    server.wait_serving().await;
    let mut client = server.client().await;

    let info = client
        .get_model_info(proto::GetModelInfoRequest {})
        .await
        .expect("info")
        .into_inner();
    assert_eq!(info.action_dim, 7);
    assert_eq!(info.cameras, CAMERAS.to_vec());
    assert_eq!((info.horizon, info.max_horizon), (16, 64));
    assert_eq!(info.preset, "tiny");
    assert!(!info.trained);
    assert!(info.parameter_count > 0);
    assert_eq!(info.normalization.as_ref().map(|n| n.scale.len()), Some(7));
    assert_eq!(info.image_size, 16);

    let obs = observation(1, 24);
    let (tensor, values) = plans(1, 40, 16);
    let score = client
        .score(score_request(&obs, &tensor))
        .await
        .expect("score")
        .into_inner();
    assert_eq!(score.scores.len(), 40);
    let steps = score.step_values.as_ref().expect("step values");
    assert_eq!(steps.shape, vec![40, 16]);
    let timing = score.timing.expect("timing");
    assert!(timing.batch_plans >= 40 && timing.batch_requests >= 1);
    assert!(timing.total_seconds >= timing.model_seconds && timing.model_seconds > 0.0);

    let steer = client
        .steer(proto::SteerRequest {
            work_fraction: 0.0,
            compute_budget_ms: 0.0,
            observation: Some(obs.clone()),
            plans: Some(tensor.clone()),
        })
        .await
        .expect("steer")
        .into_inner();
    let argmax =
        score.scores.iter().enumerate().fold(
            0,
            |best, (i, s)| if *s > score.scores[best] { i } else { best },
        );
    assert_eq!(steer.best_index as usize, argmax);
    assert_eq!(steer.best_index, score.best_index);
    assert_eq!(
        steer.scores, score.scores,
        "deterministic imagination: same input, same scores"
    );
    assert_eq!(steer.best_score, score.scores[argmax]);
    let best_plan = steer.best_plan.expect("best plan");
    assert_eq!(best_plan.shape, vec![16, 7]);
    assert_eq!(
        unpack(&best_plan),
        values[argmax * 16 * 7..(argmax + 1) * 16 * 7].to_vec()
    );

    // The same pixels as PNG bytes score exactly like the raw pixels.
    let png_obs = proto::Observation {
        images: obs
            .images
            .iter()
            .map(|image| {
                let Some(proto::camera_image::Image::Raw(raw)) = &image.image else {
                    panic!("raw expected")
                };
                let buffer = image::RgbImage::from_raw(raw.width, raw.height, raw.pixels.clone())
                    .expect("rgb");
                let mut png = Vec::new();
                buffer
                    .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
                    .expect("png");
                proto::CameraImage {
                    camera: image.camera.clone(),
                    image: Some(proto::camera_image::Image::Encoded(png)),
                }
            })
            .collect(),
        history: Vec::new(),
        proprio: Vec::new(),
    };
    let png_score = client
        .score(score_request(&png_obs, &tensor))
        .await
        .expect("png score")
        .into_inner();
    assert_eq!(png_score.scores, score.scores);

    // Metrics moved by exactly these calls.
    let text = server.scrape();
    for line in [
        "lps_requests_total{method=\"Score\",status=\"Ok\"} 2",
        "lps_requests_total{method=\"Steer\",status=\"Ok\"} 1",
        "lps_requests_total{method=\"GetModelInfo\",status=\"Ok\"} 1",
        "lps_plans_scored_total",
        "lps_request_duration_seconds_bucket{method=\"Score\"",
        "lps_inference_duration_seconds_count",
        "lps_batch_plans_bucket",
        "lps_queue_depth",
        "# HELP lps_request_duration_seconds",
    ] {
        assert!(text.contains(line), "/metrics lacks {line:?}:\n{text}");
    }
    let model_info = text
        .lines()
        .find(|l| l.starts_with("lps_model_info{"))
        .expect("model info gauge");
    assert!(
        model_info.contains("preset=\"tiny\"")
            && model_info.contains("trained=\"false\"")
            && model_info.ends_with(" 1"),
        "{model_info}"
    );
    // 40 plans x 3 scoring calls (warm-up is not counted: it runs before metrics matter? it is
    // counted by the engine only for real batches).
    let scored: f64 = text
        .lines()
        .find(|l| l.starts_with("lps_plans_scored_total "))
        .and_then(|l| l.split(' ').nth(1))
        .and_then(|v| v.parse().ok())
        .expect("plans scored");
    assert_eq!(scored, 120.0);
}

/// A Steer within half the work: the answer says what it imagined, the chosen plan reached the
/// full horizon and carries its exact score, and the work fits the budget.
#[tokio::test]
async fn steering_within_a_budget_reports_its_work_and_chooses_among_exact_scores() {
    let server = Server::start(&[]);
    server.wait_serving().await;
    let mut client = server.client().await;
    let obs = observation(3, 24);
    let (tensor, _) = plans(3, 40, 16);
    let exact = client
        .score(score_request(&obs, &tensor))
        .await
        .expect("exact score")
        .into_inner();
    assert!(exact.work.is_none(), "an exact answer reports no budget");
    let steer = client
        .steer(proto::SteerRequest {
            work_fraction: 0.5,
            compute_budget_ms: 0.0,
            observation: Some(obs.clone()),
            plans: Some(tensor.clone()),
        })
        .await
        .expect("budgeted steer")
        .into_inner();
    let work = steer.work.expect("a budgeted answer reports its work");
    assert!(work.fraction > 0.0 && work.fraction <= 0.5, "{work:?}");
    assert_eq!(work.steps_imagined.len(), 40);
    let best = steer.best_index as usize;
    assert_eq!(work.steps_imagined[best], 16);
    assert!(work.steps_imagined.iter().any(|&s| s < 16));
    assert!(
        (steer.best_score - exact.scores[best]).abs() <= 1e-5 * (1.0 + exact.scores[best].abs())
    );
    // Among the plans that reached the end, the chosen one is the exact best.
    let finished_best = (0..40)
        .filter(|&p| work.steps_imagined[p] == 16)
        .fold(best, |q, p| {
            if exact.scores[p] > exact.scores[q] {
                p
            } else {
                q
            }
        });
    assert_eq!(best, finished_best);
}

/// A budget in milliseconds: one far below the exact call's measured cost is honoured by
/// successive halving (the answer reports the work and the model time predicted for it, within
/// the budget), and one far above it scores exactly, as the plain request does.
#[tokio::test]
async fn a_budget_in_milliseconds_halves_when_it_must_and_is_exact_when_it_can() {
    let server = Server::start(&[]);
    server.wait_serving().await;
    let mut client = server.client().await;
    let obs = observation(3, 24);
    let (tensor, _) = plans(3, 200, 16);
    let steer = |budget_ms: f32| proto::SteerRequest {
        work_fraction: 0.0,
        compute_budget_ms: budget_ms,
        observation: Some(obs.clone()),
        plans: Some(tensor.clone()),
    };
    // Exact calls of this size first, and of another, so the cost model has seen both.
    let mut exact_ms = Vec::new();
    for _ in 0..3 {
        let answer = client.steer(steer(0.0)).await.expect("exact").into_inner();
        assert!(answer.work.is_none());
        exact_ms.push(answer.timing.expect("timing").model_seconds * 1e3);
    }
    let small = proto::SteerRequest {
        plans: Some(plans(3, 20, 16).0),
        ..steer(0.0)
    };
    client.steer(small).await.expect("exact, small");
    let exact = client.steer(steer(0.0)).await.expect("exact").into_inner();
    let exact_best = exact.best_index;
    let fastest = exact_ms.iter().cloned().fold(f64::INFINITY, f64::min);

    let generous = client
        .steer(steer((fastest * 1000.0) as f32))
        .await
        .expect("generous budget")
        .into_inner();
    assert!(
        generous.work.is_none(),
        "a budget above the exact cost is exact: {:?}",
        generous.work
    );
    assert_eq!(generous.best_index, exact_best);

    let budget = (fastest / 3.0) as f32;
    let tight = client
        .steer(steer(budget))
        .await
        .expect("tight budget")
        .into_inner();
    let work = tight.work.expect("a budget below the exact cost halves");
    assert!(work.fraction > 0.0 && work.fraction < 1.0, "{work:?}");
    // Within the budget, unless even the least work the schedule can do does not fit it.
    let least =
        lps::steer::budget::work(&lps::steer::budget::schedule(200, 16, 1e-6)) as f32 / 3200.0;
    assert!(
        work.predicted_ms > 0.0
            && (work.predicted_ms <= budget * 1.0001 || (work.fraction - least).abs() < 1e-6),
        "predicted {} ms for a budget of {budget} ms at work {}",
        work.predicted_ms,
        work.fraction
    );
    assert_eq!(work.steps_imagined[tight.best_index as usize], 16);
}

#[tokio::test]
async fn every_bad_input_is_invalid_argument_and_the_server_keeps_serving() {
    let server = Server::start(&["--max-plans-per-request", "64"]);
    server.wait_serving().await;
    let mut client = server.client().await;
    let obs = observation(2, 16);
    let (good, _) = plans(2, 4, 8);

    let with_plans = |mutate: &dyn Fn(&mut proto::Tensor)| {
        let mut tensor = good.clone();
        mutate(&mut tensor);
        score_request(&obs, &tensor)
    };
    let with_obs = |mutate: &dyn Fn(&mut proto::Observation)| {
        let mut observation = obs.clone();
        mutate(&mut observation);
        score_request(&observation, &good)
    };
    let nan_at = |index: usize, value: f32| {
        move |t: &mut proto::Tensor| {
            t.data[index * 4..index * 4 + 4].copy_from_slice(&value.to_le_bytes())
        }
    };
    let cases: Vec<(&str, proto::ScoreRequest, &str)> = vec![
        (
            "empty plans",
            with_plans(&|t| {
                t.shape = vec![0, 8, 7];
                t.data.clear();
            }),
            "B (the number of plans) must be at least 1, got 0",
        ),
        (
            "too many plans",
            score_request(&obs, &plans(3, 65, 2).0),
            "B = 65 exceeds the maximum of 64",
        ),
        (
            "wrong action dim",
            score_request(&obs, &lps::wire::pack(&[2, 4, 6], &[0.0; 48])),
            "A must be the model's action dim 7, got 6",
        ),
        (
            "unsupported horizon",
            score_request(&obs, &plans(4, 1, 65).0),
            "H must be in 1..=64, got 65",
        ),
        (
            "NaN",
            with_plans(&nan_at(9, f32::NAN)),
            "plan 0, step 1, dim 2 is not finite",
        ),
        (
            "Inf",
            with_plans(&nan_at(200, f32::INFINITY)),
            "plan 3, step 4, dim 4 is not finite",
        ),
        (
            "wrong dtype",
            with_plans(&|t| t.dtype = proto::DType::DtypeUnspecified as i32),
            "must be DTYPE_FLOAT32, got DTYPE_UNSPECIFIED",
        ),
        (
            "wrong byte length",
            with_plans(&|t| {
                t.data.pop();
            }),
            "needs 896 bytes, got 895",
        ),
        (
            "wrong rank",
            with_plans(&|t| t.shape = vec![4, 56]),
            "must be [B, H, A], got [4, 56]",
        ),
        (
            "no plans",
            proto::ScoreRequest {
                work_fraction: 0.0,
                compute_budget_ms: 0.0,
                observation: Some(obs.clone()),
                plans: None,
                return_step_values: false,
            },
            "invalid plans: missing",
        ),
        (
            "unknown camera",
            with_obs(&|o| o.images[1].camera = "sideview".into()),
            "observation.sideview: unknown camera",
        ),
        (
            "missing camera",
            with_obs(&|o| {
                o.images.pop();
            }),
            "observation.robot0_eye_in_hand_image: camera missing",
        ),
        (
            "corrupt image",
            with_obs(&|o| {
                o.images[0].image = Some(proto::camera_image::Image::Encoded(
                    b"\x89PNG\r\n\x1a\nnot really".to_vec(),
                ))
            }),
            "observation.agentview_image: corrupt or unsupported image bytes",
        ),
        (
            "wrong raw shape",
            with_obs(&|o| {
                if let Some(proto::camera_image::Image::Raw(raw)) = o.images[0].image.as_mut() {
                    raw.height = 17
                }
            }),
            "raw image 17x16x3 needs 816 bytes, got 768",
        ),
        (
            "no observation",
            proto::ScoreRequest {
                work_fraction: 0.0,
                compute_budget_ms: 0.0,
                observation: None,
                plans: Some(good.clone()),
                return_step_values: false,
            },
            "invalid observation: missing",
        ),
        (
            "negative budget",
            proto::ScoreRequest {
                work_fraction: -0.5,
                compute_budget_ms: 0.0,
                ..score_request(&obs, &good)
            },
            "invalid work_fraction: must be 0 (exact) or in (0, 1], got -0.5",
        ),
        (
            "NaN budget",
            proto::ScoreRequest {
                work_fraction: f32::NAN,
                compute_budget_ms: 0.0,
                ..score_request(&obs, &good)
            },
            "invalid work_fraction: must be 0 (exact) or in (0, 1], got NaN",
        ),
        (
            "negative budget in milliseconds",
            proto::ScoreRequest {
                compute_budget_ms: -3.0,
                ..score_request(&obs, &good)
            },
            "invalid compute_budget_ms: must be 0 (none) or a positive number of milliseconds, got -3",
        ),
        (
            "two budgets",
            proto::ScoreRequest {
                work_fraction: 0.5,
                compute_budget_ms: 20.0,
                ..score_request(&obs, &good)
            },
            "invalid compute_budget_ms: 20 was sent together with work_fraction 0.5",
        ),
    ];
    for (name, request, needle) in cases {
        let status = client.score(request).await.expect_err(name);
        assert_eq!(status.code(), Code::InvalidArgument, "{name}: {status:?}");
        assert!(
            status.message().contains(needle),
            "{name}: {:?} should contain {needle:?}",
            status.message()
        );
        // The server keeps serving: a good request right after succeeds.
        let ok = client
            .score(score_request(&obs, &good))
            .await
            .unwrap_or_else(|e| panic!("good request after {name}: {e:?}"));
        assert_eq!(ok.into_inner().scores.len(), 4);
    }
    let text = server.scrape();
    assert!(
        text.contains("lps_requests_total{method=\"Score\",status=\"InvalidArgument\"} 19"),
        "{text}"
    );
    // The same answers by error type: all the client's input, none the server's fault.
    assert!(
        text.contains("lps_errors_total{method=\"Score\",error_type=\"invalid_input\"} 19"),
        "{text}"
    );
    assert!(
        text.contains("lps_errors_total{method=\"Score\",error_type=\"server_fault\"} 0"),
        "{text}"
    );
}

#[tokio::test]
async fn an_oversized_message_is_resource_exhausted() {
    let server = Server::start(&["--max-message-bytes", "100000"]);
    server.wait_serving().await;
    let mut client = server.client().await;
    let (tensor, _) = plans(5, 2, 4);
    let status = client
        .score(score_request(&observation(5, 200), &tensor))
        .await
        .expect_err("oversized");
    assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
    assert!(
        status.message().contains("100000"),
        "the message names the bound: {status:?}"
    );
    client
        .score(score_request(&observation(5, 16), &tensor))
        .await
        .expect("a normal request still works");
}

#[tokio::test]
async fn health_goes_from_not_serving_to_serving() {
    // Many warm-up requests keep the model busy long enough to observe NOT_SERVING.
    let server = Server::start(&["--warmup-requests", "400"]);
    let mut health = tonic_health::pb::health_client::HealthClient::new(server.channel().await);
    let request = tonic_health::pb::HealthCheckRequest {
        service: "lps.v1.Steering".into(),
    };
    let first = health
        .check(request.clone())
        .await
        .expect("health answers at once")
        .into_inner()
        .status;
    assert_eq!(
        first,
        tonic_health::pb::health_check_response::ServingStatus::NotServing as i32,
        "log:\n{}",
        server.log()
    );
    let mut client = server.client().await;
    let early = client
        .get_model_info(proto::GetModelInfoRequest {})
        .await
        .expect_err("not ready yet");
    assert_eq!(early.code(), Code::Unavailable);
    server.wait_serving().await;
    let overall = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: String::new(),
        })
        .await
        .expect("overall")
        .into_inner()
        .status;
    assert_eq!(
        overall,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );
    client
        .get_model_info(proto::GetModelInfoRequest {})
        .await
        .expect("ready now");
}

#[tokio::test]
async fn sigterm_finishes_every_request_in_flight_and_exits_zero() {
    let mut server = Server::start(&["--max-batch-delay-ms", "0", "--max-batch-plans", "1024"]);
    server.wait_serving().await;
    let obs = observation(6, 16);
    let (tensor, _) = plans(6, 1024, 64);
    let mut tasks = Vec::new();
    for _ in 0..6 {
        let mut client = server.client().await;
        let request = score_request(&obs, &tensor);
        tasks.push(tokio::spawn(async move {
            let reply = client.score(request).await;
            (reply, std::time::Instant::now())
        }));
    }
    // Let the requests reach the queue, then ask the server to stop.
    tokio::time::sleep(Duration::from_millis(150)).await;
    server.terminate();
    let signalled = std::time::Instant::now();
    let mut after_signal = 0;
    for task in tasks {
        let (reply, finished) = task.await.expect("join");
        let reply = reply.expect("every accepted request completes");
        assert_eq!(reply.into_inner().scores.len(), 1024);
        after_signal += usize::from(finished > signalled);
    }
    // Each request takes tens of ms and they run one after another: several were still in
    // flight when SIGTERM arrived, or this test proves nothing.
    assert!(
        after_signal >= 2,
        "only {after_signal} requests finished after SIGTERM"
    );
    let status = server.wait_exit(Duration::from_secs(60));
    assert!(
        status.success(),
        "exit status {status:?}; log:\n{}",
        server.log()
    );
    let log = server.log();
    assert!(log.contains("SIGTERM") && log.contains("drained"), "{log}");
}

#[tokio::test]
async fn sigterm_while_the_model_loads_waits_for_it_and_exits_zero() {
    // Many warm-up requests keep the model thread busy well past the moment the listeners
    // are bound and the ready file appears, so the signal lands while it is still loading
    // (a process that exits under a running model thread aborts in libtorch's teardown).
    let mut server = Server::start(&["--warmup-requests", "300"]);
    server.terminate();
    let status = server.wait_exit(Duration::from_secs(60));
    let log = server.log();
    assert!(status.success(), "exit status {status:?}; log:\n{log}");
    assert!(
        log.contains("shutdown requested while loading the model")
            && log.contains("stopped before serving"),
        "{log}"
    );
}

#[tokio::test]
async fn reflection_lists_the_services_without_the_proto_file() {
    use tonic_reflection::pb::v1::{
        ServerReflectionRequest, server_reflection_client::ServerReflectionClient,
        server_reflection_request::MessageRequest, server_reflection_response::MessageResponse,
    };
    let server = Server::start(&[]);
    let mut client = ServerReflectionClient::new(server.channel().await);
    let request = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut stream = client
        .server_reflection_info(tokio_stream::iter(vec![request]))
        .await
        .expect("reflection")
        .into_inner();
    let reply = stream.message().await.expect("stream").expect("one reply");
    let Some(MessageResponse::ListServicesResponse(list)) = reply.message_response else {
        panic!("unexpected {reply:?}")
    };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    for name in ["lps.v1.Steering", "grpc.health.v1.Health"] {
        assert!(
            names.iter().any(|n| n == name),
            "{name} missing from {names:?}"
        );
    }
    // The descriptor of the Steering service is served too (what grpcurl uses to call it).
    let request = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::FileContainingSymbol(
            "lps.v1.Steering".into(),
        )),
    };
    let mut stream = client
        .server_reflection_info(tokio_stream::iter(vec![request]))
        .await
        .expect("reflection")
        .into_inner();
    let reply = stream.message().await.expect("stream").expect("one reply");
    assert!(
        matches!(reply.message_response, Some(MessageResponse::FileDescriptorResponse(ref f)) if !f.file_descriptor_proto.is_empty()),
        "{reply:?}"
    );
}

#[tokio::test]
async fn a_model_failure_is_internal_spares_its_batch_neighbours_and_the_server_keeps_serving() {
    // Finite but absurd actions (3e38) overflow inside the model: the scores come out NaN,
    // which the scorer refuses as a model failure.
    let server = Server::start(&["--max-batch-delay-ms", "100", "--max-batch-plans", "4096"]);
    server.wait_serving().await;
    let obs = observation(9, 16);
    let absurd = lps::wire::pack(&[3, 4, 7], &[3.0e38; 84]);
    let (good, _) = plans(9, 5, 4);
    // Both arrive within the 100 ms delay and share one batch.
    let mut bad_client = server.client().await;
    let mut good_client = server.client().await;
    let bad_request = score_request(&obs, &absurd);
    let good_request = score_request(&obs, &good);
    let (bad, fine) = tokio::join!(
        bad_client.score(bad_request),
        good_client.score(good_request)
    );
    let status = bad.expect_err("overflowing plans");
    assert_eq!(status.code(), Code::Internal, "{status:?}");
    assert!(status.message().contains("non-finite"), "{status:?}");
    let fine = fine
        .expect("the neighbour in the same batch is answered")
        .into_inner();
    assert_eq!(fine.scores.len(), 5);
    assert_eq!(
        fine.timing.as_ref().map(|t| t.batch_requests),
        Some(2),
        "they shared a batch"
    );
    assert!(fine.scores.iter().all(|s| s.is_finite()));
    let mut client = server.client().await;
    client
        .score(score_request(&obs, &good))
        .await
        .expect("still serving");
    let text = server.scrape();
    assert!(
        text.contains("lps_requests_total{method=\"Score\",status=\"Internal\"} 1"),
        "{text}"
    );
    assert!(
        text.contains("lps_errors_total{method=\"Score\",error_type=\"server_fault\"} 1"),
        "{text}"
    );
    assert!(
        text.contains("lps_errors_total{method=\"Score\",error_type=\"invalid_input\"} 0"),
        "{text}"
    );
}

/// The main job's demo loop on real observations: `lps client --observations` sends frames of
/// the shared robosuite Panda demos with the demonstrated chunk among perturbed copies and
/// reports where the server ranked it, `--record` keeps each request's plans and scores (what
/// bench/robosuite/demo_oracle.py replays in the simulator); a file that is not a dataset is
/// refused by name.
#[tokio::test]
async fn the_demo_loop_replays_a_robomimic_dataset_and_reports_the_demonstrated_rank() {
    let server = Server::start(&[]);
    server.wait_serving().await;
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/robosuite/lift_panda_5.hdf5");
    let record = server.dir.path().join("record.jsonl");
    let run = |path: &std::path::Path| {
        std::process::Command::new(env!("CARGO_BIN_EXE_lps"))
            .args([
                "client",
                "--addr",
                &server.grpc,
                "--plans",
                "16",
                "--requests",
                "7",
                "--print-steps",
                "--json",
                "--observations",
            ])
            .arg(path)
            .arg("--record")
            .arg(&record)
            .output()
            .expect("run lps client")
    };
    let out = run(&data);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "lps client failed: {}{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        stdout.matches("the demonstrated chunk (plan").count(),
        7,
        "{stdout}"
    );
    // Seven steps over five demos: demo_0 comes round again at a later time step.
    assert!(
        stdout.contains("demo_4 t=")
            && stdout.contains("demo_0 t=0")
            && stdout.contains("demo_1 t="),
        "{stdout}"
    );
    let json: serde_json::Value =
        serde_json::from_str(stdout.lines().last().expect("a JSON line")).expect("JSON");
    assert_eq!(json["replay"]["requests"], 7);
    let share = json["replay"]["mean_rank_share"].as_f64().expect("share");
    assert!((0.0..=1.0).contains(&share), "{share}");
    // Per request, in the demo loop's order, averaging to the summary.
    let per_request = json["replay"]["per_request"]
        .as_array()
        .expect("per_request");
    let steps: Vec<u64> = per_request
        .iter()
        .filter_map(|r| r["step"].as_u64())
        .collect();
    assert_eq!(steps, (0..7).collect::<Vec<u64>>(), "{per_request:?}");
    let mean = per_request
        .iter()
        .filter_map(|r| r["rank_share"].as_f64())
        .sum::<f64>()
        / 7.0;
    assert!((mean - share).abs() < 1e-9, "{mean} vs {share}");
    check_record(&record, &stdout, per_request);

    let not_a_dataset = server.dir.path().join("notes.hdf5");
    std::fs::write(&not_a_dataset, b"not hdf5").expect("write");
    let out = run(&not_a_dataset);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && stderr.contains("notes.hdf5")
            && stderr.contains("cannot open as HDF5"),
        "{stderr}"
    );
}

/// `lps client --record`'s file against what the same run printed: a line per request in the
/// loop's order, each the demo and step it printed, B plans of H steps of 7 actions with the
/// demonstrated one unlike every copy, and scores that put it where the summary said.
fn check_record(path: &std::path::Path, stdout: &str, per_request: &[serde_json::Value]) {
    let text = std::fs::read_to_string(path).expect("the record file");
    let records: Vec<serde_json::Value> = text
        .lines()
        .map(|line| serde_json::from_str(line).expect("a JSON record"))
        .collect();
    assert_eq!(records.len(), per_request.len(), "{text:.200}");
    for (record, summary) in records.iter().zip(per_request) {
        assert_eq!(record["step"], summary["step"]);
        let label = format!(
            "{} t={}:",
            record["demo"].as_str().expect("demo"),
            record["t"]
        );
        assert!(stdout.contains(&label), "{label} not in {stdout}");
        let shape: Vec<usize> = record["shape"]
            .as_array()
            .expect("shape")
            .iter()
            .filter_map(|d| d.as_u64().map(|d| d as usize))
            .collect();
        assert_eq!((shape[0], shape[2]), (16, 7), "{shape:?}");
        let values: Vec<f64> = record["plans"]
            .as_array()
            .expect("plans")
            .iter()
            .filter_map(|v| v.as_f64())
            .collect();
        let scores: Vec<f64> = record["scores"]
            .as_array()
            .expect("scores")
            .iter()
            .filter_map(|v| v.as_f64())
            .collect();
        assert_eq!(values.len(), shape.iter().product::<usize>());
        assert_eq!(scores.len(), 16);
        let d = record["demonstrated"].as_u64().expect("demonstrated") as usize;
        let plan = |j: usize| &values[j * shape[1] * 7..(j + 1) * shape[1] * 7];
        assert!((0..16).filter(|&j| j != d).all(|j| plan(j) != plan(d)));
        let better = scores.iter().filter(|s| **s > scores[d]).count() as f64;
        let tied = scores.iter().filter(|s| **s == scores[d]).count() as f64 - 1.0;
        let share = (better + tied / 2.0) / 15.0;
        let printed = summary["rank_share"].as_f64().expect("rank_share");
        assert!((share - printed).abs() < 1e-9, "{share} vs {printed}");
    }
}

/// Imagine: every imagined step of every plan as one PNG per camera at the model's size, the
/// exact scores beside them, different plans imagined differently; more than 16 plans refused
/// by rule; and `lps imagine` draws a real dataset state's filmstrip through it.
#[tokio::test]
async fn imagine_returns_a_picture_of_every_step_and_lps_imagine_draws_the_filmstrip() {
    let server = Server::start(&[]);
    server.wait_serving().await;
    let mut client = server.client().await;
    let obs = observation(4, 24);
    let (tensor, _) = plans(4, 3, 5);
    let exact = client
        .score(score_request(&obs, &tensor))
        .await
        .expect("score")
        .into_inner();
    let imagined = client
        .imagine(proto::ImagineRequest {
            observation: Some(obs.clone()),
            plans: Some(tensor.clone()),
        })
        .await
        .expect("imagine")
        .into_inner();
    assert_eq!(imagined.frames.len(), 3 * 5 * CAMERAS.len());
    let mut by_plan = vec![Vec::new(); 3];
    for (i, frame) in imagined.frames.iter().enumerate() {
        let (plan, rest) = (i / (5 * CAMERAS.len()), i % (5 * CAMERAS.len()));
        assert_eq!(
            (
                frame.plan as usize,
                frame.step as usize,
                frame.camera.as_str()
            ),
            (plan, rest / CAMERAS.len(), CAMERAS[rest % CAMERAS.len()])
        );
        let picture = image::load_from_memory(&frame.png)
            .expect("a PNG")
            .to_rgb8();
        assert_eq!(picture.dimensions(), (16, 16), "the model's image size");
        by_plan[plan].extend(picture.into_raw());
    }
    assert!(
        by_plan[0] != by_plan[1] && by_plan[1] != by_plan[2],
        "different plans, different imagination"
    );
    for (a, b) in imagined.scores.iter().zip(&exact.scores) {
        assert!((a - b).abs() <= 1e-4 * (1.0 + b.abs()), "{a} vs exact {b}");
    }
    assert_eq!(
        imagined.step_values.as_ref().map(|t| t.shape.clone()),
        Some(vec![3, 5])
    );
    let status = client
        .imagine(proto::ImagineRequest {
            observation: Some(obs.clone()),
            plans: Some(plans(5, 17, 2).0),
        })
        .await
        .expect_err("17 plans");
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(
        status.message().contains("at most 16 plans, got 17"),
        "{status:?}"
    );

    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/robosuite/lift_panda_5.hdf5");
    let film = server.dir.path().join("film.png");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_lps"))
        .args([
            "imagine",
            "--addr",
            &server.grpc,
            "--plans",
            "3",
            "--step",
            "2",
        ])
        .arg("--observations")
        .arg(&data)
        .arg("--out")
        .arg(&film)
        .output()
        .expect("run lps imagine");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(stdout.matches("(demonstrated)").count(), 1, "{stdout}");
    assert_eq!(stdout.matches("imagined vs real frames MSE").count(), 3);
    let picture = image::open(&film).expect("the filmstrip").to_rgb8();
    // Per camera a row of real frames and one per plan; 16 steps of 16 px zoomed 2x, 2 px gaps.
    assert_eq!(
        picture.dimensions(),
        ((6 + 2 + 16 * 34) as u32, (CAMERAS.len() * 4 * 34) as u32)
    );
}
