//! Alive motion: the fast part of the head motion, which the deterministic systems get wrong
//! (they hold one pose in every pause, and in speech move several times as fast as the
//! original), replaced by a sample of a per-angle autoregressive model of the original's fast
//! part, drawn with a seeded, counter-based generator, so that the head keeps moving in
//! pauses and its speeds look like a real talker's.
//!
//! The bands. A motion's high band is the motion minus its Savitzky-Golay smoothing (order
//! [`HIGHPASS_ORDER`], [`AliveModel::window`] frames, chosen among [`WINDOWS`] on the
//! validation recordings: a window of 101 frames passes about 1 Hz). The low band is what the
//! systems' CCA scores live on (local CCA windows span 3 s); the high band of a deterministic
//! output is mostly the amplified jitter of its network after variance rescaling.
//!
//! The model. For each of pitch, yaw and roll, the high band of the original training
//! recordings is modelled as an AR(p) process
//! `x[n] = a_1 x[n-1] + ... + a_p x[n-p] + s(c_n) e[n]`, fitted by least squares, with the
//! innovation's scale `s` fitted separately for speech and pause frames (`c_n`,
//! [`pause_mask`]) as 1.4826 times the median absolute deviation: the bulk of the
//! innovations, not the few spikes that would inflate a root mean square. The order is chosen per angle among [`ORDERS`] by the one-step
//! prediction error on the validation recordings; orders whose polynomial is not stable are
//! skipped. Order 0 is white noise of the high band's variance, the simpler alternative the
//! experiment measures against ([`AliveModel::white`]).
//!
//! Holds. A real head also holds still now and then in a pause (the original's frozen runs:
//! about 0.5% of the pause time on the default corpus). [`Holds`] models them as an
//! alternating renewal process fitted on the training recordings: in a pause a hold starts
//! with probability [`Holds::onset`] per frame and keeps the pose for a duration drawn from the
//! original's; speech ends it. Without holds the sample is never still for 0.3 s.
//!
//! Synthesis with multiplier `K` ([`AliveModel::apply`]): `y = post - min(K, 1) high(post) +
//! K x`. `K = 0` is the deterministic output; `K = 1` swaps the deterministic high band for
//! the sample; above 1 the sample grows and the deterministic high band stays out. Adding a
//! sample of the residual (original minus prediction) to the deterministic output instead
//! kept the too-fast motion of speech: docs/RESULTS.md gives both.
//!
//! Live. The live path has no look-ahead for the centred smoothing or the pause rule:
//! [`LiveAlive`] takes the high band against Brown's double exponential smoothing with the
//! window's -3 dB point, and [`LivePauses`] decides a pause at its 30th quiet frame against a
//! running median; the sample is the same.
//!
//! Sampling. The innovation of frame `n` and angle `j` is a standard normal drawn by
//! Box-Muller from two SplitMix64 hashes of `(seed, n, j)`: it depends on nothing else, so
//! synthesis in chunks draws the same numbers as synthesis of the whole recording, and
//! [`AliveSampler`] carries the last `p` values across chunks. The process starts from its
//! state after [`BURN_IN`] frames of speech-condition innovations (drawn from their own
//! counter range), so the first frames are not quieter than the rest.
//!
//! # References
//! - G. E. P. Box, G. M. Jenkins. *Time Series Analysis: Forecasting and Control* (1970),
//!   ch. 3 and 7: AR processes, least-squares fitting, the stationarity condition.
//! - G. L. Steele, D. Lea, C. H. Flood. *Fast splittable pseudorandom number generators.*
//!   OOPSLA 2014: SplitMix64.
//! - G. E. P. Box, M. E. Muller. *A note on the generation of random normal deviates.* Ann.
//!   Math. Statist. 29 (1958).
//! - D. R. Cox. *Renewal Theory* (1962), ch. 7: alternating renewal processes.

use crate::error::{Result, SystemError};
use ndarray::{Array2, ArrayView2, ArrayViewMut2};
use serde::{Deserialize, Serialize};

/// Orders the fit chooses from.
pub const ORDERS: std::ops::RangeInclusive<usize> = 2..=16;
/// Largest order a stored model may have.
pub const MAX_ORDER: usize = 32;
/// The high-band windows (frames) the experiment chooses from on the validation recordings:
/// 0.5, 1 and 2 s, passing about 1.9, 0.94 and 0.47 Hz (the -3 dB point of a quadratic
/// Savitzky-Golay smoother of `N` frames lies near `3 / (3.2 N)` cycles per frame).
pub const WINDOWS: [usize; 3] = [51, 101, 201];
/// Polynomial order of that smoothing.
pub const HIGHPASS_ORDER: usize = 2;
/// A frame is unvoiced below this voicing probability (openSMILE's `voiceProb`, the largest
/// autocorrelation peak over the energy: below one half the periodic part does not dominate).
pub const VOICING_THRESHOLD: f64 = 0.5;
/// Shortest pause, in frames (0.3 s): unvoiced consonants and closures inside words last less
/// (up to about 0.2 s), so a stretch this long of unvoiced, quiet frames is a pause.
pub const MIN_PAUSE_FRAMES: usize = 30;
/// Frames the process runs before frame 0.
pub const BURN_IN: usize = 500;
/// The speed quantile of the original recording under which the head is still: a tenth of
/// the time the original head moves slower than this.
pub const FROZEN_QUANTILE: f64 = 0.1;
/// Frames a still stretch lasts before it counts as frozen (0.3 s).
pub const FROZEN_MIN_FRAMES: usize = 30;
/// Most hold durations a stored model may list.
pub const MAX_HOLDS: usize = 10_000;
/// Longest hold a stored model may list, in frames.
pub const MAX_HOLD_FRAMES: usize = 100_000;
#[cfg(feature = "train")]
/// Frames a condition needs in the training data for its own innovation variance (fewer:
/// it takes the variance of all frames).
const MIN_CONDITION_FRAMES: usize = 100;

/// Pause frames of a recording from its smoothed voicing and energy columns: a run of at
/// least [`MIN_PAUSE_FRAMES`] frames that are unvoiced ([`VOICING_THRESHOLD`]) and quieter than
/// the recording's median energy (monologue speech fills most of a recording, so the median
/// lies within speech; the energy rule keeps long voiceless fricatives out).
pub fn pause_mask(voicing: &[f64], energy: &[f64]) -> Vec<bool> {
    let n = voicing.len().min(energy.len());
    let mut sorted: Vec<f64> = energy[..n].to_vec();
    sorted.sort_by(f64::total_cmp);
    let median = sorted.get(n / 2).copied().unwrap_or(0.0);
    let quiet: Vec<bool> = (0..n)
        .map(|t| voicing[t] < VOICING_THRESHOLD && energy[t] < median)
        .collect();
    let mut pause = vec![false; n];
    let mut t = 0;
    while t < n {
        if !quiet[t] {
            t += 1;
            continue;
        }
        let start = t;
        while t < n && quiet[t] {
            t += 1;
        }
        if t - start >= MIN_PAUSE_FRAMES {
            pause[start..t].iter_mut().for_each(|p| *p = true);
        }
    }
    pause
}

/// The indices of the `voicing` and `energy` columns among speech feature `names`.
///
/// # Errors
/// Either column missing.
pub fn voice_columns(names: &[String]) -> Result<(usize, usize)> {
    let find = |want: &str| {
        names.iter().position(|n| n == want).ok_or_else(|| {
            SystemError::Input(format!(
                "the speech features have no `{want}` column (alive motion tells pauses from speech by voicing and energy)"
            ))
        })
    };
    Ok((find("voicing")?, find("energy")?))
}

/// One angle's AR process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArAngle {
    /// `a_1 ..= a_p` (empty: white noise).
    pub coefficients: Vec<f64>,
    /// Innovation standard deviation in speech frames (degrees).
    pub sigma_speech: f64,
    /// Innovation standard deviation in pause frames (degrees).
    pub sigma_pause: f64,
}

impl ArAngle {
    fn check(&self, j: usize) -> std::result::Result<(), String> {
        let p = self.coefficients.len();
        if p > MAX_ORDER {
            return Err(format!(
                "angle {j}: order {p}; at most {MAX_ORDER} coefficients"
            ));
        }
        if let Some(c) = self.coefficients.iter().find(|c| !c.is_finite()) {
            return Err(format!("angle {j}: coefficient {c} is not finite"));
        }
        for (name, s) in [
            ("sigma_speech", self.sigma_speech),
            ("sigma_pause", self.sigma_pause),
        ] {
            if !(s.is_finite() && (0.0..=1e3).contains(&s)) {
                return Err(format!(
                    "angle {j}: field `{name}` is {s}; it must lie in 0..=1000 degrees"
                ));
            }
        }
        if !is_stable(&self.coefficients) {
            return Err(format!(
                "angle {j}: the coefficients {:?} are not a stable AR process",
                self.coefficients
            ));
        }
        Ok(())
    }
}

/// Whether the AR polynomial `1 - a_1 z^-1 - ... - a_p z^-p` has all roots inside the unit
/// circle: every reflection coefficient of the step-down recursion lies in (-1, 1).
pub fn is_stable(a: &[f64]) -> bool {
    let mut c = a.to_vec();
    while let Some(&k) = c.last() {
        if k.is_nan() || k.abs() >= 1.0 {
            return false;
        }
        let p = c.len();
        let d = 1.0 - k * k;
        c = (0..p - 1).map(|i| (c[i] + k * c[p - 2 - i]) / d).collect();
    }
    true
}

/// The alive model of one speaker (or the pooled one): the window of the high band it
/// replaces, and the processes of pitch, yaw and roll.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "AliveFile")]
pub struct AliveModel {
    window: usize,
    angles: Vec<ArAngle>,
    holds: Holds,
}

/// The stored form, checked into an [`AliveModel`].
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct AliveFile {
    window: usize,
    angles: Vec<ArAngle>,
    holds: Holds,
}

impl TryFrom<AliveFile> for AliveModel {
    type Error = String;
    fn try_from(f: AliveFile) -> std::result::Result<Self, String> {
        Self::new(f.window, f.angles, f.holds)
    }
}

/// When the head holds still in a pause: the original's frozen runs ([`FROZEN_QUANTILE`],
/// [`FROZEN_MIN_FRAMES`]) in the pauses of the training recordings, as an alternating
/// renewal process (Cox 1962): a hold starts at a pause frame with probability `onset`
/// and lasts a duration drawn from `durations` (or until speech resumes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Holds {
    /// Probability that a hold starts at a pause frame outside a hold.
    pub onset: f64,
    /// The durations of the original's holds, in frames, each drawn alike.
    pub durations: Vec<usize>,
}

impl Holds {
    /// No holds.
    pub fn none() -> Self {
        Self {
            onset: 0.0,
            durations: Vec::new(),
        }
    }

    #[cfg(feature = "train")]
    /// The holds of the original motion of `data`: every stretch of pause frames inside a
    /// frozen run of the original (speed below the recording's [`FROZEN_QUANTILE`] speed
    /// for at least [`FROZEN_MIN_FRAMES`] frames) is one hold. The onset is the method of
    /// moments': the probability under which holds drawn from those durations, cut short by
    /// speech and counted as [`hms_cca::frozen_mask`] counts them, fill the same share of
    /// the training pauses as the original's ([`HOLD_FIT_SEEDS`] draws of every recording,
    /// bisection). The plain rate (holds per free pause frame) fills less, since a drawn
    /// duration is cut short by speech again.
    ///
    /// # Errors
    /// A recording too short for a speed.
    pub fn fit(data: &[AliveData]) -> Result<Self> {
        let (mut durations, pause_frames) = observed_holds(data)?;
        durations.truncate(MAX_HOLDS);
        let held: usize = durations.iter().sum();
        if pause_frames == 0 || held == 0 {
            return Ok(Self::none());
        }
        let target = held as f64 / pause_frames as f64;
        let masks: Vec<&[bool]> = data.iter().map(|d| d.pause.as_slice()).collect();
        let mut holds = Self {
            onset: 0.0,
            durations,
        };
        let (mut lo, mut hi) = (0.0, 1.0);
        for _ in 0..HOLD_FIT_STEPS {
            holds.onset = (lo + hi) / 2.0;
            if frozen_pause_share(&holds, &masks) < target {
                lo = holds.onset;
            } else {
                hi = holds.onset;
            }
        }
        holds.onset = (lo + hi) / 2.0;
        Ok(holds)
    }

    #[cfg(feature = "train")]
    /// The share of the pause frames of `data` in the original's frozen runs: what
    /// [`Holds::fit`] matches.
    ///
    /// # Errors
    /// A recording too short for a speed.
    pub fn original_share(data: &[AliveData]) -> Result<f64> {
        let (durations, pause_frames) = observed_holds(data)?;
        let held: usize = durations.iter().sum();
        Ok(if pause_frames == 0 {
            0.0
        } else {
            held as f64 / pause_frames as f64
        })
    }

    fn check(&self) -> std::result::Result<(), String> {
        if !(self.onset.is_finite() && (0.0..=1.0).contains(&self.onset)) {
            return Err(format!(
                "field `holds.onset` is {}; a probability lies in 0..=1",
                self.onset
            ));
        }
        if self.durations.len() > MAX_HOLDS {
            return Err(format!(
                "field `holds.durations` lists {} holds; at most {MAX_HOLDS}",
                self.durations.len()
            ));
        }
        if let Some(d) = self
            .durations
            .iter()
            .find(|&&d| d == 0 || d > MAX_HOLD_FRAMES)
        {
            return Err(format!(
                "field `holds.durations` holds {d} frames; a hold lasts 1..={MAX_HOLD_FRAMES}"
            ));
        }
        if self.onset > 0.0 && self.durations.is_empty() {
            return Err(format!(
                "field `holds.onset` is {} but `holds.durations` is empty",
                self.onset
            ));
        }
        Ok(())
    }
}

#[cfg(feature = "train")]
/// Draws of every training recording's holds in the onset fit.
pub const HOLD_FIT_SEEDS: u64 = 64;
#[cfg(feature = "train")]
/// Bisection steps of the onset fit (a probability to 2^-40).
const HOLD_FIT_STEPS: usize = 40;

#[cfg(feature = "train")]
/// The original's holds in `data`: the pause parts of its frozen runs (frames), and the
/// number of pause frames.
fn observed_holds(data: &[AliveData]) -> Result<(Vec<usize>, usize)> {
    // The frame rate scales the speeds and their quantile alike: any rate gives the same
    // frames.
    const RATE: f64 = 100.0;
    let mut durations = Vec::new();
    let mut pause_frames = 0usize;
    for d in data {
        let x = d.original.view();
        let threshold = hms_cca::speed_quantile(x, RATE, FROZEN_QUANTILE)?;
        let frozen = hms_cca::frozen_mask(x, RATE, threshold, FROZEN_MIN_FRAMES)?;
        let mut run = 0usize;
        for (&p, &f) in d.pause.iter().zip(&frozen) {
            pause_frames += usize::from(p);
            if p && f {
                run += 1;
            } else if run > 0 {
                durations.push(run);
                run = 0;
            }
        }
        if run > 0 {
            durations.push(run);
        }
    }
    Ok((durations, pause_frames))
}

#[cfg(feature = "train")]
/// The share of the pause frames that `holds` freezes over the pause masks `masks`, on
/// average over seeds `0..`[`HOLD_FIT_SEEDS`] of the fit's own stream: a frame is still
/// when the next is held (the head does not move between them), and frozen in a run of
/// [`FROZEN_MIN_FRAMES`] still frames.
fn frozen_pause_share(holds: &Holds, masks: &[&[bool]]) -> f64 {
    let (mut frozen, mut pauses) = (0usize, 0usize);
    for seed in 0..HOLD_FIT_SEEDS {
        for mask in masks {
            let mut clock = HoldClock::new();
            let held: Vec<bool> = mask
                .iter()
                .enumerate()
                .map(|(t, &p)| clock.tick(holds, HOLD_FIT_BASE ^ seed, t as u64, p))
                .collect();
            let n = mask.len();
            let still = |t: usize| t + 1 < n && held[t + 1];
            let mut t = 0;
            while t < n {
                if !still(t) {
                    pauses += usize::from(mask[t]);
                    t += 1;
                    continue;
                }
                let start = t;
                while t < n && still(t) {
                    t += 1;
                }
                let p = mask[start..t].iter().filter(|&&p| p).count();
                pauses += p;
                if t - start >= FROZEN_MIN_FRAMES {
                    frozen += p;
                }
            }
        }
    }
    if pauses == 0 {
        0.0
    } else {
        frozen as f64 / pauses as f64
    }
}

#[cfg(feature = "train")]
/// The fit's seeds, apart from any a user passes (they differ in the top bits).
const HOLD_FIT_BASE: u64 = 0x686F_6C64_0000_0000;

/// Whether each frame is held: a hold starts at a pause frame after a frame that moved,
/// with probability `onset`, lasts a drawn duration and ends early at speech.
#[derive(Debug, Clone)]
struct HoldClock {
    /// Frames left in the current hold.
    left: usize,
    /// Whether the last frame moved: a hold starts only after one that did (two holds in a
    /// row would be one), so frame 0 moves.
    moved: bool,
}

impl HoldClock {
    fn new() -> Self {
        Self {
            left: 0,
            moved: false,
        }
    }

    /// Whether frame `frame` (a pause frame or not) is held.
    fn tick(&mut self, holds: &Holds, seed: u64, frame: u64, pause: bool) -> bool {
        if !pause {
            self.left = 0;
        } else if self.left == 0 && self.moved && holds.onset > 0.0 {
            let (u, v) = uniforms(seed, frame, HOLD_STREAM);
            if u <= holds.onset {
                let n = holds.durations.len();
                self.left = holds.durations[((v * n as f64) as usize).min(n - 1)];
            }
        }
        let held = self.left > 0;
        if held {
            self.left -= 1;
        }
        self.moved = !held;
        held
    }
}

/// One recording's data for the fit: the original and the synthesised (post-processed,
/// deterministic) motion, and its pause frames.
#[derive(Debug, Clone)]
pub struct AliveData {
    /// The original pitch, yaw and roll, frames x 3 (degrees).
    pub original: Array2<f64>,
    /// The deterministic output, frames x 3.
    pub synthesised: Array2<f64>,
    /// Pause frames (as many as the motion's).
    pub pause: Vec<bool>,
    /// The speech features' voicing and energy per frame, for the live path's alive motion
    /// ([`AliveModel::apply_live`]; empty when not given).
    pub voice: (Vec<f64>, Vec<f64>),
}

impl AliveData {
    /// One recording's data (frames x 3 each).
    ///
    /// # Errors
    /// Different shapes, a pause mask of another length, or non-finite values.
    pub fn new(
        original: ArrayView2<'_, f64>,
        synthesised: ArrayView2<'_, f64>,
        pause: Vec<bool>,
    ) -> Result<Self> {
        if original.dim() != synthesised.dim()
            || original.ncols() != 3
            || pause.len() != original.nrows()
        {
            return Err(SystemError::Input(format!(
                "alive data: {:?} original, {:?} synthesised frames x angles and {} pause flags; frames x 3 each, alike",
                original.dim(),
                synthesised.dim(),
                pause.len()
            )));
        }
        if let Some(v) = original
            .iter()
            .chain(synthesised.iter())
            .find(|v| !v.is_finite())
        {
            return Err(SystemError::Input(format!(
                "alive data: the motion holds {v}; it must be finite"
            )));
        }
        Ok(Self {
            original: original.to_owned(),
            synthesised: synthesised.to_owned(),
            pause,
            voice: (Vec::new(), Vec::new()),
        })
    }

    /// The data with the speech features' `voicing` and `energy` per frame.
    ///
    /// # Errors
    /// Columns of another length than the motion's.
    pub fn with_voice(mut self, voicing: Vec<f64>, energy: Vec<f64>) -> Result<Self> {
        let n = self.pause.len();
        if voicing.len() != n || energy.len() != n {
            return Err(SystemError::Input(format!(
                "alive data: {} voicing and {} energy values for {n} frames",
                voicing.len(),
                energy.len()
            )));
        }
        self.voice = (voicing, energy);
        Ok(self)
    }

    /// This recording's alive motion with `model`, multiplier `k` and `seed`: the whole
    /// recording's ([`AliveModel::apply`]) or the live path's ([`AliveModel::apply_live`]).
    ///
    /// # Errors
    /// The live path's without voicing and energy, or a failing model.
    pub fn alive(&self, model: &AliveModel, k: f64, seed: u64, live: bool) -> Result<Array2<f64>> {
        let mut y = self.synthesised.clone();
        if live {
            model.apply_live(&mut y, &self.voice.0, &self.voice.1, k, seed)?;
        } else {
            model.apply(&mut y, &self.pause, k, seed)?;
        }
        Ok(y)
    }
}

/// The high band of `x` (frames x angles): `x` minus its quadratic Savitzky-Golay smoothing
/// over `window` frames (scipy `savgol_filter(x, window, 2, mode='interp')`). A motion
/// shorter than the window takes the largest odd window it holds; one of 3 frames or fewer
/// has no high band (zeros).
///
/// # Errors
/// Non-finite values, or a window the smoother refuses.
pub fn high_band(x: ArrayView2<'_, f64>, window: usize) -> Result<Array2<f64>> {
    let n = x.nrows();
    let w = if window <= n {
        window
    } else if n % 2 == 1 {
        n
    } else {
        n - 1
    };
    if w <= HIGHPASS_ORDER + 1 {
        return Ok(Array2::zeros(x.dim()));
    }
    let sg = hms_post::SavitzkyGolay::new(w, HIGHPASS_ORDER)?;
    Ok(&x - &sg.apply(x, hms_post::Edge::Interp)?)
}

#[cfg(feature = "train")]
/// One recording's high band of the original, with its pauses: what the AR fit reads.
struct Band<'a> {
    x: Array2<f64>,
    pause: &'a [bool],
}

#[cfg(feature = "train")]
fn bands(data: &[AliveData], window: usize) -> Result<Vec<Band<'_>>> {
    data.iter()
        .map(|d| {
            Ok(Band {
                x: high_band(d.original.view(), window)?,
                pause: &d.pause,
            })
        })
        .collect()
}

impl AliveModel {
    /// A model of three checked angles over the high band of `window` frames.
    ///
    /// # Errors
    /// Not three angles, an angle out of bounds (named), or a window that is even or
    /// outside 5..=1001 frames.
    pub fn new(
        window: usize,
        angles: Vec<ArAngle>,
        holds: Holds,
    ) -> std::result::Result<Self, String> {
        if window % 2 == 0 || !(5..=hms_post::MAX_SAVGOL_WINDOW).contains(&window) {
            return Err(format!(
                "field `window` is {window}; the high band's window must be odd, in 5..={} frames",
                hms_post::MAX_SAVGOL_WINDOW
            ));
        }
        if angles.len() != 3 {
            return Err(format!(
                "field `angles` holds {} processes; pitch, yaw and roll need 3",
                angles.len()
            ));
        }
        for (j, a) in angles.iter().enumerate() {
            a.check(j)?;
        }
        holds.check()?;
        Ok(Self {
            window,
            angles,
            holds,
        })
    }

    /// When the head holds still in pauses.
    pub fn holds(&self) -> &Holds {
        &self.holds
    }

    /// The three processes (pitch, yaw, roll).
    pub fn angles(&self) -> &[ArAngle] {
        &self.angles
    }

    /// The window (frames) of the high band the model replaces.
    pub fn window(&self) -> usize {
        self.window
    }

    /// The orders of pitch, yaw and roll.
    pub fn orders(&self) -> [usize; 3] {
        [0, 1, 2].map(|j| self.angles[j].coefficients.len())
    }

    #[cfg(feature = "train")]
    /// Fits the model of the original's high band of `window` frames on `train`, choosing
    /// each angle's order among [`ORDERS`] by the one-step prediction error on `valid`.
    ///
    /// # Errors
    /// No training data, a bad window, or no stable order for an angle.
    pub fn fit(train: &[AliveData], valid: &[AliveData], window: usize) -> Result<Self> {
        let holds = Holds::fit(train)?;
        Self::fit_bands(
            &bands(train, window)?,
            &bands(valid, window)?,
            window,
            holds,
        )
    }

    #[cfg(feature = "train")]
    fn fit_bands(tb: &[Band<'_>], vb: &[Band<'_>], window: usize, holds: Holds) -> Result<Self> {
        let mut angles = Vec::with_capacity(3);
        for j in 0..3 {
            let mut best: Option<(f64, ArAngle)> = None;
            for p in ORDERS {
                let Ok(a) = fit_angle(tb, j, p) else {
                    continue;
                };
                if !is_stable(&a.coefficients) {
                    continue;
                }
                let err = one_step_error(vb, j, &a.coefficients);
                if best.as_ref().is_none_or(|(e, _)| err < *e) {
                    best = Some((err, a));
                }
            }
            let (_, a) = best.ok_or_else(|| {
                SystemError::Input(format!(
                    "alive model: no stable AR order in {ORDERS:?} for angle {j}"
                ))
            })?;
            angles.push(a);
        }
        Self::new(window, angles, holds).map_err(SystemError::Input)
    }

    #[cfg(feature = "train")]
    /// Fits each angle with order `p` exactly (no choice).
    ///
    /// # Errors
    /// Too few frames, a bad window or a singular system.
    pub fn fit_order(train: &[AliveData], window: usize, p: usize) -> Result<Self> {
        let tb = bands(train, window)?;
        let angles = (0..3)
            .map(|j| fit_angle(&tb, j, p))
            .collect::<Result<Vec<_>>>()?;
        Self::new(window, angles, Holds::fit(train)?).map_err(SystemError::Input)
    }

    #[cfg(feature = "train")]
    /// White noise of the high band's variance (per condition): the simpler alternative.
    ///
    /// # Errors
    /// No training frames.
    pub fn white(train: &[AliveData], window: usize) -> Result<Self> {
        Self::fit_order(train, window, 0)
    }

    /// Alive motion with multiplier `k` and `seed` on the deterministic output `y` (frames
    /// x 3) of a whole recording with pause frames `pause`: `y - min(k, 1) high(y) + k x`.
    ///
    /// # Errors
    /// `y` of another shape than `pause.len()` x 3, or non-finite values.
    pub fn apply(&self, y: &mut Array2<f64>, pause: &[bool], k: f64, seed: u64) -> Result<()> {
        if k == 0.0 {
            return check_shape(y.dim(), pause.len());
        }
        let high = high_band(y.view(), self.window)?;
        y.scaled_add(-k.min(1.0), &high);
        AliveSampler::new(self, seed).add_to(y.view_mut(), pause, k)
    }

    /// Alive motion as the live path makes it ([`LiveAlive`]), frame by frame over a whole
    /// recording: `y` (frames x 3) with the speech features' `voicing` and `energy` per frame.
    ///
    /// # Errors
    /// Arrays of other lengths.
    pub fn apply_live(
        &self,
        y: &mut Array2<f64>,
        voicing: &[f64],
        energy: &[f64],
        k: f64,
        seed: u64,
    ) -> Result<()> {
        check_shape(y.dim(), voicing.len())?;
        check_shape(y.dim(), energy.len())?;
        let mut live = LiveAlive::new(self, k, seed);
        for (t, mut row) in y.rows_mut().into_iter().enumerate() {
            let mut a = [row[0], row[1], row[2]];
            live.step(voicing[t], energy[t], &mut a)?;
            row.assign(&ndarray::aview1(&a));
        }
        Ok(())
    }

    /// The model as JSON.
    ///
    /// # Errors
    /// Never in practice (serialisation of plain numbers).
    pub fn to_json(&self) -> Result<Vec<u8>> {
        serde_json::to_vec_pretty(self)
            .map_err(|e| SystemError::Input(format!("encoding an alive model: {e}")))
    }

    /// A model from JSON, checked.
    ///
    /// # Errors
    /// Malformed JSON or values out of bounds, described.
    pub fn from_json(bytes: &[u8]) -> std::result::Result<Self, String> {
        serde_json::from_slice(bytes).map_err(|e| e.to_string())
    }
}

#[cfg(feature = "train")]
/// Least-squares AR(p) fit of angle `j` over the recordings, and the innovation's standard
/// deviation per condition.
fn fit_angle(train: &[Band<'_>], j: usize, p: usize) -> Result<ArAngle> {
    let mut xtx = vec![vec![0.0; p]; p];
    let mut xty = vec![0.0; p];
    let mut rows = 0usize;
    for d in train {
        let x = d.x.column(j);
        for t in p..x.len() {
            for a in 0..p {
                xty[a] += x[t - 1 - a] * x[t];
                for b in 0..p {
                    xtx[a][b] += x[t - 1 - a] * x[t - 1 - b];
                }
            }
            rows += 1;
        }
    }
    if rows < MIN_CONDITION_FRAMES.max(10 * p) {
        return Err(SystemError::Input(format!(
            "alive model: {rows} training frames for an AR({p}) fit; at least {} needed",
            MIN_CONDITION_FRAMES.max(10 * p)
        )));
    }
    let a = solve(xtx, xty).ok_or_else(|| {
        SystemError::Input(format!(
            "alive model: the AR({p}) normal equations are singular"
        ))
    })?;
    // The innovations' scale per condition.
    let (mut speech, mut pause) = (Vec::new(), Vec::new());
    for d in train {
        let x = d.x.column(j);
        for t in p..x.len() {
            let e = x[t] - (0..p).map(|k| a[k] * x[t - 1 - k]).sum::<f64>();
            if d.pause[t] {
                pause.push(e);
            } else {
                speech.push(e);
            }
        }
    }
    let mut all: Vec<f64> = speech.iter().chain(&pause).copied().collect();
    let all = robust_scale(&mut all);
    let sigma = |mut v: Vec<f64>| {
        if v.len() >= MIN_CONDITION_FRAMES {
            robust_scale(&mut v)
        } else {
            all
        }
    };
    Ok(ArAngle {
        coefficients: a,
        sigma_speech: sigma(speech),
        sigma_pause: sigma(pause),
    })
}

#[cfg(feature = "train")]
/// The standard deviation a normal distribution with the median absolute deviation of `v`
/// would have (1.4826 MAD; Hampel 1974): the scale of the bulk of the values, which a few
/// spikes (the original's innovations have a kurtosis of up to 165) do not inflate. With the
/// root mean square instead, the alive motion's median acceleration came out 1.4 times the
/// original's on the quick corpus.
fn robust_scale(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let median = |v: &mut [f64]| {
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        }
    };
    let m = median(v);
    v.iter_mut().for_each(|x| *x = (*x - m).abs());
    1.482_602_218_505_602 * median(v)
}

#[cfg(feature = "train")]
/// Mean squared one-step prediction error of angle `j` with coefficients `a`.
fn one_step_error(data: &[Band<'_>], j: usize, a: &[f64]) -> f64 {
    let p = a.len();
    let (mut s, mut n) = (0.0, 0usize);
    for d in data {
        let x = d.x.column(j);
        // Every order is scored on the same frames (from the largest order on).
        for t in *ORDERS.end()..x.len() {
            let e = x[t] - (0..p).map(|k| a[k] * x[t - 1 - k]).sum::<f64>();
            s += e * e;
            n += 1;
        }
    }
    if n == 0 {
        f64::INFINITY
    } else {
        s / n as f64
    }
}

#[cfg(feature = "train")]
/// Solves the small symmetric system `m a = v` by Gaussian elimination with partial
/// pivoting; `None` when singular.
fn solve(mut m: Vec<Vec<f64>>, mut v: Vec<f64>) -> Option<Vec<f64>> {
    let p = v.len();
    let scale = (0..p).map(|i| m[i][i].abs()).fold(0.0, f64::max);
    for c in 0..p {
        let piv = (c..p).max_by(|&a, &b| m[a][c].abs().total_cmp(&m[b][c].abs()))?;
        if m[piv][c].abs() <= scale * 1e-12 || !m[piv][c].is_finite() {
            return None;
        }
        m.swap(c, piv);
        v.swap(c, piv);
        for r in c + 1..p {
            let f = m[r][c] / m[c][c];
            for k in c..p {
                m[r][k] -= f * m[c][k];
            }
            v[r] -= f * v[c];
        }
    }
    let mut a = vec![0.0; p];
    for c in (0..p).rev() {
        let s: f64 = (c + 1..p).map(|k| m[c][k] * a[k]).sum();
        a[c] = (v[c] - s) / m[c][c];
    }
    Some(a)
}

/// Frames of energy the live pause rule takes its median over (60 s; fewer at the start of
/// a stream: all so far).
pub const LIVE_MEDIAN_FRAMES: usize = 6000;

/// The pause rule of [`pause_mask`], decided frame by frame without look-ahead: the median
/// energy is that of the last [`LIVE_MEDIAN_FRAMES`] frames, and a run of quiet frames
/// becomes a pause at its [`MIN_PAUSE_FRAMES`]-th frame (a whole recording's rule marks the
/// run from its start).
#[derive(Debug, Clone)]
pub struct LivePauses {
    recent: std::collections::VecDeque<f64>,
    sorted: Vec<f64>,
    quiet: usize,
}

impl Default for LivePauses {
    fn default() -> Self {
        Self::new()
    }
}

impl LivePauses {
    /// A stream at its start (the buffers sized once).
    pub fn new() -> Self {
        Self {
            recent: std::collections::VecDeque::with_capacity(LIVE_MEDIAN_FRAMES),
            sorted: Vec::with_capacity(LIVE_MEDIAN_FRAMES),
            quiet: 0,
        }
    }

    /// Whether the next frame, of `voicing` and `energy`, is a pause frame.
    pub fn push(&mut self, voicing: f64, energy: f64) -> bool {
        if self.recent.len() == LIVE_MEDIAN_FRAMES {
            if let Some(old) = self.recent.pop_front() {
                let i = self.sorted.partition_point(|x| x.total_cmp(&old).is_lt());
                if i < self.sorted.len() {
                    self.sorted.remove(i);
                }
            }
        }
        self.recent.push_back(energy);
        let i = self
            .sorted
            .partition_point(|x| x.total_cmp(&energy).is_lt());
        self.sorted.insert(i, energy);
        let median = self.sorted[self.sorted.len() / 2];
        if voicing < VOICING_THRESHOLD && energy < median {
            self.quiet += 1;
        } else {
            self.quiet = 0;
        }
        self.quiet >= MIN_PAUSE_FRAMES
    }
}

/// The live pause frames ([`LivePauses`]) of a whole recording.
pub fn live_pause_mask(voicing: &[f64], energy: &[f64]) -> Vec<bool> {
    let mut p = LivePauses::new();
    voicing
        .iter()
        .zip(energy)
        .map(|(&v, &e)| p.push(v, e))
        .collect()
}

/// The causal low band the live path swaps the high band against: Brown's double
/// exponential smoothing, `2 s1 - s2` with `s1` the exponential smoothing of the motion and
/// `s2` that of `s1`, which follows a linear trend without lag (R. G. Brown, *Smoothing,
/// Forecasting and Prediction*, 1963). Its factor `alpha` puts the -3 dB point of `2 s1 -
/// s2` at the centred window's (`f = 3 / (3.2 N)` cycles per frame), found by bisection:
/// about `0.4 * 2 pi f` (a factor matched to the single smoothing instead passes 1.11 of
/// the motion at `f`).
#[derive(Debug, Clone, Copy)]
struct BrownLow {
    alpha: f64,
    s1: [f64; 3],
    s2: [f64; 3],
    started: bool,
}

impl BrownLow {
    fn new(window: usize) -> Self {
        let w = 2.0 * std::f64::consts::PI * 3.0 / (3.2 * window as f64);
        // |2E - E^2| at angular frequency w, E = a / (1 - (1 - a) e^{-iw}).
        let gain = |a: f64| {
            let (c, s) = (w.cos(), -w.sin());
            // E = a / (1 - (1 - a)(c + i s)).
            let (dr, di) = (1.0 - (1.0 - a) * c, -(1.0 - a) * s);
            let d2 = dr * dr + di * di;
            let (er, ei) = (a * dr / d2, -a * di / d2);
            let (hr, hi) = (2.0 * er - (er * er - ei * ei), 2.0 * ei - 2.0 * er * ei);
            (hr * hr + hi * hi).sqrt()
        };
        // The gain at w grows with alpha: bisect for 1/sqrt(2).
        let (mut lo, mut hi) = (1e-6, 1.0);
        for _ in 0..60 {
            let mid = (lo + hi) / 2.0;
            if gain(mid) < std::f64::consts::FRAC_1_SQRT_2 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Self {
            alpha: (lo + hi) / 2.0,
            s1: [0.0; 3],
            s2: [0.0; 3],
            started: false,
        }
    }

    /// The low band at the next frame `y`.
    fn step(&mut self, y: &[f64; 3]) -> [f64; 3] {
        if !self.started {
            self.s1 = *y;
            self.s2 = *y;
            self.started = true;
        }
        let a = self.alpha;
        let mut low = [0.0; 3];
        for j in 0..3 {
            self.s1[j] += a * (y[j] - self.s1[j]);
            self.s2[j] += a * (self.s1[j] - self.s2[j]);
            low[j] = 2.0 * self.s1[j] - self.s2[j];
        }
        low
    }
}

/// Alive motion frame by frame, for the live path: `y - min(K, 1) high(y) + K x` with a
/// causal high band (the motion minus its double exponential smoothing, whose -3 dB point is
/// the window's; Brown 1963) and the pauses of [`LivePauses`]; the sample is
/// [`AliveSampler`]'s. Nothing is allocated per frame.
#[derive(Debug, Clone)]
pub struct LiveAlive<'m> {
    sampler: AliveSampler<'m>,
    low: BrownLow,
    pauses: LivePauses,
    k: f64,
}

impl<'m> LiveAlive<'m> {
    /// Alive motion of `model` with multiplier `k` and `seed`, at the start of a stream.
    pub fn new(model: &'m AliveModel, k: f64, seed: u64) -> Self {
        Self {
            sampler: AliveSampler::new(model, seed),
            low: BrownLow::new(model.window),
            pauses: LivePauses::new(),
            k,
        }
    }

    /// Makes the next post-processed frame `angles` (pitch, yaw, roll) alive, with its
    /// speech features' `voicing` and `energy`. `K = 0` leaves it alone.
    ///
    /// # Errors
    /// Never in practice (a frame of 3 angles).
    pub fn step(&mut self, voicing: f64, energy: f64, angles: &mut [f64; 3]) -> Result<()> {
        let pause = self.pauses.push(voicing, energy);
        if self.k == 0.0 {
            return Ok(());
        }
        let low = self.low.step(angles);
        let keep = self.k.min(1.0);
        for j in 0..3 {
            angles[j] -= keep * (angles[j] - low[j]);
        }
        let view = ArrayViewMut2::from_shape((1, 3), &mut angles[..])
            .map_err(|e| SystemError::Input(format!("internal: {e}")))?;
        self.sampler.add_to(view, &[pause], self.k)
    }
}

/// Alive motion of `dim` (frames, angles) needs one pause flag per frame and 3 angles.
fn check_shape(dim: (usize, usize), flags: usize) -> Result<()> {
    if dim != (flags, 3) {
        return Err(SystemError::Input(format!(
            "alive motion: {dim:?} frames x angles for {flags} pause flags"
        )));
    }
    Ok(())
}

/// SplitMix64's finaliser.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Two independent uniforms in (0, 1] and [0, 1) of counter `n` and stream `j` under `seed`.
fn uniforms(seed: u64, n: u64, j: u64) -> (f64, f64) {
    let key = mix(mix(seed) ^ n.wrapping_mul(4).wrapping_add(j));
    let u1 = ((mix(key) >> 11) as f64 + 1.0) / (1u64 << 53) as f64;
    let u2 = (mix(key ^ 0xA5A5_A5A5_A5A5_A5A5) >> 11) as f64 / (1u64 << 53) as f64;
    (u1, u2)
}

/// The standard normal of counter `n` and angle `j` (0..3) under `seed`.
pub fn innovation(seed: u64, n: u64, j: u64) -> f64 {
    let (u1, u2) = uniforms(seed, n, j);
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// The stream of the hold draws (after the three angles').
const HOLD_STREAM: u64 = 3;

/// Per frame, how much of a hold's offset stays after the hold: `exp(-1/50)`, fading over
/// 0.5 s (about the original's mean hold), so that the head's speed on leaving a hold
/// changes by 2% of the offset at most.
pub const RELEASE: f64 = 0.980_198_673_306_755_3;

/// Counters of the burn-in draws: the top of the range, far from any frame index.
const BURN_IN_BASE: u64 = u64::MAX - BURN_IN as u64;

/// Draws alive motion frame by frame, in pieces of any size.
#[derive(Debug, Clone)]
pub struct AliveSampler<'m> {
    model: &'m AliveModel,
    seed: u64,
    /// The next frame's index.
    frame: u64,
    /// Per angle, the last values, newest first.
    history: [Vec<f64>; 3],
    /// The last frame's output pitch, yaw and roll (the pose a hold keeps).
    pose: [f64; 3],
    /// Per angle, the process's last value (a hold pauses the process).
    last: [f64; 3],
    /// Per angle, what the sample adds to the process to cancel the deterministic output's
    /// motion in a hold, fading by [`RELEASE`] per frame after it.
    offset: [f64; 3],
    /// When the head holds.
    clock: HoldClock,
}

impl<'m> AliveSampler<'m> {
    /// A sampler at frame 0, after the burn-in.
    pub fn new(model: &'m AliveModel, seed: u64) -> Self {
        let history = [0, 1, 2].map(|j| vec![0.0; model.angles[j].coefficients.len()]);
        let mut s = Self {
            model,
            seed,
            frame: 0,
            history,
            pose: [0.0; 3],
            last: [0.0; 3],
            offset: [0.0; 3],
            clock: HoldClock::new(),
        };
        for i in 0..BURN_IN as u64 {
            for j in 0..3 {
                let sigma = s.model.angles[j].sigma_speech;
                s.last[j] = s.step(j, sigma * innovation(seed, BURN_IN_BASE + i, j as u64));
            }
        }
        s
    }

    fn step(&mut self, j: usize, e: f64) -> f64 {
        let a = &self.model.angles[j].coefficients;
        let x = e + a
            .iter()
            .zip(self.history[j].iter())
            .map(|(a, x)| a * x)
            .sum::<f64>();
        self.push(j, x);
        x
    }

    fn push(&mut self, j: usize, x: f64) {
        let h = &mut self.history[j];
        if !h.is_empty() {
            h.rotate_right(1);
            h[0] = x;
        }
    }

    /// Adds `k` times the next `pause.len()` frames of alive motion to `out` (frames x 3,
    /// as many frames as `pause`). In a hold ([`Holds`]) the head keeps the pose of the
    /// frame before: the processes pause, and an offset cancels the motion of `out`; after
    /// the hold the processes go on from where they paused and the offset fades by
    /// [`RELEASE`] per frame, so the head moves on without a jump. Speech ends a hold, and
    /// the frame after a hold moves. With `k = 0` nothing is added and nothing holds.
    ///
    /// # Errors
    /// `out` of another shape.
    pub fn add_to(
        &mut self,
        mut out: ArrayViewMut2<'_, f64>,
        pause: &[bool],
        k: f64,
    ) -> Result<()> {
        check_shape(out.dim(), pause.len())?;
        for (t, &p) in pause.iter().enumerate() {
            let held = k != 0.0 && self.clock.tick(&self.model.holds, self.seed, self.frame, p);
            if held {
                for j in 0..3 {
                    self.offset[j] = (self.pose[j] - out[[t, j]]) / k - self.last[j];
                    out[[t, j]] = self.pose[j];
                }
            } else {
                for j in 0..3 {
                    let a = &self.model.angles[j];
                    let sigma = if p { a.sigma_pause } else { a.sigma_speech };
                    let e = sigma * innovation(self.seed, self.frame, j as u64);
                    self.last[j] = self.step(j, e);
                    self.offset[j] *= RELEASE;
                    out[[t, j]] += k * (self.last[j] + self.offset[j]);
                    self.pose[j] = out[[t, j]];
                }
            }
            self.frame += 1;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ar2(n: usize, a: [f64; 2], sigma: f64, seed: u64) -> Vec<f64> {
        let mut x = vec![0.0; n];
        for t in 2..n {
            x[t] = a[0] * x[t - 1] + a[1] * x[t - 2] + sigma * innovation(seed, t as u64, 0);
        }
        x
    }

    fn band(cols: [Vec<f64>; 3], pause: &[bool]) -> Band<'_> {
        let n = cols[0].len();
        Band {
            x: Array2::from_shape_fn((n, 3), |(t, j)| cols[j][t]),
            pause,
        }
    }

    #[test]
    fn the_fit_recovers_a_known_ar2_process() {
        // x[n] = 1.5 x[n-1] - 0.7 x[n-2] + e (poles at radius 0.84); 20,000 frames give a
        // standard error of about 0.005 per coefficient, so 0.03 is a 6-sigma tolerance.
        // The innovations' scale is a median absolute deviation: its standard error is
        // about 1.65 / sqrt(n) relative (0.012 here), so 0.05 relative is 4 sigma.
        let n = 20_000;
        let speech = vec![false; n];
        let cols = [
            ar2(n, [1.5, -0.7], 0.2, 1),
            ar2(n, [0.5, 0.2], 1.0, 2),
            ar2(n, [1.5, -0.7], 0.2, 3),
        ];
        let d = band(cols, &speech);
        let a = fit_angle(std::slice::from_ref(&d), 0, 2).unwrap();
        assert!((a.coefficients[0] - 1.5).abs() < 0.03, "{a:?}");
        assert!((a.coefficients[1] + 0.7).abs() < 0.03, "{a:?}");
        assert!((a.sigma_speech - 0.2).abs() < 0.01, "{a:?}");
        let b = fit_angle(std::slice::from_ref(&d), 1, 2).unwrap();
        assert!((b.coefficients[0] - 0.5).abs() < 0.03, "{b:?}");
        assert!((b.coefficients[1] - 0.2).abs() < 0.03, "{b:?}");
        assert!((b.sigma_speech - 1.0).abs() < 0.05, "{b:?}");
        // The order chosen on held-out data of the same process: the true order 2 fits as
        // well as any higher one, and its coefficients stay within tolerance either way.
        let v = band(
            [
                ar2(n, [1.5, -0.7], 0.2, 4),
                ar2(n, [0.5, 0.2], 1.0, 5),
                ar2(n, [1.5, -0.7], 0.2, 6),
            ],
            &speech,
        );
        let c = AliveModel::fit_bands(&[d], &[v], 101, Holds::none()).unwrap();
        let a = &c.angles()[0];
        assert!((a.coefficients[0] - 1.5).abs() < 0.05, "{a:?}");
        assert!(a.coefficients[2..].iter().all(|c| c.abs() < 0.05), "{a:?}");
        assert_eq!(c.window(), 101);
    }

    #[test]
    fn pauses_get_their_own_innovation_scale_which_spikes_do_not_inflate() {
        // 40,000 frames, half of them pauses: 1.65 / sqrt(20,000) = 1.2% standard error of
        // each scale, so 5% is 4 sigma. One frame in a hundred carries a spike of 50 times
        // the scale: the root mean square would be 5.1 times it.
        let n = 40_000;
        let pause: Vec<bool> = (0..n).map(|t| (t / 500) % 2 == 1).collect();
        let x: Vec<f64> = (0..n)
            .map(|t| {
                let spike = if t % 100 == 37 { 50.0 } else { 1.0 };
                innovation(9, t as u64, 0) * spike * if pause[t] { 0.1 } else { 1.0 }
            })
            .collect();
        let d = band([x.clone(), x.clone(), x.clone()], &pause);
        let a = fit_angle(&[d], 0, 0).unwrap();
        assert!(a.coefficients.is_empty());
        assert!((a.sigma_speech - 1.0).abs() < 0.05, "{a:?}");
        assert!((a.sigma_pause - 0.1).abs() < 0.005, "{a:?}");
        let rms = (x.iter().map(|v| v * v).sum::<f64>() / n as f64).sqrt();
        assert!(rms > 3.0, "the spikes are there: {rms}");
    }

    #[test]
    fn the_high_band_is_what_the_smoother_leaves_and_short_motion_has_less() {
        // A 0.1 Hz and a 5 Hz sine at 100 Hz: the 101-frame quadratic smoother passes the
        // first (attenuation below 1%) and stops the second (the filter's side lobes stay
        // under 3%).
        let n = 2_000;
        let slow = |t: usize| 10.0 * (2.0 * std::f64::consts::PI * 0.1 * t as f64 / 100.0).sin();
        let fast = |t: usize| (2.0 * std::f64::consts::PI * 5.0 * t as f64 / 100.0).sin();
        let x = Array2::from_shape_fn((n, 3), |(t, _)| slow(t) + fast(t));
        let h = high_band(x.view(), 101).unwrap();
        let err = (200..n - 200)
            .map(|t| (h[[t, 0]] - fast(t)).abs())
            .fold(0.0, f64::max);
        assert!(err < 0.13, "{err}");
        // Shorter than the window: the largest odd window it holds; 3 frames or fewer: none.
        assert_eq!(
            high_band(x.slice(ndarray::s![..50, ..]), 101)
                .unwrap()
                .nrows(),
            50
        );
        let tiny = high_band(x.slice(ndarray::s![..4, ..]), 101).unwrap();
        assert!(tiny.iter().all(|&v| v == 0.0));
        let five = high_band(x.slice(ndarray::s![..5, ..]), 101).unwrap();
        assert!(five.iter().any(|&v| v != 0.0));
    }

    fn model(sigma: f64) -> AliveModel {
        AliveModel::new(
            101,
            vec![
                ArAngle {
                    coefficients: vec![1.5, -0.7],
                    sigma_speech: sigma,
                    sigma_pause: sigma / 4.0,
                };
                3
            ],
            Holds::none(),
        )
        .unwrap()
    }

    #[test]
    fn apply_swaps_the_high_band_for_the_sample_by_k() {
        let n = 2_000;
        let pause: Vec<bool> = (0..n).map(|t| t > 800).collect();
        let y = Array2::from_shape_fn((n, 3), |(t, j)| {
            (t as f64 / 300.0).sin() * (j + 1) as f64 + (t as f64 * 0.9).sin()
        });
        let high = high_band(y.view(), 101).unwrap();
        let run = |k: f64, sigma: f64| {
            let mut out = y.clone();
            model(sigma).apply(&mut out, &pause, k, 4).unwrap();
            out
        };
        // K = 0 is the deterministic output, bit for bit.
        assert_eq!(run(0.0, 0.3), y);
        // A silent model with K = 1 leaves the low band alone.
        let low = run(1.0, 0.0);
        assert!((&low - &(&y - &high)).iter().all(|v| v.abs() < 1e-12));
        // K blends: the sample x is the K = 1 output minus the low band; K = 0.5 keeps half
        // the deterministic high band and half the sample, K = 2 twice the sample and none.
        let one = run(1.0, 0.3);
        let x = &one - &low;
        assert!(x.iter().any(|v| v.abs() > 0.1));
        let half = run(0.5, 0.3);
        let want = &(&y - &(&high * 0.5)) + &(&x * 0.5);
        assert!((&half - &want).iter().all(|v| v.abs() < 1e-12));
        let two = run(2.0, 0.3);
        let want = &low + &(&x * 2.0);
        assert!((&two - &want).iter().all(|v| v.abs() < 1e-12));
        let mut bad = y.clone();
        assert!(model(0.3).apply(&mut bad, &pause[1..], 1.0, 0).is_err());
        assert!(model(0.3).apply(&mut bad, &pause[1..], 0.0, 0).is_err());
    }

    #[test]
    fn the_stability_test_knows_the_unit_circle() {
        assert!(is_stable(&[1.5, -0.7]));
        assert!(!is_stable(&[1.5, -0.4])); // a root at 1.1
        assert!(!is_stable(&[1.0]));
        assert!(is_stable(&[]));
        assert!(!is_stable(&[f64::NAN]));
    }

    #[test]
    fn innovations_are_standard_normal_and_keyed() {
        let z: Vec<f64> = (0..50_000).map(|n| innovation(7, n, 1)).collect();
        let mean = z.iter().sum::<f64>() / z.len() as f64;
        let var = z.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / z.len() as f64;
        assert!(
            mean.abs() < 0.02 && (var - 1.0).abs() < 0.03,
            "{mean} {var}"
        );
        assert_eq!(innovation(7, 3, 1).to_bits(), innovation(7, 3, 1).to_bits());
        assert_ne!(innovation(7, 3, 1), innovation(8, 3, 1));
        assert_ne!(innovation(7, 3, 1), innovation(7, 3, 2));
    }

    /// Asserts that `m` sampled onto `base` in the pieces `cuts` equals one draw.
    fn pieces_equal_whole(m: &AliveModel, base: &Array2<f64>, pause: &[bool], cuts: &[usize]) {
        let mut whole = base.clone();
        AliveSampler::new(m, 9)
            .add_to(whole.view_mut(), pause, 1.0)
            .unwrap();
        let mut s = AliveSampler::new(m, 9);
        let mut pieces = Vec::new();
        for w in cuts.windows(2) {
            let (a, b) = (w[0], w[1]);
            let mut o = base.slice(ndarray::s![a..b, ..]).to_owned();
            s.add_to(o.view_mut(), &pause[a..b], 1.0).unwrap();
            pieces.extend(o.iter().copied());
        }
        assert!(whole
            .iter()
            .zip(&pieces)
            .all(|(x, y)| x.to_bits() == y.to_bits()));
    }

    #[test]
    fn a_sampler_in_pieces_equals_one_in_one_go() {
        let pause: Vec<bool> = (0..1000).map(|t| t > 400).collect();
        pieces_equal_whole(
            &model(0.2),
            &Array2::zeros((1000, 3)),
            &pause,
            &[0, 7, 500, 1000],
        );
        // With holds, on a moving output.
        let pause: Vec<bool> = (0..3000).map(|t| (t / 300) % 2 == 1).collect();
        let base = Array2::from_shape_fn((3000, 3), |(t, j)| (t as f64 / 90.0 + j as f64).sin());
        pieces_equal_whole(
            &holding(0.05, vec![35, 90]),
            &base,
            &pause,
            &[0, 1, 333, 640, 3000],
        );
    }

    #[test]
    fn pauses_need_quiet_unvoiced_stretches_of_0_3_s() {
        let mut v = vec![0.9; 200];
        let mut e = vec![5.0; 200];
        for t in 50..90 {
            v[t] = 0.1;
            e[t] = 1.0;
        }
        for t in 120..140 {
            v[t] = 0.1;
            e[t] = 1.0;
        }
        let p = pause_mask(&v, &e);
        assert!(p[50..90].iter().all(|&x| x));
        assert!(!p[120..140].iter().any(|&x| x), "20 frames are too short");
        assert_eq!(p.iter().filter(|&&x| x).count(), 40);
    }

    #[test]
    fn a_damaged_model_is_refused_by_field() {
        const H: &str = r#""holds":{"onset":0.001,"durations":[40,75]}"#;
        let bad = format!(
            r#"{{"window":101,"angles":[{{"coefficients":[0.2],"sigma_speech":1,"sigma_pause":1}}],{H}}}"#
        );
        assert!(AliveModel::from_json(bad.as_bytes())
            .unwrap_err()
            .contains("3"));
        let a = r#"{"coefficients":[0.5],"sigma_speech":1,"sigma_pause":-1}"#;
        let bad = format!(r#"{{"window":101,"angles":[{a},{a},{a}],{H}}}"#);
        let e = AliveModel::from_json(bad.as_bytes()).unwrap_err();
        assert!(e.contains("sigma_pause"), "{e}");
        let a = r#"{"coefficients":[1.5],"sigma_speech":1,"sigma_pause":1}"#;
        let bad = format!(r#"{{"window":101,"angles":[{a},{a},{a}],{H}}}"#);
        let e = AliveModel::from_json(bad.as_bytes()).unwrap_err();
        assert!(e.contains("stable"), "{e}");
        let a = r#"{"coefficients":[0.5],"sigma_speech":1,"sigma_pause":1}"#;
        for w in [100, 3, 1003] {
            let bad = format!(r#"{{"window":{w},"angles":[{a},{a},{a}],{H}}}"#);
            let e = AliveModel::from_json(bad.as_bytes()).unwrap_err();
            assert!(e.contains("window") && e.contains(&w.to_string()), "{e}");
        }
        let good = format!(r#"{{"window":101,"angles":[{a},{a},{a}],{H}}}"#);
        let m = AliveModel::from_json(good.as_bytes()).unwrap();
        assert_eq!(m.holds().durations, [40, 75]);
        // Holds out of bounds, each named with its value.
        for (h, want) in [
            (r#"{"onset":1.5,"durations":[40]}"#, "1.5"),
            (r#"{"onset":-0.1,"durations":[40]}"#, "-0.1"),
            (r#"{"onset":0.01,"durations":[]}"#, "empty"),
            (r#"{"onset":0.01,"durations":[40,0]}"#, "0 frames"),
            (r#"{"onset":0.01,"durations":[100001]}"#, "100001"),
            (r#"{"onset":0.01,"durations":[-3]}"#, "-3"),
        ] {
            let bad = format!(r#"{{"window":101,"angles":[{a},{a},{a}],"holds":{h}}}"#);
            let e = AliveModel::from_json(bad.as_bytes()).unwrap_err();
            assert!(e.contains("holds") || e.contains("-3"), "{e}");
            assert!(e.contains(want), "{h}: {e}");
        }
        // Models of the earlier kinds (no window, no holds) are refused, naming the field.
        let old = format!(r#"{{"angles":[{a},{a},{a}],{H}}}"#);
        let e = AliveModel::from_json(old.as_bytes()).unwrap_err();
        assert!(e.contains("window"), "{e}");
        let old = format!(r#"{{"window":101,"angles":[{a},{a},{a}]}}"#);
        let e = AliveModel::from_json(old.as_bytes()).unwrap_err();
        assert!(e.contains("holds"), "{e}");
    }

    /// Pitch, yaw and roll that move at unit speed except over `still` (frames), with pause
    /// frames `pause`.
    fn moving_except(n: usize, still: &[std::ops::Range<usize>], pause: Vec<bool>) -> AliveData {
        let mut x = Array2::zeros((n, 3));
        let mut v = 0.0;
        for t in 0..n {
            if !still.iter().any(|r| r.contains(&t)) {
                v += 1.0 + 0.5 * (t as f64 * 0.37).sin();
            }
            x.row_mut(t).fill(v);
        }
        AliveData::new(x.view(), x.view(), pause).unwrap()
    }

    #[test]
    fn holds_are_the_original_s_frozen_runs_in_pauses() {
        // Pauses over 1000..1400 and 2000..2100; the head holds over 1100..1160 and
        // 1300..1450 (its pause part 1300..1400) and 2500..2560 (in speech: no hold); a still
        // stretch of 20 frames in a pause is too short.
        let pause: Vec<bool> = (0..3000)
            .map(|t| (1000..1400).contains(&t) || (2000..2100).contains(&t))
            .collect();
        let d = moving_except(
            3000,
            &[1100..1160, 1300..1450, 2500..2560, 2030..2050],
            pause,
        );
        let h = Holds::fit(std::slice::from_ref(&d)).unwrap();
        // A still frame is one whose next step is 0: frames 1099..=1158 and 1299..=1448
        // (of which 1299..=1399 in the pause).
        assert_eq!(h.durations, [60, 101]);
        let target = (60.0 + 101.0) / 500.0;
        assert!((Holds::original_share(std::slice::from_ref(&d)).unwrap() - target).abs() < 1e-15);
        // The onset makes the holds fill that share of the pauses, over the fit's draws:
        // more than the plain rate (holds per free pause frame), since speech cuts the
        // drawn holds short.
        let filled = frozen_pause_share(&h, &[d.pause.as_slice()]);
        assert!((filled - target).abs() < 0.1 * target, "{filled} {h:?}");
        assert!(h.onset > 2.0 / (500.0 - 161.0), "{h:?}");
        // A motion that never holds still has no holds.
        let pause = vec![true; 500];
        let h = Holds::fit(&[moving_except(500, &[], pause)]).unwrap();
        assert_eq!(h, Holds::none());
    }

    /// The AR(2) test model with holds.
    fn holding(onset: f64, durations: Vec<usize>) -> AliveModel {
        AliveModel::new(101, model(0.2).angles, Holds { onset, durations }).unwrap()
    }

    #[test]
    fn in_a_hold_the_head_keeps_its_pose_until_speech_resumes() {
        let m = holding(0.02, vec![40, 300]);
        let n = 20_000;
        let pause: Vec<bool> = (0..n).map(|t| (t / 1000) % 2 == 1).collect();
        // A deterministic output that drifts all the time.
        let base =
            Array2::from_shape_fn((n, 3), |(t, j)| 5.0 * (t as f64 / 200.0 + j as f64).sin());
        let mut y = base.clone();
        AliveSampler::new(&m, 5)
            .add_to(y.view_mut(), &pause, 1.0)
            .unwrap();
        // Runs of frames equal to the one before, in all three angles at once.
        let same = |t: usize| (0..3).all(|j| y[[t, j]] == y[[t - 1, j]]);
        let (mut runs, mut t) = (Vec::new(), 1);
        while t < n {
            if !same(t) {
                t += 1;
                continue;
            }
            let start = t - 1;
            while t < n && same(t) {
                assert!(pause[t], "a hold in speech at frame {t}");
                t += 1;
            }
            runs.push((start, t - start));
        }
        assert!(runs.len() > 20, "{runs:?}");
        // Each hold lasts a listed duration (plus the frame it starts from), or ends at
        // the speech after it; the head moves on from it by an ordinary step.
        let steps: Vec<f64> = (1..n)
            .map(|t| {
                (0..3)
                    .map(|j| (y[[t, j]] - y[[t - 1, j]]).abs())
                    .fold(0.0, f64::max)
            })
            .collect();
        let mut sorted = steps.clone();
        sorted.sort_by(f64::total_cmp);
        let typical = sorted[n * 99 / 100];
        for &(start, len) in &runs {
            let end = start + len;
            let cut = end == n || !pause[end];
            assert!(len == 41 || len == 301 || cut, "{start} {len}");
            if end < n {
                assert!(
                    steps[end - 1] <= typical,
                    "{start} {len}: {}",
                    steps[end - 1]
                );
            }
        }
        // Before the first hold the output is that of a model without holds, bit for bit.
        let none = holding(0.0, Vec::new());
        let mut z = base.clone();
        AliveSampler::new(&none, 5)
            .add_to(z.view_mut(), &pause, 1.0)
            .unwrap();
        let first = runs[0].0;
        assert!((0..=first).all(|t| (0..3).all(|j| y[[t, j]].to_bits() == z[[t, j]].to_bits())));
        assert_ne!(y, z);
        // K = 0 holds nothing: the output is the deterministic one.
        let mut w = base.clone();
        AliveSampler::new(&m, 5)
            .add_to(w.view_mut(), &pause, 0.0)
            .unwrap();
        assert_eq!(w, base);
    }

    #[test]
    fn live_pauses_start_at_the_30th_quiet_frame_against_a_running_median() {
        // Speech (voiced, loud) with quiet unvoiced stretches of 40 and 20 frames.
        let mut v = vec![0.9; 300];
        let mut e = vec![5.0; 300];
        for t in (100..140).chain(200..220) {
            v[t] = 0.1;
            e[t] = 1.0;
        }
        let live = live_pause_mask(&v, &e);
        let whole = pause_mask(&v, &e);
        // The whole recording's rule marks the run from its start; the live rule from its
        // 30th frame on, and a run too short never.
        assert!(whole[100..140].iter().all(|&p| p));
        assert!(!live[..129].iter().any(|&p| p));
        assert!(live[129..140].iter().all(|&p| p));
        assert_eq!(live.iter().filter(|&&p| p).count(), 11);
        // The median is the last 60 s': after a minute of quiet voiceless frames, they are
        // the median and no longer quieter than it.
        let n = LIVE_MEDIAN_FRAMES + 2_000;
        let v = vec![0.1; n];
        let e: Vec<f64> = (0..n).map(|t| if t < 1_000 { 9.0 } else { 1.0 }).collect();
        let live = live_pause_mask(&v, &e);
        assert!(live[1_029]);
        assert!(!live[n - 1]);
    }

    #[test]
    fn the_live_low_band_follows_a_trend_without_lag() {
        // Its -3 dB point is the centred window's (scipy 1.17.1, `brentq` on the same
        // response: alpha 0.023388 for 101 frames).
        assert!((BrownLow::new(101).alpha - 0.023_388).abs() < 1e-6);
        let mut low = BrownLow::new(101);
        // A constant has no high band; a ramp's is zero once the smoothing has settled.
        for _ in 0..10 {
            assert_eq!(low.step(&[2.0, -1.0, 0.5]), [2.0, -1.0, 0.5]);
        }
        let mut low = BrownLow::new(101);
        let mut last = [0.0; 3];
        for t in 0..2_000 {
            let y = [t as f64 * 0.1, -(t as f64) * 0.05, 3.0];
            let l = low.step(&y);
            last = [y[0] - l[0], y[1] - l[1], y[2] - l[2]];
        }
        assert!(last.iter().all(|h| h.abs() < 1e-9), "{last:?}");
        // A fast wiggle passes into the high band.
        let mut low = BrownLow::new(101);
        let mut high = 0.0f64;
        for t in 0..2_000 {
            let w = (t as f64 * 0.9).sin();
            let l = low.step(&[w, w, w]);
            if t > 1_000 {
                high = high.max((w - l[0]).abs());
            }
        }
        assert!(high > 0.8, "{high}");
    }

    #[test]
    fn live_alive_with_k_0_leaves_frames_alone_and_checks_its_arrays() {
        let m = holding(0.05, vec![35]);
        let mut live = LiveAlive::new(&m, 0.0, 1);
        let mut a = [1.0, 2.0, 3.0];
        for _ in 0..100 {
            live.step(0.1, 0.0, &mut a).unwrap();
        }
        assert_eq!(a, [1.0, 2.0, 3.0]);
        let mut y = Array2::zeros((10, 3));
        assert!(m.apply_live(&mut y, &[0.0; 9], &[0.0; 10], 1.0, 0).is_err());
        assert!(m
            .apply_live(&mut y, &[0.0; 10], &[0.0; 11], 1.0, 0)
            .is_err());
        m.apply_live(&mut y, &[0.0; 10], &[0.0; 10], 1.0, 0)
            .unwrap();
        assert!(y.iter().any(|&v| v != 0.0));
    }
}
