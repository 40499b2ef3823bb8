//! Z-score normalisation fitted on training tracks: apply, invert, serialise.

use crate::error::{Result, TrackError};
use crate::track::Track;
use ndarray::{Array1, Array2, ArrayView2, Axis};
use serde::{Deserialize, Serialize};

/// Columns whose standard deviation is at most this are treated as constant (std set to 1).
pub const MIN_STD: f64 = 1e-12;

/// Per-column mean and standard deviation (population, ddof = 0) of training data.
///
/// A column that is constant in training keeps its mean and gets std 1, so it maps to 0
/// instead of dividing by zero; [`Normaliser::constant_columns`] lists those columns.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normaliser {
    names: Vec<String>,
    mean: Vec<f64>,
    std: Vec<f64>,
    constant: Vec<bool>,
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
                        "training track {i} has columns [{}], track 0 has [{}]",
                        t.names().join(", "),
                        first.names().join(", ")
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
    /// No rows, or matrices whose widths differ from `names`.
    pub fn fit_matrices(xs: &[ArrayView2<'_, f64>], names: Vec<String>) -> Result<Self> {
        let d = names.len();
        let mut count = 0usize;
        let mut mean = Array1::<f64>::zeros(d);
        for (i, x) in xs.iter().enumerate() {
            if x.ncols() != d {
                return Err(TrackError::Normaliser {
                    detail: format!("matrix {i} has {} columns, expected {d}", x.ncols()),
                });
            }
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
                    "track has columns [{}], the normaliser was fitted on [{}]",
                    track.names().join(", "),
                    self.names.join(", ")
                ),
            });
        }
        Ok(())
    }
}
