//! The error of every data reader: the file, the key, and what was wrong.

/// A data error naming where and what.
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
