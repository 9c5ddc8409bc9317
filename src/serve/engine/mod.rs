//! The model behind a narrow, tch-free interface: one dedicated OS thread owns the model (any
//! [`Backend`]; the server loads the tch `Scorer`); an async batcher task merges queued
//! requests into model calls.
//!
//! ```text
//! handlers --submit--> [admission semaphore] --> batcher task (BatchQueue) --batch--> model thread
//!     ^                                                   ^                               |
//!     +------------------- oneshot reply -----------------+------------ done -------------+
//! ```
//! Admission fails fast (`Overloaded`) when `max_queued_requests` are already waiting or
//! running, so memory stays bounded under any load. While the model runs one batch, new
//! requests queue up and form the next batch, which starts the moment the model is free.

mod cost;
mod model_thread;

#[cfg(test)]
use model_thread::guarded;
use model_thread::{Warmup, model_thread};

use super::batch::{BatchPolicy, BatchQueue, Queued};
use crate::api::{
    Backend, BudgetMs, Checked, LoadOptions, ModelSummary, Plans, ScoreOutput, Shrink,
};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{OwnedSemaphorePermit, Semaphore, mpsc, oneshot};
use tokio::time::Instant;

/// How to load and run the model.
#[derive(Debug, Clone)]
pub struct EngineOptions {
    /// The model to load (handed to the server's loader).
    pub load: LoadOptions,
    /// Batching bounds.
    pub policy: BatchPolicy,
    /// Requests waiting or running at once; more are refused at admission.
    pub max_queued_requests: usize,
    /// Synthetic requests run before the server reports SERVING (at least 1).
    pub warmup_requests: usize,
}

/// One request's work.
#[derive(Debug)]
pub struct Job {
    /// The observation and its candidate plans, checked once at the edge.
    pub input: Checked,
    /// Return per-step values too.
    pub step_values: bool,
    /// A compute budget in milliseconds of model time, turned into a work fraction by the
    /// model thread from what its recent exact calls cost ([`cost`]).
    pub budget_ms: Option<BudgetMs>,
    /// Fault drill only (`lps serve --allow-fault-injection` and the request's
    /// `lps-inject-fault` metadata): the model call that contains this job fails with a real
    /// libtorch error, as a corrupted input or a device fault would.
    pub inject_fault: bool,
    /// The request's memory-budget charge: it lives exactly as long as the job's decoded
    /// images and plans (freed with a queued job its request gave up, handed back with the
    /// answer otherwise).
    pub charge: Option<Arc<super::budget::Charge>>,
}

/// Where a request's time went inside the engine.
#[derive(Debug, Clone, Copy, Default)]
pub struct BatchTiming {
    /// From admission to the start of its batch.
    pub queue: Duration,
    /// Model time of its batch.
    pub model: Duration,
    /// Plans in its batch.
    pub batch_plans: usize,
    /// Requests in its batch.
    pub batch_requests: usize,
}

/// A finished request.
#[derive(Debug)]
pub struct JobDone {
    /// Its scores.
    pub output: ScoreOutput,
    /// Its timing.
    pub timing: BatchTiming,
    /// The request's plans, handed back (Steer returns the best one).
    pub plans: Plans,
    /// The request's charge, handed back with its plans.
    pub charge: Option<Arc<super::budget::Charge>>,
}

/// Why the engine did not answer with scores.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// Admission refused: the queue is full.
    #[error("server overloaded: {limit} requests already queued or running; retry later")]
    Overloaded {
        /// The admission bound.
        limit: usize,
    },
    /// The client's deadline passed while the request was queued; it was not computed.
    #[error("deadline exceeded while queued; the request was not computed")]
    DeadlineExceeded,
    /// The server is shutting down.
    #[error("server is shutting down")]
    ShuttingDown,
    /// The request broke a model rule found only at scoring time.
    #[error("{message}")]
    Invalid {
        /// Which rule.
        rule: crate::api::rules::Rule,
        /// The message naming the field and the value.
        message: String,
    },
    /// libtorch failed (the server keeps serving).
    #[error("model failure: {0}")]
    Internal(String),
}

/// A queued job, shared between the queue and its request's handler: the handler takes it back
/// (freeing its decoded images and plans at once) when the request is cancelled or expires
/// while queued; the batcher takes it out when its batch starts.
type JobSlot = Arc<std::sync::Mutex<Option<Job>>>;

/// The slot's content (a poisoned lock still holds a valid `Option`: nothing panics while
/// holding it but `take`).
fn slot_content(slot: &JobSlot) -> std::sync::MutexGuard<'_, Option<Job>> {
    slot.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Takes the job out of `slot` (`None`: its request already gave it up).
fn take_job(slot: &JobSlot) -> Option<Job> {
    slot_content(slot).take()
}

/// Held by [`Engine::submit`]'s future: dropping it (the request finished, was cancelled or
/// expired) frees the job if it is still queued.
struct Reclaim(JobSlot);

impl Drop for Reclaim {
    fn drop(&mut self) {
        drop(take_job(&self.0));
    }
}

struct Pending {
    job: JobSlot,
    plans: usize,
    enqueued: Instant,
    deadline: Option<Instant>,
    reply: oneshot::Sender<Result<JobDone, EngineError>>,
}

/// A job of a batch the model runs, taken out of its slot.
struct Running {
    job: Job,
    enqueued: Instant,
    reply: oneshot::Sender<Result<JobDone, EngineError>>,
}

impl Queued for Pending {
    fn plans(&self) -> usize {
        self.plans
    }
    fn enqueued(&self) -> Instant {
        self.enqueued
    }
    fn deadline(&self) -> Option<Instant> {
        self.deadline
    }
    fn abandoned(&self) -> bool {
        self.reply.is_closed() || slot_content(&self.job).is_none()
    }
}

/// A cheap, cloneable handle to the model.
#[derive(Clone)]
pub struct Engine {
    queue: mpsc::Sender<Pending>,
    admission: Arc<Semaphore>,
    limit: usize,
    summary: Arc<ModelSummary>,
    shrink: Option<Shrink>,
}

/// Joins the model thread once every [`Engine`] handle is gone and the queue is drained.
pub struct EngineThread(std::thread::JoinHandle<()>);

impl EngineThread {
    /// Waits for the model thread to finish its last batch.
    pub fn join(self) {
        let _ = self.0.join();
    }
}

impl Engine {
    /// Starts the model thread, where `load` builds the backend that the thread then owns, runs
    /// the warm-up requests, and starts the batcher. Returns once the model is ready to serve.
    pub async fn start_with<B, F>(
        load: F,
        policy: BatchPolicy,
        max_queued_requests: usize,
        warmup_requests: usize,
    ) -> crate::Result<(Engine, EngineThread)>
    where
        B: Backend + 'static,
        F: FnOnce() -> crate::Result<B> + Send + 'static,
    {
        let (ready_tx, ready_rx) = oneshot::channel();
        let (batch_tx, batch_rx) = std::sync::mpsc::sync_channel::<Vec<Running>>(1);
        let (done_tx, done_rx) = mpsc::unbounded_channel();
        let warmup = Warmup {
            requests: warmup_requests.max(1),
            plans: 16.min(policy.max_batch_plans.max(1)),
        };
        let thread = std::thread::Builder::new()
            .name("lps-model".into())
            .spawn(move || model_thread(load, warmup, ready_tx, batch_rx, done_tx))
            .map_err(|e| crate::Error::internal("model thread", format!("cannot start: {e}")))?;
        let loaded = ready_rx
            .await
            .map_err(|_| crate::Error::internal("model thread", "died while loading"))
            .and_then(|loaded| loaded);
        let (summary, shrink) = match loaded {
            Ok(loaded) => loaded,
            Err(e) => {
                // The thread has given up (or died): wait until it has ended, so no libtorch
                // work outlives the caller's return.
                let _ = tokio::task::spawn_blocking(move || thread.join()).await;
                return Err(e);
            }
        };
        let limit = max_queued_requests.max(1);
        let (queue_tx, queue_rx) = mpsc::channel(limit);
        tokio::spawn(batcher(queue_rx, batch_tx, done_rx, policy));
        let engine = Engine {
            queue: queue_tx,
            admission: Arc::new(Semaphore::new(limit)),
            limit,
            summary: Arc::new(summary),
            shrink,
        };
        Ok((engine, EngineThread(thread)))
    }

    /// The loaded model's summary.
    pub fn summary(&self) -> &ModelSummary {
        &self.summary
    }

    /// The model's image shrinker ([`Backend::shrinker`]), for decoding tasks.
    pub fn shrinker(&self) -> Option<Shrink> {
        self.shrink
    }

    /// Admits `job` (or refuses it at once when full) and waits for its scores. Dropping the
    /// returned future abandons the request; the batcher then skips it.
    pub async fn submit(
        &self,
        job: Job,
        deadline: Option<Instant>,
    ) -> Result<JobDone, EngineError> {
        let permit: OwnedSemaphorePermit = self
            .admission
            .clone()
            .try_acquire_owned()
            .map_err(|_| EngineError::Overloaded { limit: self.limit })?;
        let (reply, answer) = oneshot::channel();
        let plans = job.input.plans().count;
        let slot: JobSlot = Arc::new(std::sync::Mutex::new(Some(job)));
        let _reclaim = Reclaim(Arc::clone(&slot));
        let pending = Pending {
            job: slot,
            plans,
            enqueued: Instant::now(),
            deadline,
            reply,
        };
        self.queue.try_send(pending).map_err(|e| match e {
            mpsc::error::TrySendError::Full(_) => EngineError::Overloaded { limit: self.limit },
            mpsc::error::TrySendError::Closed(_) => EngineError::ShuttingDown,
        })?;
        let result = answer
            .await
            .map_err(|_| EngineError::Internal("the model thread stopped".into()))?;
        drop(permit);
        result
    }
}

async fn batcher(
    mut incoming: mpsc::Receiver<Pending>,
    model: std::sync::mpsc::SyncSender<Vec<Running>>,
    mut done: mpsc::UnboundedReceiver<()>,
    policy: BatchPolicy,
) {
    let mut queue: BatchQueue<Pending> = BatchQueue::default();
    let mut idle = true;
    let mut open = true;
    loop {
        let wake = if idle { queue.ready_at(&policy) } else { None };
        tokio::select! {
            item = incoming.recv(), if open => match item {
                Some(pending) => queue.push(pending),
                None => open = false,
            },
            Some(()) = done.recv(), if !idle => idle = true,
            _ = tokio::time::sleep_until(wake.unwrap_or_else(Instant::now)), if wake.is_some() => {}
        }
        // Take everything that already arrived before deciding on a batch.
        while open {
            match incoming.try_recv() {
                Ok(pending) => queue.push(pending),
                Err(mpsc::error::TryRecvError::Empty) => break,
                Err(mpsc::error::TryRecvError::Disconnected) => open = false,
            }
        }
        let now = Instant::now();
        if idle && queue.ready_at(&policy).is_some_and(|t| t <= now) {
            let taken = queue.take(now, &policy);
            for pending in taken.expired {
                metrics::counter!(super::metrics::DROPPED, "reason" => "deadline").increment(1);
                let _ = pending.reply.send(Err(EngineError::DeadlineExceeded));
            }
            if !taken.abandoned.is_empty() {
                metrics::counter!(super::metrics::DROPPED, "reason" => "cancelled")
                    .increment(taken.abandoned.len() as u64);
            }
            // Out of their slots: a request that gave up between `take` and here has already
            // freed its job and is skipped too.
            let batch: Vec<Running> = taken
                .batch
                .into_iter()
                .filter_map(|p| {
                    take_job(&p.job).map(|job| Running {
                        job,
                        enqueued: p.enqueued,
                        reply: p.reply,
                    })
                })
                .collect();
            if !batch.is_empty() {
                if model.send(batch).is_err() {
                    break; // the model thread is gone; replies are dropped, handlers see Internal
                }
                idle = false;
            }
        }
        metrics::gauge!(super::metrics::QUEUE_DEPTH).set(queue.len() as f64);
        if !open && queue.is_empty() && idle {
            break;
        }
    }
}

#[cfg(test)]
mod tests;
