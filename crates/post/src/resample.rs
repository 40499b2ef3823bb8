//! Resampling of synthesised motion to other frame rates (video: 24, 25, 30, 50, 60 fps, or
//! any positive rate) by band-limited interpolation, not by dropping or repeating frames.

use crate::{check_finite, PostError, Result};
use ndarray::{Array2, ArrayView2};

/// Lobes of the Lanczos window.
const LOBES: f64 = 3.0;
/// Accepted frame rates, in frames per second.
pub const RATE_RANGE: std::ops::RangeInclusive<f64> = 0.1..=10_000.0;
/// Largest output accepted, in frames.
const MAX_FRAMES: f64 = 1e9;

fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-12 {
        1.0
    } else {
        let p = std::f64::consts::PI * x;
        p.sin() / p
    }
}

/// The Lanczos-3 kernel.
fn lanczos(x: f64) -> f64 {
    if x.abs() >= LOBES {
        0.0
    } else {
        sinc(x) * sinc(x / LOBES)
    }
}

/// The number of frames [`resample_motion`] gives for `n` frames: every output time `k / to`
/// that lies within the input's span `[0, (n - 1) / from]`.
pub fn resampled_len(n: usize, from: f64, to: f64) -> usize {
    if n == 0 {
        return 0;
    }
    (((n - 1) as f64 * to / from) + 1e-9).floor() as usize + 1
}

/// Resamples `x` (frames x columns, frame `t` at `t / from` seconds) to `to` frames per
/// second: output frame `k` at `k / to`, [`resampled_len`] frames. Each output value is a
/// Lanczos-3 windowed-sinc interpolation of the input; when the rate goes down the kernel is
/// widened by `from / to`, a low-pass at the new Nyquist frequency (so a 25 fps output has no
/// aliased 10 Hz jitter). The weights are normalised to sum to 1 (constants are kept exactly),
/// and the input is extended by repeating its first and last frames.
///
/// # Errors
/// A rate outside [`RATE_RANGE`], an output of more than 10^9 frames, or non-finite values.
pub fn resample_motion(x: ArrayView2<'_, f64>, from: f64, to: f64) -> Result<Array2<f64>> {
    for (name, r) in [("from", from), ("to", to)] {
        if !(r.is_finite() && RATE_RANGE.contains(&r)) {
            return Err(PostError::Value {
                name,
                value: r,
                why: "frame rates must be within 0.1..=10000 frames per second",
            });
        }
    }
    check_finite(x, "motion to resample")?;
    let n = x.nrows();
    if n as f64 * to / from > MAX_FRAMES {
        return Err(PostError::Value {
            name: "to",
            value: to,
            why: "the output would exceed 10^9 frames",
        });
    }
    if from == to {
        return Ok(x.to_owned());
    }
    let m = resampled_len(n, from, to);
    let stretch = (from / to).max(1.0);
    let reach = (LOBES * stretch).ceil() as i64;
    let last = n as i64 - 1;
    let mut out = Array2::<f64>::zeros((m, x.ncols()));
    let mut weights = Vec::with_capacity(2 * reach as usize + 1);
    for k in 0..m {
        // Output frame k in input frames.
        let pos = k as f64 * from / to;
        let centre = pos.floor() as i64;
        weights.clear();
        let mut total = 0.0;
        for i in centre - reach..=centre + reach + 1 {
            let w = lanczos((pos - i as f64) / stretch);
            if w != 0.0 {
                weights.push((i.clamp(0, last) as usize, w));
                total += w;
            }
        }
        let mut row = out.row_mut(k);
        for &(i, w) in &weights {
            row.scaled_add(w / total, &x.row(i));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sine(n: usize, rate: f64, hz: f64) -> Array2<f64> {
        Array2::from_shape_fn((n, 2), |(t, j)| {
            (2.0 * std::f64::consts::PI * hz * t as f64 / rate + j as f64).sin()
        })
    }

    #[test]
    fn lengths_constants_and_slow_motion_are_kept() {
        assert_eq!(resampled_len(1000, 100.0, 25.0), 250);
        assert_eq!(resampled_len(1001, 100.0, 25.0), 251);
        assert_eq!(resampled_len(1000, 100.0, 30.0), 300);
        assert_eq!(resampled_len(1, 100.0, 60.0), 1);
        let c = Array2::from_elem((50, 3), 7.5);
        let r = resample_motion(c.view(), 100.0, 24.0).unwrap();
        assert!(r.iter().all(|v| (v - 7.5).abs() < 1e-12));
        // A 1 Hz nod survives 100 -> 25 -> 100 fps; frame k of the output is at k / to.
        let x = sine(1000, 100.0, 1.0);
        for to in [24.0, 25.0, 30.0, 50.0, 60.0, 120.0] {
            let y = resample_motion(x.view(), 100.0, to).unwrap();
            let want = sine(y.nrows(), to, 1.0);
            let err = (&y - &want)
                .slice(ndarray::s![10..y.nrows() - 10, ..])
                .iter()
                .fold(0.0f64, |e, v| e.max(v.abs()));
            assert!(err < 2e-3, "{to} fps: {err}");
        }
    }

    #[test]
    fn fast_jitter_is_filtered_when_the_rate_drops() {
        // 20 Hz at 100 fps is above the 12.5 Hz Nyquist frequency of 25 fps: it must not alias
        // into a slow wobble (frame dropping would keep it at full amplitude).
        let x = sine(2000, 100.0, 20.0);
        let y = resample_motion(x.view(), 100.0, 25.0).unwrap();
        let peak = y
            .slice(ndarray::s![20..y.nrows() - 20, ..])
            .iter()
            .fold(0.0f64, |e, v| e.max(v.abs()));
        assert!(peak < 0.05, "{peak}");
        let dropped = x.slice(ndarray::s![..;4, ..]).to_owned();
        assert!(dropped.iter().fold(0.0f64, |e, v| e.max(v.abs())) > 0.5);
    }

    #[test]
    fn bad_rates_are_refused() {
        let x = sine(10, 100.0, 1.0);
        assert!(resample_motion(x.view(), 100.0, 0.0).is_err());
        assert!(resample_motion(x.view(), 100.0, f64::NAN).is_err());
        assert!(resample_motion(x.view(), 1e-30, 25.0).is_err());
        assert!(resample_motion(x.view(), 100.0, 1e9).is_err());
    }
}
