//! The error type of `hms-mocap`: messages name the file, field and value.

use std::path::PathBuf;

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, MocapError>;

/// What can go wrong reading motion capture or computing head motion.
#[derive(Debug, thiserror::Error)]
pub enum MocapError {
    /// Reading a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A file's content is not what its format requires.
    #[error("{path}: {detail}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, with the field and value.
        detail: String,
    },
    /// A named marker does not exist.
    #[error("no marker {name:?}; the markers are: {available}")]
    UnknownMarker {
        /// The requested name.
        name: String,
        /// Comma-separated labels that exist.
        available: String,
    },
    /// A marker name matches more than one label.
    #[error("marker {name:?} matches several labels: {matches}")]
    AmbiguousMarker {
        /// The requested name.
        name: String,
        /// The labels it matches.
        matches: String,
    },
    /// Too few head markers to fit a rotation.
    #[error("{got} head marker(s) given; at least 3 are needed to fit a rotation")]
    TooFewMarkers {
        /// Markers given.
        got: usize,
    },
    /// No frame qualifies as the reference pose.
    #[error("no reference pose: {detail}")]
    NoReference {
        /// Why (every frame occluded, no rigid-consistent frame, ...).
        detail: String,
    },
    /// The head markers are collinear in the reference pose.
    #[error("head markers are collinear in the reference pose (frame {frame}): singular value ratio {ratio:.4} < {tol}")]
    Collinear {
        /// The reference frame.
        frame: usize,
        /// s2 / s1 of the centred marker positions.
        ratio: f64,
        /// The threshold.
        tol: f64,
    },
    /// Too few fitted frames to produce motion.
    #[error("only {fitted} frame(s) could be fitted; at least {needed} are needed")]
    TooFewFrames {
        /// Frames fitted.
        fitted: usize,
        /// Frames needed.
        needed: usize,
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
    /// An error about a file's content that does not name the file by itself.
    #[error("{path}: {source}")]
    InFile {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        #[source]
        source: Box<MocapError>,
    },
    /// Building a track failed.
    #[error(transparent)]
    Track(#[from] hms_track::TrackError),
}
