//! The affine (dense) layer `y = act(x W^T + b)` with tanh or linear activation.

use crate::float::Float;
use crate::par::mat_mul;
use ndarray::{Array1, Array2, ArrayView2, Axis};
use serde::{Deserialize, Serialize};

/// Activation of a dense layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Activation {
    /// Hyperbolic tangent.
    Tanh,
    /// Identity (output layers).
    Linear,
}

/// A dense layer; `w` is out x in as in PyTorch (`weight`), `b` is `bias`.
#[derive(Debug, Clone, PartialEq)]
pub struct Dense<F: Float> {
    /// Weights, out x in.
    pub w: Array2<F>,
    /// Biases, out.
    pub b: Array1<F>,
    /// Activation.
    pub act: Activation,
}

impl<F: Float> Dense<F> {
    /// A zero layer of the given shape.
    pub fn zeros(inp: usize, out: usize, act: Activation) -> Self {
        Self {
            w: Array2::zeros((out, inp)),
            b: Array1::zeros(out),
            act,
        }
    }

    /// Forward pass: `x` (rows x in) to rows x out.
    pub fn forward(&self, x: ArrayView2<'_, F>) -> Array2<F> {
        let mut y = Array2::<F>::zeros((x.nrows(), self.w.nrows()));
        for mut row in y.rows_mut() {
            row.assign(&self.b);
        }
        mat_mul(F::one(), &x, &self.w.t(), F::one(), &mut y.view_mut());
        if self.act == Activation::Tanh {
            if let Some(v) = y.as_slice_mut() {
                crate::float::par_apply(v, F::tanh_slice);
            }
        }
        y
    }

    /// Backward pass: from `dy` (gradient of the loss with respect to this layer's output `y`)
    /// writes the weight and bias gradients into `grad` and returns the input gradient if
    /// `need_dx`.
    pub fn backward(
        &self,
        x: ArrayView2<'_, F>,
        y: ArrayView2<'_, F>,
        mut dy: Array2<F>,
        grad: &mut Dense<F>,
        need_dx: bool,
    ) -> Option<Array2<F>> {
        if self.act == Activation::Tanh {
            // d tanh(z) / dz = 1 - tanh(z)^2, from the cached output.
            ndarray::Zip::from(&mut dy)
                .and(&y)
                .for_each(|d, &a| *d *= F::one() - a * a);
        }
        mat_mul(F::one(), &dy.t(), &x, F::zero(), &mut grad.w.view_mut());
        grad.b.assign(&dy.sum_axis(Axis(0)));
        if need_dx {
            let mut dx = Array2::<F>::zeros((dy.nrows(), self.w.ncols()));
            mat_mul(
                F::one(),
                &dy.view(),
                &self.w.view(),
                F::zero(),
                &mut dx.view_mut(),
            );
            Some(dx)
        } else {
            None
        }
    }
}
