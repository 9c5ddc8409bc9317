//! Fault drills and hostile input against the real binary on loopback, each bounded in time:
//! a model call that fails, stalled / dripping / idle / surplus connections, size bombs. Each
//! drill prints what it measured (README "Security" has the table).

mod common;

use bytes::Bytes;
use common::Server;
use lps::wire::proto::{self, steering_client::SteeringClient};
use std::time::{Duration, Instant};
use tokio::io::AsyncReadExt;

fn request(seed: u64, plans: usize) -> proto::SteerRequest {
    let (tensor, _) = common::plans(seed, plans, 16);
    proto::SteerRequest {
        work_fraction: 0.0,
        compute_budget_ms: 0.0,
        observation: Some(common::observation(seed, 32)),
        plans: Some(tensor),
    }
}

fn metric(text: &str, name_and_labels: &str) -> f64 {
    text.lines()
        .filter(|l| l.starts_with(name_and_labels))
        .filter_map(|l| l.split_whitespace().last()?.parse::<f64>().ok())
        .sum()
}

fn percentile(values: &mut [f64], p: f64) -> f64 {
    values.sort_by(|a, b| a.total_cmp(b));
    values[((values.len() - 1) as f64 * p).round() as usize]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failing_model_call_fails_only_its_own_request_and_is_counted() {
    let server = Server::start(&["--allow-fault-injection", "--max-batch-delay-ms", "300"]);
    server.wait_serving().await;
    let mut calls = Vec::new();
    for i in 0..4u64 {
        let mut client = server.client().await;
        calls.push(tokio::spawn(async move {
            let mut call = tonic::Request::new(request(i + 1, 16));
            if i == 2 {
                call.metadata_mut()
                    .insert("lps-inject-fault", "model".parse().expect("header"));
            }
            client.steer(call).await.map(|r| r.into_inner())
        }));
    }
    let mut ok = Vec::new();
    let mut failed = Vec::new();
    for call in calls {
        match call.await.expect("join") {
            Ok(reply) => ok.push(reply),
            Err(status) => failed.push(status),
        }
    }
    assert_eq!(failed.len(), 1, "only the faulty request fails: {failed:?}");
    assert_eq!(failed[0].code(), tonic::Code::Internal);
    assert!(
        failed[0].message().contains("model failure"),
        "{}",
        failed[0].message()
    );
    assert_eq!(ok.len(), 3);
    let batched = ok
        .iter()
        .map(|r| r.timing.as_ref().map_or(0, |t| t.batch_requests))
        .max()
        .unwrap_or(0);
    let text = server.scrape();
    let (batch_failures, request_failures) = (
        metric(&text, "lps_model_failures_total{scope=\"batch\"}"),
        metric(&text, "lps_model_failures_total{scope=\"request\"}"),
    );
    eprintln!(
        "fault drill: 1 of 4 concurrent requests asked for a libtorch error: it got INTERNAL, the other 3 got scores; batch failures {batch_failures}, request failures {request_failures}"
    );
    assert_eq!(request_failures, 1.0);
    if batched > 1 {
        assert!(
            batch_failures >= 1.0,
            "the merged call failed and its requests were retried alone"
        );
    }
    // The server keeps serving, and without the flag the metadata does nothing.
    server
        .client()
        .await
        .steer(request(9, 16))
        .await
        .expect("still serving");
    let plain = Server::start(&[]);
    plain.wait_serving().await;
    let mut call = tonic::Request::new(request(1, 16));
    call.metadata_mut()
        .insert("lps-inject-fault", "model".parse().expect("header"));
    plain
        .client()
        .await
        .steer(call)
        .await
        .expect("fault injection is off unless allowed");
}

/// Sends the headers and the first bytes of a Steer message that claims 1 MB, then either
/// stalls or drips one byte every `drip`; returns (gRPC status of the answer, when it came).
async fn slow_upload(addr: String, drip: Option<Duration>) -> (Option<String>, Duration) {
    let tcp = tokio::net::TcpStream::connect(&addr)
        .await
        .expect("connect");
    let (client, connection) = h2::client::handshake(tcp).await.expect("h2 handshake");
    tokio::spawn(async move {
        let _ = connection.await;
    });
    let mut client = client.ready().await.expect("ready");
    let head = http::Request::builder()
        .method("POST")
        .uri(format!("http://{addr}/lps.v1.Steering/Steer"))
        .header("content-type", "application/grpc")
        .header("te", "trailers")
        .body(())
        .expect("request");
    let (response, mut body) = client.send_request(head, false).expect("send headers");
    let mut frame = vec![0u8];
    frame.extend(1_000_000u32.to_be_bytes());
    frame.extend([0u8; 100]);
    body.send_data(Bytes::from(frame), false)
        .expect("first bytes");
    let started = Instant::now();
    let dripping = async {
        if let Some(every) = drip {
            loop {
                tokio::time::sleep(every).await;
                if body.send_data(Bytes::from_static(&[0]), false).is_err() {
                    break;
                }
            }
        }
        std::future::pending::<()>().await
    };
    let answer = tokio::select! {
        answer = tokio::time::timeout(Duration::from_secs(15), response) => answer,
        _ = dripping => unreachable!(),
    };
    let status = match answer {
        Ok(Ok(response)) => response
            .headers()
            .get("grpc-status")
            .and_then(|v| v.to_str().ok())
            .map(str::to_string)
            .or(Some("(in trailers)".into())),
        Ok(Err(e)) => Some(format!("stream reset: {e}")),
        Err(_) => None,
    };
    (status, started.elapsed())
}

/// Opens a raw TCP connection and waits for the server to close it; returns how long that took.
async fn wait_closed(addr: String, limit: Duration) -> Option<Duration> {
    let mut tcp = tokio::net::TcpStream::connect(&addr).await.ok()?;
    let started = Instant::now();
    let mut buf = [0u8; 64];
    loop {
        match tokio::time::timeout(limit.saturating_sub(started.elapsed()), tcp.read(&mut buf))
            .await
        {
            Ok(Ok(0)) | Ok(Err(_)) => return Some(started.elapsed()),
            Ok(Ok(_)) => continue,
            Err(_) => return None,
        }
    }
}

async fn steady_latencies(
    client: &mut SteeringClient<tonic::transport::Channel>,
    n: usize,
) -> Vec<f64> {
    let mut latencies = Vec::new();
    for i in 0..n {
        let started = Instant::now();
        let mut call = tonic::Request::new(request(100 + i as u64, 64));
        call.set_timeout(Duration::from_secs(5));
        client
            .steer(call)
            .await
            .expect("a well-behaved client is served during the drill");
        latencies.push(started.elapsed().as_secs_f64() * 1e3);
    }
    latencies
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stalled_dripping_idle_and_surplus_connections_do_not_starve_others() {
    let server = Server::start(&[
        "--max-connections",
        "40",
        "--idle-timeout-s",
        "2",
        "--request-timeout-s",
        "1",
    ]);
    server.wait_serving().await;
    let addr = server.grpc.trim_start_matches("http://").to_string();
    let mut client = server.client().await;
    let mut before = steady_latencies(&mut client, 30).await;

    // 30 silent TCP connections, 4 stalled uploads, 4 dripping ones; a normal client meanwhile.
    let idle: Vec<_> = (0..30)
        .map(|_| tokio::spawn(wait_closed(addr.clone(), Duration::from_secs(10))))
        .collect();
    let stalled: Vec<_> = (0..4)
        .map(|_| tokio::spawn(slow_upload(addr.clone(), None)))
        .collect();
    let drips: Vec<_> = (0..4)
        .map(|_| tokio::spawn(slow_upload(addr.clone(), Some(Duration::from_millis(100)))))
        .collect();
    tokio::time::sleep(Duration::from_millis(200)).await;
    let mut during = steady_latencies(&mut client, 30).await;

    // Beyond --max-connections new sockets are closed at once.
    let surplus: Vec<_> = (0..20)
        .map(|_| tokio::spawn(wait_closed(addr.clone(), Duration::from_secs(10))))
        .collect();
    let mut surplus_closed = Vec::new();
    for s in surplus {
        surplus_closed.push(s.await.expect("join"));
    }
    let mut during_surplus = steady_latencies(&mut client, 10).await;

    let mut idle_closed = Vec::new();
    for s in idle {
        idle_closed.push(
            s.await
                .expect("join")
                .expect("a silent connection is closed within 10 s"),
        );
    }
    let mut upload_ends = Vec::new();
    for s in stalled.into_iter().chain(drips) {
        let (status, after) = s.await.expect("join");
        assert!(
            status.is_some(),
            "a slow upload must be answered or reset, not left hanging"
        );
        assert!(
            after < Duration::from_secs(5),
            "a slow upload is cut within the request timeout plus slack, took {after:?}"
        );
        upload_ends.push((status.unwrap_or_default(), after));
    }
    let quickly_refused = surplus_closed
        .iter()
        .filter(|c| c.is_some_and(|d| d < Duration::from_secs(1)))
        .count();
    let slowest_idle = idle_closed.iter().max().copied().unwrap_or_default();
    let text = server.scrape();
    eprintln!(
        "connection drill: p50/max Steer B=64 latency {:.1}/{:.1} ms before, {:.1}/{:.1} ms during, {:.1}/{:.1} ms with surplus sockets; \
         30 silent sockets closed after {:.2}-{:.2} s (idle timeout 2 s); slow uploads ended {:?}; \
         {quickly_refused} of 20 surplus sockets closed within 1 s; closed by reason: idle {}, max_connections {}",
        percentile(&mut before, 0.5),
        percentile(&mut before, 1.0),
        percentile(&mut during, 0.5),
        percentile(&mut during, 1.0),
        percentile(&mut during_surplus, 0.5),
        percentile(&mut during_surplus, 1.0),
        idle_closed
            .iter()
            .min()
            .copied()
            .unwrap_or_default()
            .as_secs_f64(),
        slowest_idle.as_secs_f64(),
        upload_ends,
        metric(&text, "lps_connections_closed_total{reason=\"idle\"}"),
        metric(
            &text,
            "lps_connections_closed_total{reason=\"max_connections\"}"
        ),
    );
    assert!(
        slowest_idle >= Duration::from_millis(1500),
        "silent sockets are kept for the idle timeout, not dropped at once"
    );
    assert!(
        quickly_refused >= 15,
        "with 30 silent + 8 slow + 1 client in 40 slots, at most one of 20 surplus sockets fits"
    );
    assert!(metric(&text, "lps_connections_closed_total{reason=\"idle\"}") >= 30.0);
    assert!(
        metric(
            &text,
            "lps_connections_closed_total{reason=\"max_connections\"}"
        ) >= 15.0
    );
    server
        .client()
        .await
        .steer(request(7, 16))
        .await
        .expect("still serving after the drill");
}

/// A PNG whose header declares `width x height` but carries almost no data.
fn png_declaring(width: u32, height: u32) -> Vec<u8> {
    fn crc32(bytes: &[u8]) -> u32 {
        let mut crc = 0xffff_ffffu32;
        for &b in bytes {
            crc ^= u32::from(b);
            for _ in 0..8 {
                crc = if crc & 1 == 1 {
                    (crc >> 1) ^ 0xedb8_8320
                } else {
                    crc >> 1
                };
            }
        }
        !crc
    }
    let chunk = |kind: &[u8], data: &[u8]| {
        let mut out = (data.len() as u32).to_be_bytes().to_vec();
        let mut body = kind.to_vec();
        body.extend(data);
        out.extend(&body);
        out.extend(crc32(&body).to_be_bytes());
        out
    };
    let mut ihdr = width.to_be_bytes().to_vec();
    ihdr.extend(height.to_be_bytes());
    ihdr.extend([8, 2, 0, 0, 0]);
    let mut png = vec![0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
    png.extend(chunk(b"IHDR", &ihdr));
    png.extend(chunk(
        b"IDAT",
        &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
    ));
    png.extend(chunk(b"IEND", &[]));
    png
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn size_bombs_are_refused_before_allocating_and_the_server_keeps_serving() {
    let server = Server::start(&["--max-message-bytes", "2000000"]);
    server.wait_serving().await;
    let mut client = server.client().await;
    let with_images = |images: Vec<proto::CameraImage>| {
        let (plans, _) = common::plans(1, 4, 16);
        proto::SteerRequest {
            work_fraction: 0.0,
            compute_budget_ms: 0.0,
            observation: Some(proto::Observation {
                images,
                history: Vec::new(),
                proprio: Vec::new(),
            }),
            plans: Some(plans),
        }
    };
    let encoded = |camera: &str, bytes: Vec<u8>| proto::CameraImage {
        camera: camera.into(),
        image: Some(proto::camera_image::Image::Encoded(bytes)),
    };
    let raw = |camera: &str, h: u32, w: u32, n: usize| proto::CameraImage {
        camera: camera.into(),
        image: Some(proto::camera_image::Image::Raw(proto::RawImage {
            height: h,
            width: w,
            pixels: vec![0; n],
        })),
    };
    let good = common::observation(1, 32).images;

    let bombs: Vec<(&str, proto::SteerRequest, tonic::Code, &str)> = vec![
        (
            "a 100 KB-pixel-side PNG in 60 bytes",
            with_images(vec![
                encoded(common::CAMERAS[0], png_declaring(100_000, 100_000)),
                good[1].clone(),
            ]),
            tonic::Code::InvalidArgument,
            "declares 100000x100000",
        ),
        (
            "a PNG just over the side limit",
            with_images(vec![
                encoded(common::CAMERAS[0], png_declaring(4097, 16)),
                good[1].clone(),
            ]),
            tonic::Code::InvalidArgument,
            "declares 4097x16",
        ),
        (
            "a raw image declaring 1e6 x 1e6",
            with_images(vec![
                raw(common::CAMERAS[0], 1_000_000, 1_000_000, 12),
                good[1].clone(),
            ]),
            tonic::Code::InvalidArgument,
            "outside 1..=4096",
        ),
        (
            "raw bytes shorter than declared",
            with_images(vec![raw(common::CAMERAS[0], 32, 32, 100), good[1].clone()]),
            tonic::Code::InvalidArgument,
            "needs 3072 bytes",
        ),
        (
            "plans declaring 2^40 steps",
            proto::SteerRequest {
                work_fraction: 0.0,
                compute_budget_ms: 0.0,
                observation: Some(common::observation(1, 32)),
                plans: Some(proto::Tensor {
                    shape: vec![1, 1 << 40, 7],
                    dtype: proto::DType::DtypeFloat32 as i32,
                    data: vec![0; 28],
                }),
            },
            tonic::Code::InvalidArgument,
            "plans",
        ),
        (
            "plans declaring 2^62 x 2^62 x 7",
            proto::SteerRequest {
                work_fraction: 0.0,
                compute_budget_ms: 0.0,
                observation: Some(common::observation(1, 32)),
                plans: Some(proto::Tensor {
                    shape: vec![1 << 62, 1 << 62, 7],
                    dtype: proto::DType::DtypeFloat32 as i32,
                    data: vec![0; 28],
                }),
            },
            tonic::Code::InvalidArgument,
            "exceeds the maximum",
        ),
        (
            "a 3 MB message over a 2 MB limit",
            with_images(vec![
                raw(common::CAMERAS[0], 1000, 1000, 3_000_000),
                good[1].clone(),
            ]),
            tonic::Code::ResourceExhausted,
            "",
        ),
    ];
    for (what, bomb, code, needle) in bombs {
        let started = Instant::now();
        let status = client.steer(bomb).await.expect_err(what);
        eprintln!(
            "size bomb: {what}: {:?} in {:.1} ms: {}",
            status.code(),
            started.elapsed().as_secs_f64() * 1e3,
            status.message()
        );
        assert_eq!(status.code(), code, "{what}: {status:?}");
        assert!(
            status.message().contains(needle),
            "{what}: {}",
            status.message()
        );
    }
    client.steer(request(3, 16)).await.expect("still serving");
}

/// A real PNG of `side x side` noise-free pixels: a few KB that decode to `side^2 x 3` bytes.
fn blank_png(side: u32) -> Vec<u8> {
    let mut png = Vec::new();
    image::RgbImage::new(side, side)
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .expect("png");
    png
}

fn png_request(side: u32, plans: usize) -> proto::SteerRequest {
    let (tensor, _) = common::plans(1, plans, 16);
    proto::SteerRequest {
        work_fraction: 0.0,
        compute_budget_ms: 0.0,
        observation: Some(proto::Observation {
            images: common::CAMERAS
                .iter()
                .map(|camera| proto::CameraImage {
                    camera: camera.to_string(),
                    image: Some(proto::camera_image::Image::Encoded(blank_png(side))),
                })
                .collect(),
            history: Vec::new(),
            proprio: Vec::new(),
        }),
        plans: Some(tensor),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn memory_is_bounded_by_bytes_declared_before_decoding() {
    // A request of 2 cameras x side^2 RGB PNG pixels is charged 2 x side^2 x 6 bytes (the
    // decoder's buffer and the kept RGB copy): 1536 px -> 27 MiB, one fits in 40 MiB.
    let server = Server::start(&[
        "--memory-budget-mb",
        "40",
        "--max-request-pixels",
        "9000000",
    ]);
    server.wait_serving().await;
    let mut client = server.client().await;
    let info = client
        .get_model_info(proto::GetModelInfoRequest {})
        .await
        .expect("info")
        .into_inner();
    assert_eq!(info.memory_budget_bytes, 40 << 20);
    assert_eq!(info.max_request_pixels, 9_000_000);

    // More pixels than a request may carry: the client's fault, named, before decoding.
    let status = client
        .steer(png_request(2200, 4))
        .await
        .expect_err("2 x 2200^2 pixels > 9e6");
    assert_eq!(status.code(), tonic::Code::InvalidArgument, "{status:?}");
    assert!(
        status.message().contains("9680000 pixels"),
        "{}",
        status.message()
    );
    assert_eq!(
        status
            .metadata()
            .get("lps-rule")
            .and_then(|v| v.to_str().ok()),
        Some("too_many_pixels")
    );

    // Within the pixel bound but larger than the whole budget (2 x 2048^2 x 6 = 48 MiB): it
    // can never fit, and says so.
    let status = client
        .steer(png_request(2048, 4))
        .await
        .expect_err("48 MiB > 40 MiB");
    assert_eq!(status.code(), tonic::Code::ResourceExhausted, "{status:?}");
    assert!(
        status
            .message()
            .contains("too large for the server's memory budget"),
        "{}",
        status.message()
    );

    // Many large requests at once: each is admitted or refused at once by its declared bytes,
    // none fails otherwise, and every charge is back when they are done.
    let mut calls = Vec::new();
    for _ in 0..8 {
        let mut client = server.client().await;
        calls.push(tokio::spawn(async move {
            client.steer(png_request(1536, 4)).await
        }));
    }
    let (mut served, mut refused) = (0, 0);
    for call in calls {
        match call.await.expect("join") {
            Ok(_) => served += 1,
            Err(status) => {
                assert_eq!(status.code(), tonic::Code::ResourceExhausted, "{status:?}");
                assert!(
                    status.message().contains("memory budget exhausted")
                        && status.message().contains("retry later"),
                    "{}",
                    status.message()
                );
                refused += 1;
            }
        }
    }
    eprintln!(
        "memory budget: 8 concurrent 2 x 1536^2 PNG requests: {served} served, {refused} refused"
    );
    assert!(served >= 1, "the budget admits what fits");
    let text = server.scrape();
    assert_eq!(
        metric(&text, "lps_memory_charged_bytes"),
        0.0,
        "every charge given back"
    );
    // The refusals counted, plus the request larger than the budget.
    assert_eq!(
        metric(&text, "lps_requests_dropped_total{reason=\"memory\"}"),
        (refused + 1) as f64
    );
    assert_eq!(
        metric(&text, "lps_memory_budget_bytes"),
        (40u64 << 20) as f64
    );
    client.steer(request(3, 16)).await.expect("still serving");
}
