//! The error type of `hms-sim`.

use std::path::PathBuf;

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, SimError>;

/// What can go wrong writing a simulated corpus.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// Reading or writing a file failed, or the output folder is refused.
    #[error("{path}: {detail}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What failed.
        detail: String,
    },
    /// A parameter is out of range.
    #[error("invalid parameter {name} = {value}: {why}")]
    Parameter {
        /// Parameter name.
        name: &'static str,
        /// Its value.
        value: String,
        /// The allowed range.
        why: &'static str,
    },
}
