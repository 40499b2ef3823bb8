//! AVX2+FMA kernels for the mcep matrix-vector products, used when the CPU has them.
//!
//! Why intrinsics: `wide` picks its implementation from the crate's compile-time target
//! features, so inside a run-time-dispatched function it still runs on 128-bit halves, which
//! doubles the instruction count of these load-and-multiply-add loops; LLVM does not
//! vectorise the `mul_add` form of them by itself. These functions are the only `unsafe` in
//! the crate: each is a `#[target_feature]` function, called only after
//! [`have_avx2_fma`] has confirmed the features at run time. Inside them every intrinsic is
//! value-based (loads are `_mm256_set_pd` of slice elements, which LLVM merges into one
//! load), so the bodies need no `unsafe`.
//!
//! Per vector the arithmetic is the same whatever the number of vectors `N` in a pass: four
//! lanes of fused multiply-adds, the lanes summed pairwise, then the tail.
#![allow(unsafe_code)]

use std::arch::x86_64::{
    __m256d, _mm256_broadcast_sd, _mm256_castpd256_pd128, _mm256_extractf128_pd, _mm256_fmadd_pd,
    _mm256_set_pd, _mm256_setzero_pd, _mm_cvtsd_f64, _mm_unpackhi_pd,
};

/// Whether this CPU runs the kernels of this module (detected once, cached by `std`).
pub(crate) fn have_avx2_fma() -> bool {
    std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
}

/// Runs [`rows`] on `idx` in groups of up to four vectors (`by_count!`) and returns true, or returns false
/// (doing nothing) if the CPU lacks AVX2 or FMA.
pub(crate) fn rows_many(
    m: &[f64],
    n: usize,
    xs: &[f64],
    idx: &[usize],
    out: &mut [f64],
    ostride: usize,
    ooff: usize,
) -> bool {
    if !have_avx2_fma() {
        return false;
    }
    // SAFETY: the CPU supports AVX2 and FMA (checked above).
    by_count!(idx, |g| unsafe { rows(m, n, xs, g, out, ostride, ooff) });
    true
}

/// Runs [`cols`] on `idx` in groups of up to four vectors (`by_count!`) and returns true, or returns false
/// (doing nothing) if the CPU lacks AVX2 or FMA.
pub(crate) fn cols_many(
    m: &[f64],
    h: usize,
    xs: &[f64],
    xs_len: usize,
    idx: &[usize],
    out: &mut [f64],
) -> bool {
    if !have_avx2_fma() {
        return false;
    }
    // SAFETY: the CPU supports AVX2 and FMA (checked above).
    by_count!(idx, |g| unsafe { cols(m, h, xs, xs_len, g, out) });
    true
}

/// Four values of `v` from `k`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn load4(v: &[f64], k: usize) -> __m256d {
    let c = &v[k..k + 4];
    _mm256_set_pd(c[3], c[2], c[1], c[0])
}

/// The four lanes of `v`, low first.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn lanes(v: __m256d) -> [f64; 4] {
    let lo = _mm256_castpd256_pd128(v);
    let hi = _mm256_extractf128_pd::<1>(v);
    [
        _mm_cvtsd_f64(lo),
        _mm_cvtsd_f64(_mm_unpackhi_pd(lo, lo)),
        _mm_cvtsd_f64(hi),
        _mm_cvtsd_f64(_mm_unpackhi_pd(hi, hi)),
    ]
}

/// As `rows_kernel` in `mcep.rs`: `out[i * ostride + ooff + r] = (M x_i)[r]`, `M` row-major
/// with rows of `n`, `x_i = xs[i * n..][..n]`, for the `N` vectors `idx`. Rows go three at a
/// time, so each step loads 3 + N vectors for 3 N multiply-adds (loads, not arithmetic, bound
/// these loops on Zen cores).
///
/// # Safety
/// The CPU must support AVX2 and FMA ([`have_avx2_fma`]).
#[target_feature(enable = "avx2,fma")]
unsafe fn rows<const N: usize>(
    m: &[f64],
    n: usize,
    xs: &[f64],
    idx: [usize; N],
    out: &mut [f64],
    ostride: usize,
    ooff: usize,
) {
    if n == 0 {
        return;
    }
    let x: [&[f64]; N] = std::array::from_fn(|s| &xs[idx[s] * n..idx[s] * n + n]);
    let n_rows = m.len() / n;
    let full = n_rows / 3 * 3;
    for r in (0..full).step_by(3) {
        rows_block::<3, N>(&m[r * n..(r + 3) * n], n, &x, &idx, out, ostride, ooff + r);
    }
    for r in full..n_rows {
        rows_block::<1, N>(&m[r * n..(r + 1) * n], n, &x, &idx, out, ostride, ooff + r);
    }
}

/// `R` consecutive rows of [`rows`].
#[inline]
#[target_feature(enable = "avx2,fma")]
fn rows_block<const R: usize, const N: usize>(
    m: &[f64],
    n: usize,
    x: &[&[f64]; N],
    idx: &[usize; N],
    out: &mut [f64],
    ostride: usize,
    ooff: usize,
) {
    let main = n / 4 * 4;
    let row: [&[f64]; R] = std::array::from_fn(|r| &m[r * n..(r + 1) * n]);
    let mut acc = [[_mm256_setzero_pd(); N]; R];
    for k in (0..main).step_by(4) {
        let xv: [__m256d; N] = std::array::from_fn(|s| load4(x[s], k));
        for (accr, rv) in acc.iter_mut().zip(row) {
            let t = load4(rv, k);
            for (a, &v) in accr.iter_mut().zip(&xv) {
                *a = _mm256_fmadd_pd(t, v, *a);
            }
        }
    }
    for (r, (accr, rv)) in acc.iter().zip(row).enumerate() {
        for ((a, xv), &i) in accr.iter().zip(x).zip(idx) {
            let l = lanes(*a);
            let tail: f64 = rv[main..].iter().zip(&xv[main..]).map(|(p, q)| p * q).sum();
            out[i * ostride + ooff + r] = ((l[0] + l[1]) + (l[2] + l[3])) + tail;
        }
    }
}

/// As `cols_kernel` in `mcep.rs`: `out[i * h..][..h] = M x_i`, `M` of `h` rows stored column
/// by column, `x_i = xs[i * xs_len..][..xs_len]`, for the `N` vectors `idx`. Twelve outputs
/// of each vector at a time, so each column step loads 3 + N vectors for 3 N multiply-adds.
///
/// # Safety
/// The CPU must support AVX2 and FMA ([`have_avx2_fma`]).
#[target_feature(enable = "avx2,fma")]
unsafe fn cols<const N: usize>(
    m: &[f64],
    h: usize,
    xs: &[f64],
    xs_len: usize,
    idx: [usize; N],
    out: &mut [f64],
) {
    if h == 0 {
        return;
    }
    let x: [&[f64]; N] = std::array::from_fn(|s| &xs[idx[s] * xs_len..idx[s] * xs_len + xs_len]);
    let main = h / 4 * 4;
    let wide = main / 12 * 12;
    for i in (0..wide).step_by(12) {
        cols_block::<3, N>(m, h, &x, &idx, out, i);
    }
    for i in (wide..main).step_by(4) {
        cols_block::<1, N>(m, h, &x, &idx, out, i);
    }
    for i in main..h {
        for (xv, &v) in x.iter().zip(&idx) {
            out[v * h + i] = m
                .chunks_exact(h)
                .zip(*xv)
                .map(|(col, &xk)| col[i] * xk)
                .sum();
        }
    }
}

/// Outputs `i..i + 4 R` of [`cols`].
#[inline]
#[target_feature(enable = "avx2,fma")]
fn cols_block<const R: usize, const N: usize>(
    m: &[f64],
    h: usize,
    x: &[&[f64]; N],
    idx: &[usize; N],
    out: &mut [f64],
    i: usize,
) {
    let mut acc = [[_mm256_setzero_pd(); N]; R];
    for (kk, col) in m.chunks_exact(h).enumerate() {
        let xv: [__m256d; N] = std::array::from_fn(|s| _mm256_broadcast_sd(&x[s][kk]));
        for (q, accq) in acc.iter_mut().enumerate() {
            let t = load4(col, i + 4 * q);
            for (a, &v) in accq.iter_mut().zip(&xv) {
                *a = _mm256_fmadd_pd(t, v, *a);
            }
        }
    }
    for (q, accq) in acc.iter().enumerate() {
        for (a, &v) in accq.iter().zip(idx) {
            let o = v * h + i + 4 * q;
            out[o..o + 4].copy_from_slice(&lanes(*a));
        }
    }
}
