//! Where a parameter gradient goes: written out (for clipping, Adam, checks), or folded into
//! the SGD-with-momentum update on the spot (`v <- mu v + g` as the weight-gradient GEMM's
//! `beta`, then `p <- p - lr v` while the block is in the core's cache), so that training
//! with the paper's optimiser never makes a separate pass over the parameters.

use crate::float::Float;
use crate::par::{for_blocks, Split};
use ndarray::linalg::general_mat_mul;
use ndarray::{s, ArrayView2, ArrayViewMut1, ArrayViewMut2, Axis, Zip};

/// The SGD-with-momentum step folded into the gradient computation (PyTorch's form).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Sgd<F> {
    /// Learning rate.
    pub(crate) lr: F,
    /// Momentum.
    pub(crate) mu: F,
}

/// A weight matrix's destination.
pub(crate) enum WeightSink<'a, F> {
    /// The gradient is written here.
    Grad(ArrayViewMut2<'a, F>),
    /// `v <- mu v + g; p <- p - lr v`.
    Sgd {
        /// Parameters.
        p: ArrayViewMut2<'a, F>,
        /// Velocity.
        v: ArrayViewMut2<'a, F>,
        /// Step.
        step: Sgd<F>,
    },
}

/// A bias vector's destination (as [`WeightSink`]).
pub(crate) enum BiasSink<'a, F> {
    /// The gradient is written here.
    Grad(ArrayViewMut1<'a, F>),
    /// `v <- mu v + g; p <- p - lr v`.
    Sgd {
        /// Parameters.
        p: ArrayViewMut1<'a, F>,
        /// Velocity.
        v: ArrayViewMut1<'a, F>,
        /// Step.
        step: Sgd<F>,
    },
}

impl<F: Float> Split for WeightSink<'_, F> {
    /// Cuts by rows.
    fn split_at(self, at: usize) -> (Self, Self) {
        match self {
            WeightSink::Grad(g) => {
                let (a, b) = g.split_at(Axis(0), at);
                (WeightSink::Grad(a), WeightSink::Grad(b))
            }
            WeightSink::Sgd { p, v, step } => {
                let (p1, p2) = p.split_at(Axis(0), at);
                let (v1, v2) = v.split_at(Axis(0), at);
                (
                    WeightSink::Sgd { p: p1, v: v1, step },
                    WeightSink::Sgd { p: p2, v: v2, step },
                )
            }
        }
    }
}

impl<F: Float> Split for BiasSink<'_, F> {
    fn split_at(self, at: usize) -> (Self, Self) {
        match self {
            BiasSink::Grad(g) => {
                let (a, b) = g.split_at(Axis(0), at);
                (BiasSink::Grad(a), BiasSink::Grad(b))
            }
            BiasSink::Sgd { p, v, step } => {
                let (p1, p2) = p.split_at(Axis(0), at);
                let (v1, v2) = v.split_at(Axis(0), at);
                (
                    BiasSink::Sgd { p: p1, v: v1, step },
                    BiasSink::Sgd { p: p2, v: v2, step },
                )
            }
        }
    }
}

impl<'a, F: Float> WeightSink<'a, F> {
    /// Writes the gradient `pg^T q` (rows of `pg` are frames) into the sink, on the calling
    /// thread.
    fn apply(self, pg: ArrayView2<'_, F>, q: ArrayView2<'_, F>) {
        match self {
            WeightSink::Grad(mut g) => general_mat_mul(F::one(), &pg.t(), &q, F::zero(), &mut g),
            WeightSink::Sgd {
                mut p,
                mut v,
                step: Sgd { lr, mu },
            } => {
                general_mat_mul(F::one(), &pg.t(), &q, mu, &mut v);
                Zip::from(&mut p).and(&v).for_each(|p, &v| *p -= lr * v);
            }
        }
    }
}

impl<'a, F: Float> BiasSink<'a, F> {
    /// Writes the gradient `g` (the column sums) into the sink.
    fn apply(self, g: &[F]) {
        match self {
            BiasSink::Grad(mut b) => {
                for (b, &g) in b.iter_mut().zip(g) {
                    *b = g;
                }
            }
            BiasSink::Sgd {
                mut p,
                mut v,
                step: Sgd { lr, mu },
            } => {
                for ((p, v), &g) in p.iter_mut().zip(v.iter_mut()).zip(g) {
                    *v = mu * *v + g;
                    *p -= lr * *v;
                }
            }
        }
    }
}

/// Column sums of `m` (frames x columns).
fn column_sums<F: Float>(m: ArrayView2<'_, F>) -> Vec<F> {
    let mut s = vec![F::zero(); m.ncols()];
    for row in m.rows() {
        for (a, &v) in s.iter_mut().zip(row) {
            *a += v;
        }
    }
    s
}

/// The gradients of a layer `z = x W^T + b` (or of one LSTM direction's `W` with two bias
/// vectors) from the output gradient `dz` (frames x out) and the input `x` (frames x in):
/// `dW = dz^T x` into `w` and the column sums of `dz` into every bias sink, cut by rows of
/// `W` into `parts` blocks (see [`crate::par::parts_for`]) over rayon's threads; each
/// block's update happens on its thread.
pub(crate) fn weight_and_bias_grads<'s, F: Float>(
    parts: usize,
    dz: ArrayView2<'_, F>,
    x: ArrayView2<'_, F>,
    w: WeightSink<'s, F>,
    b1: Option<BiasSink<'s, F>>,
    b2: Option<BiasSink<'s, F>>,
) {
    let out = dz.ncols();
    let align = if out >= 64 { 16 } else { 1 };
    for_blocks(out, parts, align, (w, b1, b2), &|r, (w, b1, b2)| {
        let dzr = dz.slice(s![.., r]);
        w.apply(dzr, x);
        if b1.is_some() || b2.is_some() {
            let g = column_sums(dzr);
            for b in [b1, b2].into_iter().flatten() {
                b.apply(&g);
            }
        }
    });
}
