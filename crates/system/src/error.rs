//! The error type of `hms-system`.

use std::path::PathBuf;

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, SystemError>;

/// What can go wrong configuring, training, storing, loading or running a system.
#[derive(Debug, thiserror::Error)]
pub enum SystemError {
    /// A configuration value is out of range.
    #[error("invalid system configuration: {field} = {value}: {why}")]
    Config {
        /// The field (dotted path, e.g. `bottleneck.position`).
        field: String,
        /// Its value.
        value: String,
        /// The allowed range.
        why: String,
    },
    /// The corpus does not fit the experiment.
    #[error("corpus: {0}")]
    Corpus(String),
    /// A speaker the bundle has no network for.
    #[error("speaker {speaker:?} is not in this system; it has: {available}")]
    UnknownSpeaker {
        /// The speaker asked for.
        speaker: String,
        /// The speakers the bundle has, comma separated.
        available: String,
    },
    /// No speaker was named, and the bundle has several and no pooled model.
    #[error("this system has {count} speakers and no pooled network; name one of: {available}")]
    SpeakerNeeded {
        /// How many speakers it has.
        count: usize,
        /// The speakers, comma separated.
        available: String,
    },
    /// A system bundle is missing, truncated, from another version or inconsistent.
    #[error("{path}: {detail}")]
    Bundle {
        /// The bundle file or folder at fault.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// Input audio or features that cannot be synthesised from.
    #[error("input: {0}")]
    Input(String),
    /// A baseline of other settings, or scores below it.
    #[error("{0}")]
    Baseline(String),
    /// The run was stopped between updates by its hooks (e.g. on Ctrl-C).
    #[error("cancelled during {stage}")]
    Cancelled {
        /// What was running.
        stage: String,
    },
    /// A step store failed.
    #[error("step store: {0}")]
    Store(String),
    /// The networks failed.
    #[error(transparent)]
    Nets(#[from] hms_nets::NetError),
    /// The speech front-end failed.
    #[error(transparent)]
    Speech(#[from] hms_speech::SpeechError),
    /// Tracks failed.
    #[error(transparent)]
    Track(#[from] hms_track::TrackError),
    /// Stacking failed.
    #[error(transparent)]
    Stack(#[from] hms_stack::StackError),
    /// Post-processing failed.
    #[error(transparent)]
    Post(#[from] hms_post::PostError),
    /// The acoustic-to-articulatory inversion failed.
    #[error(transparent)]
    Inversion(#[from] hms_articulatory::InversionError),
    /// Scoring failed.
    #[error(transparent)]
    Cca(#[from] hms_cca::CcaError),
    /// Linear algebra failed (the linear baselines).
    #[cfg(feature = "train")]
    #[error("linear algebra: {0}")]
    Linalg(#[from] ndarray_linalg::error::LinalgError),
}

impl SystemError {
    pub(crate) fn config(field: &str, value: impl ToString, why: impl ToString) -> Self {
        SystemError::Config {
            field: field.to_string(),
            value: value.to_string(),
            why: why.to_string(),
        }
    }
}
