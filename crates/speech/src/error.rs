//! The error type of `hms-speech`: messages name the file, field and value.

use std::path::PathBuf;

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, SpeechError>;

/// What can go wrong in the speech front-end.
#[derive(Debug, thiserror::Error)]
pub enum SpeechError {
    /// The WAV file could not be opened or decoded.
    #[error("{path}: {detail}")]
    Wav {
        /// The file.
        path: PathBuf,
        /// What hound or the checks said.
        detail: String,
    },
    /// The chosen channel does not exist.
    #[error(
        "{path}: channel {channel} requested, but the file has {channels} channel(s) (0-based)"
    )]
    Channel {
        /// The file.
        path: PathBuf,
        /// Requested channel.
        channel: usize,
        /// Channels in the file.
        channels: usize,
    },
    /// A sample is NaN or infinite.
    #[error("non-finite sample {value} at sample {index}")]
    NonFinite {
        /// Sample index.
        index: usize,
        /// The value.
        value: f64,
    },
    /// The audio is shorter than one analysis frame.
    #[error(
        "audio has {samples} samples at {rate} Hz; at least {needed} (one 25 ms frame) are needed"
    )]
    TooShort {
        /// Samples given.
        samples: usize,
        /// Their rate.
        rate: u32,
        /// Samples needed.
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
    /// An exact-zero periodogram bin with no floor (SPTK: "periodogram has '0'").
    #[error(
        "periodogram bin {bin} is exactly 0 (digital silence?); SPTK mcep fails here: \
         set a periodogram floor (SPTK -e, --mcep-floor)"
    )]
    ZeroPeriodogram {
        /// The zero bin.
        bin: usize,
    },
    /// A 2x2 block in SPTK's `theq` solver is singular.
    #[error("mcep: theq() failed at iteration {iteration}: |det| of a 2x2 block is {det:e}")]
    SingularTheq {
        /// Determinant found.
        det: f64,
        /// Newton iteration.
        iteration: usize,
    },
    /// An error at a given frame (wraps the analyser's error).
    #[error("frame {frame} ({time:.3} s): {source}")]
    AtFrame {
        /// Frame index.
        frame: usize,
        /// Its centre time.
        time: f64,
        /// The error.
        #[source]
        source: Box<SpeechError>,
    },
    /// An EMA track does not fit the audio.
    #[error("EMA: {detail}")]
    Ema {
        /// The lengths, times and frames involved.
        detail: String,
    },
    /// FFT planning or execution failed.
    #[error("FFT: {0}")]
    Fft(String),
    /// Resampling failed.
    #[error("resampling {from} Hz -> {to} Hz: {detail}")]
    Resample {
        /// Input rate.
        from: u32,
        /// Output rate.
        to: u32,
        /// What rubato said.
        detail: String,
    },
    /// Building a track failed.
    #[error(transparent)]
    Track(#[from] hms_track::TrackError),
}
