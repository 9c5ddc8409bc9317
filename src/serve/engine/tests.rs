//! Tests of the parent module.

use super::*;
use crate::api::{ScoreJob, synthetic_inputs};
use crate::config::{BundleConfig, Preset};

/// The request's faults are INVALID_ARGUMENT material, everything else (a stopped rollout
/// thread, a libtorch or file failure, a panic) is the server's: INTERNAL, never blamed on the client.
#[test]
fn only_input_errors_are_the_clients_fault() {
    let invalid = guarded::<()>(|| {
        Err(crate::Error::invalid(
            crate::api::rules::Rule::Horizon,
            "plans.shape",
            "H must be in 1..=64",
        ))
    });
    assert!(
        matches!(invalid, Err(EngineError::Invalid { rule: crate::api::rules::Rule::Horizon, ref message }) if message.contains("plans.shape")),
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
    // Any other kind of failure (libtorch's, a file's) takes the same branch as this one.
    let io = guarded::<()>(|| {
        Err(crate::Error::io(
            "model.safetensors",
            std::io::Error::other("boom"),
        ))
    });
    assert!(
        matches!(io, Err(EngineError::Internal(ref m)) if m.contains("boom")),
        "{io:?}"
    );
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
            imagination: "mode",
        }
    }

    fn score_many(
        &self,
        jobs: &[ScoreJob<'_>],
        _with_step_values: bool,
    ) -> crate::Result<Vec<ScoreOutput>> {
        let _ = self
            .calls
            .send(jobs.iter().map(|j| j.plans().count).collect());
        let released = self.release.lock().is_ok_and(|r| r.recv().is_ok());
        if !released {
            return Err(crate::Error::internal("fake", "the test went away"));
        }
        if jobs.iter().any(|j| j.plans().values[0] == POISON) {
            return Err(crate::Error::internal("fake", "poisoned batch"));
        }
        Ok(jobs
            .iter()
            .map(|j| {
                let len = j.plans().horizon * j.plans().action_dim;
                let scores: Vec<f32> = (0..j.plans().count)
                    .map(|i| j.plans().values[i * len])
                    .collect();
                ScoreOutput {
                    best_index: crate::api::argmax(&scores),
                    scores,
                    step_values: None,
                    work: None,
                    frames: None,
                    similarity: None,
                    action_distance: None,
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
        let (engine, thread) = Engine::start_with(move || Ok(fake), policy, max_queued_requests, 1)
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
            input: Checked::new(observation, plans, &self.config).expect("valid job"),
            step_values: false,
            budget_ms: None,
            inject_fault: false,
            charge: None,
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

#[tokio::test(start_paused = true)]
async fn a_queued_request_that_gives_up_frees_its_job_at_once() {
    let mut h = Harness::start(16).await;
    let budget = crate::serve::budget::MemoryBudget::new(64 << 20);
    let blocker = h.submit(h.job(&[1.0]), None);
    assert_eq!(h.calls.recv().await, Some(vec![1]), "the model is busy");
    let mut queued = h.job(&[2.0, 3.0]);
    queued.charge = Some(Arc::new(budget.try_charge(10 << 20).expect("charge")));
    let waiting = h.submit(queued, None);
    tokio::task::yield_now().await;
    assert_eq!(budget.charged_bytes(), 10 << 20, "held while queued");
    waiting.abort();
    let _ = waiting.await;
    assert_eq!(
        budget.charged_bytes(),
        0,
        "freed when its request gave up, while the model is still busy with the blocker"
    );
    h.release.send(()).expect("release the blocker");
    blocker.await.expect("join").expect("blocker");
    assert!(
        h.calls.try_recv().is_err(),
        "the abandoned request never reached the model"
    );
    h.stop().await;
}
