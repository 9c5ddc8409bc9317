//! The crate's error type: every failure names what was wrong (the file, the tensor, the field,
//! the bound and the value received), so a user can fix the input without reading the code.

use std::path::PathBuf;

/// Everything that can go wrong in lps's library code.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file involved.
        path: PathBuf,
        /// What the operating system said.
        #[source]
        source: std::io::Error,
    },
    /// A bundle's config file is missing, unparsable or inconsistent.
    #[error("{path}: invalid model config: {reason}")]
    Config {
        /// The config file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A weights file does not match the model its config describes.
    #[error("{path}: {reason}")]
    Weights {
        /// The weights file.
        path: PathBuf,
        /// What is wrong, naming the tensor where there is one.
        reason: String,
    },
    /// A request (observation or plans) broke one of the model's rules.
    #[error("invalid {field}: {reason}")]
    InvalidInput {
        /// Which rule.
        rule: Rule,
        /// The offending field, e.g. `plans.shape` or `observation.agentview_image`.
        field: String,
        /// The rule it broke and the value received.
        reason: String,
    },
    /// This machine or build cannot do what was asked (a CUDA device on a CPU-only machine).
    #[error("{what}: {reason}")]
    Unsupported {
        /// What was asked for.
        what: String,
        /// Why it cannot be done here.
        reason: String,
    },
    /// libtorch itself failed.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// A data file (HDF5, frame folders, a decision log) lacks what was asked for or holds
    /// something malformed.
    #[error(transparent)]
    Data(#[from] DataError),
    /// A command's options, or a file an option names, cannot be used: a bound, a combination,
    /// an empty token file. The operator's to fix; names the option.
    #[error("{what}: {reason}")]
    Usage {
        /// The option or the file, e.g. `--horizon` or `the token file t.txt`.
        what: String,
        /// What is wrong and what would do.
        reason: String,
    },
    /// A service lps calls (a policy sampler, a steering server) was unreachable or answered
    /// with something unusable.
    #[error("{peer}: {reason}")]
    Remote {
        /// The service and its address, e.g. `policy sampler 127.0.0.1:50061`.
        peer: String,
        /// What went wrong.
        reason: String,
    },
    /// A fault inside lps (a stopped rollout thread, a bundle the fused rollout cannot use, a
    /// broken internal invariant): not the request's fault, so the service answers INTERNAL.
    #[error("internal error in {part}: {reason}")]
    Internal {
        /// Where it happened, e.g. `rollout`.
        part: String,
        /// What went wrong.
        reason: String,
    },
}

impl Error {
    /// Shorthand for an [`Error::InvalidInput`].
    pub fn invalid(rule: Rule, field: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::InvalidInput {
            rule,
            field: field.into(),
            reason: reason.into(),
        }
    }
}

impl Error {
    /// Shorthand for an [`Error::Usage`].
    pub fn usage(what: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::Usage {
            what: what.into(),
            reason: reason.into(),
        }
    }

    /// Shorthand for an [`Error::Remote`].
    pub fn remote(peer: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::Remote {
            peer: peer.into(),
            reason: reason.into(),
        }
    }

    /// Shorthand for an [`Error::Data`]: `key` of `file` is unusable for `reason`.
    pub fn data(
        file: impl Into<String>,
        key: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        Error::Data(DataError::new(file, key, reason))
    }

    /// An episode lacks data a command needs (`what`: `actions`, `rewards`, ...).
    pub fn missing(episode: &str, what: &str) -> Self {
        Error::data(episode, what, format!("the episode has no {what}"))
    }

    /// An output lps makes (an image, a report) could not be written to `path`.
    pub fn unwritable(path: &std::path::Path, e: impl std::fmt::Display) -> Self {
        Error::usage(path.display().to_string(), format!("cannot write: {e}"))
    }

    /// Shorthand for an [`Error::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// Shorthand for an [`Error::Internal`].
    pub fn internal(part: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::Internal {
            part: part.into(),
            reason: reason.into(),
        }
    }
}

/// The error of every data reader: the file, the key, and what was wrong.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {key}: {reason}")]
pub struct DataError {
    /// The file.
    pub file: String,
    /// The key (HDF5 path or frame file).
    pub key: String,
    /// What was wrong and what was expected.
    pub reason: String,
}

impl DataError {
    /// Builds an error.
    pub fn new(file: impl Into<String>, key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            file: file.into(),
            key: key.into(),
            reason: reason.into(),
        }
    }
}

/// The crate's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Which rule a request broke: one variant per rule, named in errors and counted in
/// `lps_invalid_requests_total{rule}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Rule {
    /// A required field is absent.
    Missing,
    /// A shape is malformed (wrong rank, negative or zero sizes).
    Shape,
    /// More plans than the server allows per request.
    TooManyPlans,
    /// The plan horizon H is outside the model's range.
    Horizon,
    /// The action dim A is not the model's.
    ActionDim,
    /// A tensor's dtype is not float32.
    Dtype,
    /// A tensor's or image's byte length does not match its shape.
    ByteLength,
    /// A value is NaN or infinite.
    NotFinite,
    /// A camera is unknown, given twice or missing.
    Camera,
    /// An image is undecodable, or its size is out of bounds.
    Image,
    /// The history is longer than the model's context, or malformed.
    History,
    /// The request's images declare more pixels in all than the server allows per request.
    TooManyPixels,
    /// Proprioception is missing, has the wrong number of values, or was sent to a bundle
    /// that reads none.
    Proprio,
    /// A compute budget (`work_fraction`) is negative or not finite.
    WorkFraction,
    /// A compute budget in milliseconds (`compute_budget_ms`) is negative or not finite, or
    /// was sent together with a `work_fraction`.
    ComputeBudget,
    /// A `ReportOutcome` names a decision this server did not log.
    UnknownDecision,
    /// A `ReportOutcome`'s reward is not finite, or its executed plan is not one of the
    /// decision's.
    Outcome,
}

impl Rule {
    /// The snake_case name used in error messages and the metric label.
    pub fn name(self) -> &'static str {
        match self {
            Rule::Missing => "missing",
            Rule::Shape => "shape",
            Rule::TooManyPlans => "too_many_plans",
            Rule::Horizon => "horizon",
            Rule::ActionDim => "action_dim",
            Rule::Dtype => "dtype",
            Rule::ByteLength => "byte_length",
            Rule::NotFinite => "not_finite",
            Rule::Camera => "camera",
            Rule::Image => "image",
            Rule::History => "history",
            Rule::TooManyPixels => "too_many_pixels",
            Rule::Proprio => "proprio",
            Rule::WorkFraction => "work_fraction",
            Rule::ComputeBudget => "compute_budget_ms",
            Rule::UnknownDecision => "unknown_decision",
            Rule::Outcome => "outcome",
        }
    }

    /// Every rule (for zero-initialized metrics).
    pub const ALL: [Rule; 17] = [
        Rule::Missing,
        Rule::Shape,
        Rule::TooManyPlans,
        Rule::Horizon,
        Rule::ActionDim,
        Rule::Dtype,
        Rule::ByteLength,
        Rule::NotFinite,
        Rule::Camera,
        Rule::Image,
        Rule::History,
        Rule::TooManyPixels,
        Rule::Proprio,
        Rule::WorkFraction,
        Rule::ComputeBudget,
        Rule::UnknownDecision,
        Rule::Outcome,
    ];
}
