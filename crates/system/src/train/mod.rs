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
//!
//! Each system is trained from its plan ([`SystemPlan`]), made once per run: the modules
//! below never ask a system what kind it is.
//!
//! - `hooks`: what a run tells and asks its caller; `steps`: step keys and the stored form;
//! - `jobs`: the lanes and the board; `bottleneck`: the bottleneck net's job; `speakers`: a
//!   system's job (pooled net, speaker nets, scores, bundle);
//! - `fit`: fitting one network; `diagnose`: its diagnostics; `inversion`: the inversion
//!   step; `score`: scoring synthesised motion.

mod alive;
mod bottleneck;
mod diagnose;
mod fit;
mod hooks;
mod inversion;
mod jobs;
mod score;
mod speakers;
mod steps;

pub use alive::{ALIVE_CCA_SLACK, ALIVE_K, ALIVE_SEEDS, FROZEN_SEEDS};
pub use diagnose::REACH_MAX_OFFSET;
pub use hooks::{Event, Hooks, NoHooks, StepKey};

use crate::bundle::SystemBundle;
use crate::causal::{delay_front, input_delay};
use crate::config::{EmaInput, SystemConfig};
use crate::error::{Result, SystemError};
use crate::eval::{LinearMap, RIDGE_GRID};
use crate::plan::SystemPlan;
use crate::results::{
    CorpusSummary, Entry, EntryKind, InversionSummary, NetSummary, OriginalMotion, RecordingScores,
    Results, SpeakerResult, Timings, RESULTS_FORMAT, RESULTS_VERSION,
};
use crate::system::{Lookahead, System};
use hms_articulatory::InversionModel;
use hms_corpus::{LoadedRecording, Split};
use hms_post::FixedRescaler;
use hms_track::Track;
use ndarray::{s, Array2, ArrayView2};
use score::{angles, entry, fixed_rescaler, mean_scores, score, train_rescaler, Post};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::time::Instant;
use steps::{track_hash, Steps};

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
    /// ([`crate::NetDiagnostics`]).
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

/// One recording as the systems see it.
struct Rec<'a> {
    r: &'a LoadedRecording,
    /// The speech inputs the systems see (EMA joined or inverted).
    speech: Track,
    /// Hash of its inputs, targets and names (part of the step keys).
    hash: String,
}

/// Checks that the corpus can run the experiment: every speaker has training, validation
/// and test recordings; recurrent systems get recordings of at least one window; test
/// recordings hold at least one local-CCA window; the EMA the configuration asks for exists.
fn check_corpus(input: &ExperimentInput<'_>, plans: &[SystemPlan]) -> Result<Vec<String>> {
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
    let recurrent = plans.iter().any(|p| p.recurrent);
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

/// Checks that the configuration can train the causal systems asked for: they read the 28
/// acoustic columns alone (estimated EMA would add the inversion net's look-ahead), no
/// linear map under the network (it reads a symmetric context), and choose their training
/// length by a loss (local CCA selection post-processes as the paper does, not causally).
fn check_causal(input: &ExperimentInput<'_>) -> Result<()> {
    let cfg = input.config;
    let Some(s) = input.systems.iter().find(|s| s.is_causal()) else {
        return Ok(());
    };
    if cfg.ema != EmaInput::None {
        return Err(SystemError::config(
            "ema",
            cfg.ema,
            format!("{s} reads the 28 acoustic columns alone: use --ema none"),
        ));
    }
    if cfg.linear_base {
        return Err(SystemError::config(
            "linear_base",
            true,
            format!("{s} has no linear map under its network (the map reads a symmetric context)"),
        ));
    }
    if cfg.selection == crate::config::Selection::LocalCca {
        return Err(SystemError::config(
            "selection",
            cfg.selection,
            format!("{s} chooses its training length by a loss (loss, angle-loss or common-epoch)"),
        ));
    }
    Ok(())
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

    /// Counts the inversion step: its time, and unless reused the matrix-product FLOPs of
    /// each candidate's training and validation passes.
    fn add_inversion(&mut self, summary: &InversionSummary) {
        self.seconds += summary.seconds;
        if !summary.reused {
            let r = &summary.report;
            for c in &r.candidates {
                let epochs = c.train.epochs.len() as f64;
                self.flops += c.net.train_flops_per_frame() * r.train_frames as f64 * epochs
                    + c.net.infer_flops_per_frame() * r.valid_frames as f64 * (epochs + 2.0);
            }
        }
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
    /// One plan per system, in the order of [`ExperimentInput::systems`].
    plans: Vec<SystemPlan>,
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

    /// Whether a system reads the bottleneck features (the bottleneck net is then trained).
    fn reads_bottleneck(&self) -> bool {
        self.plans.iter().any(|p| p.reads_bottleneck)
    }

    /// Steps of the systems' jobs.
    fn system_steps(&self) -> usize {
        self.plans
            .iter()
            .map(|p| p.steps(self.speakers.len()))
            .sum()
    }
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
    check_causal(input)?;
    let plans: Vec<SystemPlan> = input
        .systems
        .iter()
        .map(|&s| SystemPlan::new(s, cfg))
        .collect();
    let speakers = check_corpus(input, &plans)?;
    let uses_bn = plans.iter().any(|p| p.reads_bottleneck);
    let uses_inv = cfg.ema == EmaInput::Inversion;
    let system_steps: usize = plans.iter().map(|p| p.steps(speakers.len())).sum();
    let mut steps = Steps {
        index: 0,
        of: usize::from(uses_inv)
            + usize::from(uses_bn)
            + system_steps
            + if input.comparisons { speakers.len() } else { 0 },
    };
    let mut tally = Tally::default();
    // The inversion model, trained on every speaker's training recordings (their measured
    // EMA), early-stopped and chosen on the validation recordings, scored on the test ones.
    let (inversion, inversion_summary) = if uses_inv {
        let (model, summary) = inversion::fit_inversion(input, hooks, &mut steps)?;
        tally.add_inversion(&summary);
        (Some(model), Some(summary))
    } else {
        (None, None)
    };
    let ctx = prepare(input, plans, speakers, inversion)?;
    let (bottleneck, runs) = jobs::run_jobs(&ctx, hooks, usize::from(uses_inv), steps.of)?;
    steps.index = usize::from(uses_inv) + usize::from(uses_bn) + ctx.system_steps();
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
    let baselines = if input.comparisons {
        linear_baselines(&ctx, hooks, &mut steps, &mut motion)?
    } else {
        Vec::new()
    };
    let ceiling = ceiling(&ctx, &mut motion)?;
    let results = Results {
        format: RESULTS_FORMAT.into(),
        version: RESULTS_VERSION,
        corpus: corpus_summary(&ctx),
        config: cfg.clone(),
        updates_per_epoch: tally.updates_per_epoch,
        bottleneck: bn_summary,
        inversion: inversion_summary,
        systems,
        controls,
        baselines,
        ceiling,
        original: original_motion(&ctx)?,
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

/// The corpus as the jobs read it: every recording with the speech inputs the systems see
/// (the measured EMA joined, or EMA inverted by `inversion`), all with the same columns.
fn prepare<'a>(
    input: &ExperimentInput<'a>,
    plans: Vec<SystemPlan>,
    speakers: Vec<String>,
    inversion: Option<InversionModel>,
) -> Result<Prepared<'a>> {
    let cfg = input.config;
    let recs: Vec<Rec<'a>> = input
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
    Ok(Prepared {
        input: *input,
        plans,
        speakers,
        recs,
        speech_columns,
        inversion,
    })
}

/// The linear baselines, frame-wise and +-1 s of context every 100 ms, fitted per speaker
/// and scored on its test and validation recordings (the test motion goes to `motion`).
fn linear_baselines(
    ctx: &Prepared<'_>,
    hooks: &mut dyn Hooks,
    steps: &mut Steps,
    motion: &mut Vec<TestMotion>,
) -> Result<Vec<Entry>> {
    let cfg = ctx.input.config;
    // The paper's maps read a symmetric context; each look-ahead of a causal system in the
    // run gets maps restricted to it, delayed as its systems' inputs are.
    let mut lookaheads: Vec<Option<Lookahead>> = vec![None];
    for s in ctx.input.systems {
        if let Some(l) = s.lookahead() {
            if !lookaheads.contains(&Some(l)) {
                lookaheads.push(Some(l));
            }
        }
    }
    let mut per: BTreeMap<(Option<Lookahead>, usize), Vec<SpeakerResult>> = BTreeMap::new();
    for spk in &ctx.speakers {
        let name = format!("linear/{spk}");
        let (_, t0) = steps.begin(hooks, &name, None);
        let tri = ctx.pick(Some(spk), Split::Train);
        let vai = ctx.pick(Some(spk), Split::Valid);
        let rescaler = train_rescaler(&tri)?;
        for (lookahead, reach) in lookaheads.iter().flat_map(|&l| [(l, 0usize), (l, 100)]) {
            let delay = lookahead.map_or(0, |l| input_delay(l, &cfg.frontend, reach));
            // Speech read `delay` frames late, cut to the recording's frames (for fitting).
            let late = |r: &Rec<'_>| -> Result<Track> {
                let d = delay_front(&r.speech, delay)?;
                Ok(d.slice_frames(0..r.speech.n_frames())?)
            };
            let predict = |map: &LinearMap, r: &Rec<'_>| -> Result<Array2<f64>> {
                let y = map.predict(&delay_front(&r.speech, delay)?)?;
                Ok(y.slice(s![..r.speech.n_frames(), ..]).to_owned())
            };
            let late_train = tri.iter().map(|r| late(r)).collect::<Result<Vec<_>>>()?;
            let pairs: Vec<(&Track, ArrayView2<'_, f64>)> = late_train
                .iter()
                .zip(&tri)
                .map(|(x, r)| (x, r.r.head.data().slice(s![.., ..3])))
                .collect();
            // The penalty by the rule every recipe choice is made by: the highest mean local
            // CCA after post-processing on the validation recordings, never the test ones.
            let label = linear_label(reach, lookahead);
            let maps = LinearMap::fit_penalties(&pairs, reach, 10, &RIDGE_GRID)?;
            let mut best: Option<(f64, Vec<RecordingScores>, LinearMap, Option<FixedRescaler>)> =
                None;
            for (ridge, map) in RIDGE_GRID.iter().zip(maps) {
                let fixed = match lookahead {
                    Some(_) => Some(fixed_rescaler(
                        &tri.iter()
                            .map(|r| predict(&map, r))
                            .collect::<Result<Vec<_>>>()?,
                        &rescaler,
                    )?),
                    None => None,
                };
                let post = match &fixed {
                    Some(f) => Post::Fixed(f),
                    None => Post::Whole(&rescaler),
                };
                let mut valid = Vec::new();
                for r in &vai {
                    valid.push(score(
                        r,
                        predict(&map, r)?,
                        post,
                        cfg,
                        &label,
                        &mut Vec::new(),
                    )?);
                }
                let v = mean_scores(&valid)?.local_cca_post;
                let better = match &best {
                    None => true,
                    Some((_, b, _, _)) => v > mean_scores(b)?.local_cca_post,
                };
                if better {
                    best = Some((*ridge, valid, map, fixed));
                }
            }
            let Some((ridge, valid, map, fixed)) = best else {
                return Err(SystemError::Input("linear map: no penalty".into()));
            };
            let post = match &fixed {
                Some(f) => Post::Fixed(f),
                None => Post::Whole(&rescaler),
            };
            let mut test = Vec::new();
            for r in ctx.pick(Some(spk), Split::Test) {
                test.push(score(r, predict(&map, r)?, post, cfg, &label, motion)?);
            }
            per.entry((lookahead, reach))
                .or_default()
                .push(netless_speaker(spk, test, &valid, Some(ridge))?);
        }
        hooks.event(Event::StepDone {
            step: &name,
            seconds: t0.elapsed().as_secs_f64(),
        });
    }
    per.into_iter()
        .map(|((lookahead, reach), sp)| {
            entry(
                linear_label(reach, lookahead),
                EntryKind::Linear { reach, lookahead },
                sp,
            )
        })
        .collect()
}

/// A speaker's part of an entry without a network (a linear baseline, the ceiling): its test
/// and validation scores and means, and the ridge penalty it chose, if any.
fn netless_speaker(
    spk: &str,
    test: Vec<RecordingScores>,
    valid: &[RecordingScores],
    ridge: Option<f64>,
) -> Result<SpeakerResult> {
    Ok(SpeakerResult {
        speaker: spk.to_string(),
        net: None,
        inference: None,
        diagnostics: None,
        mean: mean_scores(&test)?,
        valid_mean: Some(mean_scores(valid)?),
        test,
        ridge,
        alive: None,
    })
}

/// The ceiling entry ([`EntryKind::Ceiling`]): every speaker's speech-determined head motion
/// scored on its test and validation recordings as a system's motion is, post-processing
/// included (its test motion goes to `motion`). `None` unless every recording has it.
fn ceiling(ctx: &Prepared<'_>, motion: &mut Vec<TestMotion>) -> Result<Option<Entry>> {
    if ctx.recs.iter().any(|r| r.r.head_speech.is_none()) {
        return Ok(None);
    }
    let cfg = ctx.input.config;
    let name = "ceiling (speech-determined motion)";
    let mut speakers = Vec::new();
    for spk in &ctx.speakers {
        let rescaler = train_rescaler(&ctx.pick(Some(spk), Split::Train))?;
        let scored = |split: Split, motion: &mut Vec<TestMotion>| -> Result<Vec<_>> {
            ctx.pick(Some(spk), split)
                .into_iter()
                .filter_map(|r| r.r.head_speech.as_ref().map(|h| (r, h.data().clone())))
                .map(|(r, h)| score(r, h, Post::Whole(&rescaler), cfg, name, motion))
                .collect()
        };
        let valid = scored(Split::Valid, &mut Vec::new())?;
        let test = scored(Split::Test, motion)?;
        speakers.push(netless_speaker(spk, test, &valid, None)?);
    }
    entry(name.into(), EntryKind::Ceiling, speakers).map(Some)
}

/// The motion statistics of every test recording's original head motion.
fn original_motion(ctx: &Prepared<'_>) -> Result<Vec<OriginalMotion>> {
    ctx.pick(None, Split::Test)
        .into_iter()
        .map(|r| {
            let a = angles(&r.r.head);
            let rate = r.r.head.rate();
            Ok(OriginalMotion {
                speaker: r.r.speaker.clone(),
                recording: r.r.id.clone(),
                stats: hms_cca::motion_stats(a.view(), rate)?,
                liveliness: Some(alive::liveliness(
                    a.view(),
                    a.view(),
                    rate,
                    &alive::rec_pause(r)?,
                )?),
                noise_free: r
                    .r
                    .head_truth
                    .as_ref()
                    .map(|t| hms_cca::motion_stats(t.data().view(), rate))
                    .transpose()?,
                captured_vs_noise_free: r
                    .r
                    .head_truth
                    .as_ref()
                    .map(|t| crate::eval::motion_scores(t.data().view(), a.view(), rate))
                    .transpose()?,
            })
        })
        .collect()
}

/// The corpus as the results describe it: its speakers, recordings and frames per split.
fn corpus_summary(ctx: &Prepared<'_>) -> CorpusSummary {
    let input = &ctx.input;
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
    CorpusSummary {
        name: input.corpus_name.into(),
        manifest_sha256: input.manifest_sha256.map(str::to_string),
        speakers: ctx.speakers.clone(),
        recordings,
        frames,
        speech_columns: ctx.speech_columns.len(),
    }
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

/// The display name of a linear baseline with `reach` frames of context on each side, or
/// restricted to a causal look-ahead (`linear +-1 s, 100 ms look-ahead`).
pub fn linear_label(reach: usize, lookahead: Option<Lookahead>) -> String {
    match lookahead {
        Some(l) => format!("{}, {} ms look-ahead", linear_name(reach), l.ms()),
        None => linear_name(reach),
    }
}

/// The display name of a linear baseline with `reach` frames of context on each side.
pub fn linear_name(reach: usize) -> String {
    if reach == 0 {
        "linear (frame-wise)".into()
    } else {
        format!("linear +-{} s", reach as f64 / 100.0)
    }
}
