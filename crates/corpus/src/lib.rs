//! Corpora for hmsynth: TOML manifests of recordings (audio + marker capture, optional EMA),
//! aligned loading of the speech and head tracks on the 100 Hz grid with an on-disk cache.
//! The built-in simulated talker corpus, written in the same formats, is `hms-sim`'s.
//!
//! - [`Manifest::load`] validates a manifest and reports every problem at once, with lines.
//! - [`load_corpus`] loads every recording in parallel: acoustic speech features (hms-speech,
//!   28 columns), the measured EMA track if the manifest gives one (12 columns; joined into
//!   the paper's 52 with `hms_speech::join_ema`), head motion (hms-mocap, 9 columns), aligned by time (offset
//!   applied) and trimmed, with the trimmed amounts reported. Extracted tracks are cached,
//!   keyed by the SHA-256 of the input files and the configuration; a changed file or setting
//!   misses, a corrupt entry is rebuilt.
//!
//! # References
//! - Haag & Shimodaira (2016), section 3: the Edinburgh Speaker Personality and MoCap Dataset
//!   (audio with one channel per speaker plus sync, optical head markers), 2/1/1 recordings
//!   per speaker for training, validation and test.
//!
//! # Example
//! ```no_run
//! # use hms_blas as _;
//! use hms_corpus::{load_corpus, LoadConfig, Manifest};
//! use hms_sim::{simulate, SimConfig};
//! let dir = std::path::Path::new("/tmp/sim");
//! let report = simulate(dir, &SimConfig { minutes: 0.5, ..SimConfig::default() })?;
//! let manifest = Manifest::load(&report.manifest)?;
//! let corpus = load_corpus(&manifest, &LoadConfig::default())?;
//! assert_eq!(corpus[0].head.n_dims(), 9);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod error;
mod load;
mod manifest;

pub use error::{CorpusError, Problem, Result};
pub use load::{load_corpus, load_recording, LoadConfig, LoadedRecording, Source};
pub use manifest::{Manifest, Recording, Split, MAX_MANIFEST_LEN};

#[cfg(test)]
use hms_blas as _;
