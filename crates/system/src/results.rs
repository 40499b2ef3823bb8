//! What an experiment reports (`results.json` is its serialisation) and the CCA regression
//! guard that compares it with a committed baseline.

use crate::config::SystemConfig;
use crate::error::{Result, SystemError};
use crate::eval::{CcaScores, MotionScores, ScoreSummary};
use crate::system::{Lookahead, System};
use hms_cca::MotionStats;
use hms_nets::{Inference, NetConfig, TrainReport};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The `format` field of `results.json`.
pub const RESULTS_FORMAT: &str = "hmsynth-results";
/// The results format version.
pub const RESULTS_VERSION: u32 = 1;

/// One trained network: layout, training curve, cost.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NetSummary {
    /// Which network (`bottleneck`, `dnn-bn/spk1`).
    pub name: String,
    /// Its layout.
    pub layout: NetConfig,
    /// Parameters.
    pub params: usize,
    /// Frames per training epoch.
    pub train_frames: usize,
    /// The training report (every epoch's losses, the best epoch).
    pub report: TrainReport,
    /// Wall time of the training in seconds (of the run that trained it, when reused).
    pub seconds: f64,
    /// FLOPs of the matrix products of the training (forward, weight and input gradients per
    /// training frame, plus the validation forward passes).
    pub flops: f64,
    /// Whether it was reused from a stored step instead of trained in this run.
    pub reused: bool,
    /// With early stopping on the validation local CCA
    /// ([`crate::Selection::LocalCca`]) or on the angle columns' validation loss
    /// ([`crate::Selection::AngleLoss`], recorded as minus the loss): the score
    /// of the initial parameters, then of every epoch (empty otherwise, and for a reused
    /// step).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub valid_scores: Vec<f64>,
}

impl NetSummary {
    /// Achieved GFLOP/s of the training (its validation passes included).
    pub fn gflops(&self) -> f64 {
        if self.seconds > 0.0 {
            self.flops / self.seconds / 1e9
        } else {
            0.0
        }
    }

    /// Achieved GFLOP/s of the training passes alone (gathering, forward, backward and
    /// update of every epoch, without the validation passes), over all epochs, the first
    /// included: what `cargo xtask bench nets` times (it reports the median of the epochs
    /// after the first). `None` when the epochs carry no training time (results written before
    /// it was recorded) or no epoch ran.
    pub fn train_pass_gflops(&self) -> Option<f64> {
        let seconds: f64 = self.report.epochs.iter().map(|e| e.train_seconds).sum();
        let frames: usize = self.report.epochs.iter().map(|e| e.frames).sum();
        (seconds > 0.0 && frames > 0)
            .then(|| self.layout.train_flops_per_frame() * frames as f64 / seconds / 1e9)
    }
}

/// The acoustic-to-articulatory inversion of a run: its training and its scores on the test
/// recordings (RMSE in mm, per-coordinate correlation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InversionSummary {
    /// Every candidate network's training, and the one kept.
    pub report: hms_articulatory::InversionReport,
    /// Scores on the test recordings.
    pub test: hms_articulatory::InversionScores,
    /// Wall time of the training (0 when reused).
    pub seconds: f64,
    /// Whether it was reused from a stored step.
    pub reused: bool,
}

/// How a BLSTM speaker net runs over whole recordings, and the validation losses that chose it
/// (with [`crate::Selection::LocalCca`] the validation local CCA chose it, with
/// [`crate::Selection::AngleLoss`] the angle columns' loss: the losses are
/// recorded all the same).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InferenceChoice {
    /// The inference kept.
    pub chosen: Inference,
    /// Validation loss of each candidate.
    pub candidates: Vec<(Inference, f64)>,
}

/// A linear map's losses in a network's own terms (the same inputs' speech features, the
/// same z-normalised 9 targets, the same criterion), for comparison with the network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinearLoss {
    /// Context frames on each side (0: frame-wise).
    pub reach: usize,
    /// Loss on the training recordings.
    pub train_loss: f64,
    /// Loss on the validation recordings.
    pub valid_loss: f64,
    /// How far its outputs respond to one input frame, in the terms of a BLSTM's
    /// [`NetDiagnostics::reach`] (`None` in results written before it was measured).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub response_reach: Option<ReachStats>,
    /// Its validation loss per target column (squared error per frame; pitch, yaw, roll,
    /// then their deltas; they sum to the loss of [`hms_nets::Loss::FrameSum`]). Empty in
    /// results written before it was measured.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub valid_column_loss: Vec<f64>,
}

/// Activation statistics of one layer on the validation recordings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LayerStats {
    /// Layer index and kind (`0 dense-tanh 768`, `2 blstm 2x256`).
    pub layer: String,
    /// Mean absolute activation.
    pub mean_abs: f64,
    /// Fraction of activations with |a| > 0.99 (saturated tanh units).
    pub saturated: f64,
    /// BLSTM layers: mean forget-gate activation per direction (forward, backward).
    pub forget_gate: Option<(f64, f64)>,
}

/// Why a network learns what it learns: its losses beside a linear map's, its layers'
/// saturation and gates (gradient norms per layer and epoch are in its training report).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NetDiagnostics {
    /// Loss of the kept network over the whole training recordings (run as in synthesis).
    pub train_loss: f64,
    /// Loss over the validation recordings.
    pub valid_loss: f64,
    /// The same losses of ridge maps from the speech features, frame-wise and with +-1 s.
    pub linear: Vec<LinearLoss>,
    /// Per layer, on the first validation recording.
    pub layers: Vec<LayerStats>,
    /// Recurrent nets: how far along the time axis the outputs respond to one input frame
    /// (`None` for frame-wise nets, whose outputs see only their own input row, and in
    /// results written before it was measured).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reach: Option<ReachStats>,
    /// Validation loss per target column of the network (with the linear map under it, if
    /// any), as [`LinearLoss::valid_column_loss`]: where the loss the network is trained on
    /// comes from (the angles the scores measure, or their deltas). Empty in results written
    /// before it was measured.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub valid_column_loss: Vec<f64>,
}

/// How far a recurrent speaker net carries one input frame along the time axis, from
/// [`hms_nets::input_reach`] on the first validation recording: the context stacked into
/// its input rows (`dnn-blstm-bn`'s bottleneck taps) comes on top of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReachStats {
    /// Frames on either side within which half of the outputs' response lies.
    pub half: usize,
    /// The same for 90%.
    pub most: usize,
    /// The largest offset measured (frames).
    pub max_offset: usize,
    /// Perturbed frames averaged.
    pub probes: usize,
}

/// The scores of one test recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingScores {
    /// Recording id.
    pub recording: String,
    /// Frames scored.
    pub frames: usize,
    /// Before post-processing.
    pub raw: CcaScores,
    /// After post-processing.
    pub post: CcaScores,
    /// Motion metrics of the post-processed motion against the original.
    pub motion: MotionScores,
    /// The same against the noise-free head motion, where the corpus has it (a simulated
    /// one's `head_truth`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motion_noise_free: Option<MotionScores>,
    /// Frozen time and spectrum of the post-processed motion (absent in older results).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub liveliness: Option<Liveliness>,
}

/// Whether a motion looks alive: the share of time it is frozen, in speech and in pauses,
/// and the share of its power above 1 Hz.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Liveliness {
    /// The speed threshold (deg/s): a low quantile of the original recording's speed
    /// ([`crate::format::FROZEN_QUANTILE`]).
    pub threshold: f64,
    /// Share of the speech frames in frozen runs (speed below the threshold for 0.3 s).
    pub frozen_speech: f64,
    /// Share of the pause frames in frozen runs.
    pub frozen_pause: f64,
    /// Share of the pause frames among all.
    pub pause_share: f64,
    /// Share of the motion's power above 1 Hz (Welch).
    pub power_above_1hz: f64,
}

/// One seed's alive motion scored on a speaker's test recordings (means over them).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AliveSeedScores {
    /// The seed.
    pub seed: u64,
    /// Global CCA after post-processing, alive motion added.
    pub global_cca_post: f64,
    /// Local CCA after post-processing, alive motion added.
    pub local_cca_post: f64,
    /// Hellinger distance of the velocity histograms to the original's.
    pub hellinger_velocity: f64,
    /// Hellinger distance of the acceleration histograms.
    pub hellinger_acceleration: f64,
    /// Mean velocity magnitude (deg/s).
    pub mean_velocity: f64,
    /// Frozen share in speech.
    pub frozen_speech: f64,
    /// Frozen share in pauses.
    pub frozen_pause: f64,
    /// Share of the power above 1 Hz.
    pub power_above_1hz: f64,
}

/// One high-band window's alive motion on a speaker's validation recordings (means over
/// the seeds and recordings): what the window is chosen on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AliveWindowScores {
    /// The window (frames).
    pub window: usize,
    /// Local CCA after post-processing.
    pub local_cca_post: f64,
    /// Hellinger distance of the velocity histograms to the original's.
    pub hellinger_velocity: f64,
    /// Hellinger distance of the acceleration histograms.
    pub hellinger_acceleration: f64,
}

/// A speaker's alive motion model and its scores beside the deterministic ones.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AliveResult {
    /// Multiplier the scores were taken at.
    pub k: f64,
    /// The high-band window (frames) chosen on the validation recordings (0 in results
    /// written before the window was chosen).
    #[serde(default)]
    pub window: usize,
    /// AR orders of pitch, yaw and roll, chosen on the validation recordings.
    pub orders: [usize; 3],
    /// Every candidate window's validation scores.
    #[serde(default)]
    pub windows: Vec<AliveWindowScores>,
    /// Scores with the AR model, one per seed.
    pub ar: Vec<AliveSeedScores>,
    /// Scores with white noise of the high band's variance, one per seed.
    pub white: Vec<AliveSeedScores>,
    /// The holds the model learnt from the original's training pauses (absent in results
    /// written before the model held still).
    #[serde(default)]
    pub holds: Option<HoldSummary>,
    /// The frozen time of the alive motion over [`crate::format::FROZEN_SEEDS`] seeds: a
    /// hold is rare (about one per test recording), so five seeds leave its share to chance
    /// (absent in earlier results).
    #[serde(default)]
    pub frozen: Option<FrozenDraws>,
}

/// The frozen share of the alive motion over many seeds, per seed the mean over the test
/// recordings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrozenDraws {
    /// Of the speech frames, seeds `0..`.
    pub speech: Vec<f64>,
    /// Of the pause frames, seeds `0..`.
    pub pause: Vec<f64>,
}

/// The holds of an alive model ([`crate::alive::Holds`]), summarised.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HoldSummary {
    /// Holds in the original's training pauses.
    pub count: usize,
    /// Their mean duration, in frames.
    pub mean_frames: f64,
    /// The probability that a hold starts at a pause frame.
    pub onset: f64,
    /// The original's frozen share of the training pause frames, which the onset matches.
    pub pause_share: f64,
}

/// One speaker's part of an entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpeakerResult {
    /// Speaker id.
    pub speaker: String,
    /// The speaker network's training (systems only).
    pub net: Option<NetSummary>,
    /// BLSTM inference choice (BLSTM systems only).
    pub inference: Option<InferenceChoice>,
    /// Training diagnostics (systems, when asked for).
    #[serde(default)]
    pub diagnostics: Option<NetDiagnostics>,
    /// Scores per test recording.
    pub test: Vec<RecordingScores>,
    /// Means over the test recordings.
    pub mean: ScoreSummary,
    /// Means over the validation recordings (systems and linear baselines): what recipes
    /// are chosen on, never the test recordings.
    #[serde(default)]
    pub valid_mean: Option<ScoreSummary>,
    /// The ridge penalty a linear baseline chose on this speaker's validation recordings
    /// (per training frame, on z-normalised features); absent for networks.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ridge: Option<f64>,
    /// The alive motion model's scores (systems; absent in older results).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alive: Option<AliveResult>,
}

/// What an entry of the comparison is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EntryKind {
    /// One of the paper's systems, trained.
    System(System),
    /// The same system with its initial (untrained) speaker networks: a control.
    Untrained(System),
    /// A ridge-regression map from speech features with `+-reach` frames of context.
    Linear {
        /// Context frames on each side (0: frame-wise).
        reach: usize,
        /// The causal look-ahead the map is restricted to (read late as a causal system's
        /// inputs are); absent for the paper's symmetric maps.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        lookahead: Option<Lookahead>,
    },
    /// The component of the head motion that the speech determines, where the corpus knows
    /// it (a simulated corpus's `head_speech`), scored as if it were synthesised: no system
    /// can correlate better with the original, so it is the ceiling of every score.
    Ceiling,
}

/// One row of the comparison: a system, a control or a baseline, scored alike.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    /// Display name (`dnn-bn`, `dnn-bn (untrained)`, `linear +-1 s`).
    pub name: String,
    /// What it is.
    pub kind: EntryKind,
    /// Per speaker.
    pub speakers: Vec<SpeakerResult>,
    /// Means over the speakers.
    pub mean: ScoreSummary,
    /// Means over the speakers of the validation scores, where every speaker has them.
    #[serde(default)]
    pub valid_mean: Option<ScoreSummary>,
    /// With [`crate::Selection::CommonEpoch`]: the epoch every speaker's network was
    /// trained for and kept at, and the first pass's validation loss averaged over the
    /// speakers there (the networks' own curves then stop at that epoch).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub common_epoch_kept: Option<(usize, f64)>,
    /// With [`crate::SystemConfig::pooled_init`]: the pooled network every speaker network
    /// started from (trained on all speakers' training recordings).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pooled: Option<NetSummary>,
}

/// The epoch, from `first` on, with the lowest validation loss averaged over `reports`
/// (epoch 0: the initial parameters), among the epochs every one of them ran, and that mean
/// loss. `None` without reports or a finite mean.
pub(crate) fn pooled_epoch(reports: &[&TrainReport], first: usize) -> Option<(usize, f64)> {
    let curves: Vec<Vec<f64>> = reports
        .iter()
        .map(|r| {
            std::iter::once(r.initial_valid_loss)
                .chain(r.epochs.iter().map(|e| e.valid_loss))
                .collect()
        })
        .collect();
    let n = curves.iter().map(Vec::len).min()?;
    (first..n)
        .map(|e| {
            let mean = curves.iter().map(|c| c[e]).sum::<f64>() / curves.len() as f64;
            (e, mean)
        })
        .filter(|(_, m)| m.is_finite())
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

impl Entry {
    /// The epoch that gives the lowest validation loss averaged over the speakers' networks
    /// (epoch 0: the initial parameters), among the epochs every one of them ran, and that
    /// mean loss: one training length for all speakers, chosen on their validation
    /// recordings pooled rather than one recording each. Rerunning with that many epochs and
    /// `keep_last` ([`hms_nets::TrainConfig::keep_last`], `--set keep=last`) keeps every
    /// speaker's network at it (training is deterministic). `None` for an entry without
    /// networks.
    ///
    /// For an entry of a `--set keep=common` run ([`Entry::common_epoch_kept`]) it is the epoch
    /// kept, with its first-pass loss: the networks' own curves stop there.
    pub fn common_epoch(&self) -> Option<(usize, f64)> {
        if self.common_epoch_kept.is_some() {
            return self.common_epoch_kept;
        }
        let reports: Vec<&TrainReport> = self
            .speakers
            .iter()
            .map(|s| s.net.as_ref().map(|n| &n.report))
            .collect::<Option<_>>()?;
        pooled_epoch(&reports, 0)
    }
}

/// The original motion of a test recording, for comparison with the synthesised metrics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OriginalMotion {
    /// Speaker.
    pub speaker: String,
    /// Recording.
    pub recording: String,
    /// Its mean velocity, acceleration and jerk magnitudes.
    pub stats: MotionStats,
    /// Its frozen time and spectrum (absent in older results).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub liveliness: Option<Liveliness>,
    /// The noise-free head motion's velocity, acceleration and jerk magnitudes, where the
    /// corpus has it (a simulated one's `head_truth`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_free: Option<MotionStats>,
    /// The captured motion's metrics against the noise-free motion: what capture and head
    /// tracking add.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub captured_vs_noise_free: Option<MotionScores>,
}

/// The corpus an experiment ran on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CorpusSummary {
    /// Corpus name.
    pub name: String,
    /// SHA-256 of the manifest file, if known.
    pub manifest_sha256: Option<String>,
    /// Speakers.
    pub speakers: Vec<String>,
    /// Recording ids per split (`train`, `valid`, `test`).
    pub recordings: BTreeMap<String, Vec<String>>,
    /// Frames per split.
    pub frames: BTreeMap<String, usize>,
    /// Speech input columns (28 acoustic, or 52 with EMA).
    pub speech_columns: usize,
}

/// Wall times and FLOPs of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// Whole run, in seconds (loading to results).
    pub total_seconds: f64,
    /// Training of the networks trained in this run (not those reused from stored steps), in
    /// seconds.
    pub training_seconds: f64,
    /// FLOPs of that training (see [`NetSummary::flops`]; the inversion's included).
    pub training_flops: f64,
    /// The machine's sgemm ceiling measured in the same process before training, GFLOP/s:
    /// only with `experiment --measure` (results without it, and older results, have none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sgemm_gflops: Option<f64>,
    /// `training_flops / sgemm rate`, seconds: the FLOP-bound limit of the training, with
    /// [`Timings::sgemm_gflops`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub flop_limit_seconds: Option<f64>,
    /// Named phases (loading, evaluation, ...) in seconds.
    pub phases: BTreeMap<String, f64>,
    /// The lanes the run's jobs ran in ([`crate::experiment::ExperimentInput::lanes`]): how many could
    /// run at once. Above 1 the networks' own training times overlap, so
    /// [`Timings::training_seconds`] (their sum) can exceed the wall time.
    #[serde(default = "one_job", skip_serializing_if = "is_one_job")]
    pub jobs_at_once: usize,
}

/// The jobs at once of results written before they could be more than one.
fn one_job() -> usize {
    1
}

// serde's `skip_serializing_if` passes a reference.
#[allow(clippy::trivially_copy_pass_by_ref)]
fn is_one_job(n: &usize) -> bool {
    *n == 1
}

impl Default for Timings {
    fn default() -> Self {
        Timings {
            total_seconds: 0.0,
            training_seconds: 0.0,
            training_flops: 0.0,
            sgemm_gflops: None,
            flop_limit_seconds: None,
            phases: BTreeMap::new(),
            jobs_at_once: 1,
        }
    }
}

/// Everything an experiment reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Results {
    /// [`RESULTS_FORMAT`].
    pub format: String,
    /// [`RESULTS_VERSION`].
    pub version: u32,
    /// The corpus.
    pub corpus: CorpusSummary,
    /// The configuration of every system.
    pub config: SystemConfig,
    /// Updates per epoch of each kind of network (frame nets, window nets), per speaker.
    pub updates_per_epoch: BTreeMap<String, usize>,
    /// The bottleneck net, if any system used it.
    pub bottleneck: Option<NetSummary>,
    /// The inversion model, if the inputs hold EMA estimated from the audio.
    pub inversion: Option<InversionSummary>,
    /// The trained systems.
    pub systems: Vec<Entry>,
    /// Untrained controls, one per system.
    pub controls: Vec<Entry>,
    /// Linear baselines.
    pub baselines: Vec<Entry>,
    /// The ceiling ([`EntryKind::Ceiling`]), where the corpus knows the speech-determined
    /// head motion of every recording (absent otherwise, and in older results).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ceiling: Option<Entry>,
    /// The original test motion.
    pub original: Vec<OriginalMotion>,
    /// Time and FLOPs.
    pub timings: Timings,
    /// Versions, threads, machine (free-form, filled by the program that ran it).
    pub environment: BTreeMap<String, String>,
}

impl Results {
    /// The FLOPs of [`Timings::training_flops`] made one row at a time in the BLSTM time
    /// loops (`NetConfig::step_flops_per_frame`): the training passes of every network
    /// ([`Results::networks`]) trained in this run (not taken from the step store), when the recurrent
    /// recipe updates on fewer than `hms_nets::BLAS_STEP_MIN_BATCH` windows, so that its
    /// steps run on the packed kernel. The validation passes and the inversion's
    /// candidates are left out: a limit built on this count stays a lower limit.
    pub fn step_flops(&self) -> f64 {
        if self.config.train_for(true).batch_windows >= hms_nets::BLAS_STEP_MIN_BATCH {
            return 0.0;
        }
        self.networks()
            .filter(|n| !n.reused)
            .map(|n| {
                n.layout.step_flops_per_frame(true)
                    * n.train_frames as f64
                    * n.report.epochs.len() as f64
            })
            .sum()
    }

    /// The trained system's entry.
    pub fn system(&self, s: System) -> Option<&Entry> {
        self.systems.iter().find(|e| e.kind == EntryKind::System(s))
    }

    /// Every network the systems trained or took from the step store: the bottleneck net,
    /// then per system its pooled net and its speaker nets (not the inversion's candidates,
    /// which [`InversionSummary`] reports).
    pub fn networks(&self) -> impl Iterator<Item = &NetSummary> {
        self.bottleneck
            .iter()
            .chain(self.systems.iter().flat_map(|e| {
                e.pooled
                    .iter()
                    .chain(e.speakers.iter().filter_map(|x| x.net.as_ref()))
            }))
    }

    /// Every entry: systems, controls, baselines.
    pub fn entries(&self) -> impl Iterator<Item = &Entry> {
        self.systems
            .iter()
            .chain(&self.controls)
            .chain(&self.baselines)
            .chain(&self.ceiling)
    }

    /// Reads `results.json` text, checking format and version.
    ///
    /// # Errors
    /// Other JSON, another format or version.
    pub fn from_json(text: &[u8]) -> Result<Self> {
        let v: serde_json::Value = serde_json::from_slice(text)
            .map_err(|e| SystemError::Input(format!("results: not valid JSON: {e}")))?;
        if v["format"] != RESULTS_FORMAT || v["version"] != RESULTS_VERSION {
            return Err(SystemError::Input(format!(
                "results: format {} version {}, this build reads {RESULTS_FORMAT} version {RESULTS_VERSION}",
                v["format"], v["version"]
            )));
        }
        serde_json::from_value(v).map_err(|e| SystemError::Input(format!("results: {e}")))
    }
}

/// A committed baseline of the four mean scores per system, with the settings it was
/// measured under and the tolerance below it that a run may fall.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Baseline {
    /// What it is.
    pub what: String,
    /// How and where it was measured.
    pub source: String,
    /// How to renew it.
    pub renew: String,
    /// A run fails if a mean score falls more than this below the baseline's.
    pub tolerance: f64,
    /// Why that tolerance.
    pub tolerance_why: String,
    /// The corpus name it was measured on.
    pub corpus: String,
    /// The configuration it was measured with.
    pub config: SystemConfig,
    /// Per system, the mean scores.
    pub systems: BTreeMap<String, ScoreSummary>,
    /// Per system, the mean scores of its untrained control (for the margins).
    #[serde(default)]
    pub controls: BTreeMap<String, ScoreSummary>,
}

/// One compared score.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreCheck {
    /// System.
    pub system: String,
    /// Score name.
    pub score: String,
    /// This run's value.
    pub value: f64,
    /// The baseline's.
    pub baseline: f64,
    /// Whether it is within the tolerance (not more than it below the baseline).
    pub ok: bool,
}

/// Compares every system of `results` with `baseline`.
///
/// # Errors
/// [`SystemError::Baseline`] for a baseline of other settings (naming the first fields that
/// differ), a system the baseline lacks, an invalid tolerance, or any score more than the
/// tolerance below its baseline (listing every one).
pub fn check_baseline(results: &Results, baseline: &Baseline) -> Result<Vec<ScoreCheck>> {
    check_baseline_settings(&results.config, &results.corpus.name, baseline)?;
    let mut checks = Vec::new();
    for e in &results.systems {
        let EntryKind::System(s) = e.kind else {
            continue;
        };
        let base = baseline.systems.get(&s.name()).ok_or_else(|| {
            SystemError::Baseline(format!(
                "the baseline has no entry for {s} (it has: {})",
                baseline
                    .systems
                    .keys()
                    .cloned()
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })?;
        for ((name, v), (_, b)) in e.mean.named().into_iter().zip(base.named()) {
            checks.push(ScoreCheck {
                system: s.name(),
                score: name.into(),
                value: v,
                baseline: b,
                ok: v.is_finite() && v >= b - baseline.tolerance,
            });
        }
    }
    let failed: Vec<String> = checks
        .iter()
        .filter(|c| !c.ok)
        .map(|c| {
            format!(
                "{} {} = {:.4} is below the baseline {:.4} - tolerance {}",
                c.system, c.score, c.value, c.baseline, baseline.tolerance
            )
        })
        .collect();
    if !failed.is_empty() {
        return Err(SystemError::Baseline(format!(
            "CCA regression:\n{}",
            failed.join("\n")
        )));
    }
    Ok(checks)
}

/// Checks that `baseline` was measured with `config` on the corpus named `corpus` and has a
/// valid tolerance, before anything is trained.
///
/// # Errors
/// As [`check_baseline`].
pub fn check_baseline_settings(
    config: &SystemConfig,
    corpus: &str,
    baseline: &Baseline,
) -> Result<()> {
    if !(baseline.tolerance.is_finite() && baseline.tolerance >= 0.0) {
        return Err(SystemError::Baseline(format!(
            "baseline tolerance {} must be a number >= 0",
            baseline.tolerance
        )));
    }
    if baseline.corpus != corpus {
        return Err(SystemError::Baseline(format!(
            "the baseline was measured on corpus {:?}, this run uses {corpus:?}",
            baseline.corpus
        )));
    }
    if &baseline.config != config {
        let a = serde_json::to_value(&baseline.config).unwrap_or_default();
        let b = serde_json::to_value(config).unwrap_or_default();
        let mut diffs = Vec::new();
        diff_values("", &a, &b, &mut diffs);
        return Err(SystemError::Baseline(format!(
            "the baseline was measured with other settings: {}",
            diffs.join("; ")
        )));
    }
    Ok(())
}

/// Leaf paths where two JSON values differ, as `path: baseline A, this run B` (at most 8).
fn diff_values(path: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
    use serde_json::Value;
    if out.len() >= 8 {
        return;
    }
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
            for k in keys {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                diff_values(
                    &p,
                    x.get(k).unwrap_or(&Value::Null),
                    y.get(k).unwrap_or(&Value::Null),
                    out,
                );
            }
        }
        _ if a != b => out.push(format!("{path}: baseline {a}, this run {b}")),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hms_nets::{EpochReport, NetConfig, TrainReport};

    fn epoch(epoch: usize, seconds: f64, train_seconds: f64, frames: usize) -> EpochReport {
        EpochReport {
            epoch,
            train_loss: 1.0,
            valid_loss: 1.0,
            lr: 0.002,
            momentum: 0.3,
            seconds,
            train_seconds,
            frames,
            updates: 1,
            clipped: 0,
            grad_norms: Vec::new(),
        }
    }

    /// The training passes' rate counts their frames and their time only; the whole rate
    /// counts the validation too.
    #[test]
    fn the_training_passes_rate_leaves_out_the_validation() {
        let layout = NetConfig::dnn(4, &[8], 2).unwrap();
        let per_frame = layout.train_flops_per_frame();
        let mut n = NetSummary {
            name: "dnn/spk1".into(),
            params: 58,
            train_frames: 1000,
            report: TrainReport {
                epochs: vec![epoch(1, 3.0, 2.0, 1000), epoch(2, 3.0, 2.0, 1000)],
                initial_valid_loss: 1.0,
                best_epoch: 1,
                best_valid_loss: 1.0,
                updates_per_epoch: 1,
            },
            layout,
            seconds: 6.5,
            flops: 1e9,
            reused: false,
            valid_scores: Vec::new(),
        };
        let got = n.train_pass_gflops().unwrap();
        assert!((got - per_frame * 2000.0 / 4.0 / 1e9).abs() < 1e-12 * got.abs().max(1.0));
        assert!((n.gflops() - 1e9 / 6.5 / 1e9).abs() < 1e-12);
        // Results written before the epochs carried their training time.
        for e in &mut n.report.epochs {
            e.train_seconds = 0.0;
        }
        assert_eq!(n.train_pass_gflops(), None);
    }

    /// Results written while every run probed the machine still load: the probe fields
    /// they carry are ignored, the FLOP-bound figures kept; without measurement none of them
    /// is written.
    #[test]
    fn timings_of_old_runs_load_and_unmeasured_ones_write_no_limits() {
        let old = r#"{"total_seconds": 10.0, "training_seconds": 8.0, "training_flops": 1e12,
            "sgemm_gflops": 100.0, "flop_limit_seconds": 10.0, "step_gflops": 20.0,
            "step_bound_seconds": 30.0, "fma_at_once_gflops": 150.0,
            "fma_at_once_during": [140.0, 145.0], "phases": {"loading": 1.0}}"#;
        let t: Timings = serde_json::from_str(old).unwrap();
        assert_eq!(t.sgemm_gflops, Some(100.0));
        assert_eq!(t.flop_limit_seconds, Some(10.0));
        assert_eq!(t.phases["loading"], 1.0);
        let written = serde_json::to_value(Timings::default()).unwrap();
        for key in ["sgemm_gflops", "flop_limit_seconds"] {
            assert!(written.get(key).is_none(), "{key} in {written}");
        }
        let back: Timings = serde_json::from_value(written).unwrap();
        assert_eq!(back, Timings::default());
    }
}
