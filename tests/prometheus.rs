//! A real Prometheus (Debian's package, installed by scripts/setup.sh) scrapes a real lps on
//! loopback while the test drives traffic; every PromQL expression of the Grafana dashboard
//! must return data through Prometheus's HTTP API, and promtool must accept the rules.

mod common;

use common::{Server, observation, plans};
use lps::wire::proto;
use std::io::{Read, Write};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("free port")
}

fn http_get(addr: &str, path: &str) -> Option<String> {
    let mut stream = std::net::TcpStream::connect(addr).ok()?;
    write!(
        stream,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut text = String::new();
    stream.read_to_string(&mut text).ok()?;
    text.split_once("\r\n\r\n")
        .map(|(_, body)| body.to_string())
}

fn urlencode(text: &str) -> String {
    text.bytes()
        .map(|b| {
            if b.is_ascii_alphanumeric() || b"-_.~".contains(&b) {
                (b as char).to_string()
            } else {
                format!("%{b:02X}")
            }
        })
        .collect()
}

/// The body may be chunked; the JSON object is between the first '{' and the last '}'.
fn json_of(body: &str) -> Option<serde_json::Value> {
    let (start, end) = (body.find('{')?, body.rfind('}')?);
    serde_json::from_str(&body[start..=end]).ok()
}

/// Runs `promtool ARGS... FILE` on a file under deploy/prometheus and fails with its output.
fn promtool(args: &[&str], file: &str) {
    let path = format!("{}/deploy/prometheus/{file}", env!("CARGO_MANIFEST_DIR"));
    let out = Command::new("promtool")
        .args(args)
        .arg(&path)
        .output()
        .expect("promtool (scripts/setup.sh installs prometheus)");
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn promtool_accepts_the_rules() {
    promtool(&["check", "rules"], "rules.yml");
}

/// Unit tests of the alerts (`deploy/prometheus/rules_test.yml`): each fires on the traffic it is
/// for, after its `for`, and stays quiet on healthy traffic and on an idle server at zero.
#[test]
fn the_alerts_fire_on_their_traffic_and_not_on_a_quiet_server() {
    promtool(&["test", "rules"], "rules_test.yml");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_dashboard_query_returns_data_from_a_real_prometheus() {
    let server = Server::start(&[
        "--max-batch-plans",
        "4096",
        "--max-plans-per-request",
        "4096",
    ]);
    server.wait_serving().await;
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    let config = dir.path().join("prometheus.yml");
    let rules = concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/prometheus/rules.yml");
    std::fs::write(&config, format!("global:\n  scrape_interval: 1s\n  evaluation_interval: 1s\nrule_files: [\"{rules}\"]\nscrape_configs:\n  - job_name: lps\n    static_configs:\n      - targets: [\"{}\"]\n", server.metrics)).expect("config");
    let check = Command::new("promtool")
        .args(["check", "config"])
        .arg(&config)
        .output()
        .expect("promtool");
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stdout)
    );
    let mut prometheus = Command::new("prometheus")
        .arg(format!("--config.file={}", config.display()))
        .arg(format!(
            "--storage.tsdb.path={}",
            dir.path().join("data").display()
        ))
        .arg(format!("--web.listen-address=127.0.0.1:{port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start prometheus");
    let prom = format!("127.0.0.1:{port}");

    // Traffic for ~8 s: steady Steer and Score calls, some invalid, and some requests that
    // time out or are abandoned behind a long blocker (so the drop counters exist).
    let started = Instant::now();
    let mut client = server.client().await;
    let obs = observation(1, 16);
    let mut round = 0u64;
    while started.elapsed() < Duration::from_secs(8) {
        let (tensor, _) = plans(round, 32, 16);
        client
            .steer(proto::SteerRequest {
                work_fraction: 0.0,
                compute_budget_ms: 0.0,
                observation: Some(obs.clone()),
                plans: Some(tensor.clone()),
            })
            .await
            .expect("steer");
        client
            .score(proto::ScoreRequest {
                work_fraction: 0.0,
                compute_budget_ms: 0.0,
                observation: Some(obs.clone()),
                plans: Some(tensor),
                return_step_values: false,
            })
            .await
            .expect("score");
        if round.is_multiple_of(10) {
            let bad = lps::wire::pack(&[1, 2, 3], &[0.0; 6]);
            let _ = client
                .steer(proto::SteerRequest {
                    work_fraction: 0.0,
                    compute_budget_ms: 0.0,
                    observation: Some(obs.clone()),
                    plans: Some(bad),
                })
                .await;
            let mut blocker_client = server.client().await;
            let (big, _) = plans(round + 1, 4096, 64);
            let blocker = tokio::spawn({
                let obs = obs.clone();
                async move {
                    blocker_client
                        .steer(proto::SteerRequest {
                            work_fraction: 0.0,
                            compute_budget_ms: 0.0,
                            observation: Some(obs),
                            plans: Some(big),
                        })
                        .await
                }
            });
            // The 7 MB blocker takes a while to arrive; then it runs for a few hundred ms.
            tokio::time::sleep(Duration::from_millis(150)).await;
            let mut late = server.client().await;
            let mut request = tonic::Request::new(proto::SteerRequest {
                work_fraction: 0.0,
                compute_budget_ms: 0.0,
                observation: Some(obs.clone()),
                plans: Some(plans(round + 2, 4, 16).0),
            });
            request
                .metadata_mut()
                .insert("grpc-timeout", "20m".parse().expect("header"));
            let _ = late.steer(request).await;
            blocker.await.expect("join").expect("the blocker is served");
        }
        round += 1;
    }
    // Let Prometheus scrape the last samples.
    tokio::time::sleep(Duration::from_secs(3)).await;

    let dashboard: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/deploy/grafana/dashboards/lps.json"
        ))
        .expect("dashboard"),
    )
    .expect("json");
    let exprs: Vec<String> = dashboard["panels"]
        .as_array()
        .expect("panels")
        .iter()
        .flat_map(|p| p["targets"].as_array().cloned().unwrap_or_default())
        .filter_map(|t| t["expr"].as_str().map(str::to_string))
        .collect();
    assert!(exprs.len() >= 10);
    let mut empty = Vec::new();
    for expr in &exprs {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let body = http_get(&prom, &format!("/api/v1/query?query={}", urlencode(expr)))
                .unwrap_or_default();
            let reply = json_of(&body);
            let ok = reply.as_ref().is_some_and(|r| {
                r["status"] == "success"
                    && r["data"]["result"]
                        .as_array()
                        .is_some_and(|a| !a.is_empty())
            });
            if ok {
                break;
            }
            if Instant::now() > deadline {
                empty.push(format!("{expr} -> {body}"));
                break;
            }
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
    }
    let rules_loaded = http_get(&prom, "/api/v1/rules")
        .and_then(|b| json_of(&b))
        .map(|r| r["data"]["groups"].as_array().map(|g| g.len()).unwrap_or(0))
        .unwrap_or(0);
    for line in server
        .scrape()
        .lines()
        .filter(|l| l.contains("dropped") || l.starts_with("lps_requests_total"))
    {
        eprintln!("lps: {line}");
    }
    let _ = prometheus.kill();
    let _ = prometheus.wait();
    assert!(
        empty.is_empty(),
        "dashboard queries without data:\n{}",
        empty.join("\n")
    );
    assert_eq!(rules_loaded, 2, "both rule groups load in Prometheus");
}
