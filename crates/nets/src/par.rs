//! How the networks share the two kinds of threads: BLAS's own and rayon's.
//!
//! By default BLAS runs each GEMM on all its threads and hms-nets calls it from one thread.
//! OpenBLAS splits the 256-row GEMMs of minibatch training poorly over its threads on AMD Zen
//! machines (62-76 GFLOP/s on a Zen 1 pair that reaches 89 with two single-threaded GEMMs at
//! once; on the 2-core Xeon of `docs/PERFORMANCE.md` the two are about equal), and it cannot
//! fuse the element-wise work into its blocks, so a program may instead make BLAS
//! single-threaded
//! (`hms_blas::set_num_threads(1)`) and say so with [`set_single_threaded_blas`]: hms-nets
//! then cuts every large GEMM into blocks on rayon's pool, one per thread, and runs the
//! element-wise work that follows a product (bias and activation, activation derivative,
//! the SGD update) on the same thread while the block is in its cache; the two BLSTM
//! directions run on two threads. Each output element is still one BLAS dot product, so
//! the results equal the unsplit ones up to floating-point rounding, and they are the same
//! from run to run for a given thread count.

use crate::float::Float;
use ndarray::{ArrayViewMut1, ArrayViewMut2, Axis};
use std::ops::Range;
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
pub(crate) const MIN_SPLIT_WORK: usize = 1 << 19;

/// Into how many blocks a product of `work` multiply-adds is cut: rayon's thread count when
/// hms-nets splits GEMMs itself and the product is large enough, else 1.
pub(crate) fn parts_for(work: usize) -> usize {
    parts_with(single_threaded_blas(), work)
}

/// [`parts_for`] with the mode given (tests use both without touching the process-wide
/// flag).
pub(crate) fn parts_with(split: bool, work: usize) -> usize {
    let threads = rayon::current_num_threads();
    if split && threads > 1 && work >= MIN_SPLIT_WORK {
        threads
    } else {
        1
    }
}

/// Pieces of work that can be cut in two at an index (relative to the piece's start), in
/// lockstep: the blocks of the outputs one parallel task writes.
pub(crate) trait Split: Send + Sized {
    /// Cuts at `at`.
    fn split_at(self, at: usize) -> (Self, Self);
}

/// A matrix cut by columns.
pub(crate) struct Cols<'a, F>(pub(crate) ArrayViewMut2<'a, F>);
/// A matrix cut by rows.
pub(crate) struct Rows<'a, F>(pub(crate) ArrayViewMut2<'a, F>);

impl<F: Float> Split for Cols<'_, F> {
    fn split_at(self, at: usize) -> (Self, Self) {
        let (a, b) = self.0.split_at(Axis(1), at);
        (Cols(a), Cols(b))
    }
}

impl<F: Float> Split for Rows<'_, F> {
    fn split_at(self, at: usize) -> (Self, Self) {
        let (a, b) = self.0.split_at(Axis(0), at);
        (Rows(a), Rows(b))
    }
}

impl<F: Float> Split for ArrayViewMut1<'_, F> {
    fn split_at(self, at: usize) -> (Self, Self) {
        self.split_at(Axis(0), at)
    }
}

impl Split for () {
    fn split_at(self, _at: usize) -> (Self, Self) {
        ((), ())
    }
}

impl<A: Split> Split for Option<A> {
    fn split_at(self, at: usize) -> (Self, Self) {
        match self {
            Some(a) => {
                let (x, y) = a.split_at(at);
                (Some(x), Some(y))
            }
            None => (None, None),
        }
    }
}

impl<A: Split, B: Split> Split for (A, B) {
    fn split_at(self, at: usize) -> (Self, Self) {
        let (a1, a2) = self.0.split_at(at);
        let (b1, b2) = self.1.split_at(at);
        ((a1, b1), (a2, b2))
    }
}

impl<A: Split, B: Split, C: Split> Split for (A, B, C) {
    fn split_at(self, at: usize) -> (Self, Self) {
        let (a1, a2) = self.0.split_at(at);
        let (b1, b2) = self.1.split_at(at);
        let (c1, c2) = self.2.split_at(at);
        ((a1, b1, c1), (a2, b2, c2))
    }
}

impl<A: Split, B: Split, C: Split, D: Split> Split for (A, B, C, D) {
    fn split_at(self, at: usize) -> (Self, Self) {
        let (a1, a2) = self.0.split_at(at);
        let (b1, b2) = self.1.split_at(at);
        let (c1, c2) = self.2.split_at(at);
        let (d1, d2) = self.3.split_at(at);
        ((a1, b1, c1, d1), (a2, b2, c2, d2))
    }
}

/// The cut points of `0..n` into `parts` blocks of whole multiples of `align` (the last takes
/// the rest; fewer blocks if `n` is small).
fn boundaries(n: usize, parts: usize, align: usize) -> Vec<usize> {
    let align = align.max(1);
    let parts = parts.clamp(1, n.div_ceil(align).max(1));
    let width = n.div_ceil(parts).div_ceil(align) * align;
    let mut cuts: Vec<usize> = (0..parts).map(|p| (p * width).min(n)).collect();
    cuts.push(n);
    cuts.dedup();
    cuts
}

/// Runs `f(range, piece)` for the blocks of `0..n` (see `boundaries`), in parallel on rayon's
/// pool when there is more than one, with `data` cut in lockstep.
pub(crate) fn for_blocks<D: Split>(
    n: usize,
    parts: usize,
    align: usize,
    data: D,
    f: &(impl Fn(Range<usize>, D) + Sync),
) {
    let cuts = boundaries(n, parts, align);
    run_blocks(&cuts, data, f);
}

fn run_blocks<D: Split>(cuts: &[usize], data: D, f: &(impl Fn(Range<usize>, D) + Sync)) {
    let blocks = cuts.len().saturating_sub(1);
    match blocks {
        0 => {}
        1 => f(cuts[0]..cuts[1], data),
        _ => {
            let mid = blocks / 2;
            let (d1, d2) = data.split_at(cuts[mid] - cuts[0]);
            let (c1, c2) = (&cuts[..=mid], &cuts[mid..]);
            rayon::join(|| run_blocks(c1, d1, f), || run_blocks(c2, d2, f));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hms_blas as _;
    use ndarray::Array2;

    #[test]
    fn boundaries_cover_the_range_in_aligned_blocks() {
        assert_eq!(boundaries(768, 2, 16), vec![0, 384, 768]);
        assert_eq!(boundaries(9, 2, 1), vec![0, 5, 9]);
        assert_eq!(boundaries(9, 2, 16), vec![0, 9]);
        assert_eq!(boundaries(100, 3, 16), vec![0, 48, 96, 100]);
        assert_eq!(boundaries(0, 2, 16), vec![0]);
        assert_eq!(boundaries(5, 1, 1), vec![0, 5]);
    }

    #[test]
    fn blocks_see_their_own_pieces_of_every_output() {
        let mut a = Array2::<f64>::zeros((3, 10));
        let mut b = ndarray::Array1::<f64>::zeros(10);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        pool.install(|| {
            for_blocks(
                10,
                3,
                2,
                (Cols(a.view_mut()), b.view_mut()),
                &|r, (mut a, mut b)| {
                    assert_eq!(a.0.ncols(), r.len());
                    for (j, c) in r.clone().enumerate() {
                        a.0.column_mut(j).fill(c as f64);
                        b[j] = c as f64;
                    }
                },
            )
        });
        for c in 0..10 {
            assert_eq!(b[c], c as f64);
            assert!(a.column(c).iter().all(|&v| v == c as f64));
        }
    }
}
