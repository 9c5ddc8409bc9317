//! `lps client` (the Steer loop and load generator) and `lps health`.

use super::access::ServerArgs;
use anyhow::Result;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct ClientArgs {
    /// Server address, TLS and token.
    #[command(flatten)]
    pub server: ServerArgs,
    /// Plans per request (B).
    #[arg(long, default_value_t = 400)]
    pub plans: usize,
    /// Steps per plan (H); 0 = the model's horizon.
    #[arg(long, default_value_t = 0)]
    pub horizon: usize,
    /// Requests per client.
    #[arg(long, default_value_t = 20)]
    pub requests: usize,
    /// Concurrent clients, each with its own connection.
    #[arg(long, default_value_t = 1)]
    pub concurrency: usize,
    /// Print each step's chosen plan, score and latency (client 0).
    #[arg(long)]
    pub print_steps: bool,
    /// Per-call deadline in milliseconds.
    #[arg(long, default_value_t = 30000)]
    pub timeout_ms: u64,
    /// Also print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// A robomimic HDF5 dataset: send its real observations, each with the demonstrated action
    /// chunk among B - 1 perturbed copies, and report where the model ranked the demonstrated
    /// one (default: synthetic noise observations and uniform plans).
    #[arg(long, env = "LPS_CLIENT_OBSERVATIONS")]
    pub observations: Option<PathBuf>,
    /// Each Steer's compute budget: a fraction in (0, 1) of the exact rollout's work, honoured
    /// by successive halving over the horizon (0 = exact).
    #[arg(long, default_value_t = 0.0)]
    pub work_fraction: f32,
    /// Each Steer's compute budget in milliseconds of model time, which the server turns into
    /// a work fraction from what its recent exact calls cost (0 = none).
    #[arg(long, default_value_t = 0.0, conflicts_with = "work_fraction")]
    pub budget_ms: f32,
    /// With --observations: write each answered request's plans (raw actions), the
    /// demonstrated chunk's index, the demo and time step, and the server's scores to this file,
    /// one JSON object per line (`bench/robosuite/demo_oracle.py` replays them in the
    /// simulator).
    #[arg(long, requires = "observations")]
    pub record: Option<PathBuf>,
}

/// `lps imagine`.
#[derive(Debug, clap::Args)]
pub struct ImagineArgs {
    /// Server address, TLS and token.
    #[command(flatten)]
    pub server: ServerArgs,
    /// A robomimic dataset whose demos give the state, its demonstrated chunk and the frames
    /// the cameras really saw over it.
    #[arg(long)]
    pub observations: PathBuf,
    /// Which state: the demo loop's step (demo `step % demos`, as `lps client --observations`).
    #[arg(long, default_value_t = 0)]
    pub step: usize,
    /// Plans: the demonstrated chunk and perturbed copies (at most 16).
    #[arg(long, default_value_t = 4)]
    pub plans: usize,
    /// The filmstrip PNG to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Screen pixels per model pixel in the filmstrip.
    #[arg(long, default_value_t = 2)]
    pub zoom: usize,
}

pub fn imagine(args: ImagineArgs) -> Result<()> {
    let options = lps::client::imagine::ImagineOptions {
        addr: args.server.addr,
        access: args.server.access.access(),
        observations: args.observations,
        step: args.step,
        plans: args.plans,
        out: args.out,
        zoom: args.zoom,
    };
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let report = runtime.block_on(lps::client::imagine::imagine(&options))?;
    println!(
        "{}: {} plans imagined, filmstrip {} (rows per camera: the real frames, then each plan; green: the demonstrated chunk)",
        report.label,
        report.plans.len(),
        options.out.display()
    );
    for (i, plan) in report.plans.iter().enumerate() {
        println!(
            "plan {i:2}{}: score {:+.4}, imagined vs real frames MSE {:.5}",
            if plan.demonstrated {
                " (demonstrated)"
            } else {
                ""
            },
            plan.score,
            plan.mse_to_real
        );
    }
    Ok(())
}

pub fn client(args: ClientArgs) -> Result<()> {
    let options = lps::client::loadgen::LoadOptions {
        addr: args.server.addr.clone(),
        plans: args.plans,
        horizon: args.horizon,
        requests: args.requests,
        concurrency: args.concurrency,
        print_steps: args.print_steps,
        timeout: std::time::Duration::from_millis(args.timeout_ms),
        access: args.server.access.access(),
        observations: args.observations,
        work_fraction: args.work_fraction,
        budget_ms: args.budget_ms,
        record: args.record.is_some(),
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let report = runtime.block_on(lps::client::loadgen::run(&options))?;
    println!(
        "C={} B={}: {}",
        options.concurrency,
        options.plans,
        report.summary()
    );
    if let Some(tally) = &report.replay {
        println!("{}", tally.summary(options.plans));
    }
    if let (Some(path), Some(tally)) = (&args.record, &report.replay) {
        write_records(path, &tally.records)?;
    }
    if args.json {
        let q = |v: &[f64], p| lps::client::loadgen::quantile(v, p);
        println!(
            "{}",
            serde_json::json!({
                "concurrency": options.concurrency, "plans": options.plans, "ok": report.ok, "errors": report.errors,
                "requests_per_second": report.requests_per_second(), "plans_per_second": report.plans_per_second(),
                "p50_ms": q(&report.latencies_ms, 0.5), "p95_ms": q(&report.latencies_ms, 0.95), "p99_ms": q(&report.latencies_ms, 0.99),
                "model_p50_ms": q(&report.model_ms, 0.5), "queue_p50_ms": q(&report.queue_ms, 0.5),
                "mean_batch_requests": report.mean_batch_requests, "overhead_share": report.overhead_share(),
                "replay": report.replay.as_ref().map(|t| serde_json::json!({"requests": t.requests, "chosen": t.chosen, "top_tenth": t.top_tenth, "mean_rank_share": t.mean_rank_share(),
                    "per_request": t.per_request.iter().map(|(step, share)| serde_json::json!({"step": step, "rank_share": share})).collect::<Vec<_>>()})),
            })
        );
    }
    if report.ok == 0 {
        anyhow::bail!("no request succeeded: {:?}", report.errors);
    }
    Ok(())
}

/// Writes `records` to `path`, one JSON object per line.
fn write_records(
    path: &std::path::Path,
    records: &[lps::client::replay::ReplayRecord],
) -> Result<()> {
    use anyhow::Context;
    use std::io::Write;
    let file =
        std::fs::File::create(path).with_context(|| format!("--record {}", path.display()))?;
    let mut out = std::io::BufWriter::new(file);
    for record in records {
        serde_json::to_writer(&mut out, record)?;
        out.write_all(b"\n")?;
    }
    out.flush()
        .with_context(|| format!("--record {}", path.display()))?;
    Ok(())
}

pub fn health(
    addr: String,
    service: String,
    access: lps::client::access::ClientAccess,
) -> Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let status = runtime.block_on(async {
        let channel = access
            .endpoint(&addr)?
            .connect_timeout(std::time::Duration::from_secs(2))
            .connect()
            .await?;
        let mut client = tonic_health::pb::health_client::HealthClient::new(channel);
        let reply = client
            .check(tonic_health::pb::HealthCheckRequest {
                service: service.clone(),
            })
            .await?;
        anyhow::Ok(reply.into_inner().status)
    })?;
    let name = tonic_health::pb::health_check_response::ServingStatus::try_from(status)
        .map(|s| s.as_str_name())
        .unwrap_or("UNKNOWN");
    println!("{addr} {service:?}: {name}");
    if status != tonic_health::pb::health_check_response::ServingStatus::Serving as i32 {
        anyhow::bail!("not serving");
    }
    Ok(())
}
