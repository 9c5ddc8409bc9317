//! What a call carries beside its message (when its headers arrived, the deadline that follows
//! from them and the client's `grpc-timeout`, the fault-drill flag) and what is recorded of it
//! once answered (the request metrics, by rule for refused input, and a log line).

use super::metrics as m;
use std::time::{Duration, Instant};
use tonic::{Code, Request, Status};

/// How much earlier than the client's deadline the handler answers DEADLINE_EXCEEDED itself.
/// tonic's own timeout layer answers CANCELLED at the exact deadline (and it polls the handler
/// first), so answering a little earlier gives the client the right status code.
pub const DEADLINE_MARGIN: Duration = Duration::from_millis(2);

/// When the request's headers reached the server (set by a layer in front of the service), so
/// a deadline counts from the same moment tonic's own timer does, not from the end of decoding.
#[derive(Debug, Clone, Copy)]
pub struct Arrival(pub tokio::time::Instant);

/// Stamps every HTTP request with its [`Arrival`].
pub fn stamp_arrival<B>(
    mut request: tonic::codegen::http::Request<B>,
) -> tonic::codegen::http::Request<B> {
    request
        .extensions_mut()
        .insert(Arrival(tokio::time::Instant::now()));
    request
}

/// The handler's deadline: arrival + the `grpc-timeout` header (`<digits><H|M|S|m|u|n>`),
/// less [`DEADLINE_MARGIN`].
pub fn deadline_of<T>(request: &Request<T>) -> Option<tokio::time::Instant> {
    let value = request.metadata().get("grpc-timeout")?.to_str().ok()?;
    let (digits, unit) = value.split_at(value.len().checked_sub(1)?);
    let amount: u64 = digits.parse().ok()?;
    let timeout = match unit {
        "H" => Duration::from_secs(amount.saturating_mul(3600)),
        "M" => Duration::from_secs(amount.saturating_mul(60)),
        "S" => Duration::from_secs(amount),
        "m" => Duration::from_millis(amount),
        "u" => Duration::from_micros(amount),
        "n" => Duration::from_nanos(amount),
        _ => return None,
    };
    let arrival = request
        .extensions()
        .get::<Arrival>()
        .map(|a| a.0)
        .unwrap_or_else(tokio::time::Instant::now);
    arrival.checked_add(timeout.saturating_sub(DEADLINE_MARGIN))
}

/// Whether the request carries the fault-drill metadata (honoured only when the server allows it).
pub fn wants_fault<T>(request: &Request<T>) -> bool {
    request.metadata().contains_key("lps-inject-fault")
}

/// The error taxonomy as the metrics see it: whose fault an answer's `code` says it was.
/// INVALID_ARGUMENT is the client's input; INTERNAL the server's own fault (never the
/// client's); the rest are limits and states a client can retry against.
pub fn error_type(code: Code) -> Option<&'static str> {
    Some(match code {
        Code::Ok => return None,
        Code::InvalidArgument | Code::OutOfRange => "invalid_input",
        Code::Internal | Code::DataLoss | Code::Unknown => "server_fault",
        Code::ResourceExhausted => "overloaded",
        Code::DeadlineExceeded => "deadline",
        Code::Unavailable => "unavailable",
        Code::Unauthenticated | Code::PermissionDenied => "unauthenticated",
        Code::Cancelled => "cancelled",
        _ => "other",
    })
}

/// Counts and times a finished call of `method`, by status and error type (and by rule for
/// refused input), and logs it.
pub fn record<T>(method: &'static str, started: Instant, result: &Result<T, Status>) {
    let code = match result {
        Ok(_) => Code::Ok,
        Err(status) => status.code(),
    };
    let elapsed = started.elapsed();
    metrics::counter!(m::REQUESTS, "method" => method, "status" => format!("{code:?}"))
        .increment(1);
    if let Some(error_type) = error_type(code) {
        metrics::counter!(m::ERRORS, "method" => method, "error_type" => error_type).increment(1);
    }
    if let Err(status) = result
        && let Some(rule) = status
            .metadata()
            .get(super::validate::RULE_METADATA)
            .and_then(|v| v.to_str().ok())
    {
        let rule = crate::api::rules::Rule::ALL
            .into_iter()
            .find(|r| r.name() == rule)
            .map_or("unknown", |r| r.name());
        metrics::counter!(m::INVALID, "method" => method, "rule" => rule).increment(1);
    }
    metrics::histogram!(m::REQUEST_DURATION, "method" => method).record(elapsed.as_secs_f64());
    match result {
        Ok(_) => {
            tracing::debug!(method, status = ?code, ms = elapsed.as_secs_f64() * 1e3, "request")
        }
        Err(status) => {
            tracing::warn!(method, status = ?code, reason = status.message(), "request failed")
        }
    }
}
