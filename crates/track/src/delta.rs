//! Delta (regression) features with SPTK `delta` semantics: `y[t] = sum_j c_j x[clamp(t + j)]`.

use crate::error::{Result, TrackError};
use crate::track::Track;
use ndarray::{Array2, ArrayView2};

/// Largest half width of any filter window (delta, regression, moving average), in frames:
/// 10 s at 100 Hz, far beyond any window in use (1 to 5 frames).
pub const MAX_HALF_WINDOW: usize = 1000;

/// A centred regression window of odd length `2h + 1`; coefficient `j` weighs frame `t + j - h`.
#[derive(Debug, Clone, PartialEq)]
pub struct DeltaWindow {
    coeffs: Vec<f64>,
}

impl DeltaWindow {
    /// A window from explicit coefficients, as SPTK `delta -d c_-h ... c_h`.
    ///
    /// # Errors
    /// An even or zero length, a half width above [`MAX_HALF_WINDOW`], or a non-finite
    /// coefficient.
    pub fn new(coeffs: Vec<f64>) -> Result<Self> {
        if coeffs.len() / 2 > MAX_HALF_WINDOW {
            return Err(TrackError::Window {
                detail: format!(
                    "a delta window of {} coefficients; at most {}",
                    coeffs.len(),
                    2 * MAX_HALF_WINDOW + 1
                ),
            });
        }
        if coeffs.is_empty() || coeffs.len() % 2 == 0 {
            return Err(TrackError::Window {
                detail: format!(
                    "a delta window needs an odd number of coefficients, got {}",
                    coeffs.len()
                ),
            });
        }
        if let Some(c) = coeffs.iter().find(|c| !c.is_finite()) {
            return Err(TrackError::Window {
                detail: format!("delta coefficient {c} is not finite"),
            });
        }
        Ok(Self { coeffs })
    }

    /// SPTK `delta -d -0.5 0 0.5`: `0.5 (x[t+1] - x[t-1])`, the first delta of PIPELINE.md.
    pub fn sptk_d() -> Self {
        Self {
            coeffs: vec![-0.5, 0.0, 0.5],
        }
    }

    /// `[1, -2, 1]`: the second delta of the head-motion columns.
    pub fn acceleration() -> Self {
        Self {
            coeffs: vec![1.0, -2.0, 1.0],
        }
    }

    /// SPTK `delta -r 1 theta` (HTK regression): `c_j = j / (2 sum_{i=1..theta} i^2)`.
    ///
    /// # Errors
    /// `theta == 0` or `theta >` [`MAX_HALF_WINDOW`].
    pub fn regression(theta: usize) -> Result<Self> {
        if theta == 0 || theta > MAX_HALF_WINDOW {
            return Err(TrackError::Window {
                detail: format!(
                    "regression width theta must be in 1..={MAX_HALF_WINDOW}, got {theta}"
                ),
            });
        }
        let denom: f64 = 2.0 * (1..=theta).map(|i| (i * i) as f64).sum::<f64>();
        let h = theta as i64;
        Ok(Self {
            coeffs: (-h..=h).map(|j| j as f64 / denom).collect(),
        })
    }

    /// The coefficients, first for the earliest frame.
    pub fn coeffs(&self) -> &[f64] {
        &self.coeffs
    }

    /// Half width `h`.
    pub fn half(&self) -> usize {
        self.coeffs.len() / 2
    }
}

/// Applies `window` down every column of `x` (frames x dims), clamping indices at the edges.
///
/// # Errors
/// An input with no frames.
pub fn delta(x: ArrayView2<'_, f64>, window: &DeltaWindow) -> Result<Array2<f64>> {
    let (t_len, dims) = x.dim();
    if t_len == 0 {
        return Err(TrackError::Empty {
            what: "input to delta".into(),
        });
    }
    let h = window.half() as i64;
    let last = t_len as i64 - 1;
    let mut y = Array2::<f64>::zeros((t_len, dims));
    for t in 0..t_len as i64 {
        let mut row = y.row_mut(t as usize);
        for (k, &c) in window.coeffs.iter().enumerate() {
            if c == 0.0 {
                continue;
            }
            let src = (t + k as i64 - h).clamp(0, last) as usize;
            row.scaled_add(c, &x.row(src));
        }
    }
    Ok(y)
}

impl Track {
    /// Delta features of every column, named `{prefix}{name}` (e.g. `d_energy`).
    ///
    /// # Errors
    /// As [`delta`].
    pub fn delta(&self, window: &DeltaWindow, prefix: &str) -> Result<Track> {
        let y = delta(self.view(), window)?;
        let names = self
            .names()
            .iter()
            .map(|n| format!("{prefix}{n}"))
            .collect();
        Track::with_start(y, self.rate(), self.start(), names)
    }
}
