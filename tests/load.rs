//! Batching and load through the real server on loopback (bounded in count and time).

mod common;

use common::{Server, observation, plans};
use lps::wire::proto;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};
use tonic::Code;

/// Load tests measure the server under a load they make themselves; run them one at a time
/// so they do not load each other's servers too (the VM has 2 cores).
static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

fn steer(obs: &proto::Observation, tensor: &proto::Tensor) -> proto::SteerRequest {
    proto::SteerRequest {
        work_fraction: 0.0,
        compute_budget_ms: 0.0,
        observation: Some(obs.clone()),
        plans: Some(tensor.clone()),
    }
}

fn assert_close(a: &[f32], b: &[f32], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= 1e-5 + 1e-4 * y.abs(),
            "{what}: score {i}: {x} vs {y}"
        );
    }
}

fn metric(text: &str, prefix: &str) -> f64 {
    text.lines()
        .find(|l| l.starts_with(prefix))
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0)
}

fn rss_kib(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).expect("proc status");
    status
        .lines()
        .find(|l| l.starts_with("VmRSS:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
        .expect("VmRSS")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_clients_are_batched_and_get_the_scores_they_get_alone() {
    let _serial = SERIAL.lock().await;
    // A generous delay makes the concurrent requests meet in one batch.
    let server = Server::start(&["--max-batch-plans", "4096", "--max-batch-delay-ms", "50"]);
    server.wait_serving().await;
    let requests: Vec<proto::SteerRequest> = (0..8)
        .map(|i| {
            steer(
                &observation(100 + i, 16),
                &plans(100 + i, 8 + i as usize, 12).0,
            )
        })
        .collect();
    let mut alone = Vec::new();
    let mut client = server.client().await;
    for request in &requests {
        let reply = client
            .steer(request.clone())
            .await
            .expect("alone")
            .into_inner();
        assert_eq!(reply.timing.as_ref().map(|t| t.batch_requests), Some(1));
        alone.push(reply);
    }
    let mut tasks = Vec::new();
    for request in requests.clone() {
        let mut client = server.client().await;
        tasks.push(tokio::spawn(async move { client.steer(request).await }));
    }
    let mut largest_batch = 0;
    for (task, single) in tasks.into_iter().zip(&alone) {
        let reply = task.await.expect("join").expect("batched").into_inner();
        let timing = reply.timing.expect("timing");
        largest_batch = largest_batch.max(timing.batch_requests);
        assert!(timing.batch_plans as usize >= reply.scores.len());
        assert_close(&reply.scores, &single.scores, "batched vs alone");
        assert_eq!(reply.best_index, single.best_index);
    }
    assert!(
        largest_batch >= 4,
        "8 concurrent requests with a 50 ms delay should share batches; largest had {largest_batch}"
    );
    let text = server.scrape();
    assert!(metric(&text, "lps_batch_requests_count") >= 9.0, "{text}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sixteen_clients_times_fifty_requests_none_lost_all_correct() {
    let _serial = SERIAL.lock().await;
    let server = Server::start(&["--max-batch-plans", "1024"]);
    server.wait_serving().await;
    let mut expected = Vec::new();
    let mut probe = server.client().await;
    let requests: Vec<proto::SteerRequest> = (0..16)
        .map(|i| steer(&observation(200 + i, 16), &plans(200 + i, 16, 16).0))
        .collect();
    for request in &requests {
        expected.push(
            probe
                .steer(request.clone())
                .await
                .expect("reference")
                .into_inner(),
        );
    }
    let started = Instant::now();
    let mut tasks = Vec::new();
    for (request, reference) in requests.into_iter().zip(expected) {
        let mut client = server.client().await;
        tasks.push(tokio::spawn(async move {
            for _ in 0..50 {
                let reply = client
                    .steer(request.clone())
                    .await
                    .expect("no request lost")
                    .into_inner();
                assert_close(&reply.scores, &reference.scores, "under load");
                assert_eq!(reply.best_index, reference.best_index);
            }
        }));
    }
    for task in tasks {
        task.await.expect("client task");
    }
    assert!(started.elapsed() < Duration::from_secs(120));
    let text = server.scrape();
    assert_eq!(
        metric(&text, "lps_requests_total{method=\"Steer\",status=\"Ok\"}"),
        16.0 + 800.0,
        "{text}"
    );
    assert!(metric(&text, "lps_batch_requests_sum") > 0.0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn overload_is_answered_fast_memory_stays_bounded_and_service_recovers() {
    let _serial = SERIAL.lock().await;
    let server = Server::start(&["--max-queued-requests", "4", "--max-batch-plans", "512"]);
    server.wait_serving().await;
    let pid = server.child.id();
    let baseline = rss_kib(pid);
    let (big, _) = plans(300, 256, 16);
    let obs = observation(300, 16);
    let mut tasks = Vec::new();
    for _ in 0..32 {
        let mut client = server.client().await;
        let request = steer(&obs, &big);
        tasks.push(tokio::spawn(async move {
            let mut codes: BTreeMap<String, usize> = BTreeMap::new();
            let mut fast_refusals = 0;
            for _ in 0..10 {
                let t = Instant::now();
                match client.steer(request.clone()).await {
                    Ok(reply) => {
                        assert_eq!(reply.into_inner().scores.len(), 256);
                        *codes.entry("Ok".into()).or_default() += 1;
                    }
                    Err(status) => {
                        assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
                        fast_refusals += usize::from(t.elapsed() < Duration::from_millis(200));
                        *codes.entry("ResourceExhausted".into()).or_default() += 1;
                    }
                }
            }
            (codes, fast_refusals)
        }));
    }
    let mut totals: BTreeMap<String, usize> = BTreeMap::new();
    let mut fast = 0;
    let mut peak = baseline;
    for task in tasks {
        let (codes, quick) = task.await.expect("client");
        fast += quick;
        for (code, n) in codes {
            *totals.entry(code).or_default() += n;
        }
        peak = peak.max(rss_kib(pid));
    }
    assert_eq!(
        totals.values().sum::<usize>(),
        320,
        "every request is answered: {totals:?}"
    );
    assert!(
        totals.get("Ok").copied().unwrap_or(0) >= 4
            && totals.get("ResourceExhausted").copied().unwrap_or(0) >= 100,
        "{totals:?}"
    );
    assert!(
        fast * 10 >= totals["ResourceExhausted"] * 9,
        "refusals must be immediate: {fast} of {}",
        totals["ResourceExhausted"]
    );
    // Bound: 4 admitted requests of ~115 KB plus working memory; far under 256 MiB of growth.
    let growth_mib = (peak.saturating_sub(baseline)) as f64 / 1024.0;
    assert!(
        growth_mib < 256.0,
        "RSS grew by {growth_mib:.0} MiB under overload"
    );
    let mut client = server.client().await;
    client
        .steer(steer(&obs, &plans(301, 8, 16).0))
        .await
        .expect("serves normally afterwards");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn expired_and_cancelled_requests_are_dropped_uncomputed() {
    let _serial = SERIAL.lock().await;
    // The `small` preset: one 1024 x 32 call keeps its model busy for a few hundred ms while
    // the request itself is under 1 MB (quick to send, so it surely runs first).
    let server = Server::start_preset("small", &["--max-batch-plans", "1024"]);
    server.wait_serving().await;
    let before = metric(&server.scrape(), "lps_plans_scored_total ");
    let (busy, _) = plans(400, 1024, 32);
    let obs = observation(400, 64);
    let mut blockers = Vec::new();
    for _ in 0..1 {
        let mut client = server.client().await;
        let request = steer(&obs, &busy);
        blockers.push(tokio::spawn(async move { client.steer(request).await }));
    }
    tokio::time::sleep(Duration::from_millis(60)).await;
    let (small, _) = plans(401, 7, 16);
    // Five requests with a 60 ms deadline, five whose client goes away (no deadline) while
    // queued. (A deadline shorter than the time to decode the request is answered by tonic
    // itself, as CANCELLED.)
    let mut expiring = Vec::new();
    let mut leaving = Vec::new();
    for i in 0..10 {
        let mut client = server.client().await;
        let mut request = tonic::Request::new(steer(&obs, &small));
        if i < 5 {
            request
                .metadata_mut()
                .insert("grpc-timeout", "60m".parse().expect("header"));
            expiring.push(tokio::spawn(async move {
                client
                    .steer(request)
                    .await
                    .map(|_| ())
                    .map_err(|s| s.code())
            }));
        } else {
            leaving.push(tokio::spawn(async move {
                client.steer(request).await.map(|_| ())
            }));
        }
    }
    // Wait until all ten are queued behind the blockers (on a loaded machine sending them
    // takes a while), then let five clients go away.
    let waiting = Instant::now();
    while metric(&server.scrape(), "lps_queue_depth ") < 10.0 {
        assert!(
            waiting.elapsed() < Duration::from_secs(10),
            "the requests never queued"
        );
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    for task in &leaving {
        task.abort();
    }
    for task in expiring {
        let code = task
            .await
            .expect("join")
            .expect_err("must not be answered with scores");
        // The server answers DEADLINE_EXCEEDED just before the deadline; tonic's *client*
        // enforces the same deadline itself and calls its own expiry CANCELLED, and under load
        // either may reach the caller first. What the server answered is in its metrics.
        assert!(
            matches!(code, Code::DeadlineExceeded | Code::Cancelled),
            "{code:?}"
        );
    }
    for task in blockers {
        task.await.expect("join").expect("blockers complete");
    }
    // Give the batcher a moment to see the abandoned requests and count them.
    let mut client = server.client().await;
    client
        .steer(steer(&obs, &plans(402, 1, 16).0))
        .await
        .expect("after");
    let text = server.scrape();
    // The server answers DEADLINE_EXCEEDED 2 ms before the deadline, but a client cancels at
    // its deadline too: on a loaded machine the cancel can reach the server first, and then no
    // status is recorded for that request. Dropping it uncomputed is what must always hold.
    assert!(
        metric(
            &text,
            "lps_requests_total{method=\"Steer\",status=\"DeadlineExceeded\"}"
        ) <= 5.0,
        "{text}"
    );
    assert_eq!(
        metric(&text, "lps_requests_dropped_total{reason=\"deadline\"}"),
        5.0,
        "{text}"
    );
    assert_eq!(
        metric(&text, "lps_requests_dropped_total{reason=\"cancelled\"}"),
        5.0,
        "{text}"
    );
    let scored = metric(&text, "lps_plans_scored_total ") - before;
    assert_eq!(
        scored,
        1024.0 + 1.0,
        "only the blocker and the last request were computed"
    );
}
