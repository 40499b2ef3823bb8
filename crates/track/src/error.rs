//! The error type of `hms-track`: every message names the offending field and value.

use std::path::PathBuf;

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, TrackError>;

/// What can go wrong when building, combining or storing tracks.
#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    /// The frame rate is not a finite positive number.
    #[error("frame rate must be finite and > 0, got {rate:?}")]
    BadRate {
        /// The rejected rate in frames per second.
        rate: f64,
    },
    /// The start time is not finite.
    #[error("start time must be finite, got {start:?}")]
    BadStart {
        /// The rejected start time in seconds.
        start: f64,
    },
    /// The number of column names does not match the number of columns.
    #[error("{names} column names given for {columns} columns")]
    NameCount {
        /// Names given.
        names: usize,
        /// Columns in the data.
        columns: usize,
    },
    /// A column name is empty.
    #[error("column {index} has an empty name")]
    EmptyName {
        /// Index of the unnamed column.
        index: usize,
    },
    /// Two columns share a name.
    #[error("column name {name:?} appears twice (columns {first} and {second})")]
    DuplicateName {
        /// The repeated name.
        name: String,
        /// First column with it.
        first: usize,
        /// Second column with it.
        second: usize,
    },
    /// A value is NaN or infinite.
    #[error("non-finite value {value} in column {column:?} at frame {frame}")]
    NonFinite {
        /// Column name.
        column: String,
        /// Frame index.
        frame: usize,
        /// The value found.
        value: f64,
    },
    /// A requested column does not exist.
    #[error("no column {name:?}; the track has: {available}")]
    UnknownColumn {
        /// The requested name.
        name: String,
        /// Comma-separated list of existing names.
        available: String,
    },
    /// A column index is out of range.
    #[error("column index {index} out of range for a track of {columns} columns")]
    ColumnIndex {
        /// The requested index.
        index: usize,
        /// Columns in the track.
        columns: usize,
    },
    /// A frame range is out of range or empty.
    #[error("frame range {start}..{end} is invalid for a track of {frames} frames")]
    FrameRange {
        /// Range start.
        start: usize,
        /// Range end (exclusive).
        end: usize,
        /// Frames in the track.
        frames: usize,
    },
    /// Tracks that must share a time grid do not.
    #[error("tracks are not on the same time grid: {detail}")]
    GridMismatch {
        /// What differs, with the values.
        detail: String,
    },
    /// Tracks do not overlap in time at all.
    #[error("tracks do not overlap in time: {detail}")]
    NoOverlap {
        /// The time spans involved.
        detail: String,
    },
    /// An operation needs at least one frame, track or column.
    #[error("{what} is empty")]
    Empty {
        /// What was empty.
        what: String,
    },
    /// A filter window (delta or smoothing) is not usable.
    #[error("invalid window: {detail}")]
    Window {
        /// Why it is rejected.
        detail: String,
    },
    /// Normalisation statistics do not fit the track.
    #[error("normaliser mismatch: {detail}")]
    Normaliser {
        /// What differs.
        detail: String,
    },
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A `.npy` file could not be read or written.
    #[error("{path}: .npy: {detail}")]
    Npy {
        /// The file.
        path: PathBuf,
        /// What the npy codec said.
        detail: String,
    },
    /// An output path cannot be used: a missing folder, a folder, a collision with an input
    /// or with another output of the same command.
    #[error("{path}: {detail}")]
    Output {
        /// The output path.
        path: PathBuf,
        /// Why it is refused.
        detail: String,
    },
    /// A file's content breaks a track's invariants (the error names the file).
    #[error("{path}: {source}")]
    File {
        /// The file.
        path: PathBuf,
        /// What is wrong with its content.
        #[source]
        source: Box<TrackError>,
    },
    /// The JSON sidecar of a `.npy` file is missing or wrong.
    #[error("{path}: sidecar: {detail}")]
    Sidecar {
        /// The sidecar file.
        path: PathBuf,
        /// What is wrong with it.
        detail: String,
    },
    /// An id (recording, speaker) that cannot name a file.
    #[error("id {id}: {detail}")]
    Id {
        /// The id, cut to 40 characters and escaped.
        id: String,
        /// Which part of the rule it breaks.
        detail: String,
    },
}
