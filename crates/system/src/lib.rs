//! The four systems of Haag & Shimodaira (2016) as a library: configurations, the one input
//! pipeline that training and synthesis share, training and scoring on a corpus, trained
//! systems as files, and synthesis of head motion from new speech.
//!
//! - [`System`]: `dnn`, `dnn-bn`, `dnn-blstm`, `dnn-blstm-bn` (paper section 3.3).
//! - [`SystemConfig`]: layouts, contexts, the bottleneck, the training recipe, BLSTM inference,
//!   post-processing, validated once (also when deserialised); [`SystemConfig::paper`] and
//!   [`SystemConfig::quick`].
//! - [`InputPipeline`]: speech features -> (z-normalise -> stack over `t-5..t+5` -> bottleneck
//!   net -> stack its 16 activations over `t-20..t+20`) -> the speaker network's inputs;
//!   [`SpeakerModel`]: z-normalise -> network (+ a ridge map of the speech features, with
//!   [`SystemConfig::linear_base`]) -> de-normalise -> pitch, yaw, roll.
//! - [`run_experiment`] (several systems) and [`train_system`] (one): the inversion model and
//!   the bottleneck net on every speaker's training data, one network per
//!   speaker and system (2 recordings train, 1 validates, 1 tests), the BLSTM inference chosen
//!   on validation data, untrained controls and linear baselines, all scored alike with
//!   global and local CCA before and after post-processing and motion metrics ([`Results`]);
//!   progress, Ctrl-C and resumable steps through [`Hooks`].
//! - [`SystemBundle`]: a trained system as a folder (`manifest.json` + model files), written
//!   atomically, validated on load; [`SystemBundle::synthesise`] turns speech into head motion,
//!   [`Synthesiser`] streams long audio in bounded memory.
//! - [`check_baseline`]: the CCA regression guard.
//!
//! # References
//! - K. Haag, H. Shimodaira, *Bidirectional LSTM Networks Employing Stacked Bottleneck
//!   Features for Expressive Speech-Driven Head Motion Synthesis*, IVA 2016: section 2
//!   (bottleneck features, BLSTM training on windows), 3.3 (the systems and their recipe),
//!   3.4 (global CCA, Eq. 1; local CCA, Eq. 2).
//! - The project's `docs/PIPELINE.md` for every decision the paper leaves open.
//!
//! # Example
//! Load a trained system and turn speech into head motion (see also
//! `examples/synthesise.rs`, which writes a CSV):
//! ```no_run
//! # use hms_blas as _;
//! use hms_system::SystemBundle;
//!
//! let bundle = SystemBundle::load("target/hmsynth-results/models/dnn-bn".as_ref())?;
//! let speaker = bundle.speakers()[0].to_string();
//! let audio = hms_speech::read_wav("speech.wav".as_ref(), 0)?;
//! let motion = bundle.synthesise(&audio.samples, audio.rate, &speaker)?;
//! assert_eq!(motion.names(), ["pitch", "yaw", "roll"]);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod bundle;
mod config;
mod error;
mod eval;
mod pipeline;
mod results;
pub mod shapes;
mod synth;
mod system;
mod train;

pub use bundle::{Provenance, SystemBundle, BUNDLE_FORMAT, BUNDLE_VERSION, MANIFEST};
pub use config::{
    BlstmInference, BottleneckConfig, EmaInput, PostConfig, Recipe, SystemConfig,
    LINEAR_BASE_REACH, LINEAR_BASE_STEP, OUTPUTS,
};
pub use error::{Result, SystemError};
pub use eval::{
    cca_scores, motion_scores, CcaScores, LinearMap, MotionScores, ScoreSummary, LINEAR_MAGIC,
    LINEAR_MAX_OFFSET, LINEAR_VERSION, LOCAL_CCA_STRIDE,
};
pub use pipeline::{Bottleneck, InputPipeline, SpeakerModel};
pub use results::{
    check_baseline, check_baseline_settings, Baseline, CorpusSummary, Entry, EntryKind,
    InferenceChoice, InversionSummary, LayerStats, LinearLoss, NetDiagnostics, NetSummary,
    OriginalMotion, ReachStats, RecordingScores, Results, ScoreCheck, SpeakerResult, Timings,
    RESULTS_FORMAT, RESULTS_VERSION,
};
pub use synth::{post_process, SynthOptions, Synthesiser, BLSTM_WHOLE_HALO};
pub use system::System;
pub use train::{
    linear_name, run_experiment, train_system, Event, Experiment, ExperimentInput, Hooks, NoHooks,
    StepKey, TestMotion, REACH_MAX_OFFSET,
};

#[cfg(test)]
use hms_blas as _;
