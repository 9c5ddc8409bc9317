//! `lps serve`: flags, logging, signals and the runtime of the gRPC steering service.

use super::seconds;
use anyhow::Context;
use anyhow::Result;
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines.
    Text,
    /// One JSON object per line.
    Json,
}

#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// The model bundle directory (config.json + model.safetensors).
    #[arg(long, env = "LPS_MODEL")]
    pub model: PathBuf,
    /// gRPC listen address; port 0 picks a free port (see --ready-file).
    #[arg(long, env = "LPS_ADDR", default_value = "127.0.0.1:50051")]
    pub addr: String,
    /// Prometheus listen address; `/metrics` is served there.
    #[arg(long, env = "LPS_METRICS_ADDR", default_value = "127.0.0.1:9464")]
    pub metrics_addr: String,
    /// Where the model runs: cpu, cuda (fails without a GPU) or auto.
    #[arg(long, env = "LPS_DEVICE", value_enum, default_value = "cpu")]
    pub device: lps::steer::DeviceChoice,
    /// Number format: f32, bf16 (faster on CPUs with AVX512-BF16/AMX and on GPUs), or auto
    /// (bf16 where the device has native bf16, else f32; the reason is logged). Default f32:
    /// bf16 reorders close plan scores (BENCHMARKS.md, "bf16 accuracy").
    #[arg(
        long = "dtype",
        visible_alias = "precision",
        env = "LPS_DTYPE",
        value_enum,
        default_value = "f32"
    )]
    pub dtype: lps::steer::dtype::DtypeChoice,
    /// Compute threads of the model. On the CPU (the fused rollout) the plans of a batch are
    /// split over this many rollout threads, each running its GEMMs on one libtorch thread, so
    /// no OpenMP team spins between them; set it to the cores given to lps. On a GPU: libtorch
    /// intra-op threads. 0 = every core.
    #[arg(long, env = "LPS_THREADS", default_value_t = 1)]
    pub threads: i32,
    /// How imagination reads the world model's stochastic state: `mode` (the most likely
    /// class; the fused CPU rollout) or `probs` (the class probabilities, which keep
    /// differences smaller than a class flip; the op-by-op rollout, slower). GetModelInfo
    /// reports it. Default: as the bundle's value head was trained to imagine (`lps
    /// train-value --imagine`, recorded in its config), the mode when unrecorded.
    #[arg(long, value_enum)]
    pub imagine: Option<lps::api::Imagination>,
    /// Threads of the async runtime that runs gRPC and the batcher.
    #[arg(long, env = "LPS_IO_THREADS", default_value_t = 1)]
    pub io_threads: usize,
    /// Most plans one request may carry (more: INVALID_ARGUMENT).
    #[arg(long, env = "LPS_MAX_PLANS_PER_REQUEST", default_value_t = 1024)]
    pub max_plans_per_request: usize,
    /// Largest request message in bytes (more: RESOURCE_EXHAUSTED).
    #[arg(long, env = "LPS_MAX_MESSAGE_BYTES", default_value_t = 32 << 20)]
    pub max_message_bytes: usize,
    /// Most pixels over all images of one request, current frame and history, as their
    /// headers declare them (more: INVALID_ARGUMENT, rule too_many_pixels). Default: two
    /// cameras of 4096 x 4096.
    #[arg(long, env = "LPS_MAX_REQUEST_PIXELS", default_value_t = lps::serve::validate::DEFAULT_MAX_REQUEST_PIXELS)]
    pub max_request_pixels: u64,
    /// Memory, in MiB, that all requests together may hold: decoded images, their message
    /// bytes and plans, charged from the declared sizes before decoding (a request that does
    /// not fit: RESOURCE_EXHAUSTED at once). 0: an eighth of the machine's memory (or of the
    /// container's cgroup limit when lower), at most 1024.
    #[arg(long, env = "LPS_MEMORY_BUDGET_MB", default_value_t = 0)]
    pub memory_budget_mb: u64,
    /// Total plans in one model call, all requests together; a larger request runs alone.
    #[arg(long, env = "LPS_MAX_BATCH_PLANS", default_value_t = 1024)]
    pub max_batch_plans: usize,
    /// How long, in milliseconds, the oldest queued request may wait for company before its
    /// batch starts (0 = as soon as the model is free).
    #[arg(long, env = "LPS_MAX_BATCH_DELAY_MS", default_value_t = 0.0)]
    pub max_batch_delay_ms: f64,
    /// Requests queued or running at once; more are refused at once with RESOURCE_EXHAUSTED.
    #[arg(long, env = "LPS_MAX_QUEUED_REQUESTS", default_value_t = 256)]
    pub max_queued_requests: usize,
    /// Synthetic requests the model runs before health reports SERVING.
    #[arg(long, env = "LPS_WARMUP_REQUESTS", default_value_t = 1)]
    pub warmup_requests: usize,
    /// Write {"grpc": ADDR, "metrics": ADDR} here once the listeners are bound.
    #[arg(long, env = "LPS_READY_FILE")]
    pub ready_file: Option<PathBuf>,
    /// Log format.
    #[arg(long, env = "LPS_LOG_FORMAT", value_enum, default_value = "text")]
    pub log_format: LogFormat,
    /// PEM certificate chain: serve gRPC over TLS (with --tls-key).
    #[arg(long, env = "LPS_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, env = "LPS_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// PEM CA: require client certificates signed by it (mutual TLS).
    #[arg(long, env = "LPS_TLS_CLIENT_CA", requires = "tls_cert")]
    pub tls_client_ca: Option<PathBuf>,
    /// File of accepted bearer tokens, one per line (also: comma-separated in LPS_TOKENS).
    /// With any token, every RPC except health needs `authorization: Bearer <token>`.
    #[arg(long, env = "LPS_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    /// Require a bearer token on /metrics as well (by default it is open but bound to loopback).
    #[arg(long, env = "LPS_METRICS_REQUIRE_TOKEN")]
    pub metrics_require_token: bool,
    /// File of tokens for /metrics only (a Prometheus scraper's, not the robots'); implies
    /// requiring a token there. Robots' tokens then do not open /metrics.
    #[arg(long, env = "LPS_METRICS_TOKEN_FILE")]
    pub metrics_token_file: Option<PathBuf>,
    /// Also serve grpc.health.v1 alone, plaintext and without tokens, here (e.g. 0.0.0.0:50052):
    /// for probes and load balancers when the main port has TLS or tokens.
    #[arg(long, env = "LPS_HEALTH_ADDR")]
    pub health_addr: Option<String>,
    /// Most client connections open at once; more are closed at accept.
    #[arg(long, env = "LPS_MAX_CONNECTIONS", default_value_t = 256)]
    pub max_connections: usize,
    /// Close a connection that sends no byte for this many seconds (keep-alive pings every
    /// 20 s keep healthy idle clients talking).
    #[arg(long, env = "LPS_IDLE_TIMEOUT_S", default_value_t = 60.0)]
    pub idle_timeout_s: f64,
    /// Longest one RPC may take, its upload included; a stalled upload ends CANCELLED.
    #[arg(long, env = "LPS_REQUEST_TIMEOUT_S", default_value_t = 30.0)]
    pub request_timeout_s: f64,
    /// Fault drills only: honour `lps-inject-fault` request metadata (the request's model call
    /// fails with a libtorch error). Never enable in production.
    #[arg(long, hide = true)]
    pub allow_fault_injection: bool,
    /// After SIGTERM/SIGINT, keep serving this long with health NOT_SERVING before closing the
    /// listener, so load balancers and Kubernetes endpoints stop routing here first (0: close at
    /// once; the k8s manifests use 5).
    #[arg(long, env = "LPS_DRAIN_DELAY_S", default_value_t = 0.0)]
    pub drain_delay_s: f64,
    /// Then the longest requests in flight may take to finish; connections still open after it
    /// (a stuck client, an endless stream) are closed.
    #[arg(long, env = "LPS_DRAIN_TIMEOUT_S", default_value_t = 30.0)]
    pub drain_timeout_s: f64,
    /// Mark answers `fallback` when the best plan's relative margin over the median (0..1) is
    /// below this: the model cannot tell the plans apart, and a client may execute the base
    /// policy's first sample instead. 0 (default): never.
    #[arg(long, env = "LPS_FALLBACK_BELOW", default_value_t = 0.0)]
    pub fallback_below: f32,
    /// Log every answered Score and Steer (frame, candidates, scores, choice, confidence) and
    /// every ReportOutcome into this folder, as data `lps train-value --decisions` reads back.
    /// Off by default.
    #[arg(long, env = "LPS_DECISION_LOG")]
    pub decision_log: Option<std::path::PathBuf>,
    /// Decisions per decision-log segment file (a segment also closes after a minute, and at
    /// shutdown).
    #[arg(long, default_value_t = 256)]
    pub decision_log_segment: usize,
    /// Most glibc heaps (arenas) the server's threads share (0: glibc's own cap, 8 per core).
    /// Each heap keeps its own peak of freed memory for reuse, so fewer heaps bound the
    /// resident size under long mixed loads (`lps::heap`).
    #[arg(long, env = "LPS_MALLOC_ARENAS", default_value_t = 2)]
    pub malloc_arenas: i32,
    /// With a bundle data bank (`lps data-bank`): add `W * (similarity - 1) / 2` to each
    /// plan's score, so plans whose imagined end state lies far from the data rank lower (the
    /// shift penalty of Alg. 1 at inference). 0 (default): scores are the values.
    #[arg(long, env = "LPS_SIMILARITY_WEIGHT", default_value_t = 0.0)]
    pub similarity_weight: f32,
    /// With a data bank that keeps action chunks: subtract `W * distance` from each plan's
    /// score, `distance` its mean squared difference per normalized action value from the
    /// nearest chunk the data recorded (the action prior). Default: the bundle's recorded
    /// `action_prior_weight`, else 0 (off).
    #[arg(long, env = "LPS_ACTION_PRIOR_WEIGHT")]
    pub action_prior_weight: Option<f32>,
    /// Subtract `W * distance` from each plan's score, `distance` its mean squared difference
    /// per normalized action value from the mean of the plans in the same request (the
    /// consensus prior: plans the policy rarely proposes rank lower; no data bank needed).
    /// Default: the bundle's recorded `consensus_weight`, else 0 (off).
    #[arg(long, env = "LPS_CONSENSUS_WEIGHT")]
    pub consensus_weight: Option<f32>,
    /// Answer with the most typical of the K best-scoring plans (the one nearest their mean,
    /// in normalized actions) instead of the best-scoring one: the elite pick, against the
    /// argmax's winner's curse. Scores are unchanged. Default: the bundle's recorded `elite`,
    /// else 1 (the best-scoring plan).
    #[arg(long, env = "LPS_ELITE")]
    pub elite: Option<usize>,
    /// With a data bank: mark answers `fallback` when every plan's similarity to the data is
    /// below this (every plan is off-distribution). Default: never.
    #[arg(long, env = "LPS_FALLBACK_SIMILARITY_BELOW")]
    pub fallback_similarity_below: Option<f32>,
}

pub fn init_logging(format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().init(),
    }
}

/// A future that resolves on SIGTERM or SIGINT. Both handlers are installed here, when it is
/// made (inside the runtime, before any listener is bound), not when it is first polled: a
/// signal that arrives as soon as the ready file appears must find them installed, or the
/// default action kills the process mid-start.
pub fn termination() -> Result<impl std::future::Future<Output = ()> + Send + 'static> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate()).context("watching SIGTERM")?;
    let mut interrupt = signal(SignalKind::interrupt()).context("watching SIGINT")?;
    Ok(async move {
        tokio::select! {
            _ = term.recv() => tracing::info!("SIGTERM"),
            _ = interrupt.recv() => tracing::info!("SIGINT"),
        }
    })
}

pub fn serve(args: ServeArgs) -> Result<()> {
    init_logging(args.log_format);
    // Before any thread allocates: freed blocks stay in the process for the next request.
    if lps::heap::keep_freed_memory(args.malloc_arenas) {
        tracing::info!(
            arenas = args.malloc_arenas,
            "allocator: freed memory kept for reuse (glibc mmap and trim thresholds raised; no fresh page faults per request)"
        );
    } else {
        tracing::info!("allocator: thresholds left as they are (not glibc, or glibc refused them)");
    }
    if !(args.max_batch_delay_ms.is_finite() && args.max_batch_delay_ms >= 0.0) {
        anyhow::bail!(
            "--max-batch-delay-ms must be a finite number >= 0, got {}",
            args.max_batch_delay_ms
        );
    }
    let options = lps::serve::ServeOptions {
        engine: lps::serve::engine::EngineOptions {
            load: lps::api::LoadOptions {
                model_dir: args.model,
                device: args.device,
                dtype: args.dtype,
                threads: args.threads,
                imagination: args.imagine,
                similarity_weight: if args.similarity_weight.is_finite()
                    && args.similarity_weight >= 0.0
                {
                    args.similarity_weight
                } else {
                    anyhow::bail!(
                        "--similarity-weight must be a finite number >= 0, got {}",
                        args.similarity_weight
                    )
                },
                action_prior_weight: args.action_prior_weight,
                consensus_weight: args.consensus_weight,
                elite: args.elite,
            },
            policy: lps::serve::batch::BatchPolicy {
                max_batch_plans: args.max_batch_plans.max(1),
                max_delay: std::time::Duration::from_secs_f64(args.max_batch_delay_ms / 1e3),
            },
            max_queued_requests: args.max_queued_requests,
            warmup_requests: args.warmup_requests,
        },
        max_plans_per_request: args.max_plans_per_request,
        max_message_bytes: args.max_message_bytes,
        max_request_pixels: args.max_request_pixels,
        memory_budget_bytes: match args.memory_budget_mb {
            0 => lps::serve::budget::default_budget_bytes(),
            mb => mb.saturating_mul(1 << 20),
        },
        ready_file: args.ready_file,
        tls: args
            .tls_cert
            .clone()
            .zip(args.tls_key.clone())
            .map(|(cert, key)| lps::serve::security::TlsFiles {
                cert,
                key,
                client_ca: args.tls_client_ca.clone(),
            }),
        tokens: lps::serve::security::Tokens::load(
            args.token_file.as_deref(),
            std::env::var("LPS_TOKENS").ok().as_deref(),
        )?,
        metrics_require_token: args.metrics_require_token,
        metrics_tokens: match &args.metrics_token_file {
            Some(path) => {
                let tokens = lps::serve::security::Tokens::load(Some(path), None)?;
                if !tokens.enabled() {
                    anyhow::bail!("--metrics-token-file {} holds no token", path.display());
                }
                Some(tokens)
            }
            None => None,
        },
        connections: lps::serve::connections::ConnectionLimits {
            max_connections: args.max_connections.max(1),
            idle_timeout: seconds("--idle-timeout-s", args.idle_timeout_s)?,
        },
        request_timeout: seconds("--request-timeout-s", args.request_timeout_s)?,
        allow_fault_injection: args.allow_fault_injection,
        drain_delay: if args.drain_delay_s == 0.0 {
            std::time::Duration::ZERO
        } else {
            seconds("--drain-delay-s", args.drain_delay_s)?
        },
        drain_timeout: seconds("--drain-timeout-s", args.drain_timeout_s)?,
        fallback_below: if (0.0..=1.0).contains(&args.fallback_below) {
            args.fallback_below
        } else {
            anyhow::bail!(
                "--fallback-below must be in [0, 1] (a relative margin), got {}",
                args.fallback_below
            )
        },
        fallback_similarity_below: args.fallback_similarity_below,
        decision_log: args
            .decision_log
            .map(|dir| lps::serve::decision_log::LogOptions {
                dir,
                segment_decisions: args.decision_log_segment.max(1),
            }),
    };
    if options.allow_fault_injection {
        tracing::warn!(
            "--allow-fault-injection is on: requests may ask for model failures (fault drills only)"
        );
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(args.io_threads.max(1))
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let shutdown = termination()?;
        let grpc = tokio::net::TcpListener::bind(&args.addr)
            .await
            .with_context(|| format!("binding --addr {}", args.addr))?;
        let metrics = tokio::net::TcpListener::bind(&args.metrics_addr)
            .await
            .with_context(|| format!("binding --metrics-addr {}", args.metrics_addr))?;
        let health = match &args.health_addr {
            Some(addr) => Some(
                tokio::net::TcpListener::bind(addr)
                    .await
                    .with_context(|| format!("binding --health-addr {addr}"))?,
            ),
            None => None,
        };
        let recorder =
            lps::serve::metrics::install().map_err(|e| anyhow::anyhow!("metrics recorder: {e}"))?;
        lps::serve::run(
            options,
            lps::steer::Scorer::load_for_serving,
            recorder,
            lps::serve::Listeners {
                grpc,
                metrics,
                health,
            },
            shutdown,
        )
        .await?;
        Ok(())
    })
}
