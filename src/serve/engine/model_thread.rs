//! The model thread: it loads the backend, runs the warm-up calls, then scores each batch the
//! batcher hands it (budgets in milliseconds resolved first, a failed batch retried job by job)
//! and answers every job with its scores and timing, keeping the cost model current.

use super::cost;
use super::{BatchTiming, EngineError, JobDone, Running};
use crate::api::{Backend, ModelSummary, ScoreJob, ScoreOutput, Shrink, synthetic_inputs};
use std::panic::{AssertUnwindSafe, catch_unwind};
use tokio::sync::{mpsc, oneshot};
use tokio::time::Instant;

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

/// The synthetic requests run before the engine reports ready.
pub(super) struct Warmup {
    pub(super) requests: usize,
    pub(super) plans: usize,
}

pub(super) fn model_thread<B: Backend, F: FnOnce() -> crate::Result<B>>(
    load: F,
    warmup: Warmup,
    ready: oneshot::Sender<crate::Result<(ModelSummary, Option<Shrink>)>>,
    batches: std::sync::mpsc::Receiver<Vec<Running>>,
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
    let job = match ScoreJob::check(&observation, &plans, &summary.config) {
        Ok(job) => job,
        Err(e) => {
            let _ = ready.send(Err(crate::Error::internal(
                "warm-up request",
                e.to_string(),
            )));
            return;
        }
    };
    let mut costs = cost::CostModel::default();
    for _ in 0..warmup.requests {
        let started = Instant::now();
        if let Err(e) = guarded(|| backend.score_many(std::slice::from_ref(&job), false)) {
            let reason = format!("failed: {e}");
            let _ = ready.send(Err(crate::Error::internal("warm-up request", reason)));
            return;
        }
        costs.observe(plans.count * plans.horizon, started.elapsed().as_secs_f64());
    }
    if ready.send(Ok((summary, backend.shrinker()))).is_err() {
        return;
    }
    while let Ok(batch) = batches.recv() {
        run_batch(&backend, batch, &mut costs);
        if done.send(()).is_err() {
            break;
        }
    }
}

/// Runs `f`, turning a libtorch panic into an error so the thread survives it.
pub(super) fn guarded<T>(f: impl FnOnce() -> crate::Result<T>) -> Result<T, EngineError> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(value)) => Ok(value),
        Ok(Err(crate::Error::InvalidInput {
            rule,
            field,
            reason,
        })) => Err(EngineError::Invalid {
            rule,
            message: format!("invalid {field}: {reason}"),
        }),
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

/// Turns each job's budget in milliseconds into the work fraction that fits it under `costs`
/// (none: exact, when the exact rollout fits); returns, per job, the model time the exact fit
/// predicts for the work chosen (seconds, unscaled by the budgeted calls' overrun).
fn resolve_budgets(batch: &mut [Running], costs: &cost::CostModel) -> Vec<Option<f64>> {
    let overrun = costs.overrun();
    batch
        .iter_mut()
        .map(|pending| {
            let budget = pending.job.budget_ms?;
            let plans = pending.job.input.plans();
            let (b, h) = (plans.count, plans.horizon);
            let exact = (b * h) as f64;
            // Before any call was timed (a server with no warm-up), the budget cannot be
            // judged: score exactly, predicting nothing.
            let cost = costs.cost()?;
            // A budget that covers the exact call is exact; a smaller one is shared out as
            // budgeted calls really run (`overrun` times the fit).
            let fraction = if cost.seconds(exact) <= budget.seconds() {
                None
            } else {
                cost.fraction_within(budget.seconds() / overrun, exact)
                    .and_then(crate::api::WorkFraction::computed)
            };
            pending.job.input.set_work_fraction(fraction);
            let work = fraction.map_or(exact, |f| {
                crate::api::budget::work(&crate::api::budget::schedule(b, h, f.get())) as f64
            });
            Some(cost.seconds(work))
        })
        .collect()
}

fn run_batch<B: Backend>(backend: &B, mut batch: Vec<Running>, costs: &mut cost::CostModel) {
    let predicted = resolve_budgets(&mut batch, costs);
    // Only calls that scored every job exactly teach the cost model what exact work costs.
    let all_exact = batch.iter().all(|p| {
        let asks = p.job.input.asks();
        asks.work_fraction.is_none() && !asks.frames
    });
    let plan_steps: usize = batch
        .iter()
        .map(|p| p.job.input.plans().count * p.job.input.plans().horizon)
        .sum();
    let started = Instant::now();
    let batch_plans: usize = batch.iter().map(|p| p.job.input.plans().count).sum();
    let batch_requests = batch.len();
    let with_steps = batch.iter().any(|p| p.job.step_values);
    let jobs: Vec<ScoreJob<'_>> = batch.iter().map(|p| p.job.input.job()).collect();
    let any_fault = batch.iter().any(|p| p.job.inject_fault);
    let results: Vec<Result<ScoreOutput, EngineError>> = match guarded(|| {
        score_jobs(backend, &jobs, any_fault, with_steps)
    }) {
        Ok(outputs) => outputs.into_iter().map(Ok).collect(),
        // One bad request must not fail its neighbours: retry each alone.
        Err(e) if jobs.len() > 1 => {
            metrics::counter!(crate::serve::metrics::MODEL_FAILURES, "scope" => "batch")
                .increment(1);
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
                        metrics::counter!(crate::serve::metrics::MODEL_FAILURES, "scope" => "request")
                            .increment(1);
                    }
                })
                .collect()
        }
        Err(e) => {
            metrics::counter!(crate::serve::metrics::MODEL_FAILURES, "scope" => "request")
                .increment(1);
            vec![Err(e)]
        }
    };
    let model = started.elapsed();
    // The overrun the budgets were shared out by, for the answers' predictions.
    let overrun = costs.overrun();
    if results.iter().all(Result::is_ok) {
        if all_exact {
            costs.observe(plan_steps, model.as_secs_f64());
        } else if let ([pending], [Some(predicted)]) = (batch.as_slice(), predicted.as_slice()) {
            // A budgeted call alone: what it took against what the exact fit predicted.
            if pending.job.input.asks().work_fraction.is_some() {
                costs.observe_budgeted(*predicted, model.as_secs_f64());
            }
        }
    }
    metrics::histogram!(crate::serve::metrics::INFERENCE_DURATION).record(model.as_secs_f64());
    metrics::histogram!(crate::serve::metrics::BATCH_PLANS).record(batch_plans as f64);
    metrics::histogram!(crate::serve::metrics::BATCH_REQUESTS).record(batch_requests as f64);
    metrics::counter!(crate::serve::metrics::PLANS_SCORED).increment(batch_plans as u64);
    for ((pending, result), predicted_s) in batch.into_iter().zip(results).zip(predicted) {
        let queue = started.duration_since(pending.enqueued);
        metrics::histogram!(crate::serve::metrics::QUEUE_DURATION).record(queue.as_secs_f64());
        let timing = BatchTiming {
            queue,
            model,
            batch_plans,
            batch_requests,
        };
        let Running { job, reply, .. } = pending;
        let _ = reply.send(result.map(|mut output| {
            if !job.step_values {
                output.step_values = None;
            }
            if let Some(work) = output.work.as_mut() {
                work.predicted_ms = predicted_s.map(|s| (s * overrun * 1e3) as f32);
            }
            JobDone {
                output,
                timing,
                plans: job.input.into_plans(),
                charge: job.charge,
            }
        }));
    }
}
