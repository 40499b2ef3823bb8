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
//! Synthesis with multiplier `K` ([`AliveModel::apply`]): `y = post - min(K, 1) high(post) +
//! K x`. `K = 0` is the deterministic output; `K = 1` swaps the deterministic high band for
//! the sample; above 1 the sample grows and the deterministic high band stays out. Adding a
//! sample of the residual (original minus prediction) to the deterministic output instead
//! kept the too-fast motion of speech: docs/RESULTS.md gives both.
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
}

/// The stored form, checked into an [`AliveModel`].
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct AliveFile {
    window: usize,
    angles: Vec<ArAngle>,
}

impl TryFrom<AliveFile> for AliveModel {
    type Error = String;
    fn try_from(f: AliveFile) -> std::result::Result<Self, String> {
        Self::new(f.window, f.angles)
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
        })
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

/// One recording's high band of the original, with its pauses: what the AR fit reads.
struct Band<'a> {
    x: Array2<f64>,
    pause: &'a [bool],
}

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
    pub fn new(window: usize, angles: Vec<ArAngle>) -> std::result::Result<Self, String> {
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
        Ok(Self { window, angles })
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

    /// Fits the model of the original's high band of `window` frames on `train`, choosing
    /// each angle's order among [`ORDERS`] by the one-step prediction error on `valid`.
    ///
    /// # Errors
    /// No training data, a bad window, or no stable order for an angle.
    pub fn fit(train: &[AliveData], valid: &[AliveData], window: usize) -> Result<Self> {
        Self::fit_bands(&bands(train, window)?, &bands(valid, window)?, window)
    }

    fn fit_bands(tb: &[Band<'_>], vb: &[Band<'_>], window: usize) -> Result<Self> {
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
        Self::new(window, angles).map_err(SystemError::Input)
    }

    /// Fits each angle with order `p` exactly (no choice).
    ///
    /// # Errors
    /// Too few frames, a bad window or a singular system.
    pub fn fit_order(train: &[AliveData], window: usize, p: usize) -> Result<Self> {
        let tb = bands(train, window)?;
        let angles = (0..3)
            .map(|j| fit_angle(&tb, j, p))
            .collect::<Result<Vec<_>>>()?;
        Self::new(window, angles).map_err(SystemError::Input)
    }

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

/// The standard normal of counter `n` and angle `j` under `seed`.
pub fn innovation(seed: u64, n: u64, j: u64) -> f64 {
    let key = mix(mix(seed) ^ n.wrapping_mul(4).wrapping_add(j));
    let u1 = ((mix(key) >> 11) as f64 + 1.0) / (1u64 << 53) as f64; // (0, 1]
    let u2 = (mix(key ^ 0xA5A5_A5A5_A5A5_A5A5) >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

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
        };
        for i in 0..BURN_IN as u64 {
            for j in 0..3 {
                let sigma = s.model.angles[j].sigma_speech;
                s.step(j, sigma * innovation(seed, BURN_IN_BASE + i, j as u64));
            }
        }
        s
    }

    fn step(&mut self, j: usize, e: f64) -> f64 {
        let a = &self.model.angles[j].coefficients;
        let h = &mut self.history[j];
        let x = e + a.iter().zip(h.iter()).map(|(a, x)| a * x).sum::<f64>();
        if !h.is_empty() {
            h.rotate_right(1);
            h[0] = x;
        }
        x
    }

    /// Adds `k` times the next `pause.len()` frames of alive motion to `out` (frames x 3,
    /// as many frames as `pause`).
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
            for j in 0..3 {
                let a = &self.model.angles[j];
                let sigma = if p { a.sigma_pause } else { a.sigma_speech };
                let e = sigma * innovation(self.seed, self.frame, j as u64);
                out[[t, j]] += k * self.step(j, e);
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
        let c = AliveModel::fit_bands(&[d], &[v], 101).unwrap();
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

    #[test]
    fn a_sampler_in_pieces_equals_one_in_one_go() {
        let m = model(0.2);
        let pause: Vec<bool> = (0..1000).map(|t| t > 400).collect();
        let mut whole = Array2::zeros((1000, 3));
        AliveSampler::new(&m, 3)
            .add_to(whole.view_mut(), &pause, 1.0)
            .unwrap();
        let mut s = AliveSampler::new(&m, 3);
        let mut pieces = Vec::new();
        for (a, b) in [(0, 7), (7, 500), (500, 1000)] {
            let mut o = Array2::zeros((b - a, 3));
            s.add_to(o.view_mut(), &pause[a..b], 1.0).unwrap();
            pieces.extend(o.iter().copied());
        }
        assert!(whole
            .iter()
            .zip(&pieces)
            .all(|(x, y)| x.to_bits() == y.to_bits()));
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
        let bad =
            br#"{"window":101,"angles":[{"coefficients":[0.2],"sigma_speech":1,"sigma_pause":1}]}"#;
        assert!(AliveModel::from_json(bad).unwrap_err().contains("3"));
        let a = r#"{"coefficients":[0.5],"sigma_speech":1,"sigma_pause":-1}"#;
        let bad = format!(r#"{{"window":101,"angles":[{a},{a},{a}]}}"#);
        let e = AliveModel::from_json(bad.as_bytes()).unwrap_err();
        assert!(e.contains("sigma_pause"), "{e}");
        let a = r#"{"coefficients":[1.5],"sigma_speech":1,"sigma_pause":1}"#;
        let bad = format!(r#"{{"window":101,"angles":[{a},{a},{a}]}}"#);
        let e = AliveModel::from_json(bad.as_bytes()).unwrap_err();
        assert!(e.contains("stable"), "{e}");
        let a = r#"{"coefficients":[0.5],"sigma_speech":1,"sigma_pause":1}"#;
        for w in [100, 3, 1003] {
            let bad = format!(r#"{{"window":{w},"angles":[{a},{a},{a}]}}"#);
            let e = AliveModel::from_json(bad.as_bytes()).unwrap_err();
            assert!(e.contains("window") && e.contains(&w.to_string()), "{e}");
        }
        // A model of the earlier kind (no window) is refused, naming the field.
        let old = format!(r#"{{"angles":[{a},{a},{a}]}}"#);
        let e = AliveModel::from_json(old.as_bytes()).unwrap_err();
        assert!(e.contains("window"), "{e}");
    }
}
