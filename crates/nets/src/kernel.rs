//! A single-threaded GEMM on pre-packed weights for the small per-time-step products of the
//! LSTM: `B x H @ H x 4H` forwards and `B x 4H @ 4H x H` backwards, with `B` = 1 (one window
//! per update, one whole recording at inference) up to a few sequences.
//!
//! Why not BLAS: the two LSTM directions are independent, so the layer runs them on two
//! threads at once, and each time step is far too small to split again. A one-row product is
//! bound by streaming the weights (1 MiB for 256 cells in f32), so they are packed once per
//! pass into contiguous panels of [`PW`] columns that the core's prefetchers stream in order
//! (and that its L2 cache holds across the time steps where it is large enough); BLAS would
//! re-read the strided matrix at every step.
//!
//! The panels are arrays (`[F; PW]` per row of `B`), so every block the kernel touches has
//! its size in its type: there is no bounds-checked conversion that could fail. The kernel
//! keeps a 1 x 64 block of `C` in two fixed-size accumulators that LLVM vectorises, one row
//! of `A` at a time (batches of [`crate::BLAS_STEP_MIN_BATCH`] rows or more go to BLAS); the
//! AVX-512 and AVX2 versions are chosen at run time (multiversion). Measured on a 2-core
//! Xeon: 12-14 us for the 1 x 256 @ 256 x 1024 step (about 75 GB/s from L2), against 17-25
//! us for OpenBLAS's gemv on the unpacked matrix.
//!
//! Where the weights are larger than the L2 cache but part of them fits (1 MiB against 512
//! KiB on AMD Zen 1-3), reading the panels in one fixed order starts every step on the panel
//! read longest ago, which a cache that evicts the least recently used lines no longer
//! holds. The time loops therefore alternate the order ([`Sweep`]), so each step can start
//! on the panels the one before ended on. Each output column is summed inside its own panel,
//! so the values do not depend on the order (a test checks the bits). On a 2-vCPU AMD EPYC
//! Zen 3 with both threads stepping at once (`cargo xtask bench ceiling`, both orders in
//! the same rounds) the kernel alone ran about 10% faster alternating: the figures are in
//! `docs/PERFORMANCE.md`.

use ndarray::ArrayView2;
use num_traits::Float;
use std::ops::AddAssign;

/// Columns per packed panel.
pub(crate) const PW: usize = 64;

/// A `k x n` matrix `B` packed for the LSTM step kernel ([`crate::Float::packed_gemm`]): column
/// panels of 64, each `k` rows of 64 contiguous values (the last panel zero-padded), so one
/// product streams it in order.
#[derive(Debug, Clone, PartialEq)]
pub struct Packed<F> {
    k: usize,
    n: usize,
    panels: Vec<[F; PW]>,
}

impl<F: Float + AddAssign> Packed<F> {
    /// Packs `b` (any memory layout).
    pub fn new(b: ArrayView2<'_, F>) -> Self {
        let (k, n) = b.dim();
        let mut panels = vec![[F::zero(); PW]; n.div_ceil(PW) * k];
        fill(&mut panels, b);
        Self { k, n, panels }
    }

    /// Packs the first `k n` values of `b`, a row-major `k x n` matrix.
    ///
    /// # Panics
    /// If `b` holds fewer than `k n` values.
    pub fn from_row_major(k: usize, n: usize, b: &[F]) -> Self {
        let b = &b[..k * n];
        let mut panels = vec![[F::zero(); PW]; n.div_ceil(PW) * k];
        if n > 0 {
            for (p, row) in b.chunks_exact(n).enumerate() {
                for (j, src) in row.chunks(PW).enumerate() {
                    panels[j * k + p][..src.len()].copy_from_slice(src);
                }
            }
        }
        Self { k, n, panels }
    }

    /// Re-packs `b` into this buffer (same shape) without allocating; a new buffer otherwise.
    pub fn repack(&mut self, b: ArrayView2<'_, F>) {
        if b.dim() != (self.k, self.n) {
            *self = Self::new(b);
            return;
        }
        fill(&mut self.panels, b);
    }

    /// Rows of `B`.
    pub fn k(&self) -> usize {
        self.k
    }

    /// Columns of `B`.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The packed values in the order the kernel streams them (the last panel's padding
    /// included).
    pub fn values(&self) -> &[F] {
        self.panels.as_flattened()
    }
}

/// Writes `b` (`k x n`) into `panels` (`ceil(n / PW) k` rows; the padding of the last panel
/// is left as it is, zero since the buffer was made): column by column when `b`'s columns
/// are contiguous in memory, forwards or backwards (the transposed recurrent weights of the
/// forward step), row by row otherwise, so that it reads a row- or column-major `b` in its
/// memory order.
fn fill<F: Float + AddAssign>(panels: &mut [[F; PW]], b: ArrayView2<'_, F>) {
    let k = b.nrows();
    if k > 1 && b.strides()[0].unsigned_abs() == 1 {
        for (c, col) in b.columns().into_iter().enumerate() {
            let (j, x) = (c / PW, c % PW);
            for (d, &v) in panels[j * k..(j + 1) * k].iter_mut().zip(col.iter()) {
                d[x] = v;
            }
        }
    } else {
        for (p, row) in b.rows().into_iter().enumerate() {
            for (c, &v) in row.iter().enumerate() {
                panels[(c / PW) * k + p][c % PW] = v;
            }
        }
    }
}

/// The order in which one product of the step kernel reads the panels of its packed `B`.
///
/// Every output column is summed within its own panel, so the order changes no value: it
/// only decides which panels may still be in cache when the next product starts. A time
/// loop that alternates the two ([`Sweep::alternate`]) begins each step on the panels the
/// step before ended on, the most recently read, where one fixed order would begin each
/// step on the panel read longest ago, the first a least-recently-used cache evicts once
/// the weights are larger than it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sweep {
    /// Panel 0 first.
    FirstToLast,
    /// The last panel first.
    LastToFirst,
}

impl Sweep {
    /// The sweep of time step `step` in a loop that alternates, starting with
    /// [`Sweep::FirstToLast`].
    pub fn alternate(step: usize) -> Self {
        if step % 2 == 0 {
            Self::FirstToLast
        } else {
            Self::LastToFirst
        }
    }
}

/// `C = A B` or `C += A B` (if `accumulate`) for row-major `A` (`m x k`, `a.len() >= m k`),
/// packed `B` and row-major `C` (`m x n`, `c.len() >= m n`); overwriting ignores what `C`
/// held (NaN included).
///
/// # Panics
/// If `a` or `c` is shorter than stated (an internal caller's error, never data).
#[inline(always)]
fn gemm_generic<F: Float + AddAssign>(
    m: usize,
    a: &[F],
    b: &Packed<F>,
    accumulate: bool,
    c: &mut [F],
    sweep: Sweep,
) {
    let (k, n) = (b.k, b.n);
    let (a, c) = (&a[..m * k], &mut c[..m * n]);
    if k == 0 {
        if !accumulate {
            c.fill(F::zero());
        }
        return;
    }
    let np = b.panels.len() / k;
    for jj in 0..np {
        let j = match sweep {
            Sweep::FirstToLast => jj,
            Sweep::LastToFirst => np - 1 - jj,
        };
        let panel = &b.panels[j * k..(j + 1) * k];
        let c0 = j * PW;
        let w = PW.min(n - c0);
        for i in 0..m {
            // Two accumulator rows (even and odd rows of the panel) give the FMA units twice
            // the independent chains; the panel row is loaded once per FMA either way, so the
            // product runs at the speed the cache streams the panel.
            let mut acc0 = [F::zero(); PW];
            let mut acc1 = [F::zero(); PW];
            let ar = &a[i * k..(i + 1) * k];
            let mut pairs = panel.chunks_exact(2).zip(ar.chunks_exact(2));
            for (rows, av) in &mut pairs {
                for x in 0..PW {
                    acc0[x] = av[0].mul_add(rows[0][x], acc0[x]);
                }
                for x in 0..PW {
                    acc1[x] = av[1].mul_add(rows[1][x], acc1[x]);
                }
            }
            if k % 2 == 1 {
                let (row, av) = (&panel[k - 1], ar[k - 1]);
                for x in 0..PW {
                    acc0[x] = av.mul_add(row[x], acc0[x]);
                }
            }
            for x in 0..PW {
                acc0[x] += acc1[x];
            }
            let o = i * n + c0;
            store(&mut c[o..o + w], &acc0[..w], accumulate);
        }
    }
}

#[inline(always)]
fn store<F: Float + AddAssign>(c: &mut [F], acc: &[F], accumulate: bool) {
    if accumulate {
        for (x, &v) in c.iter_mut().zip(acc) {
            *x += v;
        }
    } else {
        c.copy_from_slice(acc);
    }
}

/// The f32 kernel, compiled for AVX-512 and AVX2 CPUs too and chosen at run time.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+avx512bw+avx512dq+avx2+fma",
    "x86_64+avx2+fma"
))]
pub(crate) fn gemm_packed_f32(
    m: usize,
    a: &[f32],
    b: &Packed<f32>,
    accumulate: bool,
    c: &mut [f32],
    sweep: Sweep,
) {
    gemm_generic(m, a, b, accumulate, c, sweep);
}

/// The f64 kernel (exact-check path), compiled for AVX-512 and AVX2 CPUs too.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+avx512bw+avx512dq+avx2+fma",
    "x86_64+avx2+fma"
))]
pub(crate) fn gemm_packed_f64(
    m: usize,
    a: &[f64],
    b: &Packed<f64>,
    accumulate: bool,
    c: &mut [f64],
    sweep: Sweep,
) {
    gemm_generic(m, a, b, accumulate, c, sweep);
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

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
            (1, 256, 1024),
            (1, 1024, 256),
            (1, 7, 3),
            (5, 9, 17),
            (4, 1, 16),
            (9, 33, 50),
            (3, 2, 15),
            (6, 5, 130),
            (2, 0, 3),
        ] {
            let a: Vec<f64> = (0..m * k)
                .map(|i| ((i * 37 % 101) as f64 - 50.0) / 17.0)
                .collect();
            let b: Vec<f64> = (0..k * n)
                .map(|i| ((i * 53 % 89) as f64 - 44.0) / 13.0)
                .collect();
            let c0: Vec<f64> = (0..m * n).map(|i| (i % 7) as f64).collect();
            let bm = Array2::from_shape_vec((k, n), b.clone()).unwrap();
            // Packed from a transposed (column-major) view too.
            let bt = bm.t().as_standard_layout().into_owned();
            for (pb, what) in [
                (Packed::new(bm.view()), "row-major"),
                (Packed::new(bt.t()), "transposed"),
            ] {
                assert_eq!((pb.k(), pb.n()), (k, n));
                for acc in [false, true] {
                    let want = naive(m, k, n, &a, &b, &c0, acc);
                    let mut c = c0.clone();
                    gemm_packed_f64(m, &a, &pb, acc, &mut c, Sweep::FirstToLast);
                    for (x, y) in c.iter().zip(&want) {
                        assert!(
                            (x - y).abs() <= 1e-12 * (1.0 + y.abs()),
                            "{what} {m}x{k}x{n}: {x} vs {y}"
                        );
                    }
                    let af: Vec<f32> = a.iter().map(|&v| v as f32).collect();
                    let bf = bm.mapv(|v| v as f32);
                    let mut cf: Vec<f32> = c0.iter().map(|&v| v as f32).collect();
                    gemm_packed_f32(
                        m,
                        &af,
                        &Packed::new(bf.view()),
                        acc,
                        &mut cf,
                        Sweep::FirstToLast,
                    );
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
    }

    #[test]
    fn both_sweeps_give_the_same_bits() {
        // Every output column is summed inside its own panel, so the order of the panels
        // cannot change a value; a kernel that carried anything from panel to panel would.
        for &(m, k, n) in &[
            (1, 256, 1024),
            (1, 1024, 256),
            (3, 9, 130),
            (4, 33, 200),
            (2, 0, 3),
            (1, 3, 0),
        ] {
            let a: Vec<f32> = (0..m * k)
                .map(|i| ((i * 29 % 97) as f32 - 48.0) / 11.0)
                .collect();
            let b = Array2::from_shape_fn((k, n), |(p, j)| ((p * 31 + j * 7) % 83) as f32 / 9.0);
            let pb = Packed::new(b.view());
            for acc in [false, true] {
                let c0: Vec<f32> = (0..m * n).map(|i| (i % 5) as f32 - 2.0).collect();
                let (mut c1, mut c2) = (c0.clone(), c0.clone());
                gemm_packed_f32(m, &a, &pb, acc, &mut c1, Sweep::FirstToLast);
                gemm_packed_f32(m, &a, &pb, acc, &mut c2, Sweep::LastToFirst);
                assert!(
                    c1.iter().zip(&c2).all(|(x, y)| x.to_bits() == y.to_bits()),
                    "{m}x{k}x{n} acc={acc}: the two sweeps differ"
                );
                if k > 0 && n > 0 {
                    assert_ne!(c1, c0, "{m}x{k}x{n}: the product wrote nothing");
                }
            }
        }
        assert_eq!(Sweep::alternate(0), Sweep::FirstToLast);
        assert_eq!(Sweep::alternate(1), Sweep::LastToFirst);
        assert_eq!(Sweep::alternate(6), Sweep::FirstToLast);
    }

    #[test]
    fn packing_reads_any_layout_into_the_same_panels() {
        // The recurrent weights are packed from a row-major matrix (backward step) and from
        // its transpose (forward step): both read orders, and a strided view, must agree.
        for &(k, n) in &[
            (256, 1024),
            (1024, 256),
            (7, 130),
            (1, 65),
            (65, 1),
            (3, 64),
            (0, 5),
            (4, 0),
        ] {
            let b = Array2::from_shape_fn((k, n), |(p, j)| (p * 1000 + j) as f32);
            let want = Packed::new(b.view());
            let bt = b.t().as_standard_layout().into_owned();
            assert_eq!(Packed::new(bt.t()), want, "{k}x{n} transposed");
            let wide = Array2::from_shape_fn((k, 2 * n), |(p, j)| (p * 1000 + j / 2) as f32);
            let strided = wide.slice(ndarray::s![.., ..;2]);
            assert_eq!(Packed::new(strided), want, "{k}x{n} strided");
            let flat: Vec<f32> = b.iter().copied().collect();
            assert_eq!(Packed::from_row_major(k, n, &flat), want, "{k}x{n} slice");
            // Views that run backwards through memory (negative strides), both layouts.
            let rev = b.slice(ndarray::s![..;-1, ..;-1]).to_owned();
            let rev_t = rev.t().as_standard_layout().into_owned();
            for view in [
                rev.slice(ndarray::s![..;-1, ..;-1]),
                rev_t.t().slice_move(ndarray::s![..;-1, ..;-1]),
            ] {
                assert_eq!(Packed::new(view), want, "{k}x{n} reversed");
            }
            // Re-packing over other values, from either layout, leaves no trace of them.
            let mut p = Packed::new(b.mapv(|v| -v - 1.0).view());
            p.repack(bt.t());
            assert_eq!(p, want, "{k}x{n} repacked");
            for (j, panel) in want.values().chunks_exact((PW * k).max(1)).enumerate() {
                let w = PW.min(n - j * PW);
                assert!(panel
                    .chunks_exact(PW)
                    .all(|r| r[w..].iter().all(|&v| v == 0.0)));
            }
        }
    }

    #[test]
    fn overwrite_ignores_nan_in_the_output_and_repack_reuses_the_buffer() {
        let b = Array2::from_shape_vec((2, 1), vec![3.0f32, 4.0]).unwrap();
        let mut pb = Packed::new(b.view());
        let mut c = [f32::NAN];
        gemm_packed_f32(1, &[1.0, 2.0], &pb, false, &mut c, Sweep::FirstToLast);
        assert_eq!(c[0], 11.0);
        let b2 = Array2::from_shape_vec((2, 1), vec![5.0f32, 6.0]).unwrap();
        pb.repack(b2.view());
        gemm_packed_f32(1, &[1.0, 2.0], &pb, true, &mut c, Sweep::LastToFirst);
        assert_eq!(c[0], 28.0);
        let b3 = Array2::from_shape_vec((1, 2), vec![1.0f32, 2.0]).unwrap();
        pb.repack(b3.view());
        assert_eq!((pb.k(), pb.n()), (1, 2));
    }
}
