//! A single-threaded, register-blocked GEMM for the small per-time-step products of the LSTM
//! (`B x H @ H x 4H` forwards, `B x 4H @ 4H x H` backwards, with `B` = 16 sequences).
//!
//! Why not BLAS: the two LSTM directions are independent, so the layer runs them on two
//! threads at once, and each time step is far too small to split again. A second concurrent
//! caller would make OpenBLAS's thread pool serialise or oversubscribe; this kernel runs
//! entirely on the calling thread. Its weights (`H x 4H`, 1 MiB for 256 cells in f32) stay in
//! the core's L2 cache across the time steps.
//!
//! The kernel computes 4 x 16 blocks of `C` in fixed-size accumulators, streaming a
//! 16-column panel of `B` once per 4 rows; LLVM vectorises the fixed-size loops, and the
//! AVX2 version is chosen at run time (multiversion).

use crate::float::Float;

/// Rows of `C` per register block.
const MR: usize = 4;
/// Columns of `C` per register block.
const NR: usize = 16;

/// `C = A B`, or `C += A B` if `accumulate`, for row-major contiguous `A` (m x k), `B`
/// (k x n) and `C` (m x n); overwriting ignores what `C` held (NaN included). The callers
/// pass owned contiguous buffers of exactly these sizes.
///
/// Multiplies and adds separately: LLVM vectorises this form of the 4 x 16 block (measured:
/// the `mul_add` form was left scalar), and on AMD Zen cores separate multiply and add pipes
/// give the same peak as fused multiply-adds.
#[inline(always)]
fn gemm_generic<F: Float>(
    m: usize,
    k: usize,
    n: usize,
    a: &[F],
    b: &[F],
    accumulate: bool,
    c: &mut [F],
) {
    let (a, b, c) = (&a[..m * k], &b[..k * n], &mut c[..m * n]);
    let n_main = n / NR * NR;
    let m_main = m / MR * MR;
    // Full 16-column panels.
    for j in (0..n_main).step_by(NR) {
        let mut i = 0;
        while i < m_main {
            let mut acc = [[F::zero(); NR]; MR];
            for p in 0..k {
                let brow: &[F; NR] = match b[p * n + j..p * n + j + NR].try_into() {
                    Ok(r) => r,
                    Err(_) => return,
                };
                for (r, accr) in acc.iter_mut().enumerate() {
                    let av = a[(i + r) * k + p];
                    for (x, &bv) in accr.iter_mut().zip(brow) {
                        *x = av * bv + *x;
                    }
                }
            }
            for (r, accr) in acc.iter().enumerate() {
                let crow = &mut c[(i + r) * n + j..(i + r) * n + j + NR];
                store(crow, accr, accumulate);
            }
            i += MR;
        }
        // Remaining rows, one at a time.
        while i < m {
            let mut acc = [F::zero(); NR];
            for p in 0..k {
                let av = a[i * k + p];
                for (x, &bv) in acc.iter_mut().zip(&b[p * n + j..p * n + j + NR]) {
                    *x = av * bv + *x;
                }
            }
            store(&mut c[i * n + j..i * n + j + NR], &acc, accumulate);
            i += 1;
        }
    }
    // Remaining columns.
    if n_main < n {
        let w = n - n_main;
        for i in 0..m {
            let mut acc = [F::zero(); NR];
            for p in 0..k {
                let av = a[i * k + p];
                for (x, &bv) in acc[..w].iter_mut().zip(&b[p * n + n_main..p * n + n]) {
                    *x = av * bv + *x;
                }
            }
            store(&mut c[i * n + n_main..i * n + n], &acc[..w], accumulate);
        }
    }
}

#[inline(always)]
fn store<F: Float>(c: &mut [F], acc: &[F], accumulate: bool) {
    if accumulate {
        for (x, &v) in c.iter_mut().zip(acc) {
            *x += v;
        }
    } else {
        c.copy_from_slice(&acc[..c.len()]);
    }
}

/// The f32 kernel, compiled for AVX2 CPUs too and chosen at run time.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
pub(crate) fn gemm_f32(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    b: &[f32],
    accumulate: bool,
    c: &mut [f32],
) {
    gemm_generic(m, k, n, a, b, accumulate, c);
}

/// The f64 kernel (exact-check path), compiled for AVX2 CPUs too and chosen at run time.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
pub(crate) fn gemm_f64(
    m: usize,
    k: usize,
    n: usize,
    a: &[f64],
    b: &[f64],
    accumulate: bool,
    c: &mut [f64],
) {
    gemm_generic(m, k, n, a, b, accumulate, c);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(
        m: usize,
        k: usize,
        n: usize,
        a: &[f64],
        b: &[f64],
        c0: &[f64],
        acc: bool,
    ) -> Vec<f64> {
        (0..m * n)
            .map(|ij| {
                let (i, j) = (ij / n, ij % n);
                let s: f64 = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
                if acc {
                    c0[ij] + s
                } else {
                    s
                }
            })
            .collect()
    }

    #[test]
    fn matches_the_naive_product_on_every_remainder_shape() {
        for &(m, k, n) in &[
            (16, 256, 1024),
            (1, 7, 3),
            (5, 9, 17),
            (4, 1, 16),
            (9, 33, 50),
            (3, 2, 15),
        ] {
            let a: Vec<f64> = (0..m * k)
                .map(|i| ((i * 37 % 101) as f64 - 50.0) / 17.0)
                .collect();
            let b: Vec<f64> = (0..k * n)
                .map(|i| ((i * 53 % 89) as f64 - 44.0) / 13.0)
                .collect();
            let c0: Vec<f64> = (0..m * n).map(|i| (i % 7) as f64).collect();
            for acc in [false, true] {
                let want = naive(m, k, n, &a, &b, &c0, acc);
                let mut c = c0.clone();
                f64::small_gemm(m, k, n, &a, &b, acc, &mut c);
                for (x, y) in c.iter().zip(&want) {
                    assert!(
                        (x - y).abs() <= 1e-12 * (1.0 + y.abs()),
                        "{m}x{k}x{n}: {x} vs {y}"
                    );
                }
                let af: Vec<f32> = a.iter().map(|&v| v as f32).collect();
                let bf: Vec<f32> = b.iter().map(|&v| v as f32).collect();
                let mut cf: Vec<f32> = c0.iter().map(|&v| v as f32).collect();
                f32::small_gemm(m, k, n, &af, &bf, acc, &mut cf);
                let scale: f64 = (k as f64).sqrt() * 20.0;
                for (x, y) in cf.iter().zip(&want) {
                    assert!(
                        ((*x as f64) - y).abs() <= 1e-5 * scale * (1.0 + y.abs()),
                        "f32 {m}x{k}x{n}"
                    );
                }
            }
        }
    }

    #[test]
    fn overwrite_ignores_nan_in_the_output() {
        let (a, b) = ([1.0f32, 2.0], [3.0f32, 4.0]);
        let mut c = [f32::NAN];
        f32::small_gemm(1, 2, 1, &a, &b, false, &mut c);
        assert_eq!(c[0], 11.0);
    }
}
