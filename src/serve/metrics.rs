//! Prometheus metrics: descriptions, buckets, the recorder, and the `/metrics` HTTP endpoint on
//! its own listener. The names live in `metric_names` (re-exported here).

use metrics::{Unit, describe_counter, describe_gauge, describe_histogram};
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};

pub use super::metric_names::*;

const SECONDS_BUCKETS: [f64; 16] = [
    0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.25, 0.5, 1.0, 2.5, 5.0,
];
const PLANS_BUCKETS: [f64; 12] = [
    1.0, 4.0, 16.0, 32.0, 64.0, 128.0, 256.0, 400.0, 512.0, 1024.0, 2048.0, 4096.0,
];
const REQUESTS_BUCKETS: [f64; 9] = [1.0, 2.0, 3.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0];
const FRACTION_BUCKETS: [f64; 10] = [0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0];

/// Installs the global Prometheus recorder and describes every metric. Call once per process.
pub fn install() -> crate::Result<PrometheusHandle> {
    let fault =
        |e: &dyn std::fmt::Display| crate::Error::internal("metrics recorder", e.to_string());
    let handle = PrometheusBuilder::new()
        .set_buckets_for_metric(Matcher::Suffix("_seconds".into()), &SECONDS_BUCKETS)
        .and_then(|b| b.set_buckets_for_metric(Matcher::Full(BATCH_PLANS.into()), &PLANS_BUCKETS))
        .and_then(|b| {
            b.set_buckets_for_metric(Matcher::Full(BATCH_REQUESTS.into()), &REQUESTS_BUCKETS)
        })
        .and_then(|b| b.set_buckets_for_metric(Matcher::Full(CONFIDENCE.into()), &FRACTION_BUCKETS))
        .map_err(|e| fault(&e))?
        .install_recorder()
        .map_err(|e| fault(&e))?;
    describe_counter!(
        REQUESTS,
        "gRPC requests answered, by method and status code"
    );
    describe_histogram!(
        REQUEST_DURATION,
        Unit::Seconds,
        "Server time per request, by method"
    );
    describe_histogram!(INFERENCE_DURATION, Unit::Seconds, "Model time per batch");
    describe_histogram!(
        QUEUE_DURATION,
        Unit::Seconds,
        "Time from admission to the start of the request's batch"
    );
    describe_histogram!(BATCH_PLANS, Unit::Count, "Plans per model call");
    describe_histogram!(BATCH_REQUESTS, Unit::Count, "Requests per model call");
    describe_gauge!(QUEUE_DEPTH, Unit::Count, "Requests waiting for the model");
    describe_gauge!(
        MEMORY_CHARGED,
        Unit::Bytes,
        "Bytes of decoded images, messages and plans charged to requests now"
    );
    describe_gauge!(
        MEMORY_BUDGET,
        Unit::Bytes,
        "The memory budget requests are charged against"
    );
    describe_counter!(DROPPED, "Requests dropped before computing, by reason");
    describe_counter!(PLANS_SCORED, "Plans scored");
    describe_counter!(
        MODEL_FAILURES,
        "Failed model calls, by scope (batch: retried alone; request: answered INTERNAL)"
    );
    describe_counter!(
        UNAUTHENTICATED,
        "RPCs refused for a missing or wrong bearer token"
    );
    describe_gauge!(OPEN_CONNECTIONS, Unit::Count, "Client connections open now");
    describe_counter!(
        CONNECTIONS_CLOSED,
        "Client connections closed by the server's bounds, by reason"
    );
    describe_gauge!(MODEL_INFO, "The loaded model (value 1; labels describe it)");
    describe_histogram!(
        CONFIDENCE,
        "Relative margin of the best plan's score over the median (0: no preference, 1: alone), by method"
    );
    describe_counter!(
        ERRORS,
        "Requests answered with an error, by method and error_type (whose fault, or which limit)"
    );
    describe_counter!(
        INVALID,
        "Requests answered INVALID_ARGUMENT, by method and the rule they broke"
    );
    describe_counter!(DECISIONS_LOGGED, "Decisions written to the decision log");
    describe_counter!(
        DECISIONS_DROPPED,
        "Decisions not logged, by reason (queue_full, write)"
    );
    describe_counter!(OUTCOMES_REPORTED, "Outcomes accepted by ReportOutcome");
    describe_counter!(
        FALLBACKS,
        "Answers with relative margin below --fallback-below, by method"
    );
    export_at_zero();
    Ok(handle)
}

/// The RPC methods, as the `method` label names them.
pub const METHODS: [&str; 5] = ["Score", "Steer", "Imagine", "GetModelInfo", "ReportOutcome"];

/// Registers every lps_* series with its known label values at zero, so a live server's
/// `/metrics` has them from the start: dashboards and alert rules then read 0, not "no data",
/// before the first request, drop or failure. (Histograms have no zero to register in the
/// exporter; they appear with their first observation. `lps_requests_total` starts with the
/// `Ok` status of each method; other statuses appear when they first happen.)
fn export_at_zero() {
    for method in METHODS {
        metrics::counter!(REQUESTS, "method" => method, "status" => "Ok").absolute(0);
        for error_type in ERROR_TYPES {
            metrics::counter!(ERRORS, "method" => method, "error_type" => error_type).absolute(0);
        }
    }
    for reason in ["deadline", "cancelled", "memory"] {
        metrics::counter!(DROPPED, "reason" => reason).absolute(0);
    }
    for scope in ["batch", "request"] {
        metrics::counter!(MODEL_FAILURES, "scope" => scope).absolute(0);
    }
    for reason in ["max_connections", "idle"] {
        metrics::counter!(CONNECTIONS_CLOSED, "reason" => reason).absolute(0);
    }
    metrics::counter!(PLANS_SCORED).absolute(0);
    metrics::counter!(DECISIONS_LOGGED).absolute(0);
    metrics::counter!(OUTCOMES_REPORTED).absolute(0);
    for reason in ["queue_full", "write"] {
        metrics::counter!(DECISIONS_DROPPED, "reason" => reason).absolute(0);
    }
    for method in ["Score", "Steer"] {
        metrics::counter!(FALLBACKS, "method" => method).absolute(0);
        for rule in crate::api::rules::Rule::ALL {
            metrics::counter!(INVALID, "method" => method, "rule" => rule.name()).absolute(0);
        }
    }
    metrics::counter!(UNAUTHENTICATED).absolute(0);
    metrics::gauge!(QUEUE_DEPTH).set(0.0);
    metrics::gauge!(OPEN_CONNECTIONS).set(0.0);
    metrics::gauge!(MEMORY_CHARGED).set(0.0);
}

/// Serves `GET /metrics` on `listener` until `shutdown` resolves; with `tokens`, only to
/// requests that carry `authorization: Bearer <token>` (401 otherwise).
pub async fn serve(
    listener: tokio::net::TcpListener,
    handle: PrometheusHandle,
    tokens: Option<super::security::Tokens>,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    use axum::response::IntoResponse;
    let render = move |headers: axum::http::HeaderMap| {
        let allowed = tokens.as_ref().map_or(Ok(()), |t| {
            t.check_header(headers.get("authorization").map(|v| v.as_bytes()))
        });
        std::future::ready(match allowed {
            Ok(()) => handle.render().into_response(),
            Err(reason) => (axum::http::StatusCode::UNAUTHORIZED, reason).into_response(),
        })
    };
    let app = axum::Router::new().route("/metrics", axum::routing::get(render));
    axum::serve(listener, app)
        .with_graceful_shutdown(shutdown)
        .await
}
