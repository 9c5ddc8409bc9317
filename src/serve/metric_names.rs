//! The names of every lps_* series, in one place that both the recorder (`metrics`) and the
//! code that counts (`security`, `engine`, `service`, `connections`) depend on.

/// Requests answered, by `method` and gRPC `status`.
pub const REQUESTS: &str = "lps_requests_total";
/// Handler time, by `method`.
pub const REQUEST_DURATION: &str = "lps_request_duration_seconds";
/// Model time per batch.
pub const INFERENCE_DURATION: &str = "lps_inference_duration_seconds";
/// Time from admission to the start of the request's batch.
pub const QUEUE_DURATION: &str = "lps_queue_duration_seconds";
/// Plans per model call.
pub const BATCH_PLANS: &str = "lps_batch_plans";
/// Requests per model call.
pub const BATCH_REQUESTS: &str = "lps_batch_requests";
/// Requests waiting for the model.
pub const QUEUE_DEPTH: &str = "lps_queue_depth";
/// Requests dropped uncomputed, by `reason` (`deadline`, `cancelled`, `memory`: refused by the
/// byte budget).
pub const DROPPED: &str = "lps_requests_dropped_total";
/// Plans scored.
pub const PLANS_SCORED: &str = "lps_plans_scored_total";
/// Failed model calls, by `scope` (`batch`: a merged call, whose requests are then retried
/// alone; `request`: a request answered INTERNAL).
pub const MODEL_FAILURES: &str = "lps_model_failures_total";
/// RPCs refused for a missing or wrong bearer token.
pub const UNAUTHENTICATED: &str = "lps_unauthenticated_total";
/// Client connections open now.
pub const OPEN_CONNECTIONS: &str = "lps_open_connections";
/// Client connections closed by the server's bounds, by `reason` (`max_connections`, `idle`).
pub const CONNECTIONS_CLOSED: &str = "lps_connections_closed_total";
/// 1, labelled with the loaded model's preset, bundle version, trained flag, precision, device.
pub const MODEL_INFO: &str = "lps_model_info";
/// The relative margin of each answer's best plan over the median (`api::confidence`), by
/// `method`.
pub const CONFIDENCE: &str = "lps_confidence_relative_margin";
/// Answers that carried `fallback` (relative margin below `--fallback-below`), by `method`.
pub const FALLBACKS: &str = "lps_fallbacks_total";
/// Requests answered with an error, by `method` and `error_type` (one of [`ERROR_TYPES`], as
/// `serve::call::error_type` reads the status): whose fault it was (the client's input, the
/// server's own) or which limit answered.
pub const ERRORS: &str = "lps_errors_total";
/// The `error_type` label values of [`ERRORS`].
pub const ERROR_TYPES: [&str; 8] = [
    "invalid_input",
    "server_fault",
    "overloaded",
    "deadline",
    "unavailable",
    "unauthenticated",
    "cancelled",
    "other",
];
/// Requests answered INVALID_ARGUMENT, by `method` and the broken `rule` (`api::rules::Rule`).
pub const INVALID: &str = "lps_invalid_requests_total";
/// Bytes charged to requests now by the memory budget (`serve::budget`).
pub const MEMORY_CHARGED: &str = "lps_memory_charged_bytes";
/// The memory budget, bytes.
pub const MEMORY_BUDGET: &str = "lps_memory_budget_bytes";
/// Decisions written to the decision log (`lps serve --decision-log`).
pub const DECISIONS_LOGGED: &str = "lps_decisions_logged_total";
/// Decisions not logged, by `reason` (`queue_full`: the writer fell behind; `write`: the file
/// could not be written).
pub const DECISIONS_DROPPED: &str = "lps_decisions_dropped_total";
/// Outcomes accepted by `ReportOutcome`.
pub const OUTCOMES_REPORTED: &str = "lps_outcomes_reported_total";
