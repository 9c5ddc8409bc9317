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
        rule: crate::api::rules::Rule,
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
    pub fn invalid(
        rule: crate::api::rules::Rule,
        field: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        Error::InvalidInput {
            rule,
            field: field.into(),
            reason: reason.into(),
        }
    }
}

impl Error {
    /// Shorthand for an [`Error::Internal`].
    pub fn internal(part: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::Internal {
            part: part.into(),
            reason: reason.into(),
        }
    }
}

/// The crate's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;
