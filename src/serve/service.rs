//! The `lps.v1.Steering` gRPC service: validation at the edge, the engine behind it, timing
//! and metrics on every answer. Nothing here touches tch.

use super::answer;
use super::call::{deadline_of, record, wants_fault};
use super::decision_log::Snapshot;
use super::engine::{Engine, EngineError, JobDone};
use super::metrics as m;
use super::proto::{self, steering_server::Steering};
use super::validate::{self, Limits};
use std::sync::{Arc, OnceLock};
use std::time::Instant;
use tonic::{Code, Request, Response, Status};

/// What the service needs once the model is loaded.
pub struct Ready {
    /// The model.
    pub engine: Engine,
    /// Request bounds.
    pub limits: Limits,
    /// The `GetModelInfo` answer.
    pub info: proto::ModelInfo,
    /// When answers carry `fallback`.
    pub fallback: super::answer::FallbackRule,
    /// The bundle's config, shared with the decoding tasks without a copy per request.
    pub config: Arc<crate::config::BundleConfig>,
    /// Admission by bytes: every request's declared sizes are charged here before decoding.
    pub budget: super::budget::MemoryBudget,
    /// Where requests over [`LARGE_DECODE_BYTES`] are decoded (a few background-priority
    /// threads). Smaller ones decode on tokio's blocking pool. Both are off the IO threads, so
    /// one large image cannot stall other RPCs (health included).
    pub large_decoders: super::decoders::LargeDecoders,
    /// The decision log (`--decision-log`), when on.
    pub decisions: Option<Arc<super::decision_log::DecisionLog>>,
}

/// The service; UNAVAILABLE until [`SteeringService::set_ready`] is called.
#[derive(Clone, Default)]
pub struct SteeringService {
    ready: Arc<OnceLock<Ready>>,
}

impl From<EngineError> for Status {
    fn from(e: EngineError) -> Self {
        if let EngineError::Invalid { rule, message } = e {
            return super::validate::invalid_status(rule, message);
        }
        let code = match e {
            EngineError::Overloaded { .. } => Code::ResourceExhausted,
            EngineError::DeadlineExceeded => Code::DeadlineExceeded,
            EngineError::ShuttingDown => Code::Unavailable,
            EngineError::Invalid { .. } => Code::InvalidArgument,
            EngineError::Internal(_) => Code::Internal,
        };
        Status::new(code, e.to_string())
    }
}

/// Requests charged more than this decode on [`Ready::large_decoders`]; smaller ones decode
/// at once on the blocking pool.
pub const LARGE_DECODE_BYTES: u64 = 4 << 20;

fn timing(done: &JobDone, started: Instant) -> proto::Timing {
    proto::Timing {
        queue_seconds: done.timing.queue.as_secs_f64(),
        model_seconds: done.timing.model.as_secs_f64(),
        total_seconds: started.elapsed().as_secs_f64(),
        batch_plans: done.timing.batch_plans as u32,
        batch_requests: done.timing.batch_requests as u32,
    }
}

impl SteeringService {
    /// Makes the service answer with `ready`'s model.
    pub fn set_ready(&self, ready: Ready) {
        let _ = self.ready.set(ready);
    }

    fn ready(&self) -> Result<&Ready, Status> {
        self.ready.get().ok_or_else(|| {
            Status::unavailable("the model is still loading or warming up; retry shortly")
        })
    }

    async fn run(
        &self,
        observation: Option<proto::Observation>,
        plans: Option<proto::Tensor>,
        asked: Asked,
        deadline: Option<tokio::time::Instant>,
        inject_fault: bool,
    ) -> Result<(JobDone, Option<Snapshot>), Status> {
        let ready = self.ready()?;
        let asks = crate::api::Asks {
            work_fraction: validate::work_fraction(asked.work_fraction)?,
            frames: asked.frames,
        };
        let budget_ms = validate::budget_ms(asked.budget_ms, asked.work_fraction)?;
        // Charged from the headers before any pixel is decoded; the charge then lives with the
        // job (freed the moment a queued job's request gives up) and with the decoding task if
        // that outlives a cancelled handler.
        let declared = super::budget::declared(observation.as_ref(), plans.as_ref());
        validate::check_declared_pixels(declared.pixels, &ready.limits)?;
        // An Imagine answer's frames are charged with the request, before anything is decoded.
        let answer_bytes = if asked.frames {
            super::budget::imagined_bytes(
                plans.as_ref(),
                ready.config.cameras.len(),
                ready.config.model.image_size as usize,
            )
        } else {
            0
        };
        let charge = ready
            .budget
            .try_charge(declared.bytes + answer_bytes)
            .map_err(|e| {
                metrics::counter!(m::DROPPED, "reason" => "memory").increment(1);
                Status::resource_exhausted(e.to_string())
            })?;
        let config = Arc::clone(&ready.config);
        let limits = ready.limits.clone();
        let shrink = ready.engine.shrinker();
        // The charge travels with the decoding work, so a handler cancelled meanwhile does not
        // give back bytes that the decoder still holds.
        let decode = move || {
            let job = validate::job(
                observation.as_ref(),
                plans.as_ref(),
                asked.step_values,
                asks,
                &config,
                &limits,
            )
            .and_then(|mut job| {
                if let Some(shrink) = shrink {
                    job.input
                        .shrink_images(shrink, config.model.image_size as usize)
                        .map_err(|e| {
                            Status::internal(format!("shrinking the request's images: {e}"))
                        })?;
                }
                Ok(job)
            });
            drop(observation);
            drop(plans);
            (job, charge)
        };
        // Large decodes run on the few background-priority decoding threads, so they cannot
        // take every core; small ones (a model-size frame) never wait behind them.
        let decoded = if declared.bytes > LARGE_DECODE_BYTES {
            ready
                .large_decoders
                .run(decode)
                .await
                .map_err(|e| e.to_string())
        } else {
            tokio::task::spawn_blocking(decode)
                .await
                .map_err(|e| e.to_string())
        };
        let (job, mut charge) =
            decoded.map_err(|e| Status::internal(format!("request decoding failed: {e}")))?;
        let mut job = job?;
        // What the queued job holds from now on: model-size frames and the plans.
        charge.shrink_to(super::budget::retained_bytes(&job.input) + answer_bytes);
        job.inject_fault = inject_fault && ready.limits.allow_fault_injection;
        job.budget_ms = budget_ms;
        job.charge = Some(Arc::new(charge));
        // The frame as the model sees it, for the decision log (Imagine answers are not logged).
        let snapshot = ready
            .decisions
            .as_ref()
            .filter(|_| !asked.frames)
            .map(|_| Snapshot::of(job.input.observation()));
        let submitted = ready.engine.submit(job, deadline);
        let done = match deadline {
            // Giving up drops the request's reply channel and frees its queued job: the
            // batcher then skips it uncomputed.
            Some(deadline) => match tokio::time::timeout_at(deadline, submitted).await {
                Ok(result) => result?,
                Err(_) => return Err(EngineError::DeadlineExceeded.into()),
            },
            None => submitted.await?,
        };
        Ok((done, snapshot))
    }

    async fn score_inner(
        &self,
        request: Request<proto::ScoreRequest>,
        started: Instant,
    ) -> Result<Response<proto::ScoreResponse>, Status> {
        let deadline = deadline_of(&request);
        let inject_fault = wants_fault(&request);
        let body = request.into_inner();
        let (done, snapshot) = self
            .run(
                body.observation,
                body.plans,
                Asked {
                    step_values: body.return_step_values,
                    work_fraction: body.work_fraction,
                    budget_ms: body.compute_budget_ms,
                    frames: false,
                },
                deadline,
                inject_fault,
            )
            .await?;
        let ready = self.ready()?;
        let confidence = answer::confidence(ready.fallback, "Score", &done.output);
        let decision_id =
            answer::log_decision(ready.decisions.as_deref(), snapshot, &done, &confidence);
        let step_values = done
            .output
            .step_values
            .as_ref()
            .map(|v| crate::wire::pack(&[done.plans.count, done.plans.horizon], v));
        Ok(Response::new(proto::ScoreResponse {
            best_index: done.output.best_index as u32,
            timing: Some(timing(&done, started)),
            step_values,
            scores: done.output.scores,
            confidence: Some(confidence),
            work: done.output.work.map(work_message),
            decision_id,
        }))
    }

    async fn steer_inner(
        &self,
        request: Request<proto::SteerRequest>,
        started: Instant,
    ) -> Result<Response<proto::SteerResponse>, Status> {
        let deadline = deadline_of(&request);
        let inject_fault = wants_fault(&request);
        let body = request.into_inner();
        let (done, snapshot) = self
            .run(
                body.observation,
                body.plans,
                Asked {
                    step_values: false,
                    work_fraction: body.work_fraction,
                    budget_ms: body.compute_budget_ms,
                    frames: false,
                },
                deadline,
                inject_fault,
            )
            .await?;
        let best = done.output.best_index;
        let ready = self.ready()?;
        let confidence = answer::confidence(ready.fallback, "Steer", &done.output);
        let decision_id =
            answer::log_decision(ready.decisions.as_deref(), snapshot, &done, &confidence);
        Ok(Response::new(proto::SteerResponse {
            best_index: best as u32,
            best_plan: Some(crate::wire::pack(
                &[done.plans.horizon, done.plans.action_dim],
                done.plans.plan(best),
            )),
            best_score: done.output.scores[best],
            timing: Some(timing(&done, started)),
            scores: done.output.scores,
            confidence: Some(confidence),
            work: done.output.work.map(work_message),
            decision_id,
        }))
    }

    async fn imagine_inner(
        &self,
        request: Request<proto::ImagineRequest>,
        started: Instant,
    ) -> Result<Response<proto::ImagineResponse>, Status> {
        let deadline = deadline_of(&request);
        let inject_fault = wants_fault(&request);
        let body = request.into_inner();
        if let Some(&count) = body.plans.as_ref().and_then(|t| t.shape.first())
            && count > MAX_IMAGINE_PLANS as i64
        {
            return Err(validate::invalid_status(
                crate::api::rules::Rule::TooManyPlans,
                format!(
                    "invalid plans: Imagine returns a picture of every step, at most {MAX_IMAGINE_PLANS} plans, got {count}"
                ),
            ));
        }
        let (mut done, _) = self
            .run(
                body.observation,
                body.plans,
                Asked {
                    step_values: true,
                    work_fraction: 0.0,
                    budget_ms: 0.0,
                    frames: true,
                },
                deadline,
                inject_fault,
            )
            .await?;
        let (b, h) = (done.plans.count, done.plans.horizon);
        let step_values = done
            .output
            .step_values
            .as_ref()
            .map(|v| crate::wire::pack(&[b, h], v));
        let imagined = done
            .output
            .frames
            .take()
            .ok_or_else(|| Status::internal("the model returned no imagined frames"))?;
        let frames = tokio::task::spawn_blocking(move || {
            super::imagined_png::encode_frames(&imagined, b, h)
        })
        .await
        .map_err(|e| Status::internal(format!("encoding the imagined frames failed: {e}")))??;
        Ok(Response::new(proto::ImagineResponse {
            frames,
            step_values,
            timing: Some(timing(&done, started)),
            scores: done.output.scores,
        }))
    }
}

#[tonic::async_trait]
impl Steering for SteeringService {
    async fn score(
        &self,
        request: Request<proto::ScoreRequest>,
    ) -> Result<Response<proto::ScoreResponse>, Status> {
        let started = Instant::now();
        let result = self.score_inner(request, started).await;
        record("Score", started, &result);
        result
    }

    async fn steer(
        &self,
        request: Request<proto::SteerRequest>,
    ) -> Result<Response<proto::SteerResponse>, Status> {
        let started = Instant::now();
        let result = self.steer_inner(request, started).await;
        record("Steer", started, &result);
        result
    }

    async fn imagine(
        &self,
        request: Request<proto::ImagineRequest>,
    ) -> Result<Response<proto::ImagineResponse>, Status> {
        let started = Instant::now();
        let result = self.imagine_inner(request, started).await;
        record("Imagine", started, &result);
        result
    }

    async fn report_outcome(
        &self,
        request: Request<proto::OutcomeReport>,
    ) -> Result<Response<proto::OutcomeAck>, Status> {
        let started = Instant::now();
        let result = self.ready().and_then(|ready| match &ready.decisions {
            Some(log) => log
                .report(request.get_ref())
                .map(|()| Response::new(proto::OutcomeAck {})),
            None => Err(Status::failed_precondition(
                "this server keeps no decision log (start it with --decision-log DIR)",
            )),
        });
        record("ReportOutcome", started, &result);
        result
    }

    async fn get_model_info(
        &self,
        _request: Request<proto::GetModelInfoRequest>,
    ) -> Result<Response<proto::ModelInfo>, Status> {
        let started = Instant::now();
        let result = self.ready().map(|ready| Response::new(ready.info.clone()));
        record("GetModelInfo", started, &result);
        result
    }
}

/// A budgeted answer's work, as the proto says it.
fn work_message(work: crate::api::Work) -> proto::Work {
    proto::Work {
        fraction: work.fraction,
        steps_imagined: work.steps_imagined,
        predicted_ms: work.predicted_ms.unwrap_or(0.0),
    }
}

/// Most plans one `Imagine` request may carry (each comes back as `H x cameras` pictures).
pub const MAX_IMAGINE_PLANS: usize = 16;

/// What a request asks of the model beside the scores.
#[derive(Debug, Clone, Copy)]
struct Asked {
    /// The value of every imagined state.
    step_values: bool,
    /// The compute budget as sent (0: exact).
    work_fraction: f32,
    /// The compute budget in milliseconds as sent (0: none).
    budget_ms: f32,
    /// The decoded imagined frames (`Imagine`).
    frames: bool,
}
