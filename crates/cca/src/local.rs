//! Local CCA (paper Eq. 2): windowed Pearson correlations of the global canonical variates,
//! computed from compensated running sums in O(T d), not window by window.

use crate::error::{CcaError, Result};
#[cfg(feature = "linalg")]
use crate::global::{check_pair, standard_slice, GlobalCca};
#[cfg(feature = "linalg")]
use ndarray::{Array1, Array2, ArrayBase, ArrayView1, ArrayView2, Data, Ix2};
use serde::{Deserialize, Serialize};

/// Window variance (of unit-variance variates) at most this, per frame, counts as constant.
#[cfg(feature = "linalg")]
const DEGENERATE_VAR: f64 = 1e-12;

/// Parameters of local CCA, validated by [`LocalCcaConfig::new`] (also when deserialised).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "LocalCcaRepr")]
pub struct LocalCcaConfig {
    window: usize,
    hop: usize,
}

impl Default for LocalCcaConfig {
    /// The paper's window of 300 frames (3 s at 100 Hz), every start (hop 1).
    fn default() -> Self {
        Self {
            window: 300,
            hop: 1,
        }
    }
}

/// The serialised form of a [`LocalCcaConfig`], checked by [`LocalCcaConfig::new`].
#[derive(Deserialize)]
struct LocalCcaRepr {
    window: usize,
    hop: usize,
}

impl TryFrom<LocalCcaRepr> for LocalCcaConfig {
    type Error = CcaError;

    fn try_from(r: LocalCcaRepr) -> Result<Self> {
        LocalCcaConfig::new(r.window, r.hop)
    }
}

impl LocalCcaConfig {
    /// A window of `window` frames moved by `hop` frames.
    ///
    /// # Errors
    /// `window < 3` or `hop == 0`.
    pub fn new(window: usize, hop: usize) -> Result<Self> {
        if window < 3 {
            return Err(CcaError::Parameter {
                name: "window",
                value: window.to_string(),
                why: "a correlation needs a window of at least 3 frames",
            });
        }
        if hop == 0 {
            return Err(CcaError::Parameter {
                name: "hop",
                value: "0".into(),
                why: "the hop must be at least 1 frame",
            });
        }
        Ok(Self { window, hop })
    }

    /// Window length in frames.
    pub fn window(&self) -> usize {
        self.window
    }

    /// Hop in frames.
    pub fn hop(&self) -> usize {
        self.hop
    }
}

/// The local CCA score and its parts.
#[cfg(feature = "linalg")]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LocalCca {
    /// Mean over windows of the per-window mean over canonical pairs (the paper's score).
    pub score: f64,
    /// Per window start `t = 0, hop, 2 hop, ...` (with `t + window <= T`): mean over pairs.
    pub per_window: Array1<f64>,
    /// Per canonical pair: mean over windows.
    pub per_pair: Array1<f64>,
    /// Windows in which some canonical variate was constant; their correlation counts as 0.
    pub degenerate_windows: usize,
}

#[cfg(feature = "linalg")]
impl LocalCca {
    /// Number of windows scored.
    pub fn n_windows(&self) -> usize {
        self.per_window.len()
    }
}

/// Local CCA of `x` and `y` with the coefficients of `cca` (usually the global CCA of the same
/// streams): for each window, the Pearson correlation of `X A_i` and `Y B_i` inside it,
/// averaged over the pairs, then over the windows. Only complete windows are scored.
///
/// A window where a variate is constant (window variance below 1e-12 per frame) has no
/// correlation; it counts as 0 and is reported in [`LocalCca::degenerate_windows`].
///
/// # Errors
/// Different frame counts, fewer frames than one window, non-finite values, or coefficients
/// whose row counts differ from the column counts.
#[cfg(feature = "linalg")]
pub fn local_cca<Sx, Sy>(
    x: &ArrayBase<Sx, Ix2>,
    y: &ArrayBase<Sy, Ix2>,
    cca: &GlobalCca,
    config: &LocalCcaConfig,
) -> Result<LocalCca>
where
    Sx: Data<Elem = f64>,
    Sy: Data<Elem = f64>,
{
    check_pair(x.view(), y.view())?;
    if cca.a.nrows() != x.ncols() {
        return Err(CcaError::CoefficientShape {
            which: "X",
            expected: cca.a.nrows(),
            got: x.ncols(),
        });
    }
    if cca.b.nrows() != y.ncols() {
        return Err(CcaError::CoefficientShape {
            which: "Y",
            expected: cca.b.nrows(),
            got: y.ncols(),
        });
    }
    cca.check()?;
    let t_len = x.nrows();
    let w = config.window;
    if t_len < w {
        return Err(CcaError::TooShort {
            what: "local CCA (one complete window)",
            needed: w,
            got: t_len,
        });
    }
    let d = cca.n_pairs();
    // Variates of the centred data: zero mean overall, so the running sums stay well scaled.
    let u = variates(x.view(), &cca.x_mean, &cca.a)?;
    let v = variates(y.view(), &cca.y_mean, &cca.b)?;
    let starts: Vec<usize> = (0..=t_len - w).step_by(config.hop).collect();
    let n_win = starts.len();
    let mut per_window = Array1::<f64>::zeros(n_win);
    let mut per_pair = Array1::<f64>::zeros(d);
    let mut degenerate = vec![false; n_win];
    for i in 0..d {
        let r = windowed_correlation(u.row(i), v.row(i), w, &starts);
        for (k, ri) in r.into_iter().enumerate() {
            let ri = match ri {
                Some(ri) => ri,
                None => {
                    degenerate[k] = true;
                    0.0
                }
            };
            per_window[k] += ri / d as f64;
            per_pair[i] += ri / n_win as f64;
        }
    }
    let score = per_window.mean().unwrap_or(0.0);
    Ok(LocalCca {
        score,
        per_window,
        per_pair,
        degenerate_windows: degenerate.iter().filter(|&&b| b).count(),
    })
}

/// Canonical variates `(x - mean) A`, transposed: row `i` is variate `i` over all frames.
#[cfg(feature = "linalg")]
fn variates(x: ArrayView2<'_, f64>, mean: &Array1<f64>, a: &Array2<f64>) -> Result<Array2<f64>> {
    let (n, p) = x.dim();
    let d = a.ncols();
    let xs = x.as_standard_layout();
    let flat = standard_slice(&xs)?;
    let mut out = vec![0.0_f64; d * n];
    let mut centred = vec![0.0_f64; p];
    for (t, row) in flat.chunks_exact(p.max(1)).enumerate() {
        for j in 0..p {
            centred[j] = row[j] - mean[j];
        }
        for i in 0..d {
            let mut s = 0.0;
            for j in 0..p {
                s += centred[j] * a[[j, i]];
            }
            out[i * n + t] = s;
        }
    }
    Array2::from_shape_vec((d, n), out)
        .map_err(|e| CcaError::Linalg(ndarray_linalg::error::LinalgError::Shape(e)))
}

/// One Neumaier-compensated running sum.
#[cfg(feature = "linalg")]
#[derive(Clone, Copy, Default)]
struct Compensated {
    sum: f64,
    comp: f64,
}

#[cfg(feature = "linalg")]
impl Compensated {
    #[inline]
    fn add(&mut self, x: f64) {
        let t = self.sum + x;
        if self.sum.abs() >= x.abs() {
            self.comp += (self.sum - t) + x;
        } else {
            self.comp += (x - t) + self.sum;
        }
        self.sum = t;
    }

    #[inline]
    fn value(&self) -> f64 {
        self.sum + self.comp
    }
}

/// Pearson correlation of `u`, `v` inside each window `[t, t + w)`; `None` where one is
/// constant. Uses compensated prefix sums of `u, v, u^2, v^2, uv` (one pass), so every start
/// costs O(1).
#[cfg(feature = "linalg")]
fn windowed_correlation(
    u: ArrayView1<'_, f64>,
    v: ArrayView1<'_, f64>,
    w: usize,
    starts: &[usize],
) -> Vec<Option<f64>> {
    let n = u.len();
    let mut prefix: Vec<[f64; 5]> = Vec::with_capacity(n + 1);
    prefix.push([0.0; 5]);
    let mut acc = [Compensated::default(); 5];
    for (&a, &b) in u.iter().zip(v.iter()) {
        acc[0].add(a);
        acc[1].add(b);
        acc[2].add(a * a);
        acc[3].add(b * b);
        acc[4].add(a * b);
        prefix.push([
            acc[0].value(),
            acc[1].value(),
            acc[2].value(),
            acc[3].value(),
            acc[4].value(),
        ]);
    }
    let wf = w as f64;
    starts
        .iter()
        .map(|&t| {
            let (lo, hi) = (&prefix[t], &prefix[t + w]);
            let mu = (hi[0] - lo[0]) / wf;
            let mv = (hi[1] - lo[1]) / wf;
            let vu = (hi[2] - lo[2]) / wf - mu * mu;
            let vv = (hi[3] - lo[3]) / wf - mv * mv;
            let cuv = (hi[4] - lo[4]) / wf - mu * mv;
            if vu <= DEGENERATE_VAR || vv <= DEGENERATE_VAR {
                None
            } else {
                Some((cuv / (vu * vv).sqrt()).clamp(-1.0, 1.0))
            }
        })
        .collect()
}
