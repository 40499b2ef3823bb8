//! Head-motion metrics beyond the paper, as used in the GENEA numerical evaluations: mean
//! velocity / acceleration / jerk magnitudes, Hellinger distance between velocity or
//! acceleration histograms, and the Fréchet distance between Gaussian fits of windows.

use crate::error::{CcaError, Result};
use crate::global::{check_matrix, check_pair};
use ndarray::{s, Array1, Array2, ArrayView2, Axis};
use ndarray_linalg::{Eigh, UPLO};
use serde::{Deserialize, Serialize};

/// Mean magnitudes of the time derivatives of a motion (frames x dims, e.g. degrees).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MotionStats {
    /// Mean of `|x[t+1] - x[t]| * rate` (units per second).
    pub mean_velocity: f64,
    /// Mean of `|x[t+1] - 2x[t] + x[t-1]| * rate^2` (units per second^2).
    pub mean_acceleration: f64,
    /// Mean of `|x[t+2] - 3x[t+1] + 3x[t] - x[t-1]| * rate^3` (units per second^3).
    pub mean_jerk: f64,
}

pub(crate) use crate::bounds::{MAX_BINS, MAX_FRECHET_DIMS, RATE_RANGE};

fn check_rate(rate: f64) -> Result<()> {
    if !RATE_RANGE.contains(&rate) {
        return Err(CcaError::Parameter {
            name: "rate",
            value: format!("{rate:?}"),
            why: "the frame rate must lie in 1..=10000 frames per second",
        });
    }
    Ok(())
}

/// Magnitudes (Euclidean norm over columns) of the `order`-th finite difference times
/// `rate^order`: `order` 1 is speed, 2 acceleration, 3 jerk. Length `T - order`.
///
/// # Errors
/// A rate outside [`RATE_RANGE`], `order` not in 1..=3, or too few frames.
pub fn derivative_magnitudes(
    x: ArrayView2<'_, f64>,
    rate: f64,
    order: usize,
) -> Result<Array1<f64>> {
    check_rate(rate)?;
    check_matrix(x, "motion")?;
    let coeffs: &[f64] = match order {
        1 => &[-1.0, 1.0],
        2 => &[1.0, -2.0, 1.0],
        3 => &[-1.0, 3.0, -3.0, 1.0],
        _ => {
            return Err(CcaError::Parameter {
                name: "order",
                value: order.to_string(),
                why: "derivative order must be 1, 2 or 3",
            })
        }
    };
    let t_len = x.nrows();
    if t_len <= order {
        return Err(CcaError::TooShort {
            what: "a finite difference of this order",
            needed: order + 1,
            got: t_len,
        });
    }
    let scale = rate.powi(order as i32);
    let n = t_len - order;
    let mut out = Array1::<f64>::zeros(n);
    for t in 0..n {
        let mut sq = 0.0;
        for j in 0..x.ncols() {
            let mut dj = 0.0;
            for (k, &c) in coeffs.iter().enumerate() {
                dj += c * x[[t + k, j]];
            }
            sq += dj * dj;
        }
        out[t] = sq.sqrt() * scale;
    }
    Ok(out)
}

/// Mean velocity, acceleration and jerk magnitudes of `x` sampled at `rate` frames per second.
///
/// # Errors
/// A bad rate, non-finite values or fewer than 4 frames.
pub fn motion_stats(x: ArrayView2<'_, f64>, rate: f64) -> Result<MotionStats> {
    let mean = |o| -> Result<f64> { Ok(derivative_magnitudes(x, rate, o)?.mean().unwrap_or(0.0)) };
    Ok(MotionStats {
        mean_velocity: mean(1)?,
        mean_acceleration: mean(2)?,
        mean_jerk: mean(3)?,
    })
}

/// Histograms of derivative magnitudes of the original and synthesised motion on shared bins,
/// and their Hellinger distance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HistogramComparison {
    /// Bin edges (`bins + 1` values from 0).
    pub edges: Vec<f64>,
    /// Normalised histogram of the original (sums to 1).
    pub original: Vec<f64>,
    /// Normalised histogram of the synthesised motion (sums to 1).
    pub synthesised: Vec<f64>,
    /// `sqrt(1 - sum_i sqrt(p_i q_i))`, in [0, 1]; 0 for identical histograms.
    pub hellinger: f64,
}

/// Compares the distributions of `order`-th derivative magnitudes (1 = velocity,
/// 2 = acceleration) of `original` and `synthesised` with `bins` equal bins on
/// `[0, upper]`; `upper` defaults to the largest magnitude in either, and larger values fall in
/// the last bin.
///
/// # Errors
/// As [`derivative_magnitudes`], different column counts, `bins` outside `1..=`[`MAX_BINS`]
/// or a bad `upper`.
pub fn hellinger_histograms(
    original: ArrayView2<'_, f64>,
    synthesised: ArrayView2<'_, f64>,
    rate: f64,
    order: usize,
    bins: usize,
    upper: Option<f64>,
) -> Result<HistogramComparison> {
    if original.ncols() != synthesised.ncols() {
        return Err(CcaError::CoefficientShape {
            which: "synthesised motion",
            expected: original.ncols(),
            got: synthesised.ncols(),
        });
    }
    if bins == 0 || bins > MAX_BINS {
        return Err(CcaError::Parameter {
            name: "bins",
            value: bins.to_string(),
            why: "a histogram needs 1..=100000 bins",
        });
    }
    let mo = derivative_magnitudes(original, rate, order)?;
    let ms = derivative_magnitudes(synthesised, rate, order)?;
    let top = match upper {
        Some(u) if u.is_finite() && u > 0.0 => u,
        Some(u) => {
            return Err(CcaError::Parameter {
                name: "upper",
                value: u.to_string(),
                why: "the histogram's upper edge must be finite and > 0",
            })
        }
        None => mo.iter().chain(ms.iter()).copied().fold(0.0, f64::max),
    };
    // All-still motion: one bin holds everything.
    let top = if top > 0.0 { top } else { 1.0 };
    let width = top / bins as f64;
    let hist = |m: &Array1<f64>| {
        let mut h = vec![0.0; bins];
        for &v in m {
            let k = ((v / width) as usize).min(bins - 1);
            h[k] += 1.0;
        }
        let n = m.len() as f64;
        h.iter_mut().for_each(|c| *c /= n);
        h
    };
    let p = hist(&mo);
    let q = hist(&ms);
    let bc: f64 = p.iter().zip(&q).map(|(a, b)| (a * b).sqrt()).sum();
    let hellinger = (1.0 - bc).max(0.0).sqrt();
    Ok(HistogramComparison {
        edges: (0..=bins).map(|k| k as f64 * width).collect(),
        original: p,
        synthesised: q,
        hellinger,
    })
}

/// Fréchet distance between Gaussian fits of the windows of two motions.
///
/// Every window of `window` frames (start every `hop` frames) is flattened frame by frame into
/// one vector of `window * dims` values; a Gaussian (mean, covariance with ddof 1) is fitted to
/// the vectors of each motion, and
/// `FD = |mu_1 - mu_2|^2 + tr(S_1 + S_2 - 2 (S_1^{1/2} S_2 S_1^{1/2})^{1/2})`.
/// The two motions may differ in length.
///
/// # Errors
/// Different column counts, non-finite values, `window == 0`, `hop == 0`,
/// `window * columns >` [`MAX_FRECHET_DIMS`], fewer than two windows in either motion, or an
/// eigen-decomposition failure.
pub fn frechet_distance(
    original: ArrayView2<'_, f64>,
    synthesised: ArrayView2<'_, f64>,
    window: usize,
    hop: usize,
) -> Result<f64> {
    check_matrix(original, "original")?;
    check_matrix(synthesised, "synthesised")?;
    if original.ncols() != synthesised.ncols() {
        return Err(CcaError::CoefficientShape {
            which: "synthesised motion",
            expected: original.ncols(),
            got: synthesised.ncols(),
        });
    }
    if window == 0 || hop == 0 {
        return Err(CcaError::Parameter {
            name: if window == 0 { "window" } else { "hop" },
            value: "0".into(),
            why: "window and hop must be at least 1 frame",
        });
    }
    if window.saturating_mul(original.ncols()) > MAX_FRECHET_DIMS {
        return Err(CcaError::Parameter {
            name: "window",
            value: format!("{window} (x {} columns)", original.ncols()),
            why: "window x columns must be at most 1024 (the dimension of the fitted Gaussians)",
        });
    }
    let (m1, s1) = window_gaussian(original, window, hop)?;
    let (m2, s2) = window_gaussian(synthesised, window, hop)?;
    let diff = &m1 - &m2;
    let s1h = sym_sqrt(&s1)?;
    let inner = s1h.dot(&s2).dot(&s1h);
    let (ev, _) = symmetrise(&inner).eigh(UPLO::Lower)?;
    let tr_sqrt: f64 = ev.iter().map(|&l| l.max(0.0).sqrt()).sum();
    let fd = diff.dot(&diff) + s1.diag().sum() + s2.diag().sum() - 2.0 * tr_sqrt;
    Ok(fd.max(0.0))
}

fn window_gaussian(
    x: ArrayView2<'_, f64>,
    window: usize,
    hop: usize,
) -> Result<(Array1<f64>, Array2<f64>)> {
    let t_len = x.nrows();
    let dims = x.ncols() * window;
    let n_win = if t_len >= window {
        (t_len - window) / hop + 1
    } else {
        0
    };
    if n_win < 2 {
        return Err(CcaError::TooShort {
            what: "a Gaussian fit of windows (two windows)",
            needed: window + hop,
            got: t_len,
        });
    }
    let mut z = Array2::<f64>::zeros((n_win, dims));
    for (k, mut row) in z.axis_iter_mut(Axis(0)).enumerate() {
        let t = k * hop;
        let block = x.slice(s![t..t + window, ..]);
        for (dst, &src) in row.iter_mut().zip(block.iter()) {
            *dst = src;
        }
    }
    let mean = z.mean_axis(Axis(0)).unwrap_or_else(|| Array1::zeros(dims));
    let zc = &z - &mean;
    let cov = zc.t().dot(&zc) / (n_win as f64 - 1.0);
    Ok((mean, cov))
}

fn symmetrise(a: &Array2<f64>) -> Array2<f64> {
    (a + &a.t()) * 0.5
}

/// Square root of a symmetric positive semi-definite matrix (negative eigenvalues from
/// rounding are clipped to 0).
fn sym_sqrt(a: &Array2<f64>) -> Result<Array2<f64>> {
    let (ev, vecs) = symmetrise(a).eigh(UPLO::Lower)?;
    let root = ev.mapv(|l| l.max(0.0).sqrt());
    let scaled = &vecs * &root;
    Ok(scaled.dot(&vecs.t()))
}

/// Pearson correlation of each column pair of `a` and `b` (same shape), for reporting the
/// plain per-angle correlation next to CCA.
///
/// # Errors
/// Different shapes, non-finite values, fewer than 2 frames.
pub fn columnwise_correlation(
    a: ArrayView2<'_, f64>,
    b: ArrayView2<'_, f64>,
) -> Result<Array1<f64>> {
    check_pair(a, b)?;
    if a.ncols() != b.ncols() {
        return Err(CcaError::CoefficientShape {
            which: "Y",
            expected: a.ncols(),
            got: b.ncols(),
        });
    }
    if a.nrows() < 2 {
        return Err(CcaError::TooShort {
            what: "a correlation",
            needed: 2,
            got: a.nrows(),
        });
    }
    let mut out = Array1::<f64>::zeros(a.ncols());
    for j in 0..a.ncols() {
        let (x, y) = (a.column(j), b.column(j));
        let (mx, my) = (x.mean().unwrap_or(0.0), y.mean().unwrap_or(0.0));
        let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
        for (&xi, &yi) in x.iter().zip(y.iter()) {
            sxy += (xi - mx) * (yi - my);
            sxx += (xi - mx) * (xi - mx);
            syy += (yi - my) * (yi - my);
        }
        out[j] = if sxx > 0.0 && syy > 0.0 {
            sxy / (sxx * syy).sqrt()
        } else {
            0.0
        };
    }
    Ok(out)
}
