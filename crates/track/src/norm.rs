//! Z-score normalisation fitted on training tracks: apply, invert, serialise.

use crate::error::{Result, TrackError};
use crate::track::{check_finite, names_differ, validate_names, Track};
use ndarray::{Array1, Array2, ArrayView2, ArrayViewMut2, Axis};
use serde::{Deserialize, Serialize};

/// Columns whose standard deviation is at most this are treated as constant (std set to 1).
pub const MIN_STD: f64 = 1e-12;

/// Per-column mean and standard deviation (population, ddof = 0) of training data.
///
/// A column that is constant in training keeps its mean and gets std 1, so it maps to 0
/// instead of dividing by zero; [`Normaliser::constant_columns`] lists those columns.
///
/// Invariants (kept by [`Normaliser::fit`] and checked when deserialised): one mean, std and
/// constant flag per name, unique non-empty names, finite means, finite positive stds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "NormaliserRepr")]
pub struct Normaliser {
    names: Vec<String>,
    mean: Vec<f64>,
    std: Vec<f64>,
    constant: Vec<bool>,
}

/// The serialised form of a [`Normaliser`], checked on the way in.
#[derive(Deserialize)]
struct NormaliserRepr {
    names: Vec<String>,
    mean: Vec<f64>,
    std: Vec<f64>,
    constant: Vec<bool>,
}

impl TryFrom<NormaliserRepr> for Normaliser {
    type Error = TrackError;

    fn try_from(r: NormaliserRepr) -> Result<Self> {
        let d = r.names.len();
        if r.mean.len() != d || r.std.len() != d || r.constant.len() != d {
            return Err(TrackError::Normaliser {
                detail: format!(
                    "{d} names but {} means, {} stds and {} constant flags",
                    r.mean.len(),
                    r.std.len(),
                    r.constant.len()
                ),
            });
        }
        validate_names(&r.names, d)?;
        for (j, (&m, &s)) in r.mean.iter().zip(&r.std).enumerate() {
            if !(m.is_finite() && s.is_finite() && s > 0.0) {
                return Err(TrackError::Normaliser {
                    detail: format!(
                        "column {j} ({:?}) has mean {m} and std {s}; both must be finite and the std > 0",
                        r.names[j]
                    ),
                });
            }
        }
        Ok(Self {
            names: r.names,
            mean: r.mean,
            std: r.std,
            constant: r.constant,
        })
    }
}

impl Normaliser {
    /// Pooled statistics over all frames of all `tracks`, which must share column names.
    ///
    /// # Errors
    /// No tracks, or tracks whose columns differ.
    pub fn fit(tracks: &[&Track]) -> Result<Self> {
        let first = tracks.first().ok_or_else(|| TrackError::Empty {
            what: "list of training tracks".into(),
        })?;
        for (i, t) in tracks.iter().enumerate() {
            if t.names() != first.names() {
                return Err(TrackError::Normaliser {
                    detail: format!(
                        "training track {i} and track 0 have different columns: {}",
                        names_differ(t.names(), first.names())
                    ),
                });
            }
        }
        let views: Vec<ArrayView2<'_, f64>> = tracks.iter().map(|t| t.view()).collect();
        Self::fit_matrices(&views, first.names().to_vec())
    }

    /// As [`Normaliser::fit`], on bare matrices with the given column names.
    ///
    /// # Errors
    /// No rows, matrices whose widths differ from `names`, empty or repeated names, or a
    /// non-finite value.
    pub fn fit_matrices(xs: &[ArrayView2<'_, f64>], names: Vec<String>) -> Result<Self> {
        let d = names.len();
        validate_names(&names, d)?;
        let mut count = 0usize;
        let mut mean = Array1::<f64>::zeros(d);
        for (i, x) in xs.iter().enumerate() {
            if x.ncols() != d {
                return Err(TrackError::Normaliser {
                    detail: format!("matrix {i} has {} columns, expected {d}", x.ncols()),
                });
            }
            check_finite(*x, &names).map_err(|e| TrackError::Normaliser {
                detail: format!("training matrix {i}: {e}"),
            })?;
            count += x.nrows();
            mean += &x.sum_axis(Axis(0));
        }
        if count == 0 {
            return Err(TrackError::Empty {
                what: "training data for the normaliser".into(),
            });
        }
        mean /= count as f64;
        // Two-pass variance: exact for constant columns and free of cancellation.
        let mut var = Array1::<f64>::zeros(d);
        for x in xs {
            for row in x.rows() {
                let diff = &row - &mean;
                var += &(&diff * &diff);
            }
        }
        var /= count as f64;
        let mut std = Vec::with_capacity(d);
        let mut constant = Vec::with_capacity(d);
        for &v in var.iter() {
            let s = v.sqrt();
            let c = s.is_nan() || s <= MIN_STD;
            constant.push(c);
            std.push(if c { 1.0 } else { s });
        }
        Ok(Self {
            names,
            mean: mean.to_vec(),
            std,
            constant,
        })
    }

    /// Column names the statistics belong to.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Per-column means.
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }

    /// Per-column standard deviations (1 for constant columns).
    pub fn std(&self) -> &[f64] {
        &self.std
    }

    /// Names of the columns that were constant in training.
    pub fn constant_columns(&self) -> Vec<&str> {
        self.names
            .iter()
            .zip(&self.constant)
            .filter(|(_, &c)| c)
            .map(|(n, _)| n.as_str())
            .collect()
    }

    fn check(&self, width: usize) -> Result<()> {
        if width != self.names.len() {
            return Err(TrackError::Normaliser {
                detail: format!(
                    "data has {width} columns, the normaliser was fitted on {}",
                    self.names.len()
                ),
            });
        }
        Ok(())
    }

    /// `(x - mean) / std` of a bare matrix (frames x columns).
    ///
    /// # Errors
    /// A column count that differs from the fitted one.
    pub fn apply_matrix(&self, x: ArrayView2<'_, f64>) -> Result<Array2<f64>> {
        self.check(x.ncols())?;
        let mean = Array1::from(self.mean.clone());
        let std = Array1::from(self.std.clone());
        Ok((&x - &mean) / &std)
    }

    /// `x * std + mean` of a bare matrix (frames x columns).
    ///
    /// # Errors
    /// A column count that differs from the fitted one.
    pub fn invert_matrix(&self, z: ArrayView2<'_, f64>) -> Result<Array2<f64>> {
        self.check(z.ncols())?;
        let mean = Array1::from(self.mean.clone());
        let std = Array1::from(self.std.clone());
        Ok(&z * &std + &mean)
    }

    /// Normalises a track whose columns have the fitted names.
    ///
    /// # Errors
    /// Different column names.
    pub fn apply(&self, track: &Track) -> Result<Track> {
        self.check_names(track)?;
        track.with_data(self.apply_matrix(track.view())?)
    }

    /// [`Normaliser::apply`] straight to float32 (the networks' input) in one pass, without
    /// the float64 intermediate: the same `(x - mean) / std` in float64, rounded once.
    ///
    /// # Errors
    /// Different column names.
    pub fn apply_f32(&self, track: &Track) -> Result<Array2<f32>> {
        self.check_names(track)?;
        let x = track.view();
        let mut out = Array2::<f32>::zeros(x.dim());
        self.apply_f32_into(x, out.view_mut())?;
        Ok(out)
    }

    /// [`Normaliser::apply_f32`] of a bare matrix (frames x the fitted columns) into `out`, a
    /// block of a larger float32 matrix (callers that build the networks' inputs block by
    /// block never hold them in float64).
    ///
    /// # Errors
    /// A column count that differs from the fitted one, or an `out` of another shape.
    pub fn apply_f32_into(
        &self,
        x: ArrayView2<'_, f64>,
        mut out: ArrayViewMut2<'_, f32>,
    ) -> Result<()> {
        self.check(x.ncols())?;
        if out.dim() != x.dim() {
            return Err(TrackError::Normaliser {
                detail: format!(
                    "output block is {:?}, the input {:?} (frames, columns)",
                    out.dim(),
                    x.dim()
                ),
            });
        }
        for (o, r) in out.rows_mut().into_iter().zip(x.rows()) {
            for ((o, &v), (m, s)) in o
                .into_iter()
                .zip(r.iter())
                .zip(self.mean.iter().zip(&self.std))
            {
                *o = ((v - m) / s) as f32;
            }
        }
        Ok(())
    }

    /// [`Normaliser::apply_f32_into`] of one row (the fitted columns) into `out`, bit for
    /// bit: for callers that build the networks' inputs a frame at a time.
    ///
    /// # Errors
    /// A row or an `out` of another width than the fitted one.
    pub fn apply_row_f32(&self, x: &[f64], out: &mut [f32]) -> Result<()> {
        self.check(x.len())?;
        self.check(out.len())?;
        for ((o, &v), (m, s)) in out.iter_mut().zip(x).zip(self.mean.iter().zip(&self.std)) {
            *o = ((v - m) / s) as f32;
        }
        Ok(())
    }

    /// `z * std + mean` ([`Normaliser::invert_matrix`]) of the first `out.len()` columns of
    /// one float32 row, into `out`.
    ///
    /// # Errors
    /// A row of another width than the fitted one, or a wider `out`.
    pub fn invert_row_f32(&self, z: &[f32], out: &mut [f64]) -> Result<()> {
        self.check(z.len())?;
        if out.len() > z.len() {
            return Err(TrackError::Normaliser {
                detail: format!("{} output columns asked of a row of {}", out.len(), z.len()),
            });
        }
        for ((o, &v), (m, s)) in out.iter_mut().zip(z).zip(self.mean.iter().zip(&self.std)) {
            *o = f64::from(v) * s + m;
        }
        Ok(())
    }

    /// Undoes [`Normaliser::apply`].
    ///
    /// # Errors
    /// Different column names.
    pub fn invert(&self, track: &Track) -> Result<Track> {
        self.check_names(track)?;
        track.with_data(self.invert_matrix(track.view())?)
    }

    fn check_names(&self, track: &Track) -> Result<()> {
        if track.names() != self.names.as_slice() {
            return Err(TrackError::Normaliser {
                detail: format!(
                    "the track's columns differ from those the normaliser was fitted on: {}",
                    names_differ(track.names(), &self.names)
                ),
            });
        }
        Ok(())
    }
}
