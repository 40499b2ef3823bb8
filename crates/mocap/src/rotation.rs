//! Rotations: the Kabsch / Soederkvist-Wedin rigid fit with the reflection fix, quaternions
//! and SLERP, and the Euler conventions of PIPELINE.md (`R = Rz(yaw) Ry(pitch) Rx(roll)`;
//! BVH `Zrotation Xrotation Yrotation`).

use crate::error::{MocapError, Result};
#[cfg(feature = "linalg")]
use ndarray::Array2;
#[cfg(feature = "linalg")]
use ndarray_linalg::SVD;

/// A 3x3 matrix, row-major: `m[row][col]`.
pub type Mat3 = [[f64; 3]; 3];

/// The identity.
pub const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// `a b`.
pub fn mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    c
}

/// `a^T`.
pub fn transpose(a: &Mat3) -> Mat3 {
    let mut t = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            t[i][j] = a[j][i];
        }
    }
    t
}

/// Determinant.
pub fn det(a: &Mat3) -> f64 {
    a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
        - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
        + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
}

/// `a v`.
pub fn apply(a: &Mat3, v: &[f64; 3]) -> [f64; 3] {
    [
        a[0][0] * v[0] + a[0][1] * v[1] + a[0][2] * v[2],
        a[1][0] * v[0] + a[1][1] * v[1] + a[1][2] * v[2],
        a[2][0] * v[0] + a[2][1] * v[1] + a[2][2] * v[2],
    ]
}

fn cross(a: &[f64; 3], b: &[f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot3(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn normalise(a: [f64; 3]) -> [f64; 3] {
    let n = dot3(&a, &a).sqrt();
    [a[0] / n, a[1] / n, a[2] / n]
}

/// Eigen-decomposition of a symmetric 3x3 matrix by cyclic Jacobi rotations: eigenvalues in
/// descending order and the eigenvectors as the columns of a proper rotation.
pub fn sym_eigen3(a: &Mat3) -> ([f64; 3], Mat3) {
    let mut m = *a;
    let mut v = IDENTITY;
    for _sweep in 0..32 {
        let off = m[0][1].abs() + m[0][2].abs() + m[1][2].abs();
        let scale = m[0][0].abs() + m[1][1].abs() + m[2][2].abs();
        if off <= 1e-300 || off <= f64::EPSILON * 1e-3 * scale {
            break;
        }
        for (p, q) in [(0usize, 1usize), (0, 2), (1, 2)] {
            let apq = m[p][q];
            if apq == 0.0 {
                continue;
            }
            let theta = (m[q][q] - m[p][p]) / (2.0 * apq);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // m <- J^T m J with J the rotation in the (p, q) plane.
            for k in 0..3 {
                let mkp = m[k][p];
                let mkq = m[k][q];
                m[k][p] = c * mkp - s * mkq;
                m[k][q] = s * mkp + c * mkq;
            }
            for k in 0..3 {
                let mpk = m[p][k];
                let mqk = m[q][k];
                m[p][k] = c * mpk - s * mqk;
                m[q][k] = s * mpk + c * mqk;
            }
            for k in 0..3 {
                let vkp = v[k][p];
                let vkq = v[k][q];
                v[k][p] = c * vkp - s * vkq;
                v[k][q] = s * vkp + c * vkq;
            }
        }
    }
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&i, &j| m[j][j].total_cmp(&m[i][i]));
    let vals = [m[idx[0]][idx[0]], m[idx[1]][idx[1]], m[idx[2]][idx[2]]];
    let mut vecs = [[0.0; 3]; 3];
    for (c, &i) in idx.iter().enumerate() {
        for r in 0..3 {
            vecs[r][c] = v[r][i];
        }
    }
    if det(&vecs) < 0.0 {
        for r in 0..3 {
            vecs[r][2] = -vecs[r][2];
        }
    }
    (vals, vecs)
}

/// The cross-covariance `C = sum_i q_i p_i^T` of centred point sets.
pub fn cross_covariance(p: &[[f64; 3]], q: &[[f64; 3]]) -> Mat3 {
    let mut c = [[0.0; 3]; 3];
    for (pi, qi) in p.iter().zip(q) {
        for a in 0..3 {
            for b in 0..3 {
                c[a][b] += qi[a] * pi[b];
            }
        }
    }
    c
}

/// The rotation `R` minimising `sum_i |q_i - R p_i|^2` for centred `p` (reference) and `q`
/// (current): Kabsch / Soederkvist-Wedin, `C = U S V^T`, `R = U diag(1, 1, det(U V^T)) V^T`.
///
/// The SVD of the 3x3 `C` comes from the symmetric eigen-decomposition of `C^T C` with `U`
/// and `V` chosen as proper rotations (`u_3 = u_1 x u_2`), which makes the reflection fix
/// implicit: `R = U V^T` is the best proper rotation even for exactly coplanar markers, where
/// the sign of the third singular vector is arbitrary. Falls back to LAPACK's SVD
/// ([`kabsch_lapack`]) when the second singular value is negligible. Returns `R` and whether
/// the unconstrained optimum was a reflection (`det C < 0`).
///
/// # Errors
/// Fewer than 3 points, or a LAPACK failure in the fallback.
pub fn kabsch(p: &[[f64; 3]], q: &[[f64; 3]]) -> Result<(Mat3, bool)> {
    if p.len() < 3 || p.len() != q.len() {
        return Err(MocapError::TooFewMarkers {
            got: p.len().min(q.len()),
        });
    }
    let c = cross_covariance(p, q);
    let ctc = mul(&transpose(&c), &c);
    let (lam, v) = sym_eigen3(&ctc);
    let s1 = lam[0].max(0.0).sqrt();
    let s2 = lam[1].max(0.0).sqrt();
    if s1.is_nan() || s1 <= 0.0 || s2 <= 1e-7 * s1 {
        #[cfg(feature = "linalg")]
        return kabsch_lapack(p, q);
        #[cfg(not(feature = "linalg"))]
        return Err(MocapError::Parameter {
            name: "markers",
            value: format!("singular values {s1:e}, {s2:e}"),
            why: "the markers are (nearly) collinear; this fit needs LAPACK's SVD (the linalg feature)",
        });
    }
    let v1 = [v[0][0], v[1][0], v[2][0]];
    let v2 = [v[0][1], v[1][1], v[2][1]];
    let v3 = cross(&v1, &v2);
    let u1 = normalise(apply(&c, &v1));
    let mut u2 = apply(&c, &v2);
    let d = dot3(&u1, &u2);
    u2 = normalise([u2[0] - d * u1[0], u2[1] - d * u1[1], u2[2] - d * u1[2]]);
    let u3 = cross(&u1, &u2);
    let mut r = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] = u1[i] * v1[j] + u2[i] * v2[j] + u3[i] * v3[j];
        }
    }
    Ok((r, det(&c) < 0.0))
}

#[cfg(feature = "linalg")]
/// The same fit with LAPACK's SVD (ndarray-linalg), as in the reference script:
/// `R = U diag(1, 1, sign det(U V^T)) V^T`. Slower; the reference for [`kabsch`].
///
/// # Errors
/// Fewer than 3 points or a LAPACK failure.
pub fn kabsch_lapack(p: &[[f64; 3]], q: &[[f64; 3]]) -> Result<(Mat3, bool)> {
    if p.len() < 3 || p.len() != q.len() {
        return Err(MocapError::TooFewMarkers {
            got: p.len().min(q.len()),
        });
    }
    let c = cross_covariance(p, q);
    let cm = Array2::from_shape_fn((3, 3), |(i, j)| c[i][j]);
    let (u, _, vt) = cm.svd(true, true).map_err(|e| MocapError::Parameter {
        name: "svd",
        value: e.to_string(),
        why: "LAPACK SVD of the 3x3 cross-covariance failed",
    })?;
    let (u, vt) = match (u, vt) {
        (Some(u), Some(vt)) => (u, vt),
        _ => {
            return Err(MocapError::Parameter {
                name: "svd",
                value: "no singular vectors".into(),
                why: "LAPACK returned no U or V",
            })
        }
    };
    let um: Mat3 = [
        [u[[0, 0]], u[[0, 1]], u[[0, 2]]],
        [u[[1, 0]], u[[1, 1]], u[[1, 2]]],
        [u[[2, 0]], u[[2, 1]], u[[2, 2]]],
    ];
    let vtm: Mat3 = [
        [vt[[0, 0]], vt[[0, 1]], vt[[0, 2]]],
        [vt[[1, 0]], vt[[1, 1]], vt[[1, 2]]],
        [vt[[2, 0]], vt[[2, 1]], vt[[2, 2]]],
    ];
    let d = det(&mul(&um, &vtm));
    let sgn = if d < 0.0 { -1.0 } else { 1.0 };
    let mut ud = um;
    for row in ud.iter_mut() {
        row[2] *= sgn;
    }
    Ok((mul(&ud, &vtm), sgn < 0.0))
}

/// A unit quaternion `w + x i + y j + z k`.
pub type Quat = [f64; 4];

/// The quaternion of a rotation matrix (Shepperd's method), with `w >= 0`.
pub fn quat_from_matrix(r: &Mat3) -> Quat {
    let tr = r[0][0] + r[1][1] + r[2][2];
    let q = if tr > r[0][0] && tr > r[1][1] && tr > r[2][2] {
        let s = (1.0 + tr).sqrt() * 2.0;
        [
            0.25 * s,
            (r[2][1] - r[1][2]) / s,
            (r[0][2] - r[2][0]) / s,
            (r[1][0] - r[0][1]) / s,
        ]
    } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
        let s = (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt() * 2.0;
        [
            (r[2][1] - r[1][2]) / s,
            0.25 * s,
            (r[0][1] + r[1][0]) / s,
            (r[0][2] + r[2][0]) / s,
        ]
    } else if r[1][1] > r[2][2] {
        let s = (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt() * 2.0;
        [
            (r[0][2] - r[2][0]) / s,
            (r[0][1] + r[1][0]) / s,
            0.25 * s,
            (r[1][2] + r[2][1]) / s,
        ]
    } else {
        let s = (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt() * 2.0;
        [
            (r[1][0] - r[0][1]) / s,
            (r[0][2] + r[2][0]) / s,
            (r[1][2] + r[2][1]) / s,
            0.25 * s,
        ]
    };
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let sgn = if q[0] < 0.0 { -1.0 } else { 1.0 };
    [
        sgn * q[0] / n,
        sgn * q[1] / n,
        sgn * q[2] / n,
        sgn * q[3] / n,
    ]
}

/// The rotation matrix of a unit quaternion.
pub fn matrix_from_quat(q: &Quat) -> Mat3 {
    let [w, x, y, z] = *q;
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// Spherical linear interpolation from `a` (`f = 0`) to `b` (`f = 1`) along the shorter arc
/// (as scipy's `Slerp`: `a exp(f log(a^-1 b))`).
pub fn slerp(a: &Quat, b: &Quat, f: f64) -> Quat {
    let mut d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
    let mut b = *b;
    if d < 0.0 {
        b = [-b[0], -b[1], -b[2], -b[3]];
        d = -d;
    }
    let d = d.min(1.0);
    let theta = d.acos();
    let (wa, wb) = if theta < 1e-12 {
        (1.0 - f, f)
    } else {
        let s = theta.sin();
        (((1.0 - f) * theta).sin() / s, (f * theta).sin() / s)
    };
    let q = [
        wa * a[0] + wb * b[0],
        wa * a[1] + wb * b[1],
        wa * a[2] + wb * b[2],
        wa * a[3] + wb * b[3],
    ];
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

/// Angle of the rotation `a^T b` in radians (the geodesic distance).
pub fn angle_between(a: &Mat3, b: &Mat3) -> f64 {
    let m = mul(&transpose(a), b);
    let c = ((m[0][0] + m[1][1] + m[2][2] - 1.0) / 2.0).clamp(-1.0, 1.0);
    // acos loses precision near 0; use the axis part for small angles.
    let s = 0.5
        * ((m[2][1] - m[1][2]).powi(2) + (m[0][2] - m[2][0]).powi(2) + (m[1][0] - m[0][1]).powi(2))
            .sqrt();
    s.atan2(c)
}

fn rx(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

fn ry(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

fn rz(a: f64) -> Mat3 {
    let (s, c) = a.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// `Rz(yaw) Ry(pitch) Rx(roll)` (radians).
pub fn from_pitch_yaw_roll(pitch: f64, yaw: f64, roll: f64) -> Mat3 {
    mul(&mul(&rz(yaw), &ry(pitch)), &rx(roll))
}

/// One rotation per frame of `angles` (frames x at least 3 columns: pitch, yaw, roll in
/// degrees), as [`from_pitch_yaw_roll`] makes them: what a single-joint BVH of head motion
/// holds.
pub fn from_angle_rows_deg(angles: ndarray::ArrayView2<'_, f64>) -> Vec<Mat3> {
    angles
        .rows()
        .into_iter()
        .map(|r| from_pitch_yaw_roll(r[0].to_radians(), r[1].to_radians(), r[2].to_radians()))
        .collect()
}

/// `[pitch, yaw, roll]` (radians) of `R = Rz(yaw) Ry(pitch) Rx(roll)`, pitch in
/// `[-pi/2, pi/2]`. At gimbal lock (`|pitch| = pi/2`, where only `yaw - roll` or `yaw + roll`
/// is defined) roll is set to 0 and yaw carries the rotation, as scipy does.
pub fn pitch_yaw_roll(r: &Mat3) -> [f64; 3] {
    let cp = (r[0][0] * r[0][0] + r[1][0] * r[1][0]).sqrt();
    let pitch = (-r[2][0]).atan2(cp);
    if cp < 1e-12 {
        // R = Rz(yaw -+ roll) ... with roll = 0: yaw from the upper-left block.
        let yaw = (-r[0][1]).atan2(r[1][1]);
        return [pitch, yaw, 0.0];
    }
    let yaw = r[1][0].atan2(r[0][0]);
    let roll = r[2][1].atan2(r[2][2]);
    [pitch, yaw, roll]
}

/// `Rz(z) Rx(x) Ry(y)` (radians): the BVH channel order `Zrotation Xrotation Yrotation`.
pub fn from_zxy(z: f64, x: f64, y: f64) -> Mat3 {
    mul(&mul(&rz(z), &rx(x)), &ry(y))
}

/// `[z, x, y]` (radians) of `R = Rz(z) Rx(x) Ry(y)`, x in `[-pi/2, pi/2]`; at gimbal lock y is 0.
pub fn zxy(r: &Mat3) -> [f64; 3] {
    let cx = (r[0][1] * r[0][1] + r[1][1] * r[1][1]).sqrt();
    let x = r[2][1].atan2(cx);
    if cx < 1e-12 {
        let z = r[1][0].atan2(r[0][0]);
        return [z, x, 0.0];
    }
    let z = (-r[0][1]).atan2(r[1][1]);
    let y = (-r[2][0]).atan2(r[2][2]);
    [z, x, y]
}

/// numpy's `unwrap` along time on each column (radians): jumps larger than pi become the
/// equivalent small step.
pub fn unwrap(series: &mut [[f64; 3]]) {
    use std::f64::consts::PI;
    for k in 0..3 {
        let mut cum = 0.0;
        let mut prev_raw = match series.first() {
            Some(r) => r[k],
            None => return,
        };
        for row in series.iter_mut().skip(1) {
            let raw = row[k];
            let dd = raw - prev_raw;
            let mut ddmod = (dd + PI).rem_euclid(2.0 * PI) - PI;
            if ddmod == -PI && dd > 0.0 {
                ddmod = PI;
            }
            if dd.abs() >= PI {
                cum += ddmod - dd;
            }
            row[k] = raw + cum;
            prev_raw = raw;
        }
    }
}

/// `R_i(a) R_j(b) R_k(c)` (radians) for the axis order `[i, j, k]`, a permutation of
/// `[0, 1, 2]` (X, Y, Z): the rotation of BVH channels listed in that order.
pub fn from_euler(order: [usize; 3], angles: [f64; 3]) -> Mat3 {
    let r = |axis: usize, a: f64| match axis {
        0 => rx(a),
        1 => ry(a),
        _ => rz(a),
    };
    mul(
        &mul(&r(order[0], angles[0]), &r(order[1], angles[1])),
        &r(order[2], angles[2]),
    )
}

/// The angles `[a, b, c]` (radians) of `R = R_i(a) R_j(b) R_k(c)` for the axis order
/// `[i, j, k]` (a permutation of `[0, 1, 2]`), `b` in `[-pi/2, pi/2]`; at gimbal lock `c` is 0.
/// [`zxy`] is the order `[2, 0, 1]`.
pub fn euler_angles(order: [usize; 3], r: &Mat3) -> [f64; 3] {
    let [i, j, k] = order;
    // +1 for the cyclic orders XYZ, YZX, ZXY, -1 for the others.
    let s = if (j + 3 - i) % 3 == 1 { 1.0 } else { -1.0 };
    let sb = (s * r[i][k]).clamp(-1.0, 1.0);
    let cb = (r[i][i] * r[i][i] + r[i][j] * r[i][j]).sqrt();
    let b = sb.atan2(cb);
    if cb < 1e-12 {
        // Only a +- c is defined: c = 0, a from the rotation about the first axis.
        let a = (s * r[k][j]).atan2(r[j][j]);
        return [a, b, 0.0];
    }
    let a = (-s * r[j][k]).atan2(r[k][k]);
    let c = (-s * r[i][j]).atan2(r[i][i]);
    [a, b, c]
}
