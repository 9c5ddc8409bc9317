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

use super::batch::{BatchPolicy, BatchQueue, Queued};
use crate::api::{
    Backend, LoadOptions, ModelSummary, Observation, Plans, ScoreJob, ScoreOutput, synthetic_inputs,
};
use std::panic::{AssertUnwindSafe, catch_unwind};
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

/// One request's work, validated.
#[derive(Debug)]
pub struct Job {
    /// The observation.
    pub observation: Observation,
    /// Its candidate plans.
    pub plans: Plans,
    /// Return per-step values too.
    pub step_values: bool,
    /// Fault drill only (`lps serve --allow-fault-injection` and the request's
    /// `lps-inject-fault` metadata): the model call that contains this job fails with a real
    /// libtorch error, as a corrupted input or a device fault would.
    pub inject_fault: bool,
}

/// Scores `jobs` in one call, failing first if any of them asks for an injected fault.
fn score_jobs<B: Backend>(
    backend: &B,
    jobs: &[ScoreJob<'_>],
    faulty: bool,
    with_steps: bool,
) -> crate::Result<Vec<ScoreOutput>> {
    if faulty {
        backend.provoke_fault()?;
    }
    backend.score_many(jobs, with_steps)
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
    #[error("{0}")]
    Invalid(String),
    /// libtorch failed (the server keeps serving).
    #[error("model failure: {0}")]
    Internal(String),
}

struct Pending {
    job: Job,
    enqueued: Instant,
    deadline: Option<Instant>,
    reply: oneshot::Sender<Result<JobDone, EngineError>>,
}

impl Queued for Pending {
    fn plans(&self) -> usize {
        self.job.plans.count
    }
    fn enqueued(&self) -> Instant {
        self.enqueued
    }
    fn deadline(&self) -> Option<Instant> {
        self.deadline
    }
    fn abandoned(&self) -> bool {
        self.reply.is_closed()
    }
}

/// A cheap, cloneable handle to the model.
#[derive(Clone)]
pub struct Engine {
    queue: mpsc::Sender<Pending>,
    admission: Arc<Semaphore>,
    limit: usize,
    summary: Arc<ModelSummary>,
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
    ) -> Result<(Engine, EngineThread), String>
    where
        B: Backend + 'static,
        F: FnOnce() -> Result<B, String> + Send + 'static,
    {
        let (ready_tx, ready_rx) = oneshot::channel();
        let (batch_tx, batch_rx) = std::sync::mpsc::sync_channel::<Vec<Pending>>(1);
        let (done_tx, done_rx) = mpsc::unbounded_channel();
        let warmup = Warmup {
            requests: warmup_requests.max(1),
            plans: 16.min(policy.max_batch_plans.max(1)),
        };
        let thread = std::thread::Builder::new()
            .name("lps-model".into())
            .spawn(move || model_thread(load, warmup, ready_tx, batch_rx, done_tx))
            .map_err(|e| format!("cannot start the model thread: {e}"))?;
        let summary = ready_rx
            .await
            .map_err(|_| "the model thread died while loading".to_string())??;
        let limit = max_queued_requests.max(1);
        let (queue_tx, queue_rx) = mpsc::channel(limit);
        tokio::spawn(batcher(queue_rx, batch_tx, done_rx, policy));
        let engine = Engine {
            queue: queue_tx,
            admission: Arc::new(Semaphore::new(limit)),
            limit,
            summary: Arc::new(summary),
        };
        Ok((engine, EngineThread(thread)))
    }

    /// The loaded model's summary.
    pub fn summary(&self) -> &ModelSummary {
        &self.summary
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
        let pending = Pending {
            job,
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
    model: std::sync::mpsc::SyncSender<Vec<Pending>>,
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
            if !taken.batch.is_empty() {
                if model.send(taken.batch).is_err() {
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

/// The synthetic requests run before the engine reports ready.
struct Warmup {
    requests: usize,
    plans: usize,
}

fn model_thread<B: Backend, F: FnOnce() -> Result<B, String>>(
    load: F,
    warmup: Warmup,
    ready: oneshot::Sender<Result<ModelSummary, String>>,
    batches: std::sync::mpsc::Receiver<Vec<Pending>>,
    done: mpsc::UnboundedSender<()>,
) {
    let backend = match load() {
        Ok(backend) => backend,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let summary = backend.summary();
    let (observation, plans) =
        synthetic_inputs(&summary.config, warmup.plans, summary.config.horizon);
    let job = ScoreJob {
        observation: &observation,
        plans: &plans,
    };
    for _ in 0..warmup.requests {
        if let Err(e) = guarded(|| backend.score_many(std::slice::from_ref(&job), false)) {
            let _ = ready.send(Err(format!("warm-up request failed: {e}")));
            return;
        }
    }
    if ready.send(Ok(summary)).is_err() {
        return;
    }
    while let Ok(batch) = batches.recv() {
        run_batch(&backend, batch);
        if done.send(()).is_err() {
            break;
        }
    }
}

/// Runs `f`, turning a libtorch panic into an error so the thread survives it.
fn guarded<T>(f: impl FnOnce() -> crate::Result<T>) -> Result<T, EngineError> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(value)) => Ok(value),
        Ok(Err(crate::Error::InvalidInput { field, reason })) => {
            Err(EngineError::Invalid(format!("invalid {field}: {reason}")))
        }
        Ok(Err(e)) => Err(EngineError::Internal(e.to_string())),
        Err(panic) => {
            let message = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "libtorch panicked".into());
            Err(EngineError::Internal(message))
        }
    }
}

fn run_batch<B: Backend>(backend: &B, batch: Vec<Pending>) {
    let started = Instant::now();
    let batch_plans: usize = batch.iter().map(|p| p.job.plans.count).sum();
    let batch_requests = batch.len();
    let with_steps = batch.iter().any(|p| p.job.step_values);
    let jobs: Vec<ScoreJob<'_>> = batch
        .iter()
        .map(|p| ScoreJob {
            observation: &p.job.observation,
            plans: &p.job.plans,
        })
        .collect();
    let any_fault = batch.iter().any(|p| p.job.inject_fault);
    let results: Vec<Result<ScoreOutput, EngineError>> = match guarded(|| {
        score_jobs(backend, &jobs, any_fault, with_steps)
    }) {
        Ok(outputs) => outputs.into_iter().map(Ok).collect(),
        // One bad request must not fail its neighbours: retry each alone.
        Err(e) if jobs.len() > 1 => {
            metrics::counter!(super::metrics::MODEL_FAILURES, "scope" => "batch").increment(1);
            tracing::warn!(requests = jobs.len(), error = %e, "batched model call failed; retrying each request alone");
            jobs.iter()
                .zip(&batch)
                .map(|(job, pending)| {
                    guarded(|| {
                        score_jobs(
                            backend,
                            std::slice::from_ref(job),
                            pending.job.inject_fault,
                            with_steps,
                        )
                        .map(|mut o| o.remove(0))
                    })
                })
                .inspect(|result| {
                    if result.is_err() {
                        metrics::counter!(super::metrics::MODEL_FAILURES, "scope" => "request")
                            .increment(1);
                    }
                })
                .collect()
        }
        Err(e) => {
            metrics::counter!(super::metrics::MODEL_FAILURES, "scope" => "request").increment(1);
            vec![Err(e)]
        }
    };
    let model = started.elapsed();
    metrics::histogram!(super::metrics::INFERENCE_DURATION).record(model.as_secs_f64());
    metrics::histogram!(super::metrics::BATCH_PLANS).record(batch_plans as f64);
    metrics::histogram!(super::metrics::BATCH_REQUESTS).record(batch_requests as f64);
    metrics::counter!(super::metrics::PLANS_SCORED).increment(batch_plans as u64);
    for (pending, result) in batch.into_iter().zip(results) {
        let queue = started.duration_since(pending.enqueued);
        metrics::histogram!(super::metrics::QUEUE_DURATION).record(queue.as_secs_f64());
        let timing = BatchTiming {
            queue,
            model,
            batch_plans,
            batch_requests,
        };
        let Pending { job, reply, .. } = pending;
        let _ = reply.send(result.map(|mut output| {
            if !job.step_values {
                output.step_values = None;
            }
            JobDone {
                output,
                timing,
                plans: job.plans,
            }
        }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{BundleConfig, Preset};

    /// The request's faults are INVALID_ARGUMENT material, everything else (a stopped rollout
    /// thread, libtorch, a panic) is the server's: INTERNAL, never blamed on the client.
    #[test]
    fn only_input_errors_are_the_clients_fault() {
        let invalid =
            guarded::<()>(|| Err(crate::Error::invalid("plans.shape", "H must be in 1..=64")));
        assert!(
            matches!(invalid, Err(EngineError::Invalid(ref m)) if m.contains("plans.shape")),
            "{invalid:?}"
        );
        let stopped = guarded::<()>(|| {
            Err(crate::Error::internal(
                "rollout",
                "a rollout thread has stopped",
            ))
        });
        assert!(
            matches!(stopped, Err(EngineError::Internal(ref m)) if m.contains("rollout thread")),
            "{stopped:?}"
        );
        let torch = guarded::<()>(|| Err(crate::Error::Torch(tch::TchError::Kind("boom".into()))));
        assert!(matches!(torch, Err(EngineError::Internal(_))), "{torch:?}");
        let panicked = guarded::<()>(|| panic!("kernel panicked"));
        assert!(
            matches!(panicked, Err(EngineError::Internal(ref m)) if m.contains("kernel panicked")),
            "{panicked:?}"
        );
    }

    /// A backend with a known answer: a plan's score is its first value. Each model call
    /// reports its jobs on `calls` and then waits for the test to `release` it; a job whose
    /// first value is `POISON` fails the call it is in.
    struct Fake {
        config: BundleConfig,
        calls: mpsc::UnboundedSender<Vec<usize>>,
        release: std::sync::Mutex<std::sync::mpsc::Receiver<()>>,
    }

    const POISON: f32 = -99.0;

    impl Backend for Fake {
        fn summary(&self) -> ModelSummary {
            ModelSummary {
                config: self.config.clone(),
                parameters: 0,
                precision: crate::api::Precision::F32,
                device: "fake".into(),
            }
        }

        fn score_many(
            &self,
            jobs: &[ScoreJob<'_>],
            _with_step_values: bool,
        ) -> crate::Result<Vec<ScoreOutput>> {
            let _ = self
                .calls
                .send(jobs.iter().map(|j| j.plans.count).collect());
            let released = self.release.lock().is_ok_and(|r| r.recv().is_ok());
            if !released {
                return Err(crate::Error::internal("fake", "the test went away"));
            }
            if jobs.iter().any(|j| j.plans.values[0] == POISON) {
                return Err(crate::Error::internal("fake", "poisoned batch"));
            }
            Ok(jobs
                .iter()
                .map(|j| {
                    let len = j.plans.horizon * j.plans.action_dim;
                    let scores: Vec<f32> = (0..j.plans.count)
                        .map(|i| j.plans.values[i * len])
                        .collect();
                    ScoreOutput {
                        best_index: crate::api::argmax(&scores),
                        scores,
                        step_values: None,
                    }
                })
                .collect())
        }

        fn provoke_fault(&self) -> crate::Result<()> {
            Err(crate::Error::internal("fake", "injected fault"))
        }
    }

    struct Harness {
        engine: Engine,
        thread: EngineThread,
        config: BundleConfig,
        /// Per model call, the plan count of each of its jobs.
        calls: mpsc::UnboundedReceiver<Vec<usize>>,
        release: std::sync::mpsc::Sender<()>,
    }

    impl Harness {
        /// An engine on a fake backend, its warm-up call already released and seen.
        async fn start(max_queued_requests: usize) -> Harness {
            let config = BundleConfig::untrained(
                Preset::Tiny,
                Preset::Tiny.config(),
                vec!["cam".into()],
                2,
                1,
            );
            let (calls_tx, mut calls) = mpsc::unbounded_channel();
            let (release, release_rx) = std::sync::mpsc::channel();
            let fake = Fake {
                config: config.clone(),
                calls: calls_tx,
                release: std::sync::Mutex::new(release_rx),
            };
            release.send(()).expect("release the warm-up");
            let policy = BatchPolicy {
                max_batch_plans: 64,
                max_delay: Duration::ZERO,
            };
            let (engine, thread) =
                Engine::start_with(move || Ok(fake), policy, max_queued_requests, 1)
                    .await
                    .expect("engine");
            assert_eq!(calls.recv().await, Some(vec![16]), "one warm-up call");
            Harness {
                engine,
                thread,
                config,
                calls,
                release,
            }
        }

        /// A job of `scores.len()` plans whose scores under the fake are `scores`.
        fn job(&self, scores: &[f32]) -> Job {
            let (observation, mut plans) = synthetic_inputs(&self.config, scores.len(), 4);
            let len = plans.horizon * plans.action_dim;
            for (i, score) in scores.iter().enumerate() {
                plans.values[i * len] = *score;
            }
            Job {
                observation,
                plans,
                step_values: false,
                inject_fault: false,
            }
        }

        fn submit(
            &self,
            job: Job,
            deadline: Option<Instant>,
        ) -> tokio::task::JoinHandle<Result<JobDone, EngineError>> {
            let engine = self.engine.clone();
            tokio::spawn(async move { engine.submit(job, deadline).await })
        }

        /// Drops every handle and waits (off the runtime thread, which the batcher needs to
        /// wind down) for the model thread to end.
        async fn stop(self) {
            drop(self.release);
            drop(self.engine);
            let thread = self.thread;
            tokio::task::spawn_blocking(move || thread.join())
                .await
                .expect("join the model thread");
        }
    }

    #[tokio::test(start_paused = true)]
    async fn a_request_whose_deadline_passes_in_the_queue_is_deadline_exceeded_and_not_computed() {
        let mut h = Harness::start(16).await;
        let blocker = h.submit(h.job(&[1.0, 2.0]), None);
        assert_eq!(
            h.calls.recv().await,
            Some(vec![2]),
            "the blocker is in the model"
        );
        let late = h.submit(
            h.job(&[5.0]),
            Some(Instant::now() + Duration::from_millis(1)),
        );
        tokio::time::advance(Duration::from_millis(5)).await;
        h.release.send(()).expect("release the blocker");
        let done = blocker.await.expect("join").expect("blocker");
        assert_eq!(done.output.best_index, 1);
        assert_eq!(
            done.timing.batch_requests, 1,
            "the late request was not batched with it"
        );
        let late = late.await.expect("join");
        assert!(
            matches!(late, Err(EngineError::DeadlineExceeded)),
            "{late:?}"
        );
        assert!(
            h.calls.try_recv().is_err(),
            "the expired request never reached the model"
        );
        assert_eq!(
            tonic::Status::from(EngineError::DeadlineExceeded).code(),
            tonic::Code::DeadlineExceeded
        );
        h.stop().await;
    }

    #[tokio::test(start_paused = true)]
    async fn admission_beyond_the_bound_is_overloaded_at_once() {
        let mut h = Harness::start(1).await;
        let blocker = h.submit(h.job(&[1.0]), None);
        assert_eq!(h.calls.recv().await, Some(vec![1]));
        let started = Instant::now();
        let refused = h.engine.submit(h.job(&[1.0]), None).await;
        assert!(
            matches!(refused, Err(EngineError::Overloaded { limit: 1 })),
            "{refused:?}"
        );
        assert_eq!(
            started.elapsed(),
            Duration::ZERO,
            "refused without waiting (paused clock)"
        );
        assert_eq!(
            tonic::Status::from(EngineError::Overloaded { limit: 1 }).code(),
            tonic::Code::ResourceExhausted
        );
        h.release.send(()).expect("release");
        blocker.await.expect("join").expect("blocker");
        let again = h.submit(h.job(&[3.0, 7.0, 5.0]), None);
        h.release.send(()).expect("release");
        let done = again
            .await
            .expect("join")
            .expect("admitted again once the slot is free");
        assert_eq!(done.output.best_index, 1);
        h.stop().await;
    }

    #[tokio::test(start_paused = true)]
    async fn requests_that_arrive_while_the_model_runs_form_the_next_batch_together() {
        let mut h = Harness::start(16).await;
        let first = h.submit(h.job(&[0.0]), None);
        assert_eq!(h.calls.recv().await, Some(vec![1]));
        let a = h.submit(h.job(&[1.0, 9.0, 3.0]), None);
        let b = h.submit(h.job(&[8.0, 2.0]), None);
        tokio::task::yield_now().await;
        h.release.send(()).expect("release the first");
        assert_eq!(
            h.calls.recv().await,
            Some(vec![3, 2]),
            "both queued requests in one call"
        );
        h.release.send(()).expect("release the batch");
        first.await.expect("join").expect("first");
        let (a, b) = (
            a.await.expect("join").expect("a"),
            b.await.expect("join").expect("b"),
        );
        assert_eq!(
            (a.output.best_index, b.output.best_index),
            (1, 0),
            "each job gets its own argmax"
        );
        assert_eq!((a.timing.batch_requests, a.timing.batch_plans), (2, 5));
        assert_eq!(a.plans.count, 3, "the request's plans come back with it");
        h.stop().await;
    }

    #[tokio::test(start_paused = true)]
    async fn a_failing_batch_is_retried_request_by_request_and_only_the_bad_one_fails() {
        let mut h = Harness::start(16).await;
        let first = h.submit(h.job(&[0.0]), None);
        assert_eq!(h.calls.recv().await, Some(vec![1]));
        let good = h.submit(h.job(&[4.0, 6.0]), None);
        let bad = h.submit(h.job(&[POISON, 1.0]), None);
        tokio::task::yield_now().await;
        h.release.send(()).expect("release the first");
        assert_eq!(h.calls.recv().await, Some(vec![2, 2]), "batched together");
        h.release.send(()).expect("the batch fails");
        assert_eq!(h.calls.recv().await, Some(vec![2]), "retried alone");
        h.release.send(()).expect("the good one alone");
        assert_eq!(h.calls.recv().await, Some(vec![2]), "retried alone");
        h.release.send(()).expect("the bad one alone");
        first.await.expect("join").expect("first");
        assert_eq!(
            good.await.expect("join").expect("good").output.best_index,
            1
        );
        let bad = bad.await.expect("join");
        assert!(
            matches!(bad, Err(EngineError::Internal(ref m)) if m.contains("poisoned")),
            "{bad:?}"
        );
        h.stop().await;
    }
}
