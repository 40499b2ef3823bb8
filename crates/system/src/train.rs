//! Training and scoring the systems on a corpus: the bottleneck net (trained once, shared by
//! the `*-bn` systems), one speaker-dependent net per speaker and system, the BLSTM inference
//! choice on validation data, the untrained controls and the linear baselines, all scored on
//! the test recordings alike. Progress, cancellation and resumable steps go through [`Hooks`],
//! so this crate neither prints nor knows where anything is stored.
//!
//! After the inversion, a run is a list of jobs: the bottleneck net, and each system with its
//! pooled and speaker nets. [`ExperimentInput::jobs_at_once`] lanes take them from a shared
//! board on rayon's one pool, so that a thread waiting at one network's split product works on
//! another job's; every network splits its products as it would alone, so the results are
//! the same bits whatever the number of lanes.

use crate::bundle::{Provenance, SystemBundle};
use crate::config::{EmaInput, SystemConfig, LINEAR_BASE_REACH, LINEAR_BASE_STEP};
use crate::error::{Result, SystemError};
use crate::eval::{cca_scores, motion_scores, LinearMap, ScoreSummary};
use crate::pipeline::{to_f32, Bottleneck, InputPipeline, SpeakerModel};
use crate::results::{pooled_epoch, LayerStats, LinearLoss, NetDiagnostics, ReachStats};
use crate::results::{
    CorpusSummary, Entry, EntryKind, InferenceChoice, InversionSummary, NetSummary, OriginalMotion,
    RecordingScores, Results, SpeakerResult, Timings, RESULTS_FORMAT, RESULTS_VERSION,
};
use crate::synth::post_process;
use crate::system::System;
use hms_articulatory::{
    evaluate as evaluate_inversion, train_inversion, InversionError, InversionModel,
    InversionReport,
};
use hms_corpus::{LoadedRecording, Split};
use hms_nets::{
    evaluate, evaluate_predictions, train_monitored, BatchProgress, EpochReport, Inference,
    ModelFile, Monitor, NetConfig, NetError, Network, Sequence, TrainReport,
};
use hms_post::VarianceRescaler;
use hms_track::{Normaliser, Track};
use ndarray::{concatenate, s, Array2, Axis};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::Instant;

/// The identity of a resumable step: a readable name and a hash of everything it depends on
/// (settings and input data), so a changed setting or input gives another key.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct StepKey {
    /// `bottleneck` or `<system>/<speaker>`.
    pub name: String,
    /// Hex SHA-256 of its inputs and settings.
    pub hash: String,
}

/// Something that happened during a run.
#[derive(Debug, Clone, Copy)]
pub enum Event<'a> {
    /// A step begins (`index` of `of`, numbered as in a run of one job at a time, so with
    /// jobs at once not announced in increasing order); `reused` when a stored result will
    /// be used.
    StepStarted {
        /// Its name.
        step: &'a str,
        /// 0-based.
        index: usize,
        /// Steps in the run.
        of: usize,
        /// Whether its result comes from the step store.
        reused: bool,
        /// Whether it trains a network in this run (not reused, and not a closed-form fit
        /// such as the linear baselines).
        trains: bool,
    },
    /// A network finished an epoch.
    Epoch {
        /// The step.
        step: &'a str,
        /// The epoch's report.
        report: &'a EpochReport,
        /// The schedule's maximum.
        max_epochs: usize,
    },
    /// A network made an update.
    Update {
        /// The step.
        step: &'a str,
        /// Progress through the epoch.
        progress: &'a BatchProgress,
        /// The schedule's maximum.
        max_epochs: usize,
    },
    /// A step finished.
    StepDone {
        /// The step.
        step: &'a str,
        /// Its wall time in seconds.
        seconds: f64,
    },
    /// A step announced as reused (`StepStarted` with `reused`) trains after all: its stored
    /// result could not be read, or was made for another layout. A [`Event::Note`] before it
    /// says so in words.
    Retrains {
        /// The step.
        step: &'a str,
    },
    /// Something worth telling (a stored step that could not be read, a choice made).
    Note {
        /// The step.
        step: &'a str,
        /// What happened.
        message: &'a str,
    },
}

/// What a run tells and asks its caller. Every method has a default that does nothing.
/// The jobs after the inversion call it from rayon's threads (from several at once with
/// [`ExperimentInput::jobs_at_once`] above 1), one call at a time, so it is `Send`. A hook
/// must not wait for work on rayon's pool (`rayon::broadcast`, say): the call holds the
/// lock the other lanes' calls wait for.
pub trait Hooks: Send {
    /// Progress.
    fn event(&mut self, _event: Event<'_>) {}
    /// Asked between updates; `true` stops the run with [`SystemError::Cancelled`].
    fn cancelled(&self) -> bool {
        false
    }
    /// The stored result of a step, if there is one (resume).
    fn load_step(&mut self, _key: &StepKey) -> Option<Vec<u8>> {
        None
    }
    /// Stores a completed step's result.
    ///
    /// # Errors
    /// The store's own failures.
    fn save_step(&mut self, _key: &StepKey, _bytes: &[u8]) -> Result<()> {
        Ok(())
    }
}

/// Hooks that do nothing.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoHooks;

impl Hooks for NoHooks {}

/// What an experiment trains and scores.
#[derive(Debug, Clone, Copy)]
pub struct ExperimentInput<'a> {
    /// The loaded corpus (every recording's speech, head and optional EMA tracks).
    pub corpus: &'a [LoadedRecording],
    /// Its name.
    pub corpus_name: &'a str,
    /// SHA-256 of its manifest, for provenance.
    pub manifest_sha256: Option<&'a str>,
    /// The systems to train.
    pub systems: &'a [System],
    /// Their configuration.
    pub config: &'a SystemConfig,
    /// Also score the untrained controls and the linear baselines.
    pub comparisons: bool,
    /// Record gradient norms per layer and epoch, and diagnose every speaker network
    /// ([`NetDiagnostics`]).
    pub diagnose: bool,
    /// How many jobs (the bottleneck net; each system with its pooled and speaker nets)
    /// run at once on rayon's pool, at most one per thread: 1 runs them one after the
    /// other. With 2 on two threads, a thread that waits at one network's split product
    /// works on the other job's instead. Every network splits its products by the pool's
    /// size as before, so the results are the same bits either way; what changes is the
    /// order of the hooks' events and the networks' own times, which overlap.
    /// [`ExperimentInput::lanes`] is the number that runs (1 while BLAS threads its own
    /// products).
    pub jobs_at_once: usize,
}

/// The synthesised motion of one test recording (for files and plots).
#[derive(Debug, Clone, PartialEq)]
pub struct TestMotion {
    /// The entry (`dnn-bn`, `linear +-1 s`).
    pub entry: String,
    /// Speaker.
    pub speaker: String,
    /// Recording.
    pub recording: String,
    /// Time of the first frame (s).
    pub start: f64,
    /// Original pitch, yaw, roll (degrees, frames x 3).
    pub original: Array2<f64>,
    /// Synthesised before post-processing.
    pub raw: Array2<f64>,
    /// Synthesised after post-processing.
    pub post: Array2<f64>,
}

/// The outcome of [`run_experiment`].
#[derive(Debug, Clone)]
pub struct Experiment {
    /// Everything scored.
    pub results: Results,
    /// One trained bundle per system, in the order asked.
    pub bundles: Vec<SystemBundle>,
    /// The synthesised test motion of every entry.
    pub motion: Vec<TestMotion>,
}

/// What a stored net step holds.
#[derive(Serialize, Deserialize)]
struct StoredNet {
    model: Vec<u8>,
    report: TrainReport,
    seconds: f64,
    flops: f64,
    inference: Option<InferenceChoice>,
}

/// The part of the bottleneck configuration the bottleneck net's training step is keyed on:
/// its fields as they were before `stack_step` existed (which only changes how its features
/// are stacked afterwards), serialised the same way, so that a run with another step reuses
/// the stored bottleneck net.
#[derive(Serialize)]
struct BottleneckNetKey {
    units: usize,
    hidden_layers: usize,
    position: usize,
    stack: usize,
}

impl BottleneckNetKey {
    fn of(b: &crate::config::BottleneckConfig) -> Self {
        BottleneckNetKey {
            units: b.units,
            hidden_layers: b.hidden_layers,
            position: b.position,
            stack: b.stack,
        }
    }
}

/// Version of the stored-step encoding (part of every key).
const STEP_VERSION: &str = "hmsynth-step-1";

struct KeyHasher(Sha256);

impl KeyHasher {
    /// The settings of the linear map under the speaker nets ([`SystemConfig::linear_base`]),
    /// fixed by code rather than held by the configuration.
    fn linear_base(&mut self) {
        self.json(&(
            "linear-base",
            LINEAR_BASE_REACH,
            LINEAR_BASE_STEP,
            crate::eval::RIDGE,
        ));
    }

    fn new(kind: &str) -> Self {
        let mut h = Sha256::new();
        h.update(STEP_VERSION);
        h.update(kind);
        KeyHasher(h)
    }
    fn json(&mut self, v: &impl Serialize) {
        self.0.update(serde_json::to_vec(v).unwrap_or_default());
    }
    fn text(&mut self, t: &str) {
        self.0.update((t.len() as u64).to_le_bytes());
        self.0.update(t);
    }
    fn finish(self, name: &str) -> StepKey {
        StepKey {
            name: name.to_string(),
            hash: self
                .0
                .finalize()
                .iter()
                .map(|b| format!("{b:02x}"))
                .collect(),
        }
    }
}

fn track_hash(t: &Track) -> String {
    let mut h = Sha256::new();
    for n in t.names() {
        h.update((n.len() as u64).to_le_bytes());
        h.update(n);
    }
    h.update(t.rate().to_le_bytes());
    h.update(t.start().to_le_bytes());
    h.update((t.n_frames() as u64).to_le_bytes());
    for v in t.data().iter() {
        h.update(v.to_le_bytes());
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// One recording as the systems see it.
struct Rec<'a> {
    r: &'a LoadedRecording,
    speech: Track,
    hash: String,
}

/// Numbers the steps of a run and announces them to the hooks.
struct Steps {
    index: usize,
    of: usize,
}

impl Steps {
    /// Announces the step `name` (keyed by `key` when its result can be stored) and returns
    /// its stored result, if any, with its start time.
    fn begin(
        &mut self,
        hooks: &mut dyn Hooks,
        name: &str,
        key: Option<&StepKey>,
    ) -> (Option<Vec<u8>>, Instant) {
        let stored = key.and_then(|k| hooks.load_step(k));
        hooks.event(Event::StepStarted {
            step: name,
            index: self.index,
            of: self.of,
            reused: stored.is_some(),
            trains: key.is_some() && stored.is_none(),
        });
        self.index += 1;
        (stored, Instant::now())
    }
}

/// The variance rescaler of a speaker: the standard deviations of pitch, yaw and roll over
/// its training recordings.
fn train_rescaler(train: &[&Rec<'_>]) -> Result<VarianceRescaler> {
    let angles: Vec<Array2<f64>> = train.iter().map(|r| angles(&r.r.head)).collect();
    let views: Vec<_> = angles.iter().map(|a| a.view()).collect();
    let all = concatenate(Axis(0), &views)
        .map_err(|e| SystemError::Input(format!("training angles: {e}")))?;
    Ok(VarianceRescaler::fit(all.view())?)
}

/// A score of a network's validation predictions (one array per validation recording, in
/// the network's normalised output space), higher is better.
type Scorer<'s> = &'s dyn Fn(&[Array2<f64>]) -> Result<f64>;

/// Hands a network's progress to the hooks, and scores its validation predictions when a
/// scorer is given (the first scoring error is kept and ends the step after training).
struct NetMonitor<'h, 's> {
    hooks: &'h mut dyn Hooks,
    step: String,
    max_epochs: usize,
    scorer: Option<Scorer<'s>>,
    error: Option<SystemError>,
    /// The scores given, in order (initial parameters first).
    scores: Vec<f64>,
}

impl Monitor for NetMonitor<'_, '_> {
    fn on_epoch(&mut self, report: &EpochReport) {
        self.hooks.event(Event::Epoch {
            step: &self.step,
            report,
            max_epochs: self.max_epochs,
        });
    }
    fn on_batch(&mut self, progress: &BatchProgress) {
        self.hooks.event(Event::Update {
            step: &self.step,
            progress,
            max_epochs: self.max_epochs,
        });
    }
    fn cancelled(&self) -> bool {
        self.hooks.cancelled() || self.error.is_some()
    }
    fn scores(&self) -> bool {
        self.scorer.is_some()
    }
    fn score(&mut self, predictions: &[Array2<f64>]) -> Option<f64> {
        let f = self.scorer?;
        match f(predictions) {
            Ok(v) => {
                self.scores.push(v);
                Some(v)
            }
            Err(e) => {
                self.error.get_or_insert(e);
                Some(f64::NAN)
            }
        }
    }
}

/// Minus the validation loss of the three angle columns (pitch, yaw, roll): the per-frame
/// squared error summed over them, averaged over all validation frames, between the
/// predictions and the targets of `valid` (one pair per recording, normalised output space).
fn angle_score(preds: &[Array2<f64>], valid: &[(Array2<f32>, Array2<f32>)]) -> Result<f64> {
    if preds.len() != valid.len() {
        return Err(SystemError::Input(format!(
            "{} predictions for {} validation recordings",
            preds.len(),
            valid.len()
        )));
    }
    let (mut sum, mut frames) = (0.0, 0usize);
    for (k, (p, (_, y))) in preds.iter().zip(valid).enumerate() {
        let cols = 3;
        if p.dim() != y.dim() || y.ncols() < cols {
            return Err(SystemError::Input(format!(
                "validation recording {k}: predictions of {:?} for targets of {:?}",
                p.dim(),
                y.dim()
            )));
        }
        for (pr, yr) in p.rows().into_iter().zip(y.rows()) {
            for c in 0..cols {
                let d = pr[c] - f64::from(yr[c]);
                sum += d * d;
            }
        }
        frames += y.nrows();
    }
    if frames == 0 {
        return Err(SystemError::Input(
            "no validation frames to score the angle loss on".into(),
        ));
    }
    Ok(-sum / frames as f64)
}

fn f32_pair(x: &Track, y: &Track) -> (Array2<f32>, Array2<f32>) {
    (to_f32(x.data()), to_f32(y.data()))
}

fn seqs(v: &[(Array2<f32>, Array2<f32>)]) -> Vec<Sequence<'_, f32>> {
    v.iter()
        .map(|(x, y)| Sequence {
            x: x.view(),
            y: y.view(),
        })
        .collect()
}

/// A network as its training starts: seeded initialisation, the configured forget-gate
/// bias, and for a speaker net over a linear map ([`SystemConfig::linear_base`]) an output
/// layer of zeros, so that the system starts as the linear map itself and early stopping
/// (which also weighs the untrained network) keeps the map wherever training does not
/// improve on it on validation data. The hidden layers keep their random initialisation: the
/// output weights' gradient is not zero, and theirs follows after the first update.
fn initial_net(layout: &NetConfig, cfg: &SystemConfig, speaker: bool) -> Result<Network<f32>> {
    let mut net = Network::<f32>::new(layout, cfg.seed())?;
    if let Some(b) = cfg.forget_bias {
        net.set_forget_bias(b as f32);
    }
    if speaker && cfg.linear_base {
        let mut t = net.tensors_mut();
        let k = t.len();
        // The last layer is the dense output layer: its weights, then its bias.
        for v in t.iter_mut().skip(k.saturating_sub(2)) {
            v.fill(0.0);
        }
    }
    Ok(net)
}

/// Trains one net (or takes it from the step store), reporting through the hooks. `speaker`:
/// a speaker net (its BLSTM inference is chosen on the validation data, and it starts over
/// the linear map when the configuration asks for one); otherwise the bottleneck net.
/// `scorer`: early stopping watches this score of the validation predictions instead of the
/// validation loss. `init`: the network training starts from instead of the seeded one
/// ([`SystemConfig::pooled_init`]).
#[allow(clippy::too_many_arguments)]
fn fit_net(
    hooks: &mut dyn Hooks,
    key: &StepKey,
    stored: Option<Vec<u8>>,
    layout: &NetConfig,
    cfg: &SystemConfig,
    train: &[(Array2<f32>, Array2<f32>)],
    valid: &[(Array2<f32>, Array2<f32>)],
    speaker: bool,
    diagnose: bool,
    scorer: Option<Scorer<'_>>,
    init: Option<&Network<f32>>,
) -> Result<(Network<f32>, NetSummary, Option<InferenceChoice>)> {
    let train_frames: usize = train.iter().map(|(x, _)| x.nrows()).sum();
    let valid_frames: usize = valid.iter().map(|(x, _)| x.nrows()).sum();
    if let Some(bytes) = stored {
        let decoded = bincode::deserialize::<StoredNet>(&bytes)
            .ok()
            .and_then(|s| {
                let m = ModelFile::from_bytes(&s.model, std::path::Path::new(&key.name)).ok()?;
                (m.config == *layout).then_some((m, s))
            });
        match decoded {
            Some((m, s)) => {
                let net = m.network()?;
                let summary = NetSummary {
                    name: key.name.clone(),
                    layout: layout.clone(),
                    params: layout.n_params(),
                    train_frames,
                    report: s.report,
                    seconds: s.seconds,
                    flops: s.flops,
                    reused: true,
                    valid_scores: Vec::new(),
                };
                return Ok((net, summary, s.inference));
            }
            None => {
                hooks.event(Event::Note {
                    step: &key.name,
                    message:
                        "the stored result could not be read or is for another layout; training again",
                });
                hooks.event(Event::Retrains { step: &key.name });
            }
        }
    }
    let t0 = Instant::now();
    let mut net = match init {
        Some(n) => n.clone(),
        None => initial_net(layout, cfg, speaker)?,
    };
    let tr = seqs(train);
    let va = seqs(valid);
    let mut tc = *cfg.train_for(layout.is_recurrent());
    tc.grad_norms = tc.grad_norms || diagnose;
    // Early stopping watches what synthesis will do: the first inference candidate.
    tc.inference = cfg
        .inference_candidates()
        .first()
        .copied()
        .unwrap_or(Inference::Whole);
    let valid_scores: Vec<f64>;
    let report = {
        let mut mon = NetMonitor {
            hooks: &mut *hooks,
            step: key.name.clone(),
            max_epochs: tc.schedule.max_epochs,
            scorer,
            error: None,
            scores: Vec::new(),
        };
        let r = train_monitored(&mut net, &tr, &va, &tc, &mut mon);
        if let Some(e) = mon.error {
            return Err(SystemError::Input(format!(
                "scoring {} on its validation recordings: {e}",
                key.name
            )));
        }
        valid_scores = mon.scores;
        r.map_err(|e| match e {
            NetError::Cancelled { epoch, update } => SystemError::Cancelled {
                stage: format!("{} (epoch {epoch}, update {update})", key.name),
            },
            other => other.into(),
        })?
    };
    let inference = if speaker && layout.is_recurrent() {
        // Each candidate runs over the validation recordings once: its loss, and with a
        // scorer its score, which then chooses (as it chose the epoch).
        let mut candidates = Vec::new();
        let mut by_score: Option<(Inference, f64)> = None;
        for inf in cfg.inference_candidates() {
            let loss = match scorer {
                Some(f) => {
                    let (loss, preds) = evaluate_predictions(&net, &va, tc.loss, inf)?;
                    let preds: Vec<_> = preds.iter().map(|y| y.mapv(f64::from)).collect();
                    let v = f(&preds)?;
                    if v.is_finite() && by_score.is_none_or(|b| v > b.1) {
                        by_score = Some((inf, v));
                    }
                    loss
                }
                None => evaluate(&net, &va, tc.loss, inf)?,
            };
            candidates.push((inf, loss));
        }
        let by_loss = candidates
            .iter()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|c| c.0);
        let chosen = by_score
            .map(|b| b.0)
            .or(by_loss)
            .unwrap_or(Inference::Whole);
        Some(InferenceChoice { chosen, candidates })
    } else {
        None
    };
    let epochs = report.epochs.len() as f64;
    let n_candidates = inference.as_ref().map_or(0, |c| c.candidates.len()) as f64;
    let flops = layout.train_flops_per_frame() * train_frames as f64 * epochs
        + layout.infer_flops_per_frame() * valid_frames as f64 * (epochs + 1.0 + n_candidates);
    let seconds = t0.elapsed().as_secs_f64();
    let stored = StoredNet {
        model: ModelFile::new(&net, None, None).to_bytes()?,
        report: report.clone(),
        seconds,
        flops,
        inference: inference.clone(),
    };
    let bytes = bincode::serialize(&stored)
        .map_err(|e| SystemError::Store(format!("encoding step {}: {e}", key.name)))?;
    hooks.save_step(key, &bytes)?;
    Ok((
        net,
        NetSummary {
            name: key.name.clone(),
            layout: layout.clone(),
            params: layout.n_params(),
            train_frames,
            report,
            seconds,
            flops,
            reused: false,
            valid_scores,
        },
        inference,
    ))
}

fn angles(t: &Track) -> Array2<f64> {
    t.data().slice(s![.., ..3]).to_owned()
}

/// Scores post-processed and raw predictions of one test recording.
fn score(
    rec: &Rec<'_>,
    raw: Array2<f64>,
    rescaler: &VarianceRescaler,
    cfg: &SystemConfig,
    entry: &str,
    motion: &mut Vec<TestMotion>,
) -> Result<RecordingScores> {
    let orig = angles(&rec.r.head);
    let post = post_process(&raw, rescaler, &cfg.post, 1.0)?;
    let id = &rec.r.id;
    let named = |e: SystemError| SystemError::Input(format!("scoring {entry} on {id}: {e}"));
    let scores = RecordingScores {
        recording: id.clone(),
        frames: raw.nrows(),
        raw: cca_scores(orig.view(), raw.view(), &cfg.local_cca).map_err(named)?,
        post: cca_scores(orig.view(), post.view(), &cfg.local_cca).map_err(named)?,
        motion: motion_scores(orig.view(), post.view(), rec.r.head.rate()).map_err(named)?,
    };
    motion.push(TestMotion {
        entry: entry.to_string(),
        speaker: rec.r.speaker.clone(),
        recording: id.clone(),
        start: rec.r.head.start(),
        original: orig,
        raw,
        post,
    });
    Ok(scores)
}

fn mean_scores(test: &[RecordingScores]) -> Result<ScoreSummary> {
    let per: Vec<ScoreSummary> = test
        .iter()
        .map(|t| ScoreSummary {
            global_cca: t.raw.global,
            local_cca: t.raw.local,
            global_cca_post: t.post.global,
            local_cca_post: t.post.local,
        })
        .collect();
    ScoreSummary::mean(&per)
}

fn entry(name: String, kind: EntryKind, speakers: Vec<SpeakerResult>) -> Result<Entry> {
    let means: Vec<ScoreSummary> = speakers.iter().map(|s| s.mean).collect();
    let valid: Option<Vec<ScoreSummary>> = speakers.iter().map(|s| s.valid_mean).collect();
    Ok(Entry {
        name,
        kind,
        mean: ScoreSummary::mean(&means)?,
        valid_mean: valid.map(|v| ScoreSummary::mean(&v)).transpose()?,
        speakers,
        common_epoch_kept: None,
        pooled: None,
    })
}

/// A network's (inputs, targets) per recording, frames x columns.
type NetData = [(Array2<f32>, Array2<f32>)];

/// Frames perturbed by the reach diagnostic ([`NetDiagnostics::reach`]).
const REACH_PROBES: usize = 16;
/// The farthest offset the reach diagnostic measures (frames; less on a validation recording
/// shorter than `2 x 300 + 1` frames).
pub const REACH_MAX_OFFSET: usize = 300;
/// The reach diagnostic's perturbation (inputs are z-scored: 1% of a standard deviation).
const REACH_EPS: f64 = 1e-2;

/// The diagnostics of a trained speaker model (see [`NetDiagnostics`]).
fn diagnose(
    model: &SpeakerModel,
    cfg: &SystemConfig,
    (tr, va): (&NetData, &NetData),
    (tri, vai): (&[&Rec<'_>], &[&Rec<'_>]),
    (yt, yv): (&[Array2<f64>], &[Array2<f64>]),
) -> Result<NetDiagnostics> {
    let loss = cfg.train.loss;
    let train_loss = evaluate(&model.net, &seqs(tr), loss, model.inference)?;
    // One pass over the validation recordings gives their loss and the predictions the
    // per-column losses are taken of.
    let (valid_loss, valid_preds) =
        evaluate_predictions(&model.net, &seqs(va), loss, model.inference)?;
    let frame_loss = |pred: &Array2<f64>, y: &Array2<f64>| -> (f64, usize) {
        let sum: f64 = (pred - y).iter().map(|e| e * e).sum();
        let per_frame = match loss {
            hms_nets::Loss::FrameSum => sum,
            hms_nets::Loss::ElementMean => sum / y.ncols().max(1) as f64,
        };
        (per_frame, y.nrows())
    };
    // Squared error per frame, per target column, pooled over the validation recordings.
    let column_loss = |preds: &[Array2<f64>]| -> Vec<f64> {
        let d = yv.first().map_or(0, Array2::ncols);
        let mut acc = vec![0.0; d];
        let mut frames = 0usize;
        for (p, y) in preds.iter().zip(yv) {
            for (pr, yr) in p.rows().into_iter().zip(y.rows()) {
                for ((a, pv), yv) in acc.iter_mut().zip(pr).zip(yr) {
                    *a += (pv - yv).powi(2);
                }
            }
            frames += y.nrows();
        }
        acc.iter().map(|a| a / frames.max(1) as f64).collect()
    };
    let net_preds = valid_preds
        .into_iter()
        .zip(vai)
        .map(|(p, r)| {
            let mut p = p.mapv(f64::from);
            if let Some(l) = &model.linear {
                p += &l.predict(&r.speech)?;
            }
            Ok(p)
        })
        .collect::<Result<Vec<_>>>()?;
    let valid_column_loss = column_loss(&net_preds);
    drop(net_preds);
    let mut linear = Vec::new();
    for reach in [0usize, 100] {
        let pairs: Vec<(&Track, ndarray::ArrayView2<'_, f64>)> = tri
            .iter()
            .zip(yt)
            .map(|(r, y)| (&r.speech, y.view()))
            .collect();
        // The map under the network, if any, is this +-1 s map fitted to these targets.
        let fitted;
        let map = match &model.linear {
            Some(l) if reach == LINEAR_BASE_REACH && LINEAR_BASE_STEP == 10 => l,
            _ => {
                fitted = LinearMap::fit_targets(&pairs, reach, 10)?;
                &fitted
            }
        };
        let pooled = |rs: &[&Rec<'_>], ys: &[Array2<f64>]| -> Result<f64> {
            let (mut s, mut n) = (0.0, 0usize);
            for (r, y) in rs.iter().zip(ys) {
                let (a, b) = frame_loss(&map.predict(&r.speech)?, y);
                s += a;
                n += b;
            }
            Ok(s / n.max(1) as f64)
        };
        let r = map.reach(REACH_PROBES, cfg.train.seed);
        let preds = vai
            .iter()
            .map(|rec| map.predict(&rec.speech))
            .collect::<Result<Vec<_>>>()?;
        linear.push(LinearLoss {
            valid_column_loss: column_loss(&preds),
            reach,
            train_loss: pooled(tri, yt)?,
            valid_loss: pooled(vai, yv)?,
            response_reach: Some(ReachStats {
                half: r.half,
                most: r.most,
                max_offset: reach,
                probes: r.probes,
            }),
        });
    }
    let layers = match va.first() {
        Some((x, _)) => hms_nets::layer_stats(&model.net, x.view())?
            .into_iter()
            .map(|l| LayerStats {
                layer: l.layer,
                mean_abs: l.mean_abs,
                saturated: l.saturated,
                forget_gate: l.forget_gate,
            })
            .collect(),
        None => Vec::new(),
    };
    let reach = match va.first() {
        Some((x, _)) if model.net.config().is_recurrent() && x.nrows() > 0 => {
            // +-3 s, or as much as the recording allows.
            let max_offset = REACH_MAX_OFFSET.min(x.nrows().saturating_sub(1) / 2);
            let r = hms_nets::input_reach(
                &model.net,
                x.view(),
                (REACH_PROBES, max_offset),
                REACH_EPS,
                cfg.train.seed,
            )?;
            Some(ReachStats {
                half: r.half,
                most: r.most,
                max_offset,
                probes: r.probes,
            })
        }
        _ => None,
    };
    Ok(NetDiagnostics {
        train_loss,
        valid_loss,
        linear,
        layers,
        reach,
        valid_column_loss,
    })
}

/// What a stored inversion step holds.
#[derive(Serialize, Deserialize)]
struct StoredInversion {
    model: Vec<u8>,
    report: InversionReport,
    seconds: f64,
}

/// Trains the inversion model (or takes it from the step store) and scores it on the test
/// recordings.
fn fit_inversion(
    input: &ExperimentInput<'_>,
    hooks: &mut dyn Hooks,
    steps: &mut Steps,
) -> Result<(InversionModel, InversionSummary)> {
    let cfg = input.config;
    let pairs = |split: Split| -> Result<Vec<(&Track, &Track)>> {
        input
            .corpus
            .iter()
            .filter(|r| r.split == split)
            .map(|r| {
                r.ema.as_ref().map(|e| (&r.speech, e)).ok_or_else(|| {
                    SystemError::Corpus(format!(
                        "recording {} has no EMA track to train or score the inversion on (use --ema none)",
                        r.id
                    ))
                })
            })
            .collect()
    };
    let (train, valid, test) = (
        pairs(Split::Train)?,
        pairs(Split::Valid)?,
        pairs(Split::Test)?,
    );
    let mut kh = KeyHasher::new("inversion");
    kh.json(&cfg.inversion);
    for (a, e) in train.iter().chain(&valid) {
        kh.text(&track_hash(a));
        kh.text(&track_hash(e));
    }
    let key = kh.finish("inversion");
    let (stored, t0) = steps.begin(hooks, &key.name, Some(&key));
    let had_stored = stored.is_some();
    let decoded = stored.and_then(|bytes| {
        let s: StoredInversion = bincode::deserialize(&bytes).ok()?;
        let m = InversionModel::from_bytes(&s.model, std::path::Path::new("inversion")).ok()?;
        Some((m, s))
    });
    if had_stored && decoded.is_none() {
        hooks.event(Event::Note {
            step: &key.name,
            message: "the stored result could not be read; training again",
        });
        hooks.event(Event::Retrains { step: &key.name });
    }
    let (model, report, seconds, reused) = match decoded {
        Some((m, s)) => (m, s.report, s.seconds, true),
        None => {
            let mut mon = NetMonitor {
                hooks: &mut *hooks,
                step: key.name.clone(),
                max_epochs: cfg.inversion.dnn.train.schedule.max_epochs,
                scorer: None,
                error: None,
                scores: Vec::new(),
            };
            let (m, report) =
                train_inversion(&train, &valid, &cfg.inversion, &mut mon).map_err(|e| match e {
                    InversionError::Net(NetError::Cancelled { epoch, update }) => {
                        SystemError::Cancelled {
                            stage: format!("inversion (epoch {epoch}, update {update})"),
                        }
                    }
                    other => other.into(),
                })?;
            let seconds = t0.elapsed().as_secs_f64();
            let stored = StoredInversion {
                model: m.to_bytes()?,
                report: report.clone(),
                seconds,
            };
            let bytes = bincode::serialize(&stored)
                .map_err(|e| SystemError::Store(format!("encoding step inversion: {e}")))?;
            hooks.save_step(&key, &bytes)?;
            (m, report, seconds, false)
        }
    };
    let test_scores = evaluate_inversion(&model, &test)?;
    hooks.event(Event::StepDone {
        step: &key.name,
        seconds: t0.elapsed().as_secs_f64(),
    });
    Ok((
        model,
        InversionSummary {
            report,
            test: test_scores,
            seconds: if reused { 0.0 } else { seconds },
            reused,
        },
    ))
}

/// Checks that the corpus can run the experiment: every speaker has training, validation
/// and test recordings; recurrent systems get recordings of at least one window; test
/// recordings hold at least one local-CCA window; the EMA the configuration asks for exists.
fn check_corpus(input: &ExperimentInput<'_>) -> Result<Vec<String>> {
    let cfg = input.config;
    if input.corpus.is_empty() {
        return Err(SystemError::Corpus("the corpus has no recordings".into()));
    }
    if input.systems.is_empty() {
        return Err(SystemError::Corpus("no systems to train".into()));
    }
    let mut speakers: Vec<String> = input.corpus.iter().map(|r| r.speaker.clone()).collect();
    speakers.sort();
    speakers.dedup();
    for spk in &speakers {
        let of = |split: Split| -> Vec<&str> {
            input
                .corpus
                .iter()
                .filter(|r| &r.speaker == spk && r.split == split)
                .map(|r| r.id.as_str())
                .collect()
        };
        for (split, name) in [
            (Split::Train, "training"),
            (Split::Valid, "validation"),
            (Split::Test, "test"),
        ] {
            if of(split).is_empty() {
                let has: Vec<String> = input
                    .corpus
                    .iter()
                    .filter(|r| &r.speaker == spk)
                    .map(|r| format!("{} ({:?})", r.id, r.split).to_lowercase())
                    .collect();
                return Err(SystemError::Corpus(format!(
                    "speaker {spk} has no {name} recording (it has: {}); every speaker needs training, validation and test recordings",
                    has.join(", ")
                )));
            }
        }
    }
    let recurrent = input.systems.iter().any(|s| s.is_recurrent());
    for r in input.corpus {
        let n = r.head.n_frames();
        if recurrent && n < cfg.train.window {
            return Err(SystemError::Corpus(format!(
                "recording {} has {n} frames ({:.2} s), fewer than one {}-frame BLSTM training window",
                r.id,
                n as f64 / 100.0,
                cfg.train.window
            )));
        }
        if r.split != Split::Train && n < cfg.local_cca.window() {
            return Err(SystemError::Corpus(format!(
                "{} recording {} has {n} frames, fewer than one {}-frame local CCA window",
                if r.split == Split::Test {
                    "test"
                } else {
                    "validation"
                },
                r.id,
                cfg.local_cca.window()
            )));
        }
        if cfg.ema != EmaInput::None && r.ema.is_none() {
            return Err(SystemError::Corpus(format!(
                "recording {} has no EMA track, but the configuration asks for {} EMA (use 28 acoustic inputs instead: --ema none)",
                r.id,
                if cfg.ema == EmaInput::Truth { "the measured" } else { "inverted (trained on measured)" }
            )));
        }
    }
    Ok(speakers)
}

/// The training a run did: its wall time and FLOPs (of the networks trained in it, not
/// those taken from the step store) and every network's updates per epoch.
#[derive(Default)]
struct Tally {
    seconds: f64,
    flops: f64,
    updates_per_epoch: BTreeMap<String, usize>,
}

impl Tally {
    /// Adds another job's tally.
    fn merge(&mut self, other: &Tally) {
        self.seconds += other.seconds;
        self.flops += other.flops;
        self.updates_per_epoch
            .extend(other.updates_per_epoch.iter().map(|(k, v)| (k.clone(), *v)));
    }

    /// Counts the network `name` of `summary`.
    fn add(&mut self, name: &str, summary: &NetSummary) {
        self.updates_per_epoch
            .insert(name.to_string(), summary.report.updates_per_epoch);
        if !summary.reused {
            self.seconds += summary.seconds;
            self.flops += summary.flops;
        }
    }
}

/// The corpus as every job of a run reads it: the speakers, the recordings with the speech
/// inputs the systems see (EMA joined or inverted), and the inversion model those were made
/// with.
struct Prepared<'a> {
    input: ExperimentInput<'a>,
    speakers: Vec<String>,
    recs: Vec<Rec<'a>>,
    speech_columns: Vec<String>,
    inversion: Option<InversionModel>,
}

impl<'a> Prepared<'a> {
    /// The recordings of `split`, of speaker `spk` or of all.
    fn pick(&self, spk: Option<&str>, split: Split) -> Vec<&Rec<'a>> {
        self.recs
            .iter()
            .filter(|r| r.r.split == split && spk.is_none_or(|s| r.r.speaker == s))
            .collect()
    }
}

/// The trained bottleneck net with its summary, its step key's hash (part of the keys of
/// the systems that read it) and its training's tally.
struct TrainedBottleneck {
    net: Bottleneck,
    summary: NetSummary,
    key_hash: String,
    tally: Tally,
}

/// What one system's job produced.
struct SystemRun {
    entry: Entry,
    control: Option<Entry>,
    bundle: SystemBundle,
    motion: Vec<TestMotion>,
    tally: Tally,
}

/// The steps one system's job announces: one per speaker and pass, and its pooled net.
fn per_system_steps(cfg: &SystemConfig, speakers: usize) -> usize {
    speakers * if cfg.common_epoch { 2 } else { 1 } + usize::from(cfg.pooled_init)
}

/// A job of a run after the inversion: the bottleneck net, which the systems that read it
/// wait for, or one system (its index in [`ExperimentInput::systems`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Job {
    Bottleneck,
    System(usize),
}

/// What the lanes share: the jobs not yet taken, and what the finished ones produced.
struct Board {
    pending: Vec<Job>,
    bottleneck: Option<Arc<TrainedBottleneck>>,
    systems: Vec<Option<SystemRun>>,
}

/// The run's hooks shared by its lanes, one call at a time. `stop` is set when a lane
/// fails: the other lanes' networks then see a cancelled run and end.
struct SharedHooks<'h> {
    inner: Mutex<&'h mut dyn Hooks>,
    stop: AtomicBool,
}

/// One lane's handle on [`SharedHooks`].
struct LaneHooks<'s, 'h>(&'s SharedHooks<'h>);

/// The guard of `m`, also after a lane panicked holding it (the panic itself reaches the
/// caller when the lanes are joined).
fn lock<T: ?Sized>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Hooks for LaneHooks<'_, '_> {
    fn event(&mut self, event: Event<'_>) {
        lock(&self.0.inner).event(event);
    }
    fn cancelled(&self) -> bool {
        self.0.stop.load(Ordering::Relaxed) || lock(&self.0.inner).cancelled()
    }
    fn load_step(&mut self, key: &StepKey) -> Option<Vec<u8>> {
        lock(&self.0.inner).load_step(key)
    }
    fn save_step(&mut self, key: &StepKey, bytes: &[u8]) -> Result<()> {
        lock(&self.0.inner).save_step(key, bytes)
    }
}

/// One lane: takes the first job in `board` whose inputs are ready and runs it, until no
/// job is left that it could start (a job waiting for the bottleneck net is then taken by
/// the lane training that net, after it). It returns rather than waits: rayon may run a
/// lane on top of another's stack on one thread, where waiting for the other would never
/// end. A failure or a panic stops the other lanes.
fn lane(
    ctx: &Prepared<'_>,
    board: &Mutex<Board>,
    hooks: &SharedHooks<'_>,
    first_step: usize,
    of: usize,
) -> Result<()> {
    let cfg = ctx.input.config;
    let uses_bn = ctx.input.systems.iter().any(|s| s.uses_bottleneck());
    let per_system = per_system_steps(cfg, ctx.speakers.len());
    let mut h = LaneHooks(hooks);
    loop {
        let (job, bn) = {
            let mut b = lock(board);
            if hooks.stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            let ready = b.pending.iter().position(|j| match *j {
                Job::Bottleneck => true,
                Job::System(i) => !ctx.input.systems[i].uses_bottleneck() || b.bottleneck.is_some(),
            });
            let Some(k) = ready else {
                return Ok(());
            };
            (b.pending.remove(k), b.bottleneck.clone())
        };
        // Steps are numbered in the order of a run of one job at a time, whatever order
        // the lanes take them in.
        let done = match job {
            Job::Bottleneck => {
                let mut steps = Steps {
                    index: first_step,
                    of,
                };
                fit_bottleneck(ctx, &mut h, &mut steps).map(|t| {
                    lock(board).bottleneck = Some(Arc::new(t));
                })
            }
            Job::System(i) => {
                let system = ctx.input.systems[i];
                let mut steps = Steps {
                    index: first_step + usize::from(uses_bn) + i * per_system,
                    of,
                };
                let bn = bn.as_deref().filter(|_| system.uses_bottleneck());
                run_system(ctx, system, bn, &mut h, &mut steps).map(|r| {
                    lock(board).systems[i] = Some(r);
                })
            }
        };
        if let Err(e) = done {
            hooks.stop.store(true, Ordering::Relaxed);
            return Err(e);
        }
    }
}

impl ExperimentInput<'_> {
    /// The jobs that run at once: [`ExperimentInput::jobs_at_once`], at least 1, at most one
    /// per thread of the current rayon pool and at most the run's jobs (the bottleneck net
    /// if a system reads it, and the systems). 1 unless hms-nets splits the products itself
    /// ([`hms_nets::single_threaded_blas`]): with BLAS threading each product, two jobs
    /// would only oversubscribe the cores.
    pub fn lanes(&self) -> usize {
        if !hms_nets::single_threaded_blas() {
            return 1;
        }
        let jobs =
            self.systems.len() + usize::from(self.systems.iter().any(|s| s.uses_bottleneck()));
        self.jobs_at_once
            .min(rayon::current_num_threads())
            .min(jobs)
            .max(1)
    }
}

/// Sets the lanes' `stop` when dropped in a panic, so that the other lanes end their job
/// instead of running every job left before the panic reaches the caller.
struct StopOnPanic<'a>(&'a AtomicBool);

impl Drop for StopOnPanic<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.store(true, Ordering::Relaxed);
        }
    }
}

/// Runs the bottleneck net's job and every system's, [`ExperimentInput::jobs_at_once`] at
/// a time on rayon's pool (one after the other when it has one thread), and returns the
/// bottleneck net with the systems' runs in the order asked. Steps are numbered from
/// `first_step`, of `of`.
fn run_jobs(
    ctx: &Prepared<'_>,
    hooks: &mut dyn Hooks,
    first_step: usize,
    of: usize,
) -> Result<(Option<Arc<TrainedBottleneck>>, Vec<SystemRun>)> {
    let systems = ctx.input.systems;
    let lanes = ctx.input.lanes();
    let mut pending: Vec<Job> = systems
        .iter()
        .any(|s| s.uses_bottleneck())
        .then_some(Job::Bottleneck)
        .into_iter()
        .chain((0..systems.len()).map(Job::System))
        .collect();
    if lanes > 1 {
        // The longest jobs first, so that the run does not end on one long job alone: the
        // bottleneck net, then the recurrent systems (their networks take the longest), the
        // bottleneck's readers before the others. Those wait for the net, so while it trains
        // the other lane takes the first system that does not read it. The order changes no
        // result.
        pending.sort_by_key(|j| match *j {
            Job::Bottleneck => (0, 0, 0),
            Job::System(i) => (
                1,
                usize::from(!systems[i].is_recurrent()),
                usize::from(!systems[i].uses_bottleneck()),
            ),
        });
    }
    let board = Mutex::new(Board {
        pending,
        bottleneck: None,
        systems: (0..systems.len()).map(|_| None).collect(),
    });
    let shared = SharedHooks {
        inner: Mutex::new(hooks),
        stop: AtomicBool::new(false),
    };
    let errors = Mutex::new(Vec::new());
    let run_lane = || {
        let _stop = StopOnPanic(&shared.stop);
        if let Err(e) = lane(ctx, &board, &shared, first_step, of) {
            lock(&errors).push(e);
        }
    };
    rayon::scope(|s| {
        for _ in 1..lanes {
            s.spawn(|_| run_lane());
        }
        run_lane();
    });
    let mut errors = errors.into_inner().unwrap_or_else(PoisonError::into_inner);
    if !errors.is_empty() {
        // The failure itself, rather than the cancellation it caused in the other lanes.
        let k = errors
            .iter()
            .position(|e| !matches!(e, SystemError::Cancelled { .. }))
            .unwrap_or(0);
        return Err(errors.swap_remove(k));
    }
    let board = board.into_inner().unwrap_or_else(PoisonError::into_inner);
    let runs = board
        .systems
        .into_iter()
        .zip(systems)
        .map(|(r, s)| r.ok_or_else(|| SystemError::Input(format!("system {s} was never trained"))))
        .collect::<Result<Vec<_>>>()?;
    Ok((board.bottleneck, runs))
}

/// Trains the bottleneck net on every speaker's training data (or takes it from the step
/// store): the net, its summary, its step key's hash (part of the keys of the systems that
/// read it) and its tally.
fn fit_bottleneck(
    ctx: &Prepared<'_>,
    hooks: &mut dyn Hooks,
    steps: &mut Steps,
) -> Result<TrainedBottleneck> {
    let (input, cfg, speech_columns) = (&ctx.input, ctx.input.config, &ctx.speech_columns);
    let pick = |spk: Option<&str>, split: Split| ctx.pick(spk, split);
    let mut tally = Tally::default();
    let mut kh = KeyHasher::new("bottleneck");
    kh.json(&(
        cfg.hidden,
        cfg.context,
        BottleneckNetKey::of(&cfg.bottleneck),
        cfg.train,
        cfg.ema,
        &speech_columns,
    ));
    kh.json(&input.diagnose);
    for r in pick(None, Split::Train)
        .iter()
        .chain(&pick(None, Split::Valid))
    {
        kh.text(&r.hash);
    }
    let key = kh.finish("bottleneck");
    let key_hash = key.hash.clone();
    let (stored, t0) = steps.begin(hooks, &key.name, Some(&key));
    let train_recs = pick(None, Split::Train);
    let norm = Normaliser::fit(&train_recs.iter().map(|r| &r.speech).collect::<Vec<_>>())?;
    let hnorm = Normaliser::fit(&train_recs.iter().map(|r| &r.r.head).collect::<Vec<_>>())?;
    let prep = |r: &Rec<'_>| -> Result<(Array2<f32>, Array2<f32>)> {
        let x = hms_stack::stack_context(&norm.apply(&r.speech)?, cfg.context, cfg.context)?;
        Ok(f32_pair(&x, &hnorm.apply(&r.r.head)?))
    };
    let tr = train_recs
        .iter()
        .map(|r| prep(r))
        .collect::<Result<Vec<_>>>()?;
    let va = pick(None, Split::Valid)
        .iter()
        .map(|r| prep(r))
        .collect::<Result<Vec<_>>>()?;
    let layout = cfg.bottleneck_net(speech_columns.len())?;
    let (net, summary, _) = fit_net(
        hooks,
        &key,
        stored,
        &layout,
        cfg,
        &tr,
        &va,
        false,
        input.diagnose,
        None,
        None,
    )?;
    tally.add("bottleneck", &summary);
    hooks.event(Event::StepDone {
        step: &key.name,
        seconds: t0.elapsed().as_secs_f64(),
    });
    let b = Bottleneck {
        net,
        input_norm: norm,
        output_norm: hnorm,
        context: cfg.context,
        tap: cfg.bottleneck.position,
        stack: cfg.bottleneck.stack,
        stack_step: cfg.bottleneck.stack_step,
    };
    b.check()?;
    Ok(TrainedBottleneck {
        net: b,
        summary,
        key_hash,
        tally,
    })
}

/// Trains and scores one system (its pooled net, if any, and one net per speaker, or takes
/// them from the step store), with its untrained control when comparisons are asked for.
/// `bn`: the trained bottleneck net, for a system that reads it.
fn run_system(
    ctx: &Prepared<'_>,
    system: System,
    bn: Option<&TrainedBottleneck>,
    hooks: &mut dyn Hooks,
    steps: &mut Steps,
) -> Result<SystemRun> {
    let (input, cfg) = (&ctx.input, ctx.input.config);
    let (speakers, speech_columns, inversion) =
        (&ctx.speakers, &ctx.speech_columns, &ctx.inversion);
    let pick = |spk: Option<&str>, split: Split| ctx.pick(spk, split);
    let bn_hash = bn.map_or("", |b| b.key_hash.as_str());
    let mut tally = Tally::default();
    let mut motion = Vec::new();
    let pipeline = InputPipeline::new(
        system,
        cfg.context,
        if system.uses_bottleneck() {
            bn.map(|b| b.net.clone())
        } else {
            None
        },
    )?;
    let mut trained = Vec::new();
    let mut untrained = Vec::new();
    let mut models = BTreeMap::new();
    let mut best_epochs = BTreeMap::new();
    // With `common_epoch` a first pass trains every speaker's net as configured and keeps
    // only its validation curve; the second trains them all for the epoch those curves
    // choose together (`SystemConfig::at_common_epoch`). One pass otherwise.
    //
    // With `pooled_init` a collecting pass (pass 0) prepares every speaker's training and
    // validation data, normalised as its speaker net sees them, without training; the
    // pooled net is trained on them all, and the training passes start from it.
    let first = usize::from(cfg.pooled_init);
    let passes = first + if cfg.common_epoch { 2 } else { 1 };
    let mut pass_cfg = cfg.clone();
    let mut first_reports: Vec<TrainReport> = Vec::new();
    let mut common_kept = None;
    let (mut pooled_tr, mut pooled_va) = (Vec::new(), Vec::new());
    // The pooled net and its step key's hash (part of every speaker net's key).
    let mut pooled: Option<(Network<f32>, String)> = None;
    let mut pooled_summary = None;
    for pass in 0..passes {
        if cfg.pooled_init && pass == first {
            let layout = cfg.speaker_net(system, pipeline.width(speech_columns.len()))?;
            let mut kh = KeyHasher::new("pooled");
            // It watches its validation loss whatever the speaker nets watch.
            let mut view = cfg.speaker_step_view(system);
            view.select_on_local_cca = false;
            view.select_on_angle_loss = false;
            kh.json(&(system, view, input.diagnose));
            if system.uses_bottleneck() {
                kh.text(bn_hash);
            }
            if cfg.linear_base {
                kh.linear_base();
            }
            for r in pick(None, Split::Train)
                .iter()
                .chain(&pick(None, Split::Valid))
            {
                kh.text(&r.hash);
            }
            let key = kh.finish(&format!("{system}/pooled"));
            let (stored, t0) = steps.begin(hooks, &key.name, Some(&key));
            // Over linear maps it starts as the speaker nets do: at the maps themselves.
            let start = if cfg.linear_base {
                Some(initial_net(&layout, cfg, true)?)
            } else {
                None
            };
            let (net, summary, _) = fit_net(
                hooks,
                &key,
                stored,
                &layout,
                cfg,
                &std::mem::take(&mut pooled_tr),
                &std::mem::take(&mut pooled_va),
                false,
                input.diagnose,
                None,
                start.as_ref(),
            )?;
            tally.add(&key.name, &summary);
            hooks.event(Event::StepDone {
                step: &key.name,
                seconds: t0.elapsed().as_secs_f64(),
            });
            pooled = Some((net, key.hash.clone()));
            pooled_summary = Some(summary);
        }
        if pass == first + 1 {
            let reports: Vec<&TrainReport> = first_reports.iter().collect();
            let (e, loss) = pooled_epoch(&reports, 1).ok_or_else(|| {
                SystemError::Input(format!(
                    "{system}: no epoch of the first pass has a finite validation loss averaged over the speakers"
                ))
            })?;
            common_kept = Some((e, loss));
            pass_cfg = cfg.at_common_epoch(system, e);
        }
        let cfg = &pass_cfg;
        for spk in speakers {
            let mut kh = KeyHasher::new("speaker");
            kh.json(&(system, cfg.speaker_step_view(system), input.diagnose));
            // Only a system that reads the bottleneck depends on it: a `dnn` net trained in
            // an `all` run is reused by a `dnn` run.
            if system.uses_bottleneck() {
                kh.text(bn_hash);
            }
            if let Some((_, h)) = &pooled {
                kh.text(h);
            }
            let collecting = pass < first;
            let (tri, vai, tei) = (
                pick(Some(spk), Split::Train),
                pick(Some(spk), Split::Valid),
                pick(Some(spk), Split::Test),
            );
            for r in tri.iter().chain(&vai) {
                kh.text(&r.hash);
            }
            // The map under the network is fitted by code whose settings the configuration
            // does not hold: they go into the key with it.
            if cfg.linear_base {
                kh.linear_base();
            }
            // The score that chooses the epoch and the inference is computed by this code.
            if cfg.select_on_local_cca {
                kh.text("select-on-local-cca: epoch and inference by the post-processed score");
            }
            if cfg.select_on_angle_loss {
                kh.text("select-on-angle-loss: epoch and inference by the angle columns' loss");
            }
            let key = kh.finish(&format!("{system}/{spk}"));
            let (stored, t0) = if collecting {
                (None, Instant::now())
            } else {
                steps.begin(hooks, &key.name, Some(&key))
            };
            let inputs = |rs: &[&Rec<'_>]| -> Result<Vec<Track>> {
                rs.iter().map(|r| pipeline.inputs(&r.speech)).collect()
            };
            let (xtr, xva) = (inputs(&tri)?, inputs(&vai)?);
            let xnorm = Normaliser::fit(&xtr.iter().collect::<Vec<_>>())?;
            // The speaker nets' targets: the 9 head-motion columns, or with `angle_targets`
            // pitch, yaw and roll alone.
            let target = |r: &Rec<'_>| -> Result<Track> {
                Ok(if cfg.angle_targets {
                    r.r.head.select_indices(&[0, 1, 2])?
                } else {
                    r.r.head.clone()
                })
            };
            let (ttr, tva) = (
                tri.iter().map(|r| target(r)).collect::<Result<Vec<_>>>()?,
                vai.iter().map(|r| target(r)).collect::<Result<Vec<_>>>()?,
            );
            let ynorm = Normaliser::fit(&ttr.iter().collect::<Vec<_>>())?;
            // The linear map under the network, if any: fitted on this speaker's training
            // recordings to the network's z-normalised targets; the network learns the rest.
            let linear = if cfg.linear_base {
                let heads = ttr
                    .iter()
                    .map(|h| Ok(ynorm.apply(h)?.into_data()))
                    .collect::<Result<Vec<_>>>()?;
                let pairs: Vec<(&Track, ndarray::ArrayView2<'_, f64>)> = tri
                    .iter()
                    .zip(&heads)
                    .map(|(r, y)| (&r.speech, y.view()))
                    .collect();
                Some(LinearMap::fit_targets(
                    &pairs,
                    LINEAR_BASE_REACH,
                    LINEAR_BASE_STEP,
                )?)
            } else {
                None
            };
            let prep = |x: &[Track],
                        rs: &[&Rec<'_>],
                        ts: &[Track]|
             -> Result<Vec<(Array2<f32>, Array2<f32>)>> {
                x.iter()
                    .zip(rs)
                    .zip(ts)
                    .map(|((x, r), t)| {
                        let mut y = ynorm.apply(t)?.into_data();
                        if let Some(l) = &linear {
                            y -= &l.predict(&r.speech)?;
                        }
                        Ok((to_f32(xnorm.apply(x)?.data()), to_f32(&y)))
                    })
                    .collect()
            };
            let (tr, va) = (prep(&xtr, &tri, &ttr)?, prep(&xva, &vai, &tva)?);
            if collecting {
                pooled_tr.extend(tr);
                pooled_va.extend(va);
                continue;
            }
            let layout = cfg.speaker_net(system, pipeline.width(speech_columns.len()))?;
            let rescaler = train_rescaler(&tri)?;
            // Early stopping on the validation recordings' local CCA after post-processing,
            // computed as the report computes it (map added back, de-normalised, rescaled and
            // smoothed), when the configuration asks for it.
            let valid_linear = match &linear {
                Some(l) => vai
                    .iter()
                    .map(|r| l.predict(&r.speech))
                    .collect::<Result<Vec<_>>>()?,
                None => Vec::new(),
            };
            let valid_orig: Vec<Array2<f64>> = vai.iter().map(|r| angles(&r.r.head)).collect();
            let local_cca = |preds: &[Array2<f64>]| -> Result<f64> {
                if preds.len() != valid_orig.len() {
                    return Err(SystemError::Input(format!(
                        "{} predictions for {} validation recordings",
                        preds.len(),
                        valid_orig.len()
                    )));
                }
                let mut sum = 0.0;
                for (k, (p, orig)) in preds.iter().zip(&valid_orig).enumerate() {
                    let y = match valid_linear.get(k) {
                        Some(l) => p + l,
                        None => p.clone(),
                    };
                    let raw = ynorm.invert_matrix(y.view())?.slice(s![.., ..3]).to_owned();
                    let post = post_process(&raw, &rescaler, &cfg.post, 1.0)?;
                    sum += cca_scores(orig.view(), post.view(), &cfg.local_cca)?.local;
                }
                Ok(sum / preds.len().max(1) as f64)
            };
            // Early stopping on the angle columns' validation loss, when asked for: minus the
            // per-frame squared error summed over pitch, yaw and roll, averaged over the
            // validation frames (the paper's loss convention, on three of its columns).
            let angle_loss = |preds: &[Array2<f64>]| -> Result<f64> { angle_score(preds, &va) };
            let scorer: Option<Scorer<'_>> = if cfg.select_on_local_cca {
                Some(&local_cca)
            } else if cfg.select_on_angle_loss {
                Some(&angle_loss)
            } else {
                None
            };
            let (net, summary, choice) = fit_net(
                hooks,
                &key,
                stored,
                &layout,
                cfg,
                &tr,
                &va,
                true,
                input.diagnose,
                scorer,
                pooled.as_ref().map(|p| &p.0),
            )?;
            tally.add(&key.name, &summary);
            // The first pass of a common-epoch run: only the validation curve is kept.
            if pass + 1 < passes {
                first_reports.push(summary.report);
                hooks.event(Event::StepDone {
                    step: &key.name,
                    seconds: t0.elapsed().as_secs_f64(),
                });
                continue;
            }
            // The test inputs only once the first pass is past.
            let xte = inputs(&tei)?;
            best_epochs.insert(spk.clone(), summary.report.best_epoch);
            let model = SpeakerModel {
                net,
                input_norm: xnorm.clone(),
                output_norm: ynorm.clone(),
                inference: choice.as_ref().map_or(Inference::Whole, |c| c.chosen),
                rescaler: rescaler.clone(),
                linear,
            };
            model.check()?;
            // Test recordings keep their synthesised motion; validation ones only their scores.
            let score_all = |xs: &[Track], rs: &[&Rec<'_>], keep: &mut Vec<_>| {
                xs.iter()
                    .zip(rs)
                    .map(|(x, r)| {
                        score(
                            r,
                            model.predict(x, &r.speech)?,
                            &rescaler,
                            cfg,
                            system.name(),
                            keep,
                        )
                    })
                    .collect::<Result<Vec<_>>>()
            };
            let test = score_all(&xte, &tei, &mut motion)?;
            let valid = score_all(&xva, &vai, &mut Vec::new())?;
            let diagnostics = if input.diagnose {
                let train_heads: Vec<Array2<f64>> = ttr
                    .iter()
                    .map(|h| Ok(ynorm.apply(h)?.into_data()))
                    .collect::<Result<_>>()?;
                let valid_heads: Vec<Array2<f64>> = tva
                    .iter()
                    .map(|h| Ok(ynorm.apply(h)?.into_data()))
                    .collect::<Result<_>>()?;
                Some(diagnose(
                    &model,
                    cfg,
                    (&tr, &va),
                    (&tri, &vai),
                    (&train_heads, &valid_heads),
                )?)
            } else {
                None
            };
            trained.push(SpeakerResult {
                speaker: spk.clone(),
                valid_mean: Some(mean_scores(&valid)?),
                mean: mean_scores(&test)?,
                net: Some(summary),
                inference: choice,
                diagnostics,
                test,
            });
            if input.comparisons {
                let control = SpeakerModel {
                    net: initial_net(&layout, cfg, true)?,
                    inference: Inference::Whole,
                    ..model.clone()
                };
                let name = format!("{system} (untrained)");
                let mut test = Vec::new();
                for (x, r) in xte.iter().zip(&tei) {
                    test.push(score(
                        r,
                        control.predict(x, &r.speech)?,
                        &rescaler,
                        cfg,
                        &name,
                        &mut motion,
                    )?);
                }
                untrained.push(SpeakerResult {
                    speaker: spk.clone(),
                    net: None,
                    inference: None,
                    diagnostics: None,
                    mean: mean_scores(&test)?,
                    valid_mean: None,
                    test,
                });
            }
            models.insert(spk.clone(), model);
            hooks.event(Event::StepDone {
                step: &key.name,
                seconds: t0.elapsed().as_secs_f64(),
            });
        }
    }
    let mut e = entry(system.name().into(), EntryKind::System(system), trained)?;
    e.common_epoch_kept = common_kept;
    e.pooled = pooled_summary;
    let control = if input.comparisons {
        Some(entry(
            format!("{system} (untrained)"),
            EntryKind::Untrained(system),
            untrained,
        )?)
    } else {
        None
    };
    let bundle = SystemBundle::new(
            cfg.clone(),
            speech_columns.clone(),
            inversion.clone(),
            pipeline,
            models,
            Provenance {
                hmsynth: env!("CARGO_PKG_VERSION").into(),
                corpus: input.corpus_name.into(),
                corpus_manifest_sha256: input.manifest_sha256.map(str::to_string),
                best_epochs,
                notes: common_kept
                    .map(|(e, loss)| {
                        (
                            "common_epoch".to_string(),
                            format!("every speaker's network trained for and kept at epoch {e} (first-pass validation loss averaged over the speakers {loss:.4})"),
                        )
                    })
                    .into_iter()
                    .collect(),
            },
        )?;
    Ok(SystemRun {
        entry: e,
        control,
        bundle,
        motion,
        tally,
    })
}

/// Trains and scores `input.systems` on `input.corpus` (see the module docs).
///
/// # Errors
/// A corpus that cannot run the experiment (named), invalid settings, training failures,
/// [`SystemError::Cancelled`] when the hooks stop it, or a failing step store.
pub fn run_experiment(input: &ExperimentInput<'_>, hooks: &mut dyn Hooks) -> Result<Experiment> {
    let t_start = Instant::now();
    let cfg = input.config;
    cfg.check()?;
    let speakers = check_corpus(input)?;
    let uses_bn = input.systems.iter().any(|s| s.uses_bottleneck());
    let uses_inv = cfg.ema == EmaInput::Inversion;
    let mut steps = Steps {
        index: 0,
        of: usize::from(uses_inv)
            + usize::from(uses_bn)
            + input.systems.len() * per_system_steps(cfg, speakers.len())
            + if input.comparisons { speakers.len() } else { 0 },
    };
    let mut tally = Tally::default();
    // The inversion model, trained on every speaker's training recordings (their measured
    // EMA), early-stopped and chosen on the validation recordings, scored on the test ones.
    let (inversion, inversion_summary) = if uses_inv {
        let (model, summary) = fit_inversion(input, hooks, &mut steps)?;
        tally.seconds += summary.seconds;
        if !summary.reused {
            // Matrix-product FLOPs of each candidate's training and validation passes.
            let r = &summary.report;
            for c in &r.candidates {
                let epochs = c.train.epochs.len() as f64;
                tally.flops += c.net.train_flops_per_frame() * r.train_frames as f64 * epochs
                    + c.net.infer_flops_per_frame() * r.valid_frames as f64 * (epochs + 2.0);
            }
        }
        (Some(model), Some(summary))
    } else {
        (None, None)
    };
    let recs: Vec<Rec<'_>> = input
        .corpus
        .iter()
        .map(|r| {
            let speech = match (cfg.ema, &r.ema, &inversion) {
                (EmaInput::Truth, Some(e), _) => hms_speech::join_ema(&r.speech, e)?,
                (EmaInput::Inversion, _, Some(m)) => m
                    .features(&r.speech, &cfg.frontend)
                    .map_err(|e| SystemError::Input(format!("recording {}: {e}", r.id)))?,
                _ => r.speech.clone(),
            };
            let mut h = Sha256::new();
            h.update(track_hash(&speech));
            h.update(track_hash(&r.head));
            h.update(&r.id);
            h.update(&r.speaker);
            let hash = h.finalize().iter().map(|b| format!("{b:02x}")).collect();
            Ok(Rec { r, speech, hash })
        })
        .collect::<Result<_>>()?;
    let speech_columns = recs[0].speech.names().to_vec();
    if let Some(bad) = recs
        .iter()
        .find(|r| r.speech.names() != speech_columns.as_slice())
    {
        return Err(SystemError::Corpus(format!(
            "recording {} has {} speech columns, {} has {}",
            bad.r.id,
            bad.speech.n_dims(),
            recs[0].r.id,
            speech_columns.len()
        )));
    }
    let ctx = Prepared {
        input: *input,
        speakers,
        recs,
        speech_columns,
        inversion,
    };
    let pick = |spk: Option<&str>, split: Split| ctx.pick(spk, split);
    let speakers = &ctx.speakers;
    let (bottleneck, runs) = run_jobs(&ctx, hooks, usize::from(uses_inv), steps.of)?;
    steps.index = usize::from(uses_inv)
        + usize::from(uses_bn)
        + input.systems.len() * per_system_steps(cfg, speakers.len());
    let bn_summary = bottleneck.map(|b| {
        tally.merge(&b.tally);
        b.summary.clone()
    });
    let mut motion = Vec::new();
    let mut systems = Vec::new();
    let mut controls = Vec::new();
    let mut bundles = Vec::new();
    for run in runs {
        tally.merge(&run.tally);
        motion.extend(run.motion);
        systems.push(run.entry);
        controls.extend(run.control);
        bundles.push(run.bundle);
    }

    // Linear baselines: frame-wise, and +-1 s of context every 100 ms.
    let mut baselines = Vec::new();
    if input.comparisons {
        let mut per: BTreeMap<usize, Vec<SpeakerResult>> = BTreeMap::new();
        for spk in speakers {
            let name = format!("linear/{spk}");
            let (_, t0) = steps.begin(hooks, &name, None);
            let tri = pick(Some(spk), Split::Train);
            let pairs: Vec<(&Track, &Track)> = tri.iter().map(|r| (&r.speech, &r.r.head)).collect();
            let rescaler = train_rescaler(&tri)?;
            for reach in [0usize, 100] {
                let map = LinearMap::fit(&pairs, reach, 10)?;
                let label = linear_name(reach);
                let mut test = Vec::new();
                for r in pick(Some(spk), Split::Test) {
                    test.push(score(
                        r,
                        map.predict(&r.speech)?,
                        &rescaler,
                        cfg,
                        &label,
                        &mut motion,
                    )?);
                }
                let mut valid = Vec::new();
                for r in pick(Some(spk), Split::Valid) {
                    valid.push(score(
                        r,
                        map.predict(&r.speech)?,
                        &rescaler,
                        cfg,
                        &label,
                        &mut Vec::new(),
                    )?);
                }
                per.entry(reach).or_default().push(SpeakerResult {
                    speaker: spk.clone(),
                    net: None,
                    inference: None,
                    diagnostics: None,
                    mean: mean_scores(&test)?,
                    valid_mean: Some(mean_scores(&valid)?),
                    test,
                });
            }
            hooks.event(Event::StepDone {
                step: &name,
                seconds: t0.elapsed().as_secs_f64(),
            });
        }
        for (reach, sp) in per {
            baselines.push(entry(linear_name(reach), EntryKind::Linear { reach }, sp)?);
        }
    }

    let mut original = Vec::new();
    for r in pick(None, Split::Test) {
        original.push(OriginalMotion {
            speaker: r.r.speaker.clone(),
            recording: r.r.id.clone(),
            stats: hms_cca::motion_stats(angles(&r.r.head).view(), r.r.head.rate())?,
        });
    }
    let mut recordings: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut frames: BTreeMap<String, usize> = BTreeMap::new();
    for r in input.corpus {
        let split = format!("{:?}", r.split).to_lowercase();
        recordings
            .entry(split.clone())
            .or_default()
            .push(r.id.clone());
        *frames.entry(split).or_default() += r.head.n_frames();
    }
    let results = Results {
        format: RESULTS_FORMAT.into(),
        version: RESULTS_VERSION,
        corpus: CorpusSummary {
            name: input.corpus_name.into(),
            manifest_sha256: input.manifest_sha256.map(str::to_string),
            speakers: speakers.clone(),
            recordings,
            frames,
            speech_columns: ctx.speech_columns.len(),
        },
        config: cfg.clone(),
        updates_per_epoch: tally.updates_per_epoch,
        bottleneck: bn_summary,
        inversion: inversion_summary,
        systems,
        controls,
        baselines,
        original,
        timings: Timings {
            total_seconds: t_start.elapsed().as_secs_f64(),
            training_seconds: tally.seconds,
            training_flops: tally.flops,
            jobs_at_once: input.lanes(),
            ..Timings::default()
        },
        environment: BTreeMap::new(),
    };
    Ok(Experiment {
        results,
        bundles,
        motion,
    })
}

/// Trains one system on a loaded corpus (the systems' default comparisons included) and
/// returns its bundle with the scores: [`run_experiment`] for a single system.
///
/// # Errors
/// As [`run_experiment`].
pub fn train_system(
    corpus: &[LoadedRecording],
    corpus_name: &str,
    system: System,
    cfg: &SystemConfig,
    hooks: &mut dyn Hooks,
) -> Result<(SystemBundle, Results)> {
    let exp = run_experiment(
        &ExperimentInput {
            corpus,
            corpus_name,
            manifest_sha256: None,
            systems: &[system],
            config: cfg,
            comparisons: true,
            diagnose: false,
            jobs_at_once: 1,
        },
        hooks,
    )?;
    let bundle = exp
        .bundles
        .into_iter()
        .next()
        .ok_or_else(|| SystemError::Corpus("no system was trained".into()))?;
    Ok((bundle, exp.results))
}

/// The display name of a linear baseline with `reach` frames of context on each side.
pub fn linear_name(reach: usize) -> String {
    if reach == 0 {
        "linear (frame-wise)".into()
    } else {
        format!("linear +-{} s", reach as f64 / 100.0)
    }
}
