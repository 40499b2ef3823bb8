//! How the networks share the two kinds of threads: BLAS's own and rayon's.
//!
//! By default BLAS runs each GEMM on all its threads and hms-nets calls it from one thread.
//! OpenBLAS splits the 256-row GEMMs of minibatch training poorly over 2 threads (62-76
//! GFLOP/s on an AMD Zen 1 pair that reaches 89 running two single-threaded GEMMs at once),
//! so a program may instead make BLAS single-threaded (`hms_blas::set_num_threads(1)`) and
//! say so with [`set_single_threaded_blas`]: hms-nets then cuts every large GEMM into column
//! blocks on rayon's pool, and runs the two BLSTM directions on two threads. The results are
//! the same up to floating-point rounding (each output element is still one BLAS dot
//! product).

use crate::float::Float;
use ndarray::linalg::general_mat_mul;
use ndarray::{ArrayView2, ArrayViewMut2, Axis};
use std::sync::atomic::{AtomicBool, Ordering};

static SINGLE_THREADED_BLAS: AtomicBool = AtomicBool::new(false);

/// Tells hms-nets whether BLAS runs single-threaded (off by default). Turn it on only after
/// making BLAS single-threaded (e.g. `hms_blas::set_num_threads(1)`), or rayon and BLAS
/// threads oversubscribe the cores.
pub fn set_single_threaded_blas(on: bool) {
    SINGLE_THREADED_BLAS.store(on, Ordering::Relaxed);
}

/// Whether [`set_single_threaded_blas`] is on.
pub fn single_threaded_blas() -> bool {
    SINGLE_THREADED_BLAS.load(Ordering::Relaxed)
}

/// Below this many multiply-adds a GEMM is not worth splitting.
const MIN_SPLIT_WORK: usize = 1 << 20;
/// Column blocks are multiples of this (whole SIMD panels for the BLAS kernel).
const COL_ALIGN: usize = 16;

/// `C = alpha A B + beta C`, through BLAS; with [`single_threaded_blas`] on and rayon holding
/// more than one thread, large products are cut into column blocks of `B` and `C`, one per
/// rayon thread.
pub(crate) fn mat_mul<F: Float>(
    alpha: F,
    a: &ArrayView2<'_, F>,
    b: &ArrayView2<'_, F>,
    beta: F,
    c: &mut ArrayViewMut2<'_, F>,
) {
    mat_mul_split(single_threaded_blas(), alpha, a, b, beta, c);
}

/// [`mat_mul`] with the choice made by the caller (tests use both without touching the
/// process-wide flag).
fn mat_mul_split<F: Float>(
    allowed: bool,
    alpha: F,
    a: &ArrayView2<'_, F>,
    b: &ArrayView2<'_, F>,
    beta: F,
    c: &mut ArrayViewMut2<'_, F>,
) {
    let threads = rayon::current_num_threads();
    let (m, k, n) = (a.nrows(), a.ncols(), b.ncols());
    if !allowed || threads < 2 || m * k * n < MIN_SPLIT_WORK {
        general_mat_mul(alpha, a, b, beta, c);
        return;
    }
    let parts = threads.min(n / COL_ALIGN).max(1);
    let width = n.div_ceil(parts).div_ceil(COL_ALIGN) * COL_ALIGN;
    split(alpha, a, b.view(), beta, c.view_mut(), width);
}

/// Halves `B` and `C` by columns (at a multiple of `width`) until each piece is at most
/// `width` wide, running the halves with `rayon::join`.
fn split<F: Float>(
    alpha: F,
    a: &ArrayView2<'_, F>,
    b: ArrayView2<'_, F>,
    beta: F,
    mut c: ArrayViewMut2<'_, F>,
    width: usize,
) {
    let n = c.ncols();
    if n <= width {
        general_mat_mul(alpha, a, &b, beta, &mut c);
        return;
    }
    let mid = n.div_ceil(width) / 2 * width;
    let (b1, b2) = b.split_at(Axis(1), mid);
    let (c1, c2) = c.split_at(Axis(1), mid);
    rayon::join(
        || split(alpha, a, b1, beta, c1, width),
        || split(alpha, a, b2, beta, c2, width),
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use hms_blas as _;
    use ndarray::Array2;

    #[test]
    fn split_products_equal_whole_ones() {
        // Shapes of the nets (and awkward ones), with transposed operands as the layers use
        // them; split and unsplit must agree to rounding.
        for (m, k, n) in [
            (256, 572, 768),
            (768, 256, 572),
            (256, 768, 9),
            (33, 300, 1001),
        ] {
            let a =
                Array2::<f64>::from_shape_fn((m, k), |(i, j)| ((i * 7 + j * 3) % 11) as f64 - 5.0);
            let bt = Array2::<f64>::from_shape_fn((n, k), |(i, j)| ((i * 5 + j) % 13) as f64 * 0.1);
            let c0 = Array2::<f64>::from_shape_fn((m, n), |(i, j)| (i + j) as f64);
            let mut whole = c0.clone();
            general_mat_mul(0.5, &a, &bt.t(), 2.0, &mut whole);
            let mut parts = c0.clone();
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(3)
                .build()
                .unwrap();
            pool.install(|| {
                mat_mul_split(true, 0.5, &a.view(), &bt.t(), 2.0, &mut parts.view_mut())
            });
            let err = (&whole - &parts).iter().fold(0.0f64, |e, v| e.max(v.abs()));
            assert!(
                err <= 1e-9 * whole.iter().fold(1.0f64, |e, v| e.max(v.abs())),
                "{m}x{k}x{n}: {err}"
            );
        }
    }
}
