//! The error type of `hms-articulatory`: messages name the setting, file, field and value.

use std::path::PathBuf;

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, InversionError>;

/// What can go wrong training, storing or applying an inversion model.
#[derive(Debug, thiserror::Error)]
pub enum InversionError {
    /// A setting is out of range.
    #[error("invalid inversion setting {name} = {value}: {why}")]
    Config {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: String,
        /// The allowed range.
        why: &'static str,
    },
    /// Training or evaluation data do not fit (columns, grids, empty sets).
    #[error("inversion data: {detail}")]
    Data {
        /// What is wrong, naming the recording (by position) and the values.
        detail: String,
    },
    /// The model was trained for other acoustic front-end settings than those given.
    #[error(
        "the inversion model was trained for front-end settings {model} but the features were made with {given}; they differ in {differences}"
    )]
    Frontend {
        /// The model's settings (JSON).
        model: String,
        /// The settings given (JSON).
        given: String,
        /// The fields that differ, with both values.
        differences: String,
    },
    /// A model file is foreign, truncated, from a newer hmsynth or inconsistent.
    #[error("{path}: {detail}")]
    Model {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// A network error (training, shapes, cancellation).
    #[error(transparent)]
    Net(#[from] hms_nets::NetError),
    /// A track error.
    #[error(transparent)]
    Track(#[from] hms_track::TrackError),
    /// Context stacking failed.
    #[error(transparent)]
    Stack(#[from] hms_stack::StackError),
    /// The speech front-end refused its settings.
    #[error(transparent)]
    Speech(#[from] hms_speech::SpeechError),
}
