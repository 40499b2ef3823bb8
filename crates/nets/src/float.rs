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
}

impl Float for f32 {
    fn of(v: f64) -> Self {
        v as f32
    }
    fn f64(self) -> f64 {
        self as f64
    }
}

impl Float for f64 {
    fn of(v: f64) -> Self {
        v
    }
    fn f64(self) -> f64 {
        self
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
