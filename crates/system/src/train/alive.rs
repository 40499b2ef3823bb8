//! A system's alive motion ([`crate::alive`]): the model fitted on a speaker's training
//! recordings, its high-band window chosen on the validation recordings, scored on the test
//! recordings with [`ALIVE_K`] and seeds `0..`[`ALIVE_SEEDS`] beside white noise of the same
//! variance; and the liveliness of any motion (frozen time in speech and pauses, power above
//! 1 Hz).

use super::{Rec, TestMotion};
use crate::alive::{
    pause_mask, voice_columns, AliveData, AliveModel, Holds, FROZEN_MIN_FRAMES, FROZEN_QUANTILE,
    WINDOWS,
};
use crate::config::SystemConfig;
use crate::error::{Result, SystemError};
use crate::eval::{cca_scores, motion_scores};
use crate::pipeline::{InputPipeline, SpeakerModel};
use crate::results::{
    AliveResult, AliveSeedScores, AliveWindowScores, FrozenDraws, HoldSummary, Liveliness,
};
use ndarray::{Array2, ArrayView2};

/// The alive multiplier the experiment scores.
pub const ALIVE_K: f64 = 1.0;
/// Seeds the experiment scores (`0..ALIVE_SEEDS`).
pub const ALIVE_SEEDS: u64 = 5;
/// Seeds the frozen time of the alive motion is measured over (`0..FROZEN_SEEDS`): holds
/// are rare, and its share varies by half from seed to seed.
pub const FROZEN_SEEDS: u64 = 64;
/// How far below the deterministic output's validation local CCA (after post-processing)
/// a high-band window's alive motion may score and still be chosen: half the loss the
/// experiment allows on the test recordings (0.02), so that the choice keeps a margin.
pub const ALIVE_CCA_SLACK: f64 = 0.01;

/// The alive data of a recording: its original and synthesised motion, and its pauses from
/// its speech features' voicing and energy (kept for the live path's alive motion).
fn rec_data(
    rec: &Rec<'_>,
    orig: ArrayView2<'_, f64>,
    post: ArrayView2<'_, f64>,
) -> Result<AliveData> {
    let (voicing, energy) = rec_voice(rec)?;
    let pause = pause_mask(&voicing, &energy);
    AliveData::new(orig, post, pause)?.with_voice(voicing, energy)
}

/// A recording's voicing and energy per frame.
fn rec_voice(rec: &Rec<'_>) -> Result<(Vec<f64>, Vec<f64>)> {
    let (v, e) = voice_columns(rec.speech.names())?;
    let d = rec.speech.data();
    Ok((d.column(v).to_vec(), d.column(e).to_vec()))
}

/// The pause frames of a recording, from its speech features' voicing and energy.
pub(super) fn rec_pause(rec: &Rec<'_>) -> Result<Vec<bool>> {
    let (voicing, energy) = rec_voice(rec)?;
    Ok(pause_mask(&voicing, &energy))
}

/// The liveliness of `motion` against the original `orig` (frames x 3, `rate` frames/s),
/// with `pause` its pause frames.
///
/// # Errors
/// Too few frames, non-finite values, or a mask of another length.
pub(super) fn liveliness(
    orig: ArrayView2<'_, f64>,
    motion: ArrayView2<'_, f64>,
    rate: f64,
    pause: &[bool],
) -> Result<Liveliness> {
    let threshold = hms_cca::speed_quantile(orig, rate, FROZEN_QUANTILE)?;
    let speech: Vec<bool> = pause.iter().map(|p| !p).collect();
    let f = hms_cca::frozen_share(motion, rate, threshold, FROZEN_MIN_FRAMES, &speech)?;
    Ok(Liveliness {
        threshold,
        frozen_speech: f.inside,
        frozen_pause: f.outside,
        pause_share: pause.iter().filter(|&&p| p).count() as f64 / pause.len().max(1) as f64,
        power_above_1hz: hms_cca::power_above(motion, rate, 1.0)?,
    })
}

/// One speaker's data for the alive fit.
pub(super) struct SpeakerAlive {
    pub(super) train: Vec<AliveData>,
    pub(super) valid: Vec<AliveData>,
}

/// The alive data of recordings `recs` under `model`: each recording's original and
/// post-processed prediction, with its pauses. Recordings shorter than the largest
/// high-band window are left out.
pub(super) fn recording_data(
    recs: &[&Rec<'_>],
    model: &SpeakerModel,
    pipeline: &InputPipeline,
    cfg: &SystemConfig,
) -> Result<Vec<AliveData>> {
    let longest = WINDOWS.iter().copied().max().unwrap_or(1);
    let mut out = Vec::new();
    for r in recs {
        if r.r.head.n_frames() < longest.max(cfg.post.smooth_window) {
            continue;
        }
        let raw = model.predict(&pipeline.inputs(&r.speech)?, &r.speech)?;
        let post = model.post_process(&raw, &cfg.post, 1.0)?;
        // Pitch, yaw and roll (the scoring module's `angles`, which imports from here).
        let orig = r.r.head.data().slice(ndarray::s![.., ..3]).to_owned();
        let named = |e: SystemError| SystemError::Input(format!("alive model on {}: {e}", r.r.id));
        out.push(rec_data(r, orig.view(), post.view()).map_err(named)?);
    }
    Ok(out)
}

/// Scores the alive motion of `model` (times [`ALIVE_K`]) on the recordings `data` with
/// every seed: the means over the recordings, one per seed; `keep` sees every recording's
/// motion.
fn score_seeds(
    model: &AliveModel,
    data: &[&AliveData],
    rate: f64,
    cfg: &SystemConfig,
    live: bool,
    mut keep: impl FnMut(u64, usize, Array2<f64>),
) -> Result<Vec<AliveSeedScores>> {
    let mut out = Vec::new();
    for seed in 0..ALIVE_SEEDS {
        let mut sum = AliveSeedScores {
            seed,
            global_cca_post: 0.0,
            local_cca_post: 0.0,
            hellinger_velocity: 0.0,
            hellinger_acceleration: 0.0,
            mean_velocity: 0.0,
            frozen_speech: 0.0,
            frozen_pause: 0.0,
            power_above_1hz: 0.0,
        };
        for (i, d) in data.iter().enumerate() {
            let y = d.alive(model, ALIVE_K, seed, live)?;
            let c = cca_scores(d.original.view(), y.view(), &cfg.local_cca)?;
            let m = motion_scores(d.original.view(), y.view(), rate)?;
            let l = liveliness(d.original.view(), y.view(), rate, &d.pause)?;
            sum.global_cca_post += c.global;
            sum.local_cca_post += c.local;
            sum.hellinger_velocity += m.hellinger_velocity;
            sum.hellinger_acceleration += m.hellinger_acceleration;
            sum.mean_velocity += m.stats.mean_velocity;
            sum.frozen_speech += l.frozen_speech;
            sum.frozen_pause += l.frozen_pause;
            sum.power_above_1hz += l.power_above_1hz;
            keep(seed, i, y);
        }
        let n = data.len().max(1) as f64;
        for v in [
            &mut sum.global_cca_post,
            &mut sum.local_cca_post,
            &mut sum.hellinger_velocity,
            &mut sum.hellinger_acceleration,
            &mut sum.mean_velocity,
            &mut sum.frozen_speech,
            &mut sum.frozen_pause,
            &mut sum.power_above_1hz,
        ] {
            *v /= n;
        }
        out.push(sum);
    }
    Ok(out)
}

/// The mean of `f` over the seeds' scores.
fn seed_mean(s: &[AliveSeedScores], f: impl Fn(&AliveSeedScores) -> f64) -> f64 {
    s.iter().map(f).sum::<f64>() / s.len().max(1) as f64
}

/// Fits a model for every window of [`WINDOWS`] and chooses one on the validation
/// recordings: the lowest mean of the velocity and acceleration Hellinger distances among
/// the windows whose local CCA after post-processing lies at most [`ALIVE_CCA_SLACK`] below
/// the deterministic output's (none: the highest local CCA).
fn choose_window(
    data: &SpeakerAlive,
    rate: f64,
    cfg: &SystemConfig,
    live: bool,
) -> Result<(AliveModel, Vec<AliveWindowScores>)> {
    let valid: Vec<&AliveData> = data.valid.iter().collect();
    let mut det = 0.0;
    for d in &valid {
        det += cca_scores(d.original.view(), d.synthesised.view(), &cfg.local_cca)?.local;
    }
    det /= valid.len().max(1) as f64;
    let mut fits = Vec::new();
    for w in WINDOWS {
        let model = AliveModel::fit(&data.train, &data.valid, w)?;
        let s = score_seeds(&model, &valid, rate, cfg, live, |_, _, _| {})?;
        let score = AliveWindowScores {
            window: w,
            local_cca_post: seed_mean(&s, |x| x.local_cca_post),
            hellinger_velocity: seed_mean(&s, |x| x.hellinger_velocity),
            hellinger_acceleration: seed_mean(&s, |x| x.hellinger_acceleration),
        };
        fits.push((model, score));
    }
    let distance = |s: &AliveWindowScores| (s.hellinger_velocity + s.hellinger_acceleration) / 2.0;
    let allowed = |s: &AliveWindowScores| s.local_cca_post >= det - ALIVE_CCA_SLACK;
    let best = if fits.iter().any(|(_, s)| allowed(s)) {
        fits.iter()
            .enumerate()
            .filter(|(_, (_, s))| allowed(s))
            .min_by(|a, b| distance(&a.1 .1).total_cmp(&distance(&b.1 .1)))
    } else {
        fits.iter()
            .enumerate()
            .max_by(|a, b| a.1 .1.local_cca_post.total_cmp(&b.1 .1.local_cca_post))
    }
    .map(|(i, _)| i)
    .ok_or_else(|| SystemError::Input("alive model: no high-band window to choose from".into()))?;
    let scores = fits.iter().map(|(_, s)| s.clone()).collect();
    Ok((fits.swap_remove(best).0, scores))
}

/// Fits the pooled alive model on every speaker's data, with the window most speakers
/// chose (the smallest on a tie).
///
/// # Errors
/// Too little data.
pub(super) fn fit_pooled(data: &[SpeakerAlive], chosen: &[usize]) -> Result<AliveModel> {
    let window = WINDOWS
        .iter()
        .copied()
        .max_by_key(|w| {
            (
                chosen.iter().filter(|c| *c == w).count(),
                std::cmp::Reverse(*w),
            )
        })
        .unwrap_or(WINDOWS[0]);
    let all = |f: fn(&SpeakerAlive) -> &Vec<AliveData>| -> Vec<AliveData> {
        data.iter().flat_map(|d| f(d).iter().cloned()).collect()
    };
    AliveModel::fit(&all(|d| &d.train), &all(|d| &d.valid), window)
}

/// The frozen time of `model`'s alive motion (times [`ALIVE_K`]) on the recordings `data`
/// over seeds `0..`[`FROZEN_SEEDS`].
fn frozen_draws(
    model: &AliveModel,
    data: &[&AliveData],
    rate: f64,
    live: bool,
) -> Result<FrozenDraws> {
    let (mut speech, mut pause) = (Vec::new(), Vec::new());
    for seed in 0..FROZEN_SEEDS {
        let (mut s, mut p) = (0.0, 0.0);
        for d in data {
            let y = d.alive(model, ALIVE_K, seed, live)?;
            let l = liveliness(d.original.view(), y.view(), rate, &d.pause)?;
            s += l.frozen_speech;
            p += l.frozen_pause;
        }
        let n = data.len().max(1) as f64;
        speech.push(s / n);
        pause.push(p / n);
    }
    Ok(FrozenDraws { speech, pause })
}

/// What the holds of `h`, fitted on `train`, are.
fn hold_summary(h: &Holds, train: &[AliveData]) -> Result<HoldSummary> {
    let count = h.durations.len();
    Ok(HoldSummary {
        count,
        mean_frames: h.durations.iter().sum::<usize>() as f64 / count.max(1) as f64,
        onset: h.onset,
        pause_share: Holds::original_share(train)?,
    })
}

/// Fits speaker `spk`'s alive model on `data` (the window chosen on its validation
/// recordings; `live`: with the live path's alive motion, which a causal system's bundle
/// synthesises) and scores it (and white noise of the same variance) on its test
/// recordings, whose deterministic motion `motion` holds (entries named `entry`); the alive
/// motion of seed 0 joins `motion` as entry `"<entry> (alive)"`.
///
/// # Errors
/// Too little data, or a failing score.
pub(super) fn fit_and_score(
    spk: &str,
    entry: &str,
    data: &SpeakerAlive,
    tests: &[&Rec<'_>],
    motion: &mut Vec<TestMotion>,
    cfg: &SystemConfig,
    live: bool,
) -> Result<(AliveModel, AliveResult)> {
    let rate = tests.first().map_or(100.0, |r| r.r.head.rate());
    let (model, windows) = choose_window(data, rate, cfg, live)?;
    let white = AliveModel::white(&data.train, model.window())?;
    let mut found = Vec::new();
    let mut test_data = Vec::new();
    for r in tests {
        let t = motion
            .iter()
            .find(|m| m.entry == entry && m.speaker == spk && m.recording == r.r.id)
            .ok_or_else(|| {
                SystemError::Input(format!(
                    "alive scores: no test motion of {entry} on {}",
                    r.r.id
                ))
            })?;
        let named = |e: SystemError| SystemError::Input(format!("alive scores on {}: {e}", r.r.id));
        test_data.push(rec_data(r, t.original.view(), t.post.view()).map_err(named)?);
        found.push(t);
    }
    let refs: Vec<&AliveData> = test_data.iter().collect();
    let mut extra = Vec::new();
    let ar = score_seeds(&model, &refs, rate, cfg, live, |seed, i, y| {
        if seed == 0 {
            extra.push(TestMotion {
                entry: format!("{entry} (alive)"),
                post: y,
                ..found[i].clone()
            });
        }
    })?;
    let white_scores = score_seeds(&white, &refs, rate, cfg, live, |_, _, _| {})?;
    motion.extend(extra);
    Ok((
        model.clone(),
        AliveResult {
            k: ALIVE_K,
            window: model.window(),
            orders: model.orders(),
            windows,
            ar,
            white: white_scores,
            holds: Some(hold_summary(model.holds(), &data.train)?),
            frozen: Some(frozen_draws(&model, &refs, rate, live)?),
        },
    ))
}
