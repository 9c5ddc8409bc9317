//! The gRPC inference service (`lps serve`): tonic + health + reflection + Prometheus, with the
//! model on its own thread behind [`engine::Engine`]. This module never touches tch.
//!
//! Life cycle: bind, report the bound addresses, serve health (NOT_SERVING) at once, load the
//! model and run a warm-up request, flip to SERVING; on shutdown flip to NOT_SERVING, stop
//! accepting, finish every request in flight, then let the model thread drain and exit.

pub mod answer;
pub mod batch;
pub mod budget;
pub mod call;
pub mod connections;
pub mod decision_log;
pub mod decoders;
pub mod engine;
pub mod health;
pub mod imagined_png;
pub mod metric_names;
pub mod metrics;
mod model_info;
pub mod security;
pub mod service;
pub mod validate;

pub use crate::wire::proto;

use engine::{Engine, EngineOptions};
use model_info::model_info;
use proto::steering_server::SteeringServer;
use service::{Ready, SteeringService};
use std::future::Future;
use std::path::PathBuf;
use tokio::net::TcpListener;
use tokio_stream::StreamExt;
use tokio_stream::wrappers::TcpListenerStream;
use tonic::codegen::http;

/// The sockets `lps serve` answers on, bound by the caller (port 0 works).
#[derive(Debug)]
pub struct Listeners {
    /// The gRPC API (TLS and tokens when configured).
    pub grpc: TcpListener,
    /// `GET /metrics`.
    pub metrics: TcpListener,
    /// Optional plaintext `grpc.health.v1` only, with no token (for probes).
    pub health: Option<TcpListener>,
}

/// Everything `lps serve` needs.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// Model, device, batching.
    pub engine: EngineOptions,
    /// Most plans one request may carry.
    pub max_plans_per_request: usize,
    /// Largest request message accepted, bytes (larger: RESOURCE_EXHAUSTED).
    pub max_message_bytes: usize,
    /// Most pixels over all of one request's images (more: INVALID_ARGUMENT).
    pub max_request_pixels: u64,
    /// Bytes all requests together may hold decoded (see [`budget`]).
    pub memory_budget_bytes: u64,
    /// Where to write `{"grpc": ADDR, "metrics": ADDR}` once bound (for tests and scripts).
    pub ready_file: Option<PathBuf>,
    /// TLS for the gRPC listener (plaintext when `None`).
    pub tls: Option<security::TlsFiles>,
    /// Accepted bearer tokens (none: no authentication).
    pub tokens: security::Tokens,
    /// Require a bearer token on `/metrics` too.
    pub metrics_require_token: bool,
    /// Tokens for `/metrics` only (a scraper's, not the robots'); implies requiring one. `None`:
    /// `/metrics` takes the robots' tokens when `metrics_require_token`.
    pub metrics_tokens: Option<security::Tokens>,
    /// Connection bounds.
    pub connections: connections::ConnectionLimits,
    /// Longest any one RPC may take, body upload included (a stalled upload ends CANCELLED).
    pub request_timeout: std::time::Duration,
    /// Honour `lps-inject-fault` request metadata (fault drills only; never in production).
    pub allow_fault_injection: bool,
    /// After a shutdown signal: how long to keep serving while health reports NOT_SERVING, so
    /// load balancers stop routing here before the listener closes.
    pub drain_delay: std::time::Duration,
    /// Then: how long requests in flight may take to finish before the remaining connections
    /// are closed.
    pub drain_timeout: std::time::Duration,
    /// Answers whose relative margin is below this carry `fallback` (0: never; see
    /// `api::confidence`).
    pub fallback_below: f32,
    /// Answers carry `fallback` when every plan's similarity to the data is below this.
    pub fallback_similarity_below: Option<f32>,
    /// The decision log, when on (`decision_log`).
    pub decision_log: Option<decision_log::LogOptions>,
}

/// Server-side HTTP/2 keep-alive: healthy idle clients answer these pings, so they stay well
/// inside the idle timeout; dead peers are detected.
pub const KEEPALIVE_INTERVAL: std::time::Duration = std::time::Duration::from_secs(20);
/// How long a keep-alive ping may go unanswered.
pub const KEEPALIVE_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);
/// Concurrent RPCs on one connection.
pub const MAX_STREAMS_PER_CONNECTION: u32 = 64;

/// tonic answers an oversized message with OUT_OF_RANGE; gRPC's convention (and our clients'
/// retry logic) is RESOURCE_EXHAUSTED, so the status is rewritten on the way out.
fn oversized_is_resource_exhausted<B>(mut response: http::Response<B>) -> http::Response<B> {
    let headers = response.headers_mut();
    let out_of_range = headers
        .get("grpc-status")
        .is_some_and(|v| v.as_bytes() == b"11");
    let too_large = headers
        .get("grpc-message")
        .and_then(|m| m.to_str().ok())
        .is_some_and(|m| m.replace("%20", " ").contains("message length too large"));
    if out_of_range && too_large {
        headers.insert("grpc-status", http::HeaderValue::from_static("8"));
    }
    response
}

/// Serves on the already-bound listeners until `shutdown` resolves, then drains. `/metrics`
/// renders `recorder` (from [`metrics::install`], once per process: the caller owns it). The
/// model is whatever `load` builds on the model thread from `options.engine.load` (`lps
/// serve`: the tch `steer::Scorer`).
pub async fn run<B, L>(
    options: ServeOptions,
    load: L,
    recorder: metrics_exporter_prometheus::PrometheusHandle,
    listeners: Listeners,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> crate::Result<()>
where
    B: crate::api::Backend + 'static,
    L: FnOnce(&crate::api::LoadOptions) -> crate::Result<B> + Send + 'static,
{
    use crate::Error;
    // What fails inside the server's own machinery (a socket's address, a task) is a fault.
    fn fault(part: &'static str, e: impl std::fmt::Display) -> Error {
        Error::internal(part, e.to_string())
    }
    let Listeners {
        grpc,
        metrics: metrics_listener,
        health: health_listener,
    } = listeners;
    let handle = recorder;
    let grpc_addr = grpc.local_addr().map_err(|e| fault("listener", e))?;
    let metrics_addr = metrics_listener
        .local_addr()
        .map_err(|e| fault("listener", e))?;
    let health_addr = health_listener
        .as_ref()
        .map(TcpListener::local_addr)
        .transpose()
        .map_err(|e| fault("listener", e))?;
    tracing::info!(%grpc_addr, %metrics_addr, health_addr = ?health_addr, tls = options.tls.is_some(), mutual_tls = options.tls.as_ref().is_some_and(|t| t.client_ca.is_some()), tokens = options.tokens.enabled(), "lps listening");
    if let Some(path) = &options.ready_file {
        let mut ready = serde_json::json!({ "grpc": grpc_addr.to_string(), "metrics": metrics_addr.to_string() });
        if let Some(addr) = health_addr {
            ready["health"] = serde_json::json!(addr.to_string());
        }
        let text = ready.to_string();
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, text)
            .and_then(|_| std::fs::rename(&tmp, path))
            .map_err(|e| Error::io(path, e))?;
    }

    // Opened first, so an unwritable folder fails the start, not the first request.
    let decisions = options
        .decision_log
        .clone()
        .map(decision_log::DecisionLog::open)
        .transpose()?
        .map(std::sync::Arc::new);
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let stopped = |mut rx: tokio::sync::watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|stop| *stop).await;
    };
    let metrics_tokens = match &options.metrics_tokens {
        Some(tokens) => Some(tokens.clone()),
        None => options
            .metrics_require_token
            .then(|| options.tokens.clone()),
    };
    if options.metrics_tokens.is_none()
        && options.metrics_require_token
        && !options.tokens.enabled()
    {
        return Err(Error::usage(
            "--metrics-require-token",
            "needs tokens (--token-file or LPS_TOKENS)",
        ));
    }
    let tls = options
        .tls
        .as_ref()
        .map(security::TlsFiles::server_config)
        .transpose()?;
    let metrics_task = tokio::spawn(metrics::serve(
        metrics_listener,
        handle,
        metrics_tokens,
        stopped(stop_rx.clone()),
    ));

    let (health, health_service) = health::health_service(stop_rx.clone());
    // The plaintext health-only port: probes and load balancers that cannot present the
    // robots' TLS client certificate or token still see SERVING / NOT_SERVING.
    let health_task = health_listener.map(|listener| {
        let service = health::health_server(&health, stop_rx.clone());
        tokio::spawn(
            tonic::transport::Server::builder()
                .add_service(service)
                .serve_with_incoming_shutdown(
                    TcpListenerStream::new(listener),
                    stopped(stop_rx.clone()),
                ),
        )
    });
    health
        .set_not_serving::<SteeringServer<SteeringService>>()
        .await;
    health
        .set_service_status("", tonic_health::ServingStatus::NotServing)
        .await;
    // Reflection in both versions: v1, and v1alpha for the clients that speak only it
    // (Python's grpcio-reflection, older grpcurl and IDE plugins).
    let reflection_config = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection = reflection_config()
        .build_v1()
        .map_err(|e| fault("reflection", e))?;
    let reflection_v1alpha = reflection_config()
        .build_v1alpha()
        .map_err(|e| fault("reflection", e))?;
    let service = SteeringService::default();
    let steering = SteeringServer::new(service.clone())
        .max_decoding_message_size(options.max_message_bytes)
        .max_encoding_message_size(options.max_message_bytes.max(64 << 20));
    // Every RPC but health needs a token (when tokens are configured), reflection included.
    let auth = security::RequireToken(options.tokens.clone());
    let steering = tonic::service::interceptor::InterceptedService::new(steering, auth.clone());
    let reflection = tonic::service::interceptor::InterceptedService::new(reflection, auth.clone());
    let reflection_v1alpha =
        tonic::service::interceptor::InterceptedService::new(reflection_v1alpha, auth);
    // Plans of a few hundred KB per request: large HTTP/2 windows avoid flow-control round
    // trips, and no Nagle delay on the accepted sockets (tonic cannot set it on an incoming
    // stream we bind ourselves). Each socket is admitted under the connection bounds.
    let admission = connections::Admission::new(options.connections);
    let incoming = TcpListenerStream::new(grpc).filter_map(move |stream| match stream {
        Ok(s) => {
            if let Err(e) = s.set_nodelay(true) {
                return Some(Err(e));
            }
            admission.admit(s).map(Ok)
        }
        Err(e) => Some(Err(e)),
    });
    let mut builder = tonic::transport::Server::builder();
    if let Some(tls) = tls {
        builder = builder.tls_config(tls).map_err(|e| {
            Error::usage(
                "TLS configuration (--tls-cert/--tls-key/--tls-client-ca)",
                e.to_string(),
            )
        })?;
    }
    let server = builder
        .initial_stream_window_size(Some(4 << 20))
        .initial_connection_window_size(Some(8 << 20))
        .http2_keepalive_interval(Some(KEEPALIVE_INTERVAL))
        .http2_keepalive_timeout(Some(KEEPALIVE_TIMEOUT))
        .max_concurrent_streams(Some(MAX_STREAMS_PER_CONNECTION))
        .timeout(options.request_timeout)
        .layer(tower::util::MapRequestLayer::new(call::stamp_arrival))
        .layer(tower::util::MapResponseLayer::new(
            oversized_is_resource_exhausted,
        ))
        .add_service(health_service)
        .add_service(reflection)
        .add_service(reflection_v1alpha)
        .add_service(steering)
        .serve_with_incoming_shutdown(incoming, stopped(stop_rx.clone()));
    let server_task = tokio::spawn(server);

    // The shutdown signal is watched from the start, so a signal during loading is honoured:
    // the listeners close at once, and the process exits once the model thread has finished
    // loading and ended (leaving it running while the process exits tears libtorch down under
    // it, which aborts).
    tokio::pin!(shutdown);
    let start = Engine::start_with(
        {
            let load_options = options.engine.load.clone();
            move || load(&load_options)
        },
        options.engine.policy,
        options.engine.max_queued_requests,
        options.engine.warmup_requests,
    );
    tokio::pin!(start);
    let (started, stopping) = tokio::select! {
        started = &mut start => (started, false),
        _ = &mut shutdown => {
            tracing::info!("shutdown requested while loading the model: stopping once it has loaded");
            let _ = stop_tx.send(true);
            (start.await, true)
        }
    };
    let (engine, model_thread) = match started {
        Ok(started) if !stopping => started,
        other => {
            let _ = stop_tx.send(true);
            let _ = server_task.await;
            let _ = metrics_task.await;
            return match other {
                Err(e) => Err(e),
                Ok((engine, model_thread)) => {
                    drop(engine);
                    tokio::task::spawn_blocking(move || model_thread.join())
                        .await
                        .map_err(|e| fault("model thread", e))?;
                    tracing::info!("stopped before serving; bye");
                    Ok(())
                }
            };
        }
    };
    let summary = engine.summary().clone();
    ::metrics::gauge!(
        metrics::MODEL_INFO,
        "preset" => summary.config.preset.name(),
        "version" => summary.config.format_version.to_string(),
        "trained" => summary.config.is_trained().to_string(),
        "precision" => summary.precision.name(),
        "device" => summary.device.clone()
    )
    .set(1.0);
    if !summary.config.is_trained() {
        tracing::warn!("the bundle is UNTRAINED (random weights): its scores are meaningless");
    }
    let info = model_info(&engine, &options);
    service.set_ready(Ready {
        info,
        limits: validate::Limits {
            max_plans_per_request: options.max_plans_per_request,
            allow_fault_injection: options.allow_fault_injection,
            max_request_pixels: options.max_request_pixels,
        },
        budget: {
            let budget = budget::MemoryBudget::new(options.memory_budget_bytes);
            budget.export();
            budget
        },
        engine,
        fallback: answer::FallbackRule {
            margin_below: options.fallback_below,
            similarity_below: options.fallback_similarity_below,
        },
        decisions: decisions.clone(),
        config: std::sync::Arc::new(summary.config.clone()),
        // Half the cores for large decodes, so the model keeps at least one.
        large_decoders: decoders::LargeDecoders::start(
            (std::thread::available_parallelism().map_or(2, |n| n.get()) / 2).max(1),
        )
        .map_err(|e| fault("image decoders", e))?,
    });
    health
        .set_serving::<SteeringServer<SteeringService>>()
        .await;
    health
        .set_service_status("", tonic_health::ServingStatus::Serving)
        .await;
    tracing::info!(preset = summary.config.preset.name(), parameters = summary.parameters, device = %summary.device, "model ready; SERVING");

    shutdown.await;
    // Drain as load balancers see it: NOT_SERVING first while still serving (so health checks
    // take the replica out of rotation), then stop accepting, then finish what is in flight.
    tracing::info!(
        drain_delay_s = options.drain_delay.as_secs_f64(),
        "shutdown requested: NOT_SERVING, still serving for the drain delay"
    );
    health
        .set_not_serving::<SteeringServer<SteeringService>>()
        .await;
    health
        .set_service_status("", tonic_health::ServingStatus::NotServing)
        .await;
    tokio::time::sleep(options.drain_delay).await;
    tracing::info!(
        drain_timeout_s = options.drain_timeout.as_secs_f64(),
        "not accepting connections; finishing requests in flight"
    );
    let _ = stop_tx.send(true);
    let mut server_task = server_task;
    match tokio::time::timeout(options.drain_timeout, &mut server_task).await {
        Ok(finished) => finished
            .map_err(|e| fault("gRPC server", e))?
            .map_err(|e| fault("gRPC server", e))?,
        Err(_) => {
            tracing::warn!("drain timeout: closing the connections still open");
            server_task.abort();
        }
    }
    metrics_task
        .await
        .map_err(|e| fault("metrics server", e))?
        .map_err(|e| fault("metrics server", e))?;
    if let Some(task) = health_task {
        task.await
            .map_err(|e| fault("health server", e))?
            .map_err(|e| fault("health server", e))?;
    }
    // The last engine handle goes with the service: the batcher drains, the model thread ends.
    drop(service);
    tokio::task::spawn_blocking(move || model_thread.join())
        .await
        .map_err(|e| fault("model thread", e))?;
    if let Some(log) = decisions {
        tokio::task::spawn_blocking(move || log.close())
            .await
            .map_err(|e| fault("decision log", e))?;
    }
    tracing::info!("drained; bye");
    Ok(())
}
