//! The server's decision log (`lps serve --decision-log DIR`, off by default; issue 23): every
//! answered Score and Steer is written with its frame, candidates, scores, choice and
//! confidence, and `ReportOutcome` adds what came of it, in the files of `data::decisions`
//! that `lps train-value --decisions DIR` reads back.
//!
//! Writing happens on a thread of its own behind a bounded queue, never on a request's path:
//! when the queue is full a decision is dropped (answered with `decision_id` 0 and counted in
//! `lps_decisions_dropped_total{reason="queue_full"}`); an outcome is refused with
//! RESOURCE_EXHAUSTED instead, so a client knows to retry. Segments close every
//! [`LogOptions::segment_decisions`] decisions or [`SEGMENT_MAX_AGE`], and at shutdown.
//!
//! Ids are `(server start, Unix seconds) << 24 | n`, n counting from 1: unique across
//! restarts into the same folder. Outcomes are checked against the last [`REMEMBERED`]
//! decisions of this server run.

use super::metrics as m;
use super::proto;
use crate::api::rules::Rule;
use crate::data::decisions::{self, Decision, Frame, Outcome, Segment};
use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::time::{Duration, Instant};
use tonic::Status;

/// A segment left open longer than this is closed at the next idle second.
pub const SEGMENT_MAX_AGE: Duration = Duration::from_secs(60);
/// Decisions whose plan count is kept for checking outcomes.
pub const REMEMBERED: usize = 1 << 16;
/// Entries the writer may fall behind by.
const QUEUE: usize = 1024;

/// Where and how to log.
#[derive(Debug, Clone)]
pub struct LogOptions {
    /// The folder (created if missing).
    pub dir: PathBuf,
    /// Decisions per segment file.
    pub segment_decisions: usize,
}

enum Entry {
    Decision(Box<Decision>),
    Outcome(Outcome),
    Close,
}

/// The observation part of a decision, taken before the request's job goes to the model.
#[derive(Debug, Clone)]
pub struct Snapshot {
    frames: Vec<Frame>,
    proprio: Vec<f32>,
}

impl Snapshot {
    /// The current frame and proprioception of `observation` (its history is not logged).
    pub fn of(observation: &crate::api::Observation) -> Self {
        Self {
            frames: observation
                .cameras
                .iter()
                .map(|c| Frame {
                    camera: c.name.clone(),
                    height: c.height,
                    width: c.width,
                    pixels: c.pixels.clone(),
                })
                .collect(),
            proprio: observation.proprio.clone(),
        }
    }
}

/// The log's handle, shared by the service's handlers.
pub struct DecisionLog {
    sender: SyncSender<Entry>,
    base: u64,
    next: AtomicU64,
    plan_counts: Mutex<(HashMap<u64, u32>, VecDeque<u64>)>,
    writer: Mutex<Option<std::thread::JoinHandle<()>>>,
}

impl DecisionLog {
    /// Creates `options.dir` and starts the writer.
    pub fn open(options: LogOptions) -> crate::Result<Self> {
        std::fs::create_dir_all(&options.dir).map_err(|e| {
            crate::Error::usage(
                format!("--decision-log {}", options.dir.display()),
                format!("cannot create: {e}"),
            )
        })?;
        let outcomes_path = options.dir.join(decisions::OUTCOMES_FILE);
        let outcomes = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&outcomes_path)
            .map_err(|e| crate::Error::io(&outcomes_path, e))?;
        let (sender, receiver) = std::sync::mpsc::sync_channel(QUEUE);
        let writer = std::thread::Builder::new()
            .name("lps-decision-log".into())
            .spawn(move || write_loop(&options, receiver, outcomes))
            .map_err(|e| {
                crate::Error::internal("decision log", format!("cannot start its writer: {e}"))
            })?;
        let start = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        Ok(Self {
            sender,
            base: start << 24,
            next: AtomicU64::new(1),
            plan_counts: Mutex::new((HashMap::new(), VecDeque::new())),
            writer: Mutex::new(Some(writer)),
        })
    }

    /// Logs one answered decision; returns its id, or 0 when the writer is too far behind.
    pub fn record(
        &self,
        snapshot: Snapshot,
        plans: &crate::api::Plans,
        scores: &[f32],
        chosen: usize,
        confidence: &proto::Confidence,
    ) -> u64 {
        let id = self.base + self.next.fetch_add(1, Ordering::Relaxed);
        let decision = Decision {
            id,
            frames: snapshot.frames,
            proprio: snapshot.proprio,
            count: plans.count,
            horizon: plans.horizon,
            action_dim: plans.action_dim,
            plans: plans.values.clone(),
            scores: scores.to_vec(),
            chosen,
            margin: confidence.margin,
            relative_margin: confidence.relative_margin,
            fallback: confidence.fallback,
            unix_time_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
        };
        match self.sender.try_send(Entry::Decision(Box::new(decision))) {
            Ok(()) => {
                self.remember(id, plans.count as u32);
                id
            }
            Err(_) => {
                metrics::counter!(m::DECISIONS_DROPPED, "reason" => "queue_full").increment(1);
                0
            }
        }
    }

    fn remember(&self, id: u64, plans: u32) {
        let Ok(mut guard) = self.plan_counts.lock() else {
            return;
        };
        let (counts, order) = &mut *guard;
        counts.insert(id, plans);
        order.push_back(id);
        while order.len() > REMEMBERED {
            if let Some(old) = order.pop_front() {
                counts.remove(&old);
            }
        }
    }

    /// Checks and queues a reported outcome.
    pub fn report(&self, report: &proto::OutcomeReport) -> Result<(), Status> {
        let plans = self
            .plan_counts
            .lock()
            .map_err(|_| Status::internal("the decision log's index is poisoned"))?
            .0
            .get(&report.decision_id)
            .copied();
        let Some(plans) = plans else {
            return Err(super::validate::invalid_status(
                Rule::UnknownDecision,
                format!(
                    "invalid decision_id: {} is not one of this server's last {REMEMBERED} logged decisions",
                    report.decision_id
                ),
            ));
        };
        if !report.reward.is_finite() {
            return Err(super::validate::invalid_status(
                Rule::Outcome,
                format!("invalid reward: must be finite, got {}", report.reward),
            ));
        }
        if let Some(k) = report.executed_index
            && k >= plans
        {
            return Err(super::validate::invalid_status(
                Rule::Outcome,
                format!("invalid executed_index: {k} is not one of the decision's {plans} plans"),
            ));
        }
        let outcome = Outcome {
            decision: report.decision_id,
            reward: report.reward,
            executed: report.executed_index,
        };
        match self.sender.try_send(Entry::Outcome(outcome)) {
            Ok(()) => {
                metrics::counter!(m::OUTCOMES_REPORTED).increment(1);
                Ok(())
            }
            Err(TrySendError::Full(_)) => Err(Status::resource_exhausted(
                "the decision log is behind; retry the outcome shortly",
            )),
            Err(TrySendError::Disconnected(_)) => Err(Status::unavailable(
                "the decision log is closed (shutting down)",
            )),
        }
    }

    /// Closes the open segment and waits for the writer.
    pub fn close(&self) {
        let _ = self.sender.send(Entry::Close);
        if let Some(writer) = self.writer.lock().ok().and_then(|mut w| w.take()) {
            let _ = writer.join();
        }
    }
}

fn finish(segment: Option<Segment>) {
    if let Some(segment) = segment {
        let written = segment.written;
        match segment.finish() {
            Ok(path) => {
                tracing::info!(path = %path.display(), decisions = written, "decision log segment closed")
            }
            Err(e) => {
                metrics::counter!(m::DECISIONS_DROPPED, "reason" => "write")
                    .increment(written as u64);
                tracing::error!("decision log: {e}");
            }
        }
    }
}

fn write_loop(options: &LogOptions, receiver: Receiver<Entry>, mut outcomes: std::fs::File) {
    let mut open: Option<(Segment, Instant)> = None;
    loop {
        match receiver.recv_timeout(Duration::from_secs(1)) {
            Ok(Entry::Decision(decision)) => {
                if open.is_none() {
                    match Segment::create(&options.dir, decision.id) {
                        Ok(segment) => open = Some((segment, Instant::now())),
                        Err(e) => {
                            metrics::counter!(m::DECISIONS_DROPPED, "reason" => "write")
                                .increment(1);
                            tracing::error!("decision log: {e}");
                            continue;
                        }
                    }
                }
                if let Some((segment, _)) = open.as_mut() {
                    match segment.append(&decision) {
                        Ok(()) => metrics::counter!(m::DECISIONS_LOGGED).increment(1),
                        Err(e) => {
                            metrics::counter!(m::DECISIONS_DROPPED, "reason" => "write")
                                .increment(1);
                            tracing::error!("decision log: {e}");
                        }
                    }
                    if segment.written >= options.segment_decisions.max(1) {
                        finish(open.take().map(|(s, _)| s));
                    }
                }
            }
            Ok(Entry::Outcome(outcome)) => {
                if let Err(e) = decisions::append_outcome(&mut outcomes, &outcome) {
                    tracing::error!("decision log: writing an outcome: {e}");
                }
            }
            Ok(Entry::Close) | Err(RecvTimeoutError::Disconnected) => {
                finish(open.take().map(|(s, _)| s));
                return;
            }
            Err(RecvTimeoutError::Timeout) => {
                if open
                    .as_ref()
                    .is_some_and(|(_, opened)| opened.elapsed() >= SEGMENT_MAX_AGE)
                {
                    finish(open.take().map(|(s, _)| s));
                }
            }
        }
    }
}
