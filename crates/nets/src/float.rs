//! The element type of the networks: f32 for speed, f64 for exact checks against PyTorch.

use ndarray::{LinalgScalar, ScalarOperand};
use serde::{de::DeserializeOwned, Serialize};
use std::fmt::Debug;

/// A float the layers compute in (`f32` or `f64`).
pub trait Float:
    LinalgScalar
    + ScalarOperand
    + num_traits::Float
    + num_traits::FromPrimitive
    + std::ops::AddAssign
    + std::ops::SubAssign
    + std::ops::MulAssign
    + Send
    + Sync
    + Debug
    + Serialize
    + DeserializeOwned
    + 'static
{
    /// Converts from f64 (exact for f64, rounded for f32).
    fn of(v: f64) -> Self;
    /// Converts to f64.
    fn f64(self) -> f64;
    /// `tanh` of every element, in place (f32: 8 lanes at a time).
    fn tanh_slice(xs: &mut [Self]);
    /// The logistic sigmoid of every element, in place (f32: 8 lanes at a time).
    fn sigmoid_slice(xs: &mut [Self]);
    /// `C = A B` (or `C += A B` if `accumulate`) for row-major contiguous `A` (m x k), `B`
    /// (k x n) and `C` (m x n), on the calling thread (the LSTM's step kernel).
    fn small_gemm(
        m: usize,
        k: usize,
        n: usize,
        a: &[Self],
        b: &[Self],
        accumulate: bool,
        c: &mut [Self],
    );
}

/// Whether long element-wise kernels are split over rayon's threads (measured: on, slightly
/// faster than off on 2 cores).
pub(crate) const PARALLEL_ELEMENTWISE: bool = true;

/// Elements per parallel task of the element-wise kernels.
pub(crate) const PAR_CHUNK: usize = 1 << 14;

/// Applies `f` to `xs` in parallel chunks when it is long.
pub(crate) fn par_apply<F: Float>(xs: &mut [F], f: fn(&mut [F])) {
    use rayon::prelude::*;
    if xs.len() <= PAR_CHUNK || !PARALLEL_ELEMENTWISE {
        f(xs);
    } else {
        xs.par_chunks_mut(PAR_CHUNK).for_each(f);
    }
}

fn tanh_f32(xs: &mut [f32]) {
    use wide::f32x8;
    let mut it = xs.chunks_exact_mut(8);
    for c in &mut it {
        let v = f32x8::new([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]);
        c.copy_from_slice(&v.tanh().to_array());
    }
    for v in it.into_remainder() {
        *v = v.tanh();
    }
}

fn sigmoid_f32(xs: &mut [f32]) {
    use wide::f32x8;
    let one = f32x8::splat(1.0);
    let mut it = xs.chunks_exact_mut(8);
    for c in &mut it {
        let v = f32x8::new([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]);
        // 1 / (1 + e^-x); e^-x overflows to inf for x < -88, giving exactly 0.
        c.copy_from_slice(&(one / (one + (-v).exp())).to_array());
    }
    for v in it.into_remainder() {
        *v = sigmoid(*v);
    }
}

impl Float for f32 {
    fn of(v: f64) -> Self {
        v as f32
    }
    fn f64(self) -> f64 {
        self as f64
    }
    fn tanh_slice(xs: &mut [Self]) {
        tanh_f32(xs);
    }
    fn sigmoid_slice(xs: &mut [Self]) {
        sigmoid_f32(xs);
    }
    fn small_gemm(
        m: usize,
        k: usize,
        n: usize,
        a: &[Self],
        b: &[Self],
        accumulate: bool,
        c: &mut [Self],
    ) {
        crate::kernel::gemm_f32(m, k, n, a, b, accumulate, c);
    }
}

impl Float for f64 {
    fn of(v: f64) -> Self {
        v
    }
    fn f64(self) -> f64 {
        self
    }
    fn tanh_slice(xs: &mut [Self]) {
        xs.iter_mut().for_each(|v| *v = v.tanh());
    }
    fn sigmoid_slice(xs: &mut [Self]) {
        xs.iter_mut().for_each(|v| *v = sigmoid(*v));
    }
    fn small_gemm(
        m: usize,
        k: usize,
        n: usize,
        a: &[Self],
        b: &[Self],
        accumulate: bool,
        c: &mut [Self],
    ) {
        crate::kernel::gemm_f64(m, k, n, a, b, accumulate, c);
    }
}

/// Logistic sigmoid, computed without overflow for large |x|.
#[inline]
pub fn sigmoid<F: Float>(x: F) -> F {
    if x >= F::zero() {
        F::one() / (F::one() + (-x).exp())
    } else {
        let e = x.exp();
        e / (F::one() + e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vector_tanh_and_sigmoid_match_libm() {
        let xs: Vec<f32> = (0..2001).map(|i| -100.0 + 0.1 * i as f32).collect();
        let mut t = xs.clone();
        f32::tanh_slice(&mut t);
        let mut s = xs.clone();
        f32::sigmoid_slice(&mut s);
        for (k, &x) in xs.iter().enumerate() {
            assert!((t[k] - x.tanh()).abs() <= 4.0 * f32::EPSILON, "tanh({x})");
            assert!(
                (s[k] - sigmoid(x)).abs() <= 4.0 * f32::EPSILON,
                "sigmoid({x})"
            );
        }
    }
}
