//! What every Score and Steer answer carries beside its scores: the confidence of its choice
//! (`api::confidence`, plus the data similarity of a bundle with a data bank and the chosen
//! plan's distance to the recorded actions under the action prior) and its id in the
//! decision log.

use super::decision_log::Snapshot;
use super::engine::JobDone;
use super::metrics as m;
use super::proto;

/// When answers say `fallback` (the server's `--fallback-below` and
/// `--fallback-similarity-below`).
#[derive(Debug, Clone, Copy)]
pub struct FallbackRule {
    /// Relative margin below which an answer falls back (0: never).
    pub margin_below: f32,
    /// Similarity to the data below which, for every plan, an answer falls back.
    pub similarity_below: Option<f32>,
}

/// The answer's confidence, recorded in the confidence histogram and the fallback counter.
pub fn confidence(
    rule: FallbackRule,
    method: &'static str,
    output: &crate::api::ScoreOutput,
) -> proto::Confidence {
    let mut c = crate::api::confidence(&output.scores, rule.margin_below);
    let similarity = output.similarity.as_deref();
    if let (Some(below), Some(s)) = (rule.similarity_below, similarity) {
        c.fallback |= s.iter().all(|&v| v < below);
    }
    metrics::histogram!(m::CONFIDENCE, "method" => method).record(c.relative_margin as f64);
    if c.fallback {
        metrics::counter!(m::FALLBACKS, "method" => method).increment(1);
    }
    proto::Confidence {
        margin: c.margin,
        relative_margin: c.relative_margin,
        fallback: c.fallback,
        data_similarity: similarity.and_then(|s| s.get(output.best_index).copied()),
        action_distance: output
            .action_distance
            .as_deref()
            .and_then(|d| d.get(output.best_index).copied()),
    }
}

/// Logs an answered decision when the log is on; its id, else 0.
pub fn log_decision(
    log: Option<&super::decision_log::DecisionLog>,
    snapshot: Option<Snapshot>,
    done: &JobDone,
    confidence: &proto::Confidence,
) -> u64 {
    match (log, snapshot) {
        (Some(log), Some(snapshot)) => log.record(
            snapshot,
            &done.plans,
            &done.output.scores,
            done.output.best_index,
            confidence,
        ),
        _ => 0,
    }
}
