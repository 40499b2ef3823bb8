//! The four systems of Haag & Shimodaira (2016) as a library: load a trained system and turn
//! speech into head motion; or train and score the systems on a corpus.
//!
//! # Synthesis from another project
//! One dependency: `hms-system` with its `blas` feature, which links the OpenBLAS backend of
//! `hms-blas` for you. A library never chooses a BLAS backend by itself (docs/ARCHITECTURE.md),
//! so the feature is off by default: a program that links its own backend, or the wasm build
//! (which has none), leaves it off. What synthesis needs is re-exported here: [`read_wav`] and
//! [`Audio`] (hms-speech), [`Track`] (hms-track), [`SystemBundle`].
//!
//! ```toml
//! hms-system = { version = "0.1", features = ["blas"] }
//! ```
//!
//! ```no_run
//! use hms_system::{read_wav, SystemBundle};
//!
//! let bundle = SystemBundle::load("target/hmsynth-results/models/dnn-bn".as_ref())?;
//! let audio = read_wav("speech.wav".as_ref(), 0)?;
//! let speaker = bundle.speakers().first().copied().ok_or("the bundle has no speakers")?;
//! let motion = bundle.synthesise(&audio.samples, audio.rate, speaker)?;
//! assert_eq!(motion.names(), ["pitch", "yaw", "roll"]);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//! (`examples/synthesise.rs` writes the motion as CSV.) [`Synthesiser`] streams long audio in
//! bounded memory; [`SystemBundle::synthesise_with`] takes [`SynthOptions`].
//!
//! # Features
//! `train` (on by default): training, scoring and experiments, which need corpora and
//! LAPACK (ndarray-linalg), with ndarray's products through CBLAS. Without it
//! (`default-features = false`) the crate is synthesis only and pure Rust, for targets
//! without BLAS such as `wasm32-unknown-unknown` (the browser build in `crates/web`):
//! [`SystemBundle`] (from a folder, or from files in memory with
//! [`SystemBundle::from_files`]), [`Synthesiser`], the configurations and [`LinearMap`]
//! remain; [`train_system`], [`experiment`], [`Results`] and the scores go. Products then run
//! on ndarray's `matrixmultiply` path, single-threaded where threads cannot be spawned.
//!
//! # What is here
//! - [`System`]: `dnn`, `dnn-bn`, `dnn-blstm`, `dnn-blstm-bn` (paper section 3.3).
//! - [`SystemConfig`]: layouts, contexts, the bottleneck, the training recipe, BLSTM inference,
//!   how the training length is chosen ([`Selection`]), post-processing, validated once (also
//!   when deserialised); the presets [`SystemConfig::paper`], [`SystemConfig::quick`] and
//!   [`SystemConfig::best`] ([`Recipe`]).
//! - [`InputPipeline`]: speech features -> (z-normalise -> stack over `t-5..t+5` -> bottleneck
//!   net -> stack its 16 activations over `t-20..t+20`) -> the speaker network's inputs;
//!   [`SpeakerModel`]: z-normalise -> network (+ a ridge map of the speech features, with
//!   [`SystemConfig::linear_base`]) -> de-normalise -> pitch, yaw, roll.
//! - [`train_system`] (one system) and [`experiment::run_experiment`] (several): the
//!   inversion model and the bottleneck net on every speaker's training data, one network per
//!   speaker and system (2 recordings train, 1 validates, 1 tests), the BLSTM inference chosen
//!   on validation data, untrained controls and linear baselines, all scored alike with
//!   global and local CCA before and after post-processing and motion metrics ([`Results`]);
//!   progress, Ctrl-C and resumable steps through [`experiment::Hooks`].
//! - [`SystemBundle`]: a trained system as a folder (`manifest.json` + model files), written
//!   atomically, validated on load.
//! - [`check_baseline`]: the CCA regression guard.
//! - [`limits`]: the one table of limits of the numeric parameters (the smoothing window,
//!   scale, rates, tolerances, jobs at once, epochs...), read by the library's checks and by
//!   the command line's flag parsers alike.
//! - [`mod@format`]: the names and versions of the files this crate writes, and the fixed sizes
//!   of the pipeline.
//!
//! # References
//! - K. Haag, H. Shimodaira, *Bidirectional LSTM Networks Employing Stacked Bottleneck
//!   Features for Expressive Speech-Driven Head Motion Synthesis*, IVA 2016: section 2
//!   (bottleneck features, BLSTM training on windows), 3.3 (the systems and their recipe),
//!   3.4 (global CCA, Eq. 1; local CCA, Eq. 2).
//! - The project's `docs/PIPELINE.md` for every decision the paper leaves open.

pub mod alive;
mod bounds;
mod bundle;
pub mod causal;
mod config;
mod error;
mod eval;
pub mod limits;
mod live;
mod options;
mod pipeline;
#[cfg(feature = "train")]
mod plan;
mod post;
#[cfg(feature = "train")]
mod results;
pub mod shapes;
mod synth;
mod system;
#[cfg(feature = "train")]
mod train;

pub use bundle::{Provenance, SystemBundle};
pub use config::{
    BlstmInference, BottleneckConfig, EmaInput, PostConfig, Recipe, Selection, SystemConfig,
};
pub use error::{Result, SystemError};
#[cfg(feature = "train")]
pub use eval::{cca_scores, motion_scores, CcaScores, MotionScores};
pub use eval::{LinearMap, ScoreSummary};
pub use hms_speech::{read_wav, Audio};
pub use hms_track::Track;
pub use live::{LiveFrame, LiveSynthesiser};
pub use options::SynthOptions;
pub use pipeline::{Bottleneck, InputPipeline, SpeakerModel};
pub use post::post_process;
#[cfg(feature = "train")]
pub use results::{
    check_baseline, check_baseline_settings, AliveResult, AliveSeedScores, AliveWindowScores,
    Baseline, CorpusSummary, Entry, EntryKind, FrozenDraws, HoldSummary, InferenceChoice,
    InversionSummary, LayerStats, LinearLoss, Liveliness, NetDiagnostics, NetSummary,
    OriginalMotion, ReachStats, RecordingScores, Results, ScoreCheck, SpeakerResult, Timings,
};
pub use synth::Synthesiser;
pub use system::{Lookahead, System};
#[cfg(feature = "train")]
pub use train::train_system;

#[cfg(feature = "train")]
pub mod experiment {
    //! Running experiments: several systems trained and scored on one corpus, with progress,
    //! cancellation and resumable steps through [`Hooks`] (what `cargo xtask experiment`
    //! drives).
    pub use crate::train::{
        linear_label, linear_name, run_experiment, Event, Experiment, ExperimentInput, Hooks,
        NoHooks, StepKey, TestMotion,
    };
}

pub mod format {
    //! The names and versions of the files this crate writes, and the fixed sizes of the
    //! pipeline.
    pub use crate::alive::{FROZEN_MIN_FRAMES, FROZEN_QUANTILE};
    pub use crate::bundle::{BUNDLE_FORMAT, BUNDLE_VERSION, MANIFEST};
    pub use crate::config::{LINEAR_BASE_REACH, LINEAR_BASE_STEP, OUTPUTS};
    pub use crate::eval::{LINEAR_MAGIC, LINEAR_MAX_OFFSET, LINEAR_VERSION, LOCAL_CCA_STRIDE};
    pub use crate::options::BLSTM_WHOLE_HALO;
    #[cfg(feature = "train")]
    pub use crate::results::{RESULTS_FORMAT, RESULTS_VERSION};
    #[cfg(feature = "train")]
    pub use crate::train::{ALIVE_CCA_SLACK, ALIVE_K, ALIVE_SEEDS, FROZEN_SEEDS, REACH_MAX_OFFSET};
}

#[cfg(any(test, feature = "blas"))]
use hms_blas as _;
