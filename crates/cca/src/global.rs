//! Global CCA (paper Eq. 1) by QR of the centred data and an SVD of `Qx^T Qy`.

use crate::error::{CcaError, Result};
use ndarray::{s, Array1, Array2, ArrayBase, ArrayView1, ArrayView2, Data, Ix2};
use ndarray_linalg::SVD;
use serde::{Deserialize, Serialize};

/// A column whose part orthogonal to the earlier columns is at most this fraction of its own
/// norm (or of the largest column norm) is treated as dependent.
const RANK_RTOL: f64 = 1e-10;

/// The canonical correlations and coefficients of X (n x p) and Y (n x q).
///
/// With `d = min(p, q)`: `correlations` holds `s_1 >= ... >= s_d` in `[0, 1]`; `a` (p x d) and
/// `b` (q x d) map the centred data to canonical variates `U = (X - mean_x) A` and
/// `V = (Y - mean_y) B`, each of unit sample variance (ddof 1), with `corr(U_i, V_i) = s_i`.
/// Each pair `(A_i, B_i)` is fixed up to a joint sign; here the entry of `A_i` with the largest
/// magnitude is made positive.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GlobalCca {
    /// Canonical correlations, largest first.
    pub correlations: Array1<f64>,
    /// X coefficients, p x d.
    pub a: Array2<f64>,
    /// Y coefficients, q x d.
    pub b: Array2<f64>,
    /// Column means of X.
    pub x_mean: Array1<f64>,
    /// Column means of Y.
    pub y_mean: Array1<f64>,
}

impl GlobalCca {
    /// Mean of the canonical correlations (the paper's global CCA score).
    pub fn mean(&self) -> f64 {
        self.correlations.mean().unwrap_or(0.0)
    }

    /// The first (largest) canonical correlation.
    pub fn first(&self) -> f64 {
        self.correlations.first().copied().unwrap_or(0.0)
    }

    /// Number of canonical pairs `d`.
    pub fn n_pairs(&self) -> usize {
        self.correlations.len()
    }

    /// Checks that the parts fit together: `d` correlations in `[0, 1]`, `a` p x d, `b`
    /// q x d, `p` X means and `q` Y means, all finite (the fields are public, so a value built
    /// by hand or deserialised is checked before use).
    ///
    /// # Errors
    /// [`CcaError::Inconsistent`] with the sizes.
    pub fn check(&self) -> Result<()> {
        let d = self.correlations.len();
        let bad = |detail: String| Err(CcaError::Inconsistent { detail });
        if d == 0 || self.a.ncols() != d || self.b.ncols() != d {
            return bad(format!(
                "{d} correlations, A has {} columns and B {}",
                self.a.ncols(),
                self.b.ncols()
            ));
        }
        if self.x_mean.len() != self.a.nrows() || self.y_mean.len() != self.b.nrows() {
            return bad(format!(
                "A has {} rows for {} X means, B {} rows for {} Y means",
                self.a.nrows(),
                self.x_mean.len(),
                self.b.nrows(),
                self.y_mean.len()
            ));
        }
        if !self.a.iter().all(|x| x.is_finite())
            || !self.b.iter().all(|x| x.is_finite())
            || !self.x_mean.iter().all(|x| x.is_finite())
            || !self.y_mean.iter().all(|x| x.is_finite())
            || !self.correlations.iter().all(|r| (0.0..=1.0).contains(r))
        {
            return bad(
                "a coefficient or mean is not finite, or a correlation is outside [0, 1]".into(),
            );
        }
        Ok(())
    }
}

/// Global CCA of `x` (n x p) and `y` (n x q), rows are frames.
///
/// Centre both; `Xc = Qx Rx`, `Yc = Qy Ry` (reduced QR); `Qx^T Qy = U diag(s) V^T`;
/// `A = Rx^-1 U[:, :d] sqrt(n-1)`, `B = Ry^-1 V[:, :d] sqrt(n-1)`.
///
/// The thin QR is modified Gram-Schmidt with one full re-orthogonalisation ("twice is
/// enough"), which is orthogonal to working precision like Householder QR and, for the few
/// columns of head motion, several times faster than LAPACK's `dgeqrf` + `dorgqr` on a
/// 24,000-row matrix. The small SVD is LAPACK's (through ndarray-linalg).
///
/// # Errors
/// Different frame counts, fewer than `max(p, q) + 2` frames, no columns, non-finite values,
/// or a constant / linearly dependent column (named, with its R diagonal).
pub fn global_cca<Sx, Sy>(x: &ArrayBase<Sx, Ix2>, y: &ArrayBase<Sy, Ix2>) -> Result<GlobalCca>
where
    Sx: Data<Elem = f64>,
    Sy: Data<Elem = f64>,
{
    let n = x.nrows();
    let p = x.ncols();
    let q = y.ncols();
    check_pair(x.view(), y.view())?;
    let needed = p.max(q) + 2;
    if n < needed {
        return Err(CcaError::TooShort {
            what: "global CCA",
            needed,
            got: n,
        });
    }
    let d = p.min(q);
    let (x_mean, xc) = centre_columns(x.view())?;
    let (y_mean, yc) = centre_columns(y.view())?;
    let (qx, rx) = thin_qr(xc, "X")?;
    let (qy, ry) = thin_qr(yc, "Y")?;
    // Qx^T Qy, p x q; qx and qy hold the Q columns as contiguous rows.
    let m = Array2::from_shape_fn((p, q), |(i, j)| dot(qx.row(i), qy.row(j)));
    let (u, sv, vt) = m.svd(true, true)?;
    let (u, vt) = match (u, vt) {
        (Some(u), Some(vt)) => (u, vt),
        _ => {
            return Err(CcaError::Linalg(ndarray_linalg::error::LinalgError::Shape(
                ndarray::ShapeError::from_kind(ndarray::ErrorKind::IncompatibleShape),
            )))
        }
    };
    let scale = ((n - 1) as f64).sqrt();
    let ud = u.slice(s![.., ..d]).to_owned() * scale;
    let vd = vt.t().slice(s![.., ..d]).to_owned() * scale;
    let mut a = back_substitute(&rx, &ud);
    let mut b = back_substitute(&ry, &vd);
    // Fix the joint sign: the largest-magnitude entry of each A column is positive.
    for i in 0..d {
        let col = a.column(i);
        let big = col
            .iter()
            .copied()
            .fold(0.0_f64, |m, v| if v.abs() > m.abs() { v } else { m });
        if big < 0.0 {
            a.column_mut(i).mapv_inplace(|v| -v);
            b.column_mut(i).mapv_inplace(|v| -v);
        }
    }
    // Rounding can push a perfect correlation a hair above 1.
    let correlations = sv.slice(s![..d]).mapv(|s| s.clamp(0.0, 1.0));
    Ok(GlobalCca {
        correlations,
        a,
        b,
        x_mean,
        y_mean,
    })
}

pub(crate) fn check_pair(x: ArrayView2<'_, f64>, y: ArrayView2<'_, f64>) -> Result<()> {
    if x.nrows() != y.nrows() {
        return Err(CcaError::LengthMismatch {
            a_name: "X",
            a: x.nrows(),
            b_name: "Y",
            b: y.nrows(),
        });
    }
    check_matrix(x, "X")?;
    check_matrix(y, "Y")
}

pub(crate) fn check_matrix(x: ArrayView2<'_, f64>, which: &'static str) -> Result<()> {
    if x.ncols() == 0 {
        return Err(CcaError::NoColumns { which });
    }
    if x.iter().all(|v| v.is_finite()) {
        return Ok(());
    }
    for ((frame, column), &value) in x.indexed_iter() {
        if !value.is_finite() {
            return Err(CcaError::NonFinite {
                which,
                frame,
                column,
                value,
            });
        }
    }
    Ok(())
}

/// Column means and the centred data, transposed: row `j` of the result is column `j`.
fn centre_columns(x: ArrayView2<'_, f64>) -> Result<(Array1<f64>, Array2<f64>)> {
    let (n, p) = x.dim();
    let xs = x.as_standard_layout();
    let flat = standard_slice(&xs)?;
    let mut mean = vec![0.0_f64; p];
    for row in flat.chunks_exact(p.max(1)) {
        for (m, &v) in mean.iter_mut().zip(row) {
            *m += v;
        }
    }
    mean.iter_mut().for_each(|m| *m /= n.max(1) as f64);
    let mut ct = vec![0.0_f64; p * n];
    for (t, row) in flat.chunks_exact(p.max(1)).enumerate() {
        for j in 0..p {
            ct[j * n + t] = row[j] - mean[j];
        }
    }
    let ct = Array2::from_shape_vec((p, n), ct)
        .map_err(|e| CcaError::Linalg(ndarray_linalg::error::LinalgError::Shape(e)))?;
    Ok((Array1::from(mean), ct))
}

/// The elements of a standard-layout (C order, contiguous) matrix as one slice. Never fails
/// on the result of `as_standard_layout`; a typed error instead of an empty slice if it did.
pub(crate) fn standard_slice<'a>(x: &'a ndarray::CowArray<'_, f64, Ix2>) -> Result<&'a [f64]> {
    x.as_slice().ok_or(CcaError::Layout)
}

/// Dot product of two equally long slices, in a vectorisable form (eight accumulators).
pub(crate) fn dot_slices(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0_f64; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

pub(crate) fn dot(a: ArrayView1<'_, f64>, b: ArrayView1<'_, f64>) -> f64 {
    match (a.as_slice(), b.as_slice()) {
        (Some(a), Some(b)) => dot_slices(a, b),
        _ => a.dot(&b),
    }
}

/// Thin QR of the matrix whose columns are the rows of `ct` (k x n, k <= n), by Gram-Schmidt run twice (MGS2).
/// Returns `Q` in the same transposed form (row `j` is column `j` of Q) and the k x k `R`.
fn thin_qr(ct: Array2<f64>, which: &'static str) -> Result<(Array2<f64>, Array2<f64>)> {
    let (k, n) = ct.dim();
    let mut q = ct.into_raw_vec_and_offset().0;
    let norms: Vec<f64> = q
        .chunks_exact(n.max(1))
        .map(|c| dot_slices(c, c).sqrt())
        .collect();
    if let Some(column) = norms.iter().position(|n| !n.is_finite()) {
        return Err(CcaError::Overflow { which, column });
    }
    let scale = norms.iter().copied().fold(0.0, f64::max);
    let mut r = Array2::<f64>::zeros((k, k));
    for j in 0..k {
        let (done, rest) = q.split_at_mut(j * n);
        let cj = &mut rest[..n];
        for _pass in 0..2 {
            for i in 0..j {
                let qi = &done[i * n..(i + 1) * n];
                let c = dot_slices(qi, cj);
                r[[i, j]] += c;
                for (v, &w) in cj.iter_mut().zip(qi) {
                    *v -= c * w;
                }
            }
        }
        let rjj = dot_slices(cj, cj).sqrt();
        if scale == 0.0 || rjj <= RANK_RTOL * norms[j] {
            return Err(CcaError::RankDeficient {
                which,
                column: j,
                r: rjj,
                r_max: scale,
            });
        }
        if rjj <= RANK_RTOL * scale {
            return Err(CcaError::Scale {
                which,
                column: j,
                r: rjj,
                r_max: scale,
            });
        }
        r[[j, j]] = rjj;
        cj.iter_mut().for_each(|v| *v /= rjj);
    }
    let q = Array2::from_shape_vec((k, n), q)
        .map_err(|e| CcaError::Linalg(ndarray_linalg::error::LinalgError::Shape(e)))?;
    Ok((q, r))
}

/// Solves `R X = B` for upper-triangular square `R` by back substitution.
fn back_substitute(r: &Array2<f64>, b: &Array2<f64>) -> Array2<f64> {
    let k = r.nrows();
    let mut x = b.clone();
    for c in 0..b.ncols() {
        for i in (0..k).rev() {
            let mut acc = x[[i, c]];
            for j in i + 1..k {
                acc -= r[[i, j]] * x[[j, c]];
            }
            x[[i, c]] = acc / r[[i, i]];
        }
    }
    x
}
