//! `lps client`: a gRPC client that drives a running server with Steer calls, from C
//! concurrent clients, and reports what a robot would see: per-step choices (optional),
//! throughput, client-side latency percentiles, and how much of it is the model.
//!
//! It is both the main job's demo loop and the load generator of the benchmarks. It sends
//! synthetic observations (noise images of the model's size) and plans uniform over the
//! model's normalized range mapped back to raw units, or, with `--observations FILE.hdf5`,
//! real observations from a robomimic dataset with the demonstrated action chunk among
//! perturbed copies of it (`replay`), and then reports where the model ranked the
//! demonstrated chunk.

use crate::api::noise;
use crate::api::noise_image;
use crate::client::replay::{DemoObservations, DemoRequest, ReplayRecord, rank_of};
use crate::wire::proto::{self, steering_client::SteeringClient};
use crate::wire::{normalization, pack, raw_image};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tonic::transport::Channel;

/// What to send.
#[derive(Debug, Clone)]
pub struct LoadOptions {
    /// `http://host:port` of the server.
    pub addr: String,
    /// Plans per request (B).
    pub plans: usize,
    /// Steps per plan (H); 0 = the model's horizon.
    pub horizon: usize,
    /// Requests per client.
    pub requests: usize,
    /// Concurrent clients, each with its own connection.
    pub concurrency: usize,
    /// Print one line per request of client 0.
    pub print_steps: bool,
    /// Per-call deadline.
    pub timeout: Duration,
    /// TLS and token.
    pub access: crate::client::access::ClientAccess,
    /// A robomimic dataset to take observations and demonstrated plans from (none = synthetic).
    pub observations: Option<PathBuf>,
    /// Each request's compute budget (`SteerRequest.work_fraction`; 0 = exact).
    pub work_fraction: f32,
    /// Each request's compute budget in milliseconds (`SteerRequest.compute_budget_ms`; 0 =
    /// none).
    pub budget_ms: f32,
    /// With `observations`: keep every answered request's plans and scores
    /// ([`ReplayTally::records`]).
    pub record: bool,
}

/// Where the model ranked the demonstrated chunk, over the requests made from a dataset.
#[derive(Debug, Clone, Default)]
pub struct ReplayTally {
    /// Requests answered.
    pub requests: usize,
    /// How often the demonstrated chunk was the chosen plan.
    pub chosen: usize,
    /// How often it ranked in the best tenth of the plans.
    pub top_tenth: usize,
    /// Sum of its rank as a share of B (0 = best, 1 = worst), for the mean.
    pub rank_share_sum: f64,
    /// Each answered request's demo loop step and the rank share there, for paired comparisons
    /// of two bundles on the same requests.
    pub per_request: Vec<(usize, f64)>,
    /// With [`LoadOptions::record`]: each answered request's plans and scores, by step.
    pub records: Vec<ReplayRecord>,
}

impl ReplayTally {
    /// Adds another client's tally to this one.
    pub fn merge(&mut self, other: &ReplayTally) {
        self.requests += other.requests;
        self.chosen += other.chosen;
        self.top_tenth += other.top_tenth;
        self.rank_share_sum += other.rank_share_sum;
        self.per_request.extend_from_slice(&other.per_request);
        self.per_request.sort_by_key(|(step, _)| *step);
        self.records.extend_from_slice(&other.records);
        self.records.sort_by_key(|record| record.step);
    }

    /// The demonstrated chunk's mean rank as a share of B (0 = best, 1 = worst).
    pub fn mean_rank_share(&self) -> f64 {
        self.rank_share_sum / self.requests.max(1) as f64
    }

    /// One human-readable line.
    pub fn summary(&self, plans: usize) -> String {
        format!(
            "the demonstrated chunk was chosen in {} of {} requests (chance {:.1}), ranked in the best tenth in {} (chance {:.1}); mean rank {:.0}% of B (chance ~50%)",
            self.chosen,
            self.requests,
            self.requests as f64 / plans.max(1) as f64,
            self.top_tenth,
            self.requests as f64 * 0.1,
            100.0 * self.mean_rank_share()
        )
    }
}

/// What came back.
#[derive(Debug, Clone)]
pub struct LoadReport {
    /// Requests answered with scores.
    pub ok: usize,
    /// Failed requests by gRPC code.
    pub errors: BTreeMap<String, usize>,
    /// Wall time of the whole run.
    pub wall: Duration,
    /// Client-side latency of each successful request, ms, sorted.
    pub latencies_ms: Vec<f64>,
    /// Server-reported model time of each successful request's batch, ms, sorted.
    pub model_ms: Vec<f64>,
    /// Server-reported queue time, ms, sorted.
    pub queue_ms: Vec<f64>,
    /// Mean requests per batch seen by the successful requests.
    pub mean_batch_requests: f64,
    /// Plans per request.
    pub plans: usize,
    /// With `observations`: where the demonstrated chunks ranked.
    pub replay: Option<ReplayTally>,
}

/// The `q` quantile of sorted values (nearest rank).
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[(((sorted.len() - 1) as f64) * q).round() as usize]
}

impl LoadReport {
    /// Successful requests per second.
    pub fn requests_per_second(&self) -> f64 {
        self.ok as f64 / self.wall.as_secs_f64()
    }

    /// Plans scored per second.
    pub fn plans_per_second(&self) -> f64 {
        self.requests_per_second() * self.plans as f64
    }

    /// Share of the client's median latency not spent in the model (gRPC, decoding,
    /// validation, queueing), relative to the median model time.
    pub fn overhead_share(&self) -> f64 {
        let total = quantile(&self.latencies_ms, 0.5);
        let model = quantile(&self.model_ms, 0.5);
        (total - model) / model
    }

    /// One human-readable summary line.
    pub fn summary(&self) -> String {
        format!(
            "{} ok, errors {:?}; {:.1} req/s, {:.0} plans/s; latency p50 {:.1} / p95 {:.1} / p99 {:.1} ms; model p50 {:.1} ms, queue p50 {:.2} ms; mean batch {:.2} requests; non-model share of p50 {:.0}%",
            self.ok,
            self.errors,
            self.requests_per_second(),
            self.plans_per_second(),
            quantile(&self.latencies_ms, 0.5),
            quantile(&self.latencies_ms, 0.95),
            quantile(&self.latencies_ms, 0.99),
            quantile(&self.model_ms, 0.5),
            quantile(&self.queue_ms, 0.5),
            self.mean_batch_requests,
            100.0 * self.overhead_share()
        )
    }
}

struct Sample {
    latency_ms: f64,
    model_ms: f64,
    queue_ms: f64,
    batch_requests: f64,
}

/// A synthetic request for `info`'s model.
pub fn synthetic_request(
    info: &proto::ModelInfo,
    plans: usize,
    horizon: usize,
    seed: u64,
) -> proto::SteerRequest {
    let mut next = noise(seed);
    let size = info.image_size as usize;
    let images = info
        .cameras
        .iter()
        .map(|camera| raw_image(noise_image(camera, size, &mut next)))
        .collect();
    let a = info.action_dim as usize;
    let (shift, scale) = normalization(info);
    let values: Vec<f32> = (0..plans * horizon * a)
        .map(|i| (next() * 2.0 - 1.0) * scale[i % a] + shift[i % a])
        .collect();
    proto::SteerRequest {
        work_fraction: 0.0,
        compute_budget_ms: 0.0,
        observation: Some(proto::Observation {
            images,
            history: Vec::new(),
            // The proprioception's normalization centre: a valid, typical state.
            proprio: info
                .proprio_normalization
                .as_ref()
                .map_or_else(Vec::new, |n| n.shift.clone()),
        }),
        plans: Some(pack(&[plans, horizon, a], &values)),
    }
}

/// A steering client for `addr`, with the large message bounds steering requests need.
pub async fn connect(
    addr: &str,
    access: &crate::client::access::ClientAccess,
) -> crate::Result<SteeringClient<Channel>> {
    let channel = access
        .endpoint(addr)?
        .tcp_nodelay(true)
        .initial_stream_window_size(Some(4 << 20))
        .initial_connection_window_size(Some(8 << 20))
        .connect()
        .await
        .map_err(|e| {
            crate::Error::remote(
                format!("steering server {addr}"),
                format!("cannot connect: {e}"),
            )
        })?;
    Ok(SteeringClient::new(channel)
        .max_decoding_message_size(256 << 20)
        .max_encoding_message_size(256 << 20))
}

/// The served model's info; a server still warming up answers UNAVAILABLE, so this waits
/// for it (at most a minute).
pub async fn model_info(
    client: &mut SteeringClient<Channel>,
    access: &crate::client::access::ClientAccess,
) -> crate::Result<proto::ModelInfo> {
    let waiting = Instant::now();
    loop {
        let mut ask = tonic::Request::new(proto::GetModelInfoRequest {});
        access.authorize(&mut ask)?;
        match client.get_model_info(ask).await {
            Ok(reply) => return Ok(reply.into_inner()),
            Err(s)
                if s.code() == tonic::Code::Unavailable
                    && waiting.elapsed() < Duration::from_secs(60) =>
            {
                tokio::time::sleep(Duration::from_millis(50)).await
            }
            Err(s) => {
                return Err(crate::Error::remote(
                    "steering server",
                    format!("GetModelInfo: {s}"),
                ));
            }
        }
    }
}

/// Runs the load and gathers the report.
pub async fn run(options: &LoadOptions) -> crate::Result<LoadReport> {
    let mut probe = connect(&options.addr, &options.access).await?;
    let info = model_info(&mut probe, &options.access).await?;
    if !info.trained {
        eprintln!(
            "note: the server's model is UNTRAINED (random weights): the chosen plans mean nothing"
        );
    }
    let horizon = if options.horizon == 0 {
        info.horizon as usize
    } else {
        options.horizon
    };
    let replay = match &options.observations {
        Some(path) => {
            let demos = DemoObservations::load(path, &info)?;
            if demos.is_empty() {
                let file = path.display().to_string();
                return Err(crate::Error::data(file, "data", "no demos"));
            }
            eprintln!(
                "observations: {} demos of {}; each request holds the demonstrated chunk among {} perturbed copies",
                demos.len(),
                path.display(),
                options.plans.saturating_sub(1)
            );
            Some(Arc::new(demos))
        }
        None => None,
    };
    let started = Instant::now();
    let mut tasks = Vec::new();
    for worker in 0..options.concurrency.max(1) {
        let mut client = connect(&options.addr, &options.access).await?;
        let request = synthetic_request(&info, options.plans, horizon, worker as u64 + 1);
        let options = options.clone();
        let info = info.clone();
        let replay = replay.clone();
        tasks.push(tokio::spawn(async move {
            let mut samples = Vec::new();
            let mut errors: BTreeMap<String, usize> = BTreeMap::new();
            let mut tally = ReplayTally::default();
            for step in 0..options.requests {
                // The demo loop shows a new observation each step; the load test resends one.
                // With a dataset, the request is sent as built; its demonstrated index and label stay.
                let loop_step = worker * options.requests + step;
                let (body, replayed) = match replay.as_ref().map(|demos| demos.request(loop_step, options.plans, horizon)) {
                    Some(DemoRequest { request, demonstrated, label, demo, t, plans }) => (request, Some((demonstrated, label, demo, t, plans))),
                    None if options.print_steps && worker == 0 => (synthetic_request(&info, options.plans, horizon, 1000 + step as u64), None),
                    None => (request.clone(), None),
                };
                let mut call = tonic::Request::new(proto::SteerRequest {
                    work_fraction: options.work_fraction,
                    compute_budget_ms: options.budget_ms,
                    ..body
                });
                if let Err(e) = options.access.authorize(&mut call) {
                    *errors.entry(e.to_string()).or_default() += 1;
                    continue;
                }
                call.set_timeout(options.timeout);
                let t = Instant::now();
                match client.steer(call).await {
                    Ok(reply) => {
                        let latency_ms = t.elapsed().as_secs_f64() * 1e3;
                        let reply = reply.into_inner();
                        let timing = reply.timing.unwrap_or_default();
                        if options.print_steps && worker == 0 {
                            println!(
                                "step {step:>3}: chose plan {:>4} of {} (score {:+.5}) in {latency_ms:.1} ms (model {:.1} ms, queued {:.2} ms, batch {} plans / {} requests)",
                                reply.best_index, options.plans, reply.best_score, timing.model_seconds * 1e3, timing.queue_seconds * 1e3, timing.batch_plans, timing.batch_requests
                            );
                        }
                        if let Some((demonstrated, label, demo, t, plans)) = &replayed {
                            let demonstrated = *demonstrated;
                            let Some(rank) = rank_of(&reply.scores, demonstrated) else {
                                *errors.entry("reply without a score per plan".into()).or_default() += 1;
                                continue;
                            };
                            tally.requests += 1;
                            tally.chosen += usize::from(reply.best_index as usize == demonstrated);
                            tally.top_tenth += usize::from(rank * 10.0 < options.plans as f64);
                            let share = rank / options.plans.max(2).saturating_sub(1) as f64;
                            tally.rank_share_sum += share;
                            tally.per_request.push((loop_step, share));
                            if options.record {
                                let a = plans.len() / (options.plans * horizon).max(1);
                                tally.records.push(ReplayRecord {
                                    step: loop_step, demo: demo.clone(), t: *t, demonstrated, shape: [options.plans, horizon, a],
                                    plans: plans.clone(), scores: reply.scores.clone(),
                                });
                            }
                            if options.print_steps && worker == 0 {
                                println!("        {}: the demonstrated chunk (plan {demonstrated}) ranked {} of {}", label, rank + 1.0, options.plans);
                            }
                        }
                        samples.push(Sample { latency_ms, model_ms: timing.model_seconds * 1e3, queue_ms: timing.queue_seconds * 1e3, batch_requests: timing.batch_requests as f64 });
                    }
                    Err(status) => *errors.entry(format!("{:?}", status.code())).or_default() += 1,
                }
            }
            (samples, errors, tally)
        }));
    }
    let mut samples = Vec::new();
    let mut errors: BTreeMap<String, usize> = BTreeMap::new();
    let mut tally = ReplayTally::default();
    for task in tasks {
        let (s, e, t) = task
            .await
            .map_err(|e| crate::Error::internal("client task", e.to_string()))?;
        samples.extend(s);
        tally.merge(&t);
        for (code, n) in e {
            *errors.entry(code).or_default() += n;
        }
    }
    let wall = started.elapsed();
    let sorted = |f: fn(&Sample) -> f64| {
        let mut v: Vec<f64> = samples.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        v
    };
    Ok(LoadReport {
        ok: samples.len(),
        errors,
        wall,
        latencies_ms: sorted(|s| s.latency_ms),
        model_ms: sorted(|s| s.model_ms),
        queue_ms: sorted(|s| s.queue_ms),
        mean_batch_requests: samples.iter().map(|s| s.batch_requests).sum::<f64>()
            / samples.len().max(1) as f64,
        plans: options.plans,
        replay: replay.map(|_| tally),
    })
}
