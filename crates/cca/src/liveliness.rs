//! Whether a head motion looks alive: the share of time it is frozen (angular speed below a
//! threshold for at least a minimum duration), inside and outside a mask such as speech vs
//! pauses, and the share of its power above a frequency (Welch periodogram).

use crate::error::{CcaError, Result};
use crate::global::check_matrix;
use crate::metrics::{derivative_magnitudes, RATE_RANGE};
use ndarray::ArrayView2;
use serde::{Deserialize, Serialize};

/// Frames of one Welch segment (2.56 s at 100 Hz: 0.39 Hz resolution).
pub const WELCH_SEGMENT: usize = 256;

/// The speed of the `q`-th quantile (0..=1, linear interpolation between order statistics)
/// of the angular speed of `x` (frames x dims, `rate` frames per second): the threshold
/// under which a motion counts as frozen, taken from the original motion.
///
/// # Errors
/// A bad rate, non-finite values, too few frames, or `q` outside 0..=1.
pub fn speed_quantile(x: ArrayView2<'_, f64>, rate: f64, q: f64) -> Result<f64> {
    if !(0.0..=1.0).contains(&q) {
        return Err(CcaError::Parameter {
            name: "quantile",
            value: format!("{q:?}"),
            why: "a quantile must lie in 0..=1",
        });
    }
    let mut v = derivative_magnitudes(x, rate, 1)?.to_vec();
    v.sort_by(f64::total_cmp);
    let pos = q * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    Ok(v[lo] + (v[hi] - v[lo]) * (pos - lo as f64))
}

/// The frozen share of a motion in the frames a mask selects and in the others.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FrozenShare {
    /// Share of the masked frames (e.g. speech) that lie in a frozen run (0..=1; 0 when the
    /// mask selects none).
    pub inside: f64,
    /// Share of the other frames (e.g. pauses) that lie in a frozen run.
    pub outside: f64,
}

/// Which frames of `x` (frames x dims, `rate` frames per second) are frozen: frame `t` is
/// still when the angular speed between frames `t` and `t + 1` is below `threshold` (the
/// last frame takes the speed before it), and frozen when it lies in a run of at least
/// `min_frames` still frames.
///
/// # Errors
/// A bad rate, non-finite values, fewer than 2 frames, a threshold that is negative or not
/// finite, or `min_frames == 0`.
pub fn frozen_mask(
    x: ArrayView2<'_, f64>,
    rate: f64,
    threshold: f64,
    min_frames: usize,
) -> Result<Vec<bool>> {
    if !(threshold.is_finite() && threshold >= 0.0) {
        return Err(CcaError::Parameter {
            name: "threshold",
            value: format!("{threshold:?}"),
            why: "the speed threshold must be finite and >= 0",
        });
    }
    if min_frames == 0 {
        return Err(CcaError::Parameter {
            name: "min_frames",
            value: "0".into(),
            why: "a frozen run lasts at least 1 frame",
        });
    }
    let speed = derivative_magnitudes(x, rate, 1)?;
    let n = x.nrows();
    let still: Vec<bool> = (0..n)
        .map(|t| speed[t.min(speed.len() - 1)] < threshold)
        .collect();
    let mut frozen = vec![false; n];
    let mut t = 0;
    while t < n {
        if !still[t] {
            t += 1;
            continue;
        }
        let start = t;
        while t < n && still[t] {
            t += 1;
        }
        if t - start >= min_frames {
            frozen[start..t].iter_mut().for_each(|f| *f = true);
        }
    }
    Ok(frozen)
}

/// The frozen share ([`frozen_mask`]) of the frames where `mask` is true and of those
/// where it is false.
///
/// # Errors
/// As [`frozen_mask`], and a mask of another length.
pub fn frozen_share(
    x: ArrayView2<'_, f64>,
    rate: f64,
    threshold: f64,
    min_frames: usize,
    mask: &[bool],
) -> Result<FrozenShare> {
    if mask.len() != x.nrows() {
        return Err(CcaError::CoefficientShape {
            which: "mask",
            expected: x.nrows(),
            got: mask.len(),
        });
    }
    let frozen = frozen_mask(x, rate, threshold, min_frames)?;
    let share = |want: bool| {
        let (mut hit, mut all) = (0usize, 0usize);
        for (&m, &f) in mask.iter().zip(&frozen) {
            if m == want {
                all += 1;
                hit += usize::from(f);
            }
        }
        if all == 0 {
            0.0
        } else {
            hit as f64 / all as f64
        }
    };
    Ok(FrozenShare {
        inside: share(true),
        outside: share(false),
    })
}

/// The share of the power of `x` (frames x dims, summed over columns, each column's mean
/// removed per segment) at frequencies above `hz`: Welch's method with Hann-windowed
/// segments of [`WELCH_SEGMENT`] frames (the whole motion if shorter) overlapping by half.
/// 0 for a motion without power.
///
/// # Errors
/// A bad rate, non-finite values, fewer than 4 frames, or `hz` outside `0..rate / 2`.
pub fn power_above(x: ArrayView2<'_, f64>, rate: f64, hz: f64) -> Result<f64> {
    if !RATE_RANGE.contains(&rate) {
        return Err(CcaError::Parameter {
            name: "rate",
            value: format!("{rate:?}"),
            why: "the frame rate must lie in 1..=10000 frames per second",
        });
    }
    check_matrix(x, "motion")?;
    if !(hz.is_finite() && hz >= 0.0 && hz < rate / 2.0) {
        return Err(CcaError::Parameter {
            name: "hz",
            value: format!("{hz:?}"),
            why: "the frequency must lie in 0..rate/2",
        });
    }
    let n = x.nrows();
    if n < 4 {
        return Err(CcaError::TooShort {
            what: "a power spectrum",
            needed: 4,
            got: n,
        });
    }
    let seg = WELCH_SEGMENT.min(n);
    let hop = (seg / 2).max(1);
    let window: Vec<f64> = (0..seg)
        .map(|i| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / seg as f64).cos())
        .collect();
    // Bins 0..=seg/2; bin k is k * rate / seg Hz.
    let bins = seg / 2 + 1;
    let twiddle: Vec<(f64, f64)> = (0..seg)
        .map(|i| {
            let a = 2.0 * std::f64::consts::PI * i as f64 / seg as f64;
            (a.cos(), a.sin())
        })
        .collect();
    let mut power = vec![0.0; bins];
    let mut buf = vec![0.0; seg];
    let mut start = 0;
    while start + seg <= n {
        for j in 0..x.ncols() {
            let col = x.column(j);
            let mean = (start..start + seg).map(|t| col[t]).sum::<f64>() / seg as f64;
            for (i, b) in buf.iter_mut().enumerate() {
                *b = (col[start + i] - mean) * window[i];
            }
            for (k, p) in power.iter_mut().enumerate() {
                let (mut re, mut im) = (0.0, 0.0);
                for (i, &b) in buf.iter().enumerate() {
                    let (c, s) = twiddle[(i * k) % seg];
                    re += b * c;
                    im -= b * s;
                }
                *p += re * re + im * im;
            }
        }
        start += hop;
    }
    let total: f64 = power.iter().sum();
    if total <= 0.0 {
        return Ok(0.0);
    }
    let high: f64 = power
        .iter()
        .enumerate()
        .filter(|(k, _)| *k as f64 * rate / seg as f64 > hz)
        .map(|(_, p)| p)
        .sum();
    Ok(high / total)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    fn sine(n: usize, hz: f64) -> Array2<f64> {
        Array2::from_shape_fn((n, 3), |(t, j)| {
            (2.0 * std::f64::consts::PI * hz * t as f64 / 100.0 + j as f64).sin()
        })
    }

    #[test]
    fn a_still_stretch_counts_only_when_long_enough() {
        // 100 moving frames, 50 still, 100 moving, 20 still (too short at 30).
        let mut x = Array2::<f64>::zeros((270, 1));
        let mut v = 0.0;
        for t in 0..270 {
            let still = (100..150).contains(&t) || (250..270).contains(&t);
            if !still {
                v += 1.0;
            }
            x[[t, 0]] = v;
        }
        let mask = vec![true; 270];
        let f = frozen_share(x.view(), 100.0, 1.0, 30, &mask).unwrap();
        // Frames 99..=148 are still (frame 99 already equals frame 100); the 21 still
        // frames at the end are too few.
        assert!((f.inside - 50.0 / 270.0).abs() < 1e-12, "{f:?}");
        assert_eq!(f.outside, 0.0);
        // Split by a mask: the still run lies outside it.
        let mask: Vec<bool> = (0..270).map(|t| !(95..160).contains(&t)).collect();
        let f = frozen_share(x.view(), 100.0, 1.0, 30, &mask).unwrap();
        assert_eq!(f.inside, 0.0);
        assert!((f.outside - 50.0 / 65.0).abs() < 1e-12, "{f:?}");
    }

    #[test]
    fn bad_arguments_are_named() {
        let x = sine(100, 1.0);
        let m = vec![true; 100];
        let e = frozen_share(x.view(), 100.0, f64::NAN, 30, &m).unwrap_err();
        assert!(e.to_string().contains("threshold"), "{e}");
        let e = frozen_share(x.view(), 100.0, 1.0, 30, &m[..99]).unwrap_err();
        assert!(e.to_string().contains("mask"), "{e}");
        assert!(power_above(x.view(), 100.0, 60.0).is_err());
        assert!(speed_quantile(x.view(), 100.0, 1.5).is_err());
    }

    #[test]
    fn power_lies_where_the_sine_is() {
        let slow = power_above(sine(1000, 0.3).view(), 100.0, 1.0).unwrap();
        let fast = power_above(sine(1000, 3.0).view(), 100.0, 1.0).unwrap();
        assert!(slow < 0.05, "{slow}");
        assert!(fast > 0.95, "{fast}");
        let still = Array2::<f64>::ones((300, 3));
        assert_eq!(power_above(still.view(), 100.0, 1.0).unwrap(), 0.0);
    }

    #[test]
    fn the_quantile_interpolates_the_sorted_speeds() {
        // Speeds 1, 2, 3, 4 (x 100 frames/s).
        let x = Array2::from_shape_vec((5, 1), vec![0.0, 0.01, 0.03, 0.06, 0.10]).unwrap();
        assert!((speed_quantile(x.view(), 100.0, 0.0).unwrap() - 1.0).abs() < 1e-9);
        assert!((speed_quantile(x.view(), 100.0, 0.5).unwrap() - 2.5).abs() < 1e-9);
        assert!((speed_quantile(x.view(), 100.0, 1.0).unwrap() - 4.0).abs() < 1e-9);
    }
}
