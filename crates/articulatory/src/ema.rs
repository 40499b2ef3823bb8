//! EMA (electromagnetic articulography) tracks: the 12 coordinates of [`EMA_COLUMNS`] found by
//! channel name, missing samples filled (short gaps) or refused (long ones), resampled to the
//! 100 Hz feature grid with a band-limited (anti-aliasing) interpolator.
//!
//! # Channel names
//! Each of the 12 coordinates (x = front-back, y = up-down in the midsagittal plane, of the
//! upper lip, lower lip, jaw, tongue tip, tongue body, tongue dorsum) is found by name,
//! case-insensitively, with `-`, `.` and spaces read as `_`, optionally prefixed `ema_`:
//!
//! | coordinate | articulator names | axis names |
//! |---|---|---|
//! | `ema_ul_*` | `ul`, `upperlip`, `upper_lip` | x: `x`, `py`; y: `y`, `pz` |
//! | `ema_ll_*` | `ll`, `lowerlip`, `lower_lip` | as above |
//! | `ema_jaw_*` | `jaw`, `li` (lower incisor, MOCHA-TIMIT), `lower_incisor` | as above |
//! | `ema_tt_*` | `tt`, `t1` (MNGU0), `tongue_tip` | as above |
//! | `ema_tb_*` | `tb`, `t2` (MNGU0), `tongue_body` | as above |
//! | `ema_td_*` | `td`, `t3` (MNGU0), `tongue_dorsum` | as above |
//!
//! So the project's own `ema_tt_x`, MOCHA-TIMIT's `tt_x` and MNGU0's `T1_py` (AG500 axes: `px`
//! lateral, `py` front-back, `pz` vertical) all name the tongue-tip x coordinate. Other
//! channels (references, angles, `px`, velum) are ignored. Two channels naming one coordinate,
//! or a coordinate no channel names, are errors that list the names.
//!
//! # Missing samples
//! A sample is missing when it is NaN or its frame is an EST break. Per channel, a run of
//! missing samples of at most [`EmaConfig::max_gap`] seconds (default [`EMA_MAX_GAP_S`],
//! 0.1 s) is filled at the source rate: inside the track by a shape-preserving cubic Hermite
//! curve between the samples around it (slopes from the neighbouring samples, limited as in
//! Fritsch & Carlson 1980, so the fill never overshoots the two ends), at either end of the
//! track by holding the nearest sample. Every filled run is listed in the [`EmaReport`]. A
//! longer run, a channel that is missing entirely, or an infinite value is refused, naming the
//! channel, the time and the duration.
//!
//! # Resampling
//! Output frame `k` is at `k / rate` seconds (the feature grid, `rate` = 100 Hz by default),
//! for every `k` within half a source period of the first and last source samples. A source
//! already on that grid is copied unchanged. Otherwise each output sample is a windowed-sinc
//! interpolation of the source: low-pass at 0.9 x half the lower of the two rates (45 Hz for
//! 200 Hz -> 100 Hz, which removes what would alias while keeping articulator motion, almost
//! all below 20 Hz), Kaiser window (beta 8, about 80 dB stopband), 16 zero crossings each side,
//! weights normalised to sum to 1 (constant signals stay exact), the source's end samples
//! repeated beyond its ends.
//!
//! # Coverage
//! [`check_ema_covers`] refuses an EMA track that misses more than
//! [`EMA_COVERAGE_TOLERANCE_S`] (0.05 s) of the audio at either end.
//!
//! # Units
//! EST headers do not record units; values are multiplied by [`EmaConfig::to_mm`] (default 1:
//! the file holds millimetres, as the simulated corpus and hmsynth's own files do). Check the
//! corpus documentation of real data and set the factor (e.g. 10 for centimetres).

use hms_speech::EMA_COLUMNS;
use hms_track::{
    is_est, read_est, read_matrix_npy, sidecar_path, EstError, EstTrack, Track, TrackError,
    TrackMeta,
};
use ndarray::{Array2, ArrayView2};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The longest `.npy` sidecar read (its JSON is a few hundred bytes).
const SIDECAR_MAX_LEN: u64 = 16 << 20;

/// Default longest run of missing samples that is filled (seconds).
pub const EMA_MAX_GAP_S: f64 = 0.1;
/// At most this much of the audio (seconds) may lack EMA at either end ([`check_ema_covers`]).
pub const EMA_COVERAGE_TOLERANCE_S: f64 = 0.05;

/// Low-pass cut-off as a fraction of the lower Nyquist frequency.
const ROLLOFF: f64 = 0.9;
/// Zero crossings of the sinc on each side of the centre.
const ZEROS: f64 = 16.0;
/// Kaiser window shape (about 80 dB stopband).
const KAISER_BETA: f64 = 8.0;
/// Times closer than this (in output frames) to a grid point count as on it.
const GRID_EPS: f64 = 1e-6;

/// Why an EMA track could not be made.
#[derive(Debug, thiserror::Error)]
pub enum EmaError {
    /// A setting is out of range.
    #[error("invalid EMA setting {name} = {value}: {why}")]
    Config {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: String,
        /// The allowed range.
        why: &'static str,
    },
    /// The channels do not name the 12 coordinates exactly once each.
    #[error("EMA channels: {detail}")]
    Channels {
        /// Which coordinates are missing or named twice, and the names the file has.
        detail: String,
    },
    /// A run of missing samples is longer than the limit, or a channel is missing entirely.
    #[error(
        "EMA channel {source_name} ({column}): {samples} missing samples ({seconds:.3} s) from {start:.3} s; at most {limit:.3} s are filled"
    )]
    Gap {
        /// The coordinate.
        column: &'static str,
        /// The channel's name in the source.
        source_name: String,
        /// Time of the first missing sample (s).
        start: f64,
        /// Missing samples in the run.
        samples: usize,
        /// Duration of the run (s).
        seconds: f64,
        /// The limit (s).
        limit: f64,
    },
    /// A value is infinite (missing values are NaN).
    #[error(
        "EMA channel {source_name}: value {value} at frame {frame} ({time:.3} s) is not finite"
    )]
    Infinite {
        /// The channel's name in the source.
        source_name: String,
        /// Source frame.
        frame: usize,
        /// Its time (s).
        time: f64,
        /// The value.
        value: f64,
    },
    /// The frame times are not usable (too few frames, uneven spacing).
    #[error("EMA times: {detail}")]
    Times {
        /// What is wrong, with the frame and its time.
        detail: String,
    },
    /// The EMA track does not cover the audio.
    #[error(
        "the EMA covers {start:.3}..{end:.3} s ({duration:.3} s) but the audio lasts {audio:.3} s: {missing:.3} s missing at the {side}; at most {tolerance:.3} s may be missing at either end"
    )]
    Short {
        /// Start of the EMA (s).
        start: f64,
        /// End of the EMA (s).
        end: f64,
        /// Its duration (s).
        duration: f64,
        /// The audio's duration (s).
        audio: f64,
        /// The missing time at the worse end (s).
        missing: f64,
        /// `start` or `end`.
        side: &'static str,
        /// The tolerance (s).
        tolerance: f64,
    },
    /// The file is neither an EST track nor a `.npy` matrix with its sidecar.
    #[error("{path}: not an EMA file: {detail}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What it starts with.
        detail: String,
    },
    /// An error about a given file.
    #[error("{path}: {source}")]
    InFile {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        #[source]
        source: Box<EmaError>,
    },
    /// Reading the EST file failed.
    #[error(transparent)]
    Est(#[from] EstError),
    /// Reading a `.npy` file or building the track failed.
    #[error(transparent)]
    Track(#[from] TrackError),
}

/// Result alias for EMA loading.
pub type EmaResult<T> = Result<T, EmaError>;

/// How an EMA source becomes the 12-column track.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EmaConfig {
    /// Output frame rate (100, the feature grid).
    pub rate: f64,
    /// Longest run of missing samples that is filled, in seconds ([`EMA_MAX_GAP_S`]).
    pub max_gap: f64,
    /// Factor from the source's unit to millimetres (1).
    pub to_mm: f64,
}

impl Default for EmaConfig {
    fn default() -> Self {
        Self {
            rate: 100.0,
            max_gap: EMA_MAX_GAP_S,
            to_mm: 1.0,
        }
    }
}

impl EmaConfig {
    /// Checks every setting.
    ///
    /// # Errors
    /// A non-positive or non-finite rate or unit factor, a negative or non-finite gap limit.
    pub fn check(&self) -> EmaResult<()> {
        if !(self.rate.is_finite() && self.rate > 0.0) {
            return Err(EmaError::Config {
                name: "rate",
                value: self.rate.to_string(),
                why: "must be finite and > 0",
            });
        }
        if !(self.max_gap.is_finite() && self.max_gap >= 0.0) {
            return Err(EmaError::Config {
                name: "max_gap",
                value: self.max_gap.to_string(),
                why: "must be finite and >= 0 seconds",
            });
        }
        if !(self.to_mm.is_finite() && self.to_mm > 0.0) {
            return Err(EmaError::Config {
                name: "to_mm",
                value: self.to_mm.to_string(),
                why: "must be finite and > 0",
            });
        }
        Ok(())
    }
}

/// One filled run of missing samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EmaGap {
    /// The coordinate ([`EMA_COLUMNS`] name).
    pub column: String,
    /// The channel's name in the source.
    pub source: String,
    /// Time of the first missing sample (s).
    pub start: f64,
    /// Missing samples.
    pub samples: usize,
    /// Duration (s): samples / source rate.
    pub seconds: f64,
    /// At an end of the track (held), not inside it (interpolated).
    pub edge: bool,
}

/// What loading an EMA source did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EmaReport {
    /// Source frame rate (Hz).
    pub source_rate: f64,
    /// Source frames.
    pub source_frames: usize,
    /// For each of the 12 coordinates, the source channel it came from.
    pub channels: Vec<String>,
    /// Source frames that were EST breaks.
    pub break_frames: usize,
    /// Every filled run, per channel in time order.
    pub filled: Vec<EmaGap>,
    /// Whether the source was resampled (`false`: already on the output grid, copied).
    pub resampled: bool,
}

impl EmaReport {
    /// Filled samples over all channels.
    pub fn filled_samples(&self) -> usize {
        self.filled.iter().map(|g| g.samples).sum()
    }

    /// The longest filled run (s), 0 if none.
    pub fn longest_gap(&self) -> f64 {
        self.filled.iter().map(|g| g.seconds).fold(0.0, f64::max)
    }
}

fn norm_name(s: &str) -> String {
    s.trim()
        .to_ascii_lowercase()
        .chars()
        .map(|c| if matches!(c, '-' | '.' | ' ') { '_' } else { c })
        .collect()
}

const ARTICULATORS: [(&str, &[&str]); 6] = [
    ("ul", &["ul", "upperlip", "upper_lip"]),
    ("ll", &["ll", "lowerlip", "lower_lip"]),
    ("jaw", &["jaw", "li", "lower_incisor"]),
    ("tt", &["tt", "t1", "tongue_tip"]),
    ("tb", &["tb", "t2", "tongue_body"]),
    ("td", &["td", "t3", "tongue_dorsum"]),
];
const AXES: [(&str, &[&str]); 2] = [("x", &["x", "py"]), ("y", &["y", "pz"])];

/// The coordinate index (into [`EMA_COLUMNS`]) a channel name stands for, if any.
pub fn ema_coordinate(name: &str) -> Option<usize> {
    let n = norm_name(name);
    let n = n.strip_prefix("ema_").unwrap_or(&n);
    let (art, axis) = n.rsplit_once('_')?;
    let a = ARTICULATORS.iter().position(|(_, al)| al.contains(&art))?;
    let x = AXES.iter().position(|(_, al)| al.contains(&axis))?;
    Some(2 * a + x)
}

/// For each of the 12 coordinates of [`EMA_COLUMNS`], the index of the channel in `names` that
/// holds it (see the module docs for the names recognised).
///
/// # Errors
/// [`EmaError::Channels`]: a coordinate no channel names, or one named by two channels.
pub fn ema_channel_map<S: AsRef<str>>(names: &[S]) -> EmaResult<[usize; 12]> {
    let mut found: [Vec<usize>; 12] = Default::default();
    for (i, n) in names.iter().enumerate() {
        if let Some(c) = ema_coordinate(n.as_ref()) {
            found[c].push(i);
        }
    }
    let list = |idx: &[usize]| {
        idx.iter()
            .map(|&i| names[i].as_ref().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let twice: Vec<String> = found
        .iter()
        .enumerate()
        .filter(|(_, f)| f.len() > 1)
        .map(|(c, f)| format!("{} by {}", EMA_COLUMNS[c], list(f)))
        .collect();
    if !twice.is_empty() {
        return Err(EmaError::Channels {
            detail: format!("named more than once: {}", twice.join("; ")),
        });
    }
    let missing: Vec<&str> = (0..12)
        .filter(|&c| found[c].is_empty())
        .map(|c| EMA_COLUMNS[c])
        .collect();
    if !missing.is_empty() {
        let all: Vec<&str> = names.iter().map(AsRef::as_ref).collect();
        return Err(EmaError::Channels {
            detail: format!(
                "no channel for {} among [{}]",
                missing.join(", "),
                all.join(", ")
            ),
        });
    }
    let mut map = [0usize; 12];
    for c in 0..12 {
        map[c] = found[c][0];
    }
    Ok(map)
}

/// Fills the missing samples (NaN) of one channel in place; returns the filled runs.
fn fill_channel(
    v: &mut [f64],
    rate: f64,
    start: f64,
    max_gap: f64,
    column: &'static str,
    source: &str,
) -> EmaResult<Vec<EmaGap>> {
    let n = v.len();
    let mut runs = Vec::new();
    let mut i = 0;
    while i < n {
        if !v[i].is_nan() {
            i += 1;
            continue;
        }
        let a = i;
        while i < n && v[i].is_nan() {
            i += 1;
        }
        runs.push((a, i));
    }
    let gap_err = |a: usize, b: usize| EmaError::Gap {
        column,
        source_name: source.to_string(),
        start: start + a as f64 / rate,
        samples: b - a,
        seconds: (b - a) as f64 / rate,
        limit: max_gap,
    };
    if runs.len() == 1 && runs[0] == (0, n) {
        return Err(gap_err(0, n));
    }
    let mut out = Vec::with_capacity(runs.len());
    for &(a, b) in &runs {
        let seconds = (b - a) as f64 / rate;
        if seconds > max_gap * (1.0 + 1e-9) + 1e-12 {
            return Err(gap_err(a, b));
        }
        let edge = a == 0 || b == n;
        if a == 0 {
            let hold = v[b];
            v[a..b].iter_mut().for_each(|x| *x = hold);
        } else if b == n {
            let hold = v[a - 1];
            v[a..b].iter_mut().for_each(|x| *x = hold);
        } else {
            hermite_fill(v, a, b);
        }
        out.push(EmaGap {
            column: column.to_string(),
            source: source.to_string(),
            start: start + a as f64 / rate,
            samples: b - a,
            seconds,
            edge,
        });
    }
    Ok(out)
}

/// Fills `v[a..b]` (missing, with `v[a - 1]` and `v[b]` present) by a monotone cubic Hermite
/// curve: slopes from the samples just outside the gap (the secant where there are none),
/// limited as in Fritsch & Carlson (1980).
fn hermite_fill(v: &mut [f64], a: usize, b: usize) {
    let n = v.len();
    let (i0, i1) = (a - 1, b);
    let (p0, p1) = (v[i0], v[i1]);
    let h = (i1 - i0) as f64;
    let d = (p1 - p0) / h;
    let mut m0 = if i0 >= 1 && !v[i0 - 1].is_nan() {
        p0 - v[i0 - 1]
    } else {
        d
    };
    let mut m1 = if i1 + 1 < n && !v[i1 + 1].is_nan() {
        v[i1 + 1] - p1
    } else {
        d
    };
    if d == 0.0 {
        m0 = 0.0;
        m1 = 0.0;
    } else {
        if m0 * d <= 0.0 {
            m0 = 0.0;
        }
        if m1 * d <= 0.0 {
            m1 = 0.0;
        }
        let (al, be) = (m0 / d, m1 / d);
        let r = al * al + be * be;
        if r > 9.0 {
            let tau = 3.0 / r.sqrt();
            m0 = tau * al * d;
            m1 = tau * be * d;
        }
    }
    for (k, x) in v[a..b].iter_mut().enumerate() {
        let s = (k + 1) as f64 / h;
        let (s2, s3) = (s * s, s * s * s);
        let h00 = 2.0 * s3 - 3.0 * s2 + 1.0;
        let h10 = s3 - 2.0 * s2 + s;
        let h01 = -2.0 * s3 + 3.0 * s2;
        let h11 = s3 - s2;
        *x = h00 * p0 + h10 * h * m0 + h01 * p1 + h11 * h * m1;
    }
}

/// Modified Bessel function of the first kind, order 0 (power series).
fn bessel_i0(x: f64) -> f64 {
    let q = x * x / 4.0;
    let mut term = 1.0;
    let mut sum = 1.0;
    for k in 1..200 {
        term *= q / (k * k) as f64;
        sum += term;
        if term < sum * 1e-17 {
            break;
        }
    }
    sum
}

/// Resamples the columns of `x` (frames x channels, frame `i` at `start + i / rate_in` s) to
/// the grid `k / rate_out` (see the module docs: windowed sinc, or a copy for a source on the
/// grid). Returns the output (frames x channels), its first frame index `k0` (its start is
/// `k0 / rate_out`) and whether it was interpolated.
///
/// # Errors
/// No frames, a non-positive rate, or a source so short that no grid point lies within half a
/// source period of it.
pub fn resample_to_grid(
    x: ArrayView2<'_, f64>,
    rate_in: f64,
    start: f64,
    rate_out: f64,
) -> EmaResult<(Array2<f64>, i64, bool)> {
    let (n, c) = x.dim();
    if n == 0 || !(rate_in.is_finite() && rate_in > 0.0) || !start.is_finite() {
        return Err(EmaError::Times {
            detail: format!("{n} frames at {rate_in} Hz starting at {start} s"),
        });
    }
    let last = start + (n - 1) as f64 / rate_in;
    let k0 = ((start - 0.5 / rate_in) * rate_out - GRID_EPS).ceil() as i64;
    let k1 = ((last + 0.5 / rate_in) * rate_out + GRID_EPS).floor() as i64;
    if k1 < k0 {
        return Err(EmaError::Times {
            detail: format!(
                "{n} frames at {rate_in} Hz from {start} s hold no {rate_out} Hz grid point"
            ),
        });
    }
    let m = (k1 - k0 + 1) as usize;
    let same_rate = (rate_in - rate_out).abs() <= 1e-9 * rate_out;
    let offset = start * rate_out;
    if same_rate && (offset - offset.round()).abs() <= GRID_EPS {
        let first = offset.round() as i64;
        // k0..=k1 are exactly the source frames.
        let out = x.slice(ndarray::s![
            (k0 - first) as usize..(k0 - first) as usize + m,
            ..
        ]);
        return Ok((out.to_owned(), k0, false));
    }
    let fc = 0.5 * rate_in.min(rate_out) * ROLLOFF;
    // Kernel half-width in seconds and in source samples.
    let half_t = ZEROS / (2.0 * fc);
    let half_s = half_t * rate_in;
    let i0_beta = bessel_i0(KAISER_BETA);
    let mut out = Array2::<f64>::zeros((m, c));
    let mut w = Vec::new();
    let mut idx = Vec::new();
    for (j, k) in (k0..=k1).enumerate() {
        let t = k as f64 / rate_out;
        let u = (t - start) * rate_in;
        let lo = (u - half_s).ceil() as i64;
        let hi = (u + half_s).floor() as i64;
        w.clear();
        idx.clear();
        let mut sum = 0.0;
        for i in lo..=hi {
            let tau = (i as f64 - u) / rate_in;
            let r = tau / half_t;
            let win = bessel_i0(KAISER_BETA * (1.0 - r * r).max(0.0).sqrt()) / i0_beta;
            let arg = 2.0 * fc * tau;
            let sinc = if arg.abs() < 1e-12 {
                1.0
            } else {
                (std::f64::consts::PI * arg).sin() / (std::f64::consts::PI * arg)
            };
            let wi = sinc * win;
            sum += wi;
            w.push(wi);
            idx.push(i.clamp(0, n as i64 - 1) as usize);
        }
        for ch in 0..c {
            let mut acc = 0.0;
            for (&wi, &i) in w.iter().zip(&idx) {
                acc += wi * x[[i, ch]];
            }
            out[[j, ch]] = acc / sum;
        }
    }
    Ok((out, k0, true))
}

/// The 12-column EMA track (mm, [`EMA_COLUMNS`], on the `cfg.rate` grid) from source samples:
/// `data` is frames x channels at `rate` Hz from `start` seconds, named `names`; NaN marks a
/// missing sample, and `present[i] == false` a break frame.
///
/// # Errors
/// An invalid setting, channels that do not name the 12 coordinates, a gap that is too long, an
/// infinite value, or unusable times.
pub fn ema_from_samples<S: AsRef<str>>(
    data: ArrayView2<'_, f64>,
    names: &[S],
    start: f64,
    rate: f64,
    present: Option<&[bool]>,
    cfg: &EmaConfig,
) -> EmaResult<(Track, EmaReport)> {
    cfg.check()?;
    let (n, width) = data.dim();
    if names.len() != width {
        return Err(EmaError::Channels {
            detail: format!("{} names for {width} channels", names.len()),
        });
    }
    if let Some(p) = present {
        if p.len() != n {
            return Err(EmaError::Times {
                detail: format!("{} break flags for {n} frames", p.len()),
            });
        }
    }
    if !(rate.is_finite() && rate > 0.0) {
        return Err(EmaError::Times {
            detail: format!("source rate {rate} Hz"),
        });
    }
    if n == 0 {
        return Err(EmaError::Times {
            detail: "the source has no frames".into(),
        });
    }
    let map = ema_channel_map(names)?;
    let breaks = present.map_or(0, |p| p.iter().filter(|&&v| !v).count());
    let mut cols = Array2::<f64>::zeros((n, 12));
    let mut filled = Vec::new();
    for (c, &src) in map.iter().enumerate() {
        let sname = names[src].as_ref();
        let mut v: Vec<f64> = data.column(src).to_vec();
        for (i, x) in v.iter_mut().enumerate() {
            if present.is_some_and(|p| !p[i]) {
                *x = f64::NAN;
            } else if x.is_infinite() {
                return Err(EmaError::Infinite {
                    source_name: sname.to_string(),
                    frame: i,
                    time: start + i as f64 / rate,
                    value: *x,
                });
            }
        }
        filled.extend(fill_channel(
            &mut v,
            rate,
            start,
            cfg.max_gap,
            EMA_COLUMNS[c],
            sname,
        )?);
        for (i, x) in v.into_iter().enumerate() {
            cols[[i, c]] = x * cfg.to_mm;
        }
    }
    let (out, k0, resampled) = resample_to_grid(cols.view(), rate, start, cfg.rate)?;
    let track = Track::with_start(out, cfg.rate, k0 as f64 / cfg.rate, EMA_COLUMNS.to_vec())?;
    let report = EmaReport {
        source_rate: rate,
        source_frames: n,
        channels: map.iter().map(|&i| names[i].as_ref().to_string()).collect(),
        break_frames: breaks,
        filled,
        resampled,
    };
    Ok((track, report))
}

/// The source rate of equally spaced times: `(n - 1) / (last - first)`, every time within 5 % of
/// a period of its grid place.
fn rate_of(times: &[f64]) -> EmaResult<f64> {
    let n = times.len();
    if n < 2 {
        return Err(EmaError::Times {
            detail: format!("{n} frame(s); at least 2 are needed to know the rate"),
        });
    }
    let span = times[n - 1] - times[0];
    if !(span.is_finite() && span > 0.0) {
        return Err(EmaError::Times {
            detail: format!(
                "the times run from {} s to {} s, not forwards",
                times[0],
                times[n - 1]
            ),
        });
    }
    let period = span / (n - 1) as f64;
    for (i, &t) in times.iter().enumerate() {
        let want = times[0] + i as f64 * period;
        let off = (t - want).abs();
        if off.is_nan() || off > 0.05 * period {
            return Err(EmaError::Times {
                detail: format!(
                    "frame {i} is at {t} s, {want:.6} s on an even {:.3} Hz grid: the frames are not equally spaced",
                    1.0 / period
                ),
            });
        }
    }
    Ok(1.0 / period)
}

/// [`ema_from_samples`] on an EST track (its times give the rate and start, its breaks the
/// missing frames).
///
/// # Errors
/// As [`ema_from_samples`], and uneven times.
pub fn ema_from_est(est: &EstTrack, cfg: &EmaConfig) -> EmaResult<(Track, EmaReport)> {
    let rate = rate_of(est.times())?;
    ema_from_samples(
        est.data().view(),
        est.names(),
        est.times()[0],
        rate,
        Some(est.present()),
        cfg,
    )
}

/// Reads an EMA file: an EST track (ASCII or binary) or a float64 `.npy` matrix with its JSON
/// sidecar (column names, rate, start; NaN for missing samples), told apart by content; see
/// [`ema_from_samples`]. Errors name the file.
///
/// # Errors
/// An unreadable or malformed file, and everything [`ema_from_samples`] refuses.
pub fn read_ema(path: &Path, cfg: &EmaConfig) -> EmaResult<(Track, EmaReport)> {
    let in_file = |e: EmaError| match e {
        // These already name the file.
        EmaError::Est(_) | EmaError::Track(_) | EmaError::Format { .. } => e,
        other => EmaError::InFile {
            path: path.to_path_buf(),
            source: Box::new(other),
        },
    };
    let mut head = [0u8; 8];
    let got = {
        use std::io::Read;
        // Opened as a regular file only (a FIFO would block, a device never end).
        let (mut f, _) = hms_track::open_regular(path).map_err(|source| {
            EmaError::Track(TrackError::Io {
                path: path.to_path_buf(),
                source,
            })
        })?;
        let mut got = 0;
        while got < head.len() {
            match f.read(&mut head[got..]) {
                Ok(0) => break,
                Ok(k) => got += k,
                Err(source) => {
                    return Err(EmaError::Track(TrackError::Io {
                        path: path.to_path_buf(),
                        source,
                    }))
                }
            }
        }
        got
    };
    let head = &head[..got];
    if is_est(head) {
        let est = read_est(path)?;
        return ema_from_est(&est, cfg).map_err(in_file);
    }
    if head.starts_with(b"\x93NUMPY") {
        let data = read_matrix_npy(path)?;
        let side = sidecar_path(path);
        let text = hms_track::read_bounded(&side, SIDECAR_MAX_LEN).map_err(|source| {
            EmaError::Track(TrackError::Io {
                path: side.clone(),
                source,
            })
        })?;
        let meta: TrackMeta = serde_json::from_slice(&text).map_err(|e| {
            EmaError::Track(TrackError::Sidecar {
                path: side.clone(),
                detail: e.to_string(),
            })
        })?;
        if meta.frames != data.nrows() || meta.columns.len() != data.ncols() {
            return Err(EmaError::Track(TrackError::Sidecar {
                path: side,
                detail: format!(
                    "sidecar says {} frames x {} columns, the matrix is {} x {}",
                    meta.frames,
                    meta.columns.len(),
                    data.nrows(),
                    data.ncols()
                ),
            }));
        }
        return ema_from_samples(data.view(), &meta.columns, meta.start, meta.rate, None, cfg)
            .map_err(in_file);
    }
    let shown: String = head
        .iter()
        .map(|&b| if b.is_ascii_graphic() { b as char } else { '.' })
        .collect();
    Err(EmaError::Format {
        path: path.to_path_buf(),
        detail: format!(
            "it starts with {shown:?}; an EMA file is an EST track (\"EST_File\") or a .npy matrix with a .json sidecar"
        ),
    })
}

/// Checks that `ema` covers audio of `audio_seconds` (from 0 s) to within
/// [`EMA_COVERAGE_TOLERANCE_S`] at each end.
///
/// # Errors
/// [`EmaError::Short`] with both spans.
pub fn check_ema_covers(ema: &Track, audio_seconds: f64) -> EmaResult<()> {
    let at_start = ema.start().max(0.0);
    let at_end = (audio_seconds - ema.end()).max(0.0);
    let tol = EMA_COVERAGE_TOLERANCE_S;
    let (missing, side) = if at_start >= at_end {
        (at_start, "start")
    } else {
        (at_end, "end")
    };
    if missing > tol + 1e-9 {
        return Err(EmaError::Short {
            start: ema.start(),
            end: ema.end(),
            duration: ema.end() - ema.start(),
            audio: audio_seconds,
            missing,
            side,
            tolerance: tol,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use hms_track::{parse_est, write_matrix_npy, ByteOrder, EstFormat};
    use ndarray::Array2;
    use std::f64::consts::PI;

    const MNGU0: [&str; 12] = [
        "upperlip_py",
        "upperlip_pz",
        "lowerlip_py",
        "lowerlip_pz",
        "jaw_py",
        "jaw_pz",
        "T1_py",
        "T1_pz",
        "T2_py",
        "T2_pz",
        "T3_py",
        "T3_pz",
    ];

    #[test]
    fn maps_project_mngu0_and_mocha_names() {
        let map = ema_channel_map(&EMA_COLUMNS).unwrap();
        assert_eq!(map, [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11]);
        // MNGU0 order differs and carries extra channels (px, angles, references).
        let names = [
            "T3_px",
            "T3_py",
            "T3_pz",
            "T3_phi",
            "T2_py",
            "T2_pz",
            "T1_py",
            "T1_pz",
            "jaw_py",
            "jaw_pz",
            "upperlip_py",
            "upperlip_pz",
            "lowerlip_py",
            "lowerlip_pz",
            "ref_py",
        ];
        let map = ema_channel_map(&names).unwrap();
        let got: Vec<&str> = map.iter().map(|&i| names[i]).collect();
        assert_eq!(
            got,
            [
                "upperlip_py",
                "upperlip_pz",
                "lowerlip_py",
                "lowerlip_pz",
                "jaw_py",
                "jaw_pz",
                "T1_py",
                "T1_pz",
                "T2_py",
                "T2_pz",
                "T3_py",
                "T3_pz"
            ]
        );
        let mocha = [
            "ui_x", "ui_y", "li_x", "li_y", "ul_x", "ul_y", "ll_x", "ll_y", "tt_x", "tt_y", "tb_x",
            "tb_y", "td_x", "td_y", "v_x", "v_y",
        ];
        let map = ema_channel_map(&mocha).unwrap();
        assert_eq!(mocha[map[4]], "li_x");
        assert_eq!(ema_coordinate("EMA-TD.Y"), Some(11));
        assert_eq!(ema_coordinate("T1_px"), None);
    }

    #[test]
    fn channel_problems_are_named() {
        let e = ema_channel_map(&MNGU0[..11]).unwrap_err().to_string();
        assert!(
            e.contains("no channel for ema_td_y") && e.contains("T3_py"),
            "{e}"
        );
        let mut twice: Vec<&str> = MNGU0.to_vec();
        twice.push("tt_x");
        let e = ema_channel_map(&twice).unwrap_err().to_string();
        assert!(e.contains("ema_tt_x by T1_py, tt_x"), "{e}");
    }

    #[test]
    fn resampling_keeps_slow_motion_and_removes_aliases() {
        let rin = 200.0;
        let n = 2000;
        let tone =
            |f: f64| Array2::from_shape_fn((n, 1), |(i, _)| (2.0 * PI * f * i as f64 / rin).sin());
        // 3 Hz motion: reproduced to 1e-4 away from the ends (passband).
        let (y, k0, interp) = resample_to_grid(tone(3.0).view(), rin, 0.0, 100.0).unwrap();
        assert!(interp);
        assert_eq!((k0, y.nrows()), (0, 1000));
        for k in 50..950 {
            let want = (2.0 * PI * 3.0 * k as f64 / 100.0).sin();
            assert!(
                (y[[k, 0]] - want).abs() < 1e-4,
                "{k}: {} vs {want}",
                y[[k, 0]]
            );
        }
        // 60 and 80 Hz would alias to 40 and 20 Hz at 100 Hz: removed to below 1e-3.
        for f in [60.0, 80.0] {
            let x = tone(f);
            let (y, _, _) = resample_to_grid(x.view(), rin, 0.0, 100.0).unwrap();
            let rms = (y
                .slice(ndarray::s![50..950, 0])
                .mapv(|v| v * v)
                .mean()
                .unwrap())
            .sqrt();
            assert!(rms < 1e-3, "{f} Hz leaks rms {rms}");
            // Plain decimation (every other sample) keeps the alias at full strength.
            let naive: f64 = (0..1000).map(|k| x[[2 * k, 0]].powi(2)).sum::<f64>() / 1000.0;
            assert!(naive.sqrt() > 0.5);
        }
        // A constant stays exact, ends included.
        let c = Array2::from_elem((n, 2), 7.25);
        let (y, _, _) = resample_to_grid(c.view(), rin, 0.0025, 100.0).unwrap();
        assert!(y.iter().all(|&v| (v - 7.25).abs() < 1e-12));
    }

    #[test]
    fn grid_sources_are_copied_and_offgrid_ones_shifted() {
        let x = Array2::from_shape_fn((300, 1), |(i, _)| (i as f64 * 0.05).sin());
        let (y, k0, interp) = resample_to_grid(x.view(), 100.0, 0.5, 100.0).unwrap();
        assert!(!interp);
        assert_eq!((k0, y), (50, x.clone()));
        // Half a frame late: interpolated onto the grid (k0 = 1 at 10 ms is 0.5 frame before
        // the first sample; within half a period).
        let (y, k0, interp) = resample_to_grid(x.view(), 100.0, 0.005, 100.0).unwrap();
        assert!(interp);
        assert_eq!(k0, 0);
        for k in 40..260 {
            let t_src = (k as f64 / 100.0 - 0.005) * 100.0;
            let want = (t_src * 0.05).sin();
            assert!((y[[k, 0]] - want).abs() < 1e-4);
        }
    }

    #[test]
    fn short_gaps_are_filled_and_reported_long_ones_refused() {
        let rate = 200.0;
        let n = 400;
        let mut x = Array2::from_shape_fn((n, 12), |(i, c)| {
            (2.0 * PI * 2.0 * i as f64 / rate + c as f64).sin() * 5.0
        });
        let truth = x.clone();
        // A 10-sample (50 ms) interior gap in one channel, 3 leading samples of another.
        for i in 100..110 {
            x[[i, 6]] = f64::NAN;
        }
        for i in 0..3 {
            x[[i, 0]] = f64::NAN;
        }
        // Two break frames.
        let mut present = vec![true; n];
        present[200] = false;
        present[201] = false;
        let (t, rep) = ema_from_samples(
            x.view(),
            &MNGU0,
            0.0,
            rate,
            Some(&present),
            &EmaConfig::default(),
        )
        .unwrap();
        assert_eq!(t.n_frames(), 200);
        assert_eq!(t.names(), EMA_COLUMNS);
        assert_eq!(rep.break_frames, 2);
        assert_eq!(rep.filled.len(), 2 + 12);
        let g = rep.filled.iter().find(|g| g.source == "T1_py").unwrap();
        assert_eq!((g.samples, g.edge), (10, false));
        assert!((g.start - 0.5).abs() < 1e-12 && (g.seconds - 0.05).abs() < 1e-12);
        assert!(rep
            .filled
            .iter()
            .any(|g| g.source == "upperlip_py" && g.edge));
        assert!((rep.longest_gap() - 0.05).abs() < 1e-12);
        // The Hermite fill of a smooth 2 Hz curve is close to the truth (before resampling).
        let mut v: Vec<f64> = x.column(6).to_vec();
        fill_channel(&mut v, rate, 0.0, 0.1, "ema_tt_x", "T1_py").unwrap();
        for i in 100..110 {
            assert!(
                (v[i] - truth[[i, 6]]).abs() < 0.05,
                "{i}: {} vs {}",
                v[i],
                truth[[i, 6]]
            );
        }
        // 21 samples at 200 Hz is 0.105 s > 0.1 s: refused, naming channel, time, length.
        for i in 100..121 {
            x[[i, 8]] = f64::NAN;
        }
        let e = ema_from_samples(x.view(), &MNGU0, 0.0, rate, None, &EmaConfig::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("T2_py (ema_tb_x): 21 missing samples (0.105 s) from 0.500 s"),
            "{e}"
        );
        x[[5, 9]] = f64::INFINITY;
        let cfg = EmaConfig {
            max_gap: 1.0,
            ..EmaConfig::default()
        };
        let e = ema_from_samples(x.view(), &MNGU0, 0.0, rate, None, &cfg)
            .unwrap_err()
            .to_string();
        assert!(e.contains("T2_pz") && e.contains("frame 5"), "{e}");
    }

    #[test]
    fn hermite_fill_never_overshoots() {
        // A step: the fill stays between the two ends.
        let mut v = vec![0.0, 0.0, 0.0, f64::NAN, f64::NAN, f64::NAN, 1.0, 1.0, 1.0];
        hermite_fill(&mut v, 3, 6);
        assert!(v[3..6].iter().all(|&x| (0.0..=1.0).contains(&x)));
        assert!(v[3] < v[4] && v[4] < v[5]);
        // A line is reproduced exactly.
        let mut v: Vec<f64> = (0..10).map(|i| 2.0 * i as f64 + 1.0).collect();
        let want = v.clone();
        v[4..7].iter_mut().for_each(|x| *x = f64::NAN);
        hermite_fill(&mut v, 4, 7);
        for (a, b) in v.iter().zip(&want) {
            assert!((a - b).abs() < 1e-12);
        }
    }

    #[test]
    fn whole_missing_channel_is_refused() {
        let mut x = Array2::from_elem((50, 12), 1.0);
        x.column_mut(3).fill(f64::NAN);
        let e = ema_from_samples(x.view(), &MNGU0, 0.0, 200.0, None, &EmaConfig::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("lowerlip_pz") && e.contains("50 missing samples"),
            "{e}"
        );
    }

    #[test]
    fn est_and_npy_files_load_alike() {
        let dir = std::env::temp_dir().join(format!("hms-ema-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let rate = 200.0;
        let n = 600;
        let x = Array2::from_shape_fn((n, 12), |(i, c)| {
            (2.0 * PI * 1.5 * i as f64 / rate + c as f64).cos() * 3.0 + c as f64
        });
        let times: Vec<f64> = (0..n).map(|i| i as f64 / rate).collect();
        let est = EstTrack::new(
            times,
            x.clone(),
            MNGU0.iter().map(|s| s.to_string()).collect(),
        )
        .unwrap();
        let pe = dir.join("u.ema");
        hms_track::write_est(&pe, &est, EstFormat::Binary(ByteOrder::Little)).unwrap();
        let (a, ra) = read_ema(&pe, &EmaConfig::default()).unwrap();
        let pn = dir.join("u.npy");
        write_matrix_npy(&pn, &x).unwrap();
        let meta = TrackMeta {
            columns: MNGU0.iter().map(|s| s.to_string()).collect(),
            rate,
            start: 0.0,
            frames: n,
            npy_sha256: None,
            extra: Default::default(),
        };
        std::fs::write(sidecar_path(&pn), serde_json::to_vec(&meta).unwrap()).unwrap();
        let (b, rb) = read_ema(&pn, &EmaConfig::default()).unwrap();
        assert_eq!(a.n_frames(), 300);
        assert_eq!(ra.channels, rb.channels);
        // The EST times are float32; the data agree to float32 precision.
        for (p, q) in a.data().iter().zip(b.data()) {
            assert!((p - q).abs() < 1e-4, "{p} vs {q}");
        }
        // Unit factor.
        let (c, _) = read_ema(
            &pn,
            &EmaConfig {
                to_mm: 10.0,
                ..EmaConfig::default()
            },
        )
        .unwrap();
        assert!((c.data()[[10, 3]] - 10.0 * b.data()[[10, 3]]).abs() < 1e-9);
        // Not an EMA file.
        let pw = dir.join("x.wav");
        std::fs::write(&pw, b"RIFF....WAVE").unwrap();
        let e = read_ema(&pw, &EmaConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.wav") && e.contains("not an EMA file"), "{e}");
        // A channel problem names the file.
        let bad = EstTrack::new(
            (0..10).map(|i| i as f64 / rate).collect(),
            Array2::zeros((10, 3)),
            vec!["a".into(), "b".into(), "c".into()],
        )
        .unwrap();
        let pb = dir.join("bad.ema");
        hms_track::write_est(&pb, &bad, EstFormat::Ascii).unwrap();
        let e = read_ema(&pb, &EmaConfig::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("bad.ema") && e.contains("no channel for ema_ul_x"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn fixture_with_a_break_loads() {
        // fixtures/articulatory/small_ascii.est has 3 channels, so map them to the 12 through a
        // 12-channel file built around it: the break frame is filled from its neighbours.
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../fixtures/articulatory/small_binary_ch_track.est");
        let e = read_est(&path).unwrap();
        assert_eq!(e.present(), [true, true, false, true]);
        let x = Array2::from_shape_fn((4, 12), |(i, c)| e.data()[[i, c % 3]]);
        let (t, rep) = ema_from_samples(
            x.view(),
            &MNGU0,
            e.times()[0],
            e.rate().unwrap(),
            Some(e.present()),
            &EmaConfig::default(),
        )
        .unwrap();
        assert_eq!(rep.break_frames, 1);
        assert_eq!(rep.filled.len(), 12);
        assert_eq!(t.n_frames(), 2);
        assert!(t.data().iter().all(|v| v.is_finite()));
    }

    #[test]
    fn uneven_times_are_refused() {
        let text =
            "EST_File Track\nNumFrames 3\nNumChannels 1\nEST_Header_End\n0 1\n0.005 2\n0.02 3\n";
        let e = parse_est(text.as_bytes(), Path::new("t.est")).unwrap();
        let err = ema_from_est(&e, &EmaConfig::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("frame 1 is at 0.005 s"), "{err}");
    }

    #[test]
    fn coverage_tolerance() {
        let t = |start: f64, frames: usize| {
            Track::with_start(
                Array2::zeros((frames, 12)),
                100.0,
                start,
                EMA_COLUMNS.to_vec(),
            )
            .unwrap()
        };
        assert!(check_ema_covers(&t(0.0, 1000), 10.0).is_ok());
        assert!(check_ema_covers(&t(0.0, 996), 10.0).is_ok());
        let e = check_ema_covers(&t(0.0, 900), 10.0)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("covers 0.000..9.000 s (9.000 s) but the audio lasts 10.000 s: 1.000 s missing at the end"),
            "{e}"
        );
        let e = check_ema_covers(&t(0.2, 1000), 10.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing at the start"), "{e}");
    }
}
