//! The affine (dense) layer `y = act(x W^T + b)` with tanh or linear activation.
//!
//! The passes write into caller-provided buffers and fuse the element-wise work into the
//! blocks of their GEMMs ([`crate::par`]): the forward pass adds the bias and applies the
//! activation to each block of `y` right after computing it; the input gradient is
//! multiplied by the previous layer's activation derivative in the same way; the weight
//! gradient goes to a [`WeightSink`] (written out, or folded into the SGD update).

use crate::float::Float;
use crate::par::{for_blocks, parts_for, Cols, Rows};
use crate::sink::{weight_and_bias_grads, BiasSink, WeightSink};
use ndarray::linalg::general_mat_mul;
use ndarray::{s, Array1, Array2, ArrayView2, ArrayViewMut2, Zip};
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

/// Blocks of a product whose output has `n` columns are cut by columns from this width on
/// (else by rows).
const MIN_COL_SPLIT: usize = 64;

/// Multiplies `dz` by `1 - a^2` (the derivative of tanh at output `a`), element by element.
pub(crate) fn tanh_derivative<F: Float>(mut dz: ArrayViewMut2<'_, F>, a: ArrayView2<'_, F>) {
    Zip::from(&mut dz)
        .and(&a)
        .for_each(|d, &a| *d *= F::one() - a * a);
}

/// The sum of products `c = sum_i a_i b_i` (all `a_i` m x k_i, `b_i` k_i x n), cut into
/// blocks of `c` over rayon's threads, calling `epi(cols, rows, block)` on each block after
/// its products (`cols` / `rows`: the block's column and row ranges in `c`).
pub(crate) fn product_with_epilogue<F: Float>(
    products: &[(ArrayView2<'_, F>, ArrayView2<'_, F>)],
    c: ArrayViewMut2<'_, F>,
    epi: &(impl Fn(std::ops::Range<usize>, std::ops::Range<usize>, ArrayViewMut2<'_, F>) + Sync),
) {
    let (m, n) = c.dim();
    let work: usize = products.iter().map(|(a, _)| m * a.ncols() * n).sum();
    product_in_parts(parts_for(work), products, c, epi);
}

/// [`product_with_epilogue`] cut into `parts` blocks (1: one BLAS call, with BLAS's own
/// threads, and the epilogue cut by rows over rayon's threads when long).
pub(crate) fn product_in_parts<F: Float>(
    parts: usize,
    products: &[(ArrayView2<'_, F>, ArrayView2<'_, F>)],
    c: ArrayViewMut2<'_, F>,
    epi: &(impl Fn(std::ops::Range<usize>, std::ops::Range<usize>, ArrayViewMut2<'_, F>) + Sync),
) {
    product_init_in_parts(parts, None, products, c, epi);
}

/// [`product_in_parts`] with `c` starting from `bias` in every row (`c = bias + sum_i a_i
/// b_i`) if given: the rows are filled first and the products accumulate with `beta = 1`,
/// which spares OpenBLAS its separate pass over `c` for `beta = 0`.
pub(crate) fn product_init_in_parts<F: Float>(
    parts: usize,
    bias: Option<ndarray::ArrayView1<'_, F>>,
    products: &[(ArrayView2<'_, F>, ArrayView2<'_, F>)],
    c: ArrayViewMut2<'_, F>,
    epi: &(impl Fn(std::ops::Range<usize>, std::ops::Range<usize>, ArrayViewMut2<'_, F>) + Sync),
) {
    let (m, n) = c.dim();
    let gemms = |c: &mut ArrayViewMut2<'_, F>,
                 rows: std::ops::Range<usize>,
                 cols: std::ops::Range<usize>| {
        if let Some(b) = bias {
            let b = b.slice(s![cols.clone()]);
            for mut row in c.rows_mut() {
                row.assign(&b);
            }
        }
        for (i, (a, b)) in products.iter().enumerate() {
            let beta = if i == 0 && bias.is_none() {
                F::zero()
            } else {
                F::one()
            };
            general_mat_mul(
                F::one(),
                &a.slice(s![rows.clone(), ..]),
                &b.slice(s![.., cols.clone()]),
                beta,
                c,
            );
        }
        if products.is_empty() && bias.is_none() {
            c.fill(F::zero());
        }
    };
    // Cut the longer side: by columns, every block packs all of `a` (cheap for the 256-row
    // minibatches); by rows, all of `b` (cheap for long recordings).
    if parts > 1 && n >= MIN_COL_SPLIT && n >= m {
        for_blocks(n, parts, 16, Cols(c), &|cols, mut cb| {
            gemms(&mut cb.0, 0..m, cols.clone());
            epi(cols, 0..m, cb.0);
        });
    } else if parts > 1 {
        for_blocks(m, parts, 16, Rows(c), &|rows, mut cb| {
            gemms(&mut cb.0, rows.clone(), 0..n);
            epi(0..n, rows, cb.0);
        });
    } else {
        let mut c = c;
        gemms(&mut c, 0..m, 0..n);
        // The element-wise pass on its own: cut by rows when long (BLAS had every thread).
        let threads = rayon::current_num_threads();
        let parts = if m * n >= 1 << 15 { threads } else { 1 };
        for_blocks(m, parts, 1, Rows(c), &|rows, cb| epi(0..n, rows, cb.0));
    }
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

    /// Inputs.
    pub fn inputs(&self) -> usize {
        self.w.ncols()
    }

    /// Outputs.
    pub fn outputs(&self) -> usize {
        self.w.nrows()
    }

    /// Forward pass: `x` (rows x in) to rows x out.
    pub fn forward(&self, x: ArrayView2<'_, F>) -> Array2<F> {
        let mut y = Array2::<F>::zeros((x.nrows(), self.w.nrows()));
        self.forward_into(x, y.view_mut());
        y
    }

    /// Forward pass into `y` (rows x out; every value overwritten).
    pub(crate) fn forward_into(&self, x: ArrayView2<'_, F>, y: ArrayViewMut2<'_, F>) {
        let act = self.act;
        let parts = parts_for(x.nrows() * x.ncols() * self.w.nrows());
        let products = [(x, self.w.t())];
        product_init_in_parts(
            parts,
            Some(self.b.view()),
            &products,
            y,
            &|_cols, _rows, mut blk| {
                if act == Activation::Tanh {
                    for mut row in blk.rows_mut() {
                        if let Some(v) = row.as_slice_mut() {
                            F::tanh_slice(v);
                        } else {
                            row.mapv_inplace(|v| v.tanh());
                        }
                    }
                }
            },
        );
    }

    /// The input gradient `dx = dz W` (rows x in) from the gradient `dz` with respect to the
    /// pre-activation (rows x out); if `prev_tanh` holds the previous layer's tanh output,
    /// `dx` is multiplied by its derivative (so it becomes that layer's `dz`).
    pub(crate) fn input_grad_into(
        &self,
        dz: ArrayView2<'_, F>,
        dx: ArrayViewMut2<'_, F>,
        prev_tanh: Option<ArrayView2<'_, F>>,
    ) {
        product_with_epilogue(&[(dz, self.w.view())], dx, &|cols, rows, blk| {
            if let Some(a) = prev_tanh {
                tanh_derivative(blk, a.slice(s![rows, cols]));
            }
        });
    }

    /// The parameter gradients from `dz` (rows x out) and the input `x` (rows x in) into a
    /// gradient layer (`Ok`) or the SGD update of `self` (`Err` holds nothing: see
    /// [`Dense::sgd_from`]).
    pub(crate) fn grads_into(dz: ArrayView2<'_, F>, x: ArrayView2<'_, F>, grad: &mut Dense<F>) {
        let parts = parts_for(dz.nrows() * dz.ncols() * x.ncols());
        weight_and_bias_grads(
            parts,
            dz,
            x,
            WeightSink::Grad(grad.w.view_mut()),
            Some(BiasSink::Grad(grad.b.view_mut())),
            None,
        );
    }

    /// The SGD-with-momentum update of this layer from `dz` and `x`, with the gradient
    /// folded into the velocity (`v <- mu v + dz^T x`, `p <- p - lr v`); `velocity` has this
    /// layer's shape.
    pub(crate) fn sgd_from(
        &mut self,
        dz: ArrayView2<'_, F>,
        x: ArrayView2<'_, F>,
        velocity: &mut Dense<F>,
        step: crate::sink::Sgd<F>,
    ) {
        let parts = parts_for(dz.nrows() * dz.ncols() * x.ncols());
        weight_and_bias_grads(
            parts,
            dz,
            x,
            WeightSink::Sgd {
                p: self.w.view_mut(),
                v: velocity.w.view_mut(),
                step,
            },
            Some(BiasSink::Sgd {
                p: self.b.view_mut(),
                v: velocity.b.view_mut(),
                step,
            }),
            None,
        );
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
            tanh_derivative(dy.view_mut(), y);
        }
        Self::grads_into(dy.view(), x, grad);
        need_dx.then(|| {
            let mut dx = Array2::<F>::zeros((dy.nrows(), self.w.ncols()));
            self.input_grad_into(dy.view(), dx.view_mut(), None);
            dx
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hms_blas as _;

    #[test]
    fn split_products_and_epilogues_equal_whole_ones() {
        // Shapes of the nets (and awkward ones), with transposed operands as the layers use
        // them, cut by columns (wide outputs) or rows (narrow ones): split and unsplit must
        // agree to rounding, epilogue included.
        for (m, k, n) in [
            (256, 572, 768),
            (768, 256, 572),
            (256, 768, 9),
            (33, 300, 1001),
            (300, 16, 40),
        ] {
            let a =
                Array2::<f64>::from_shape_fn((m, k), |(i, j)| ((i * 7 + j * 3) % 11) as f64 - 5.0);
            let bt = Array2::<f64>::from_shape_fn((n, k), |(i, j)| ((i * 5 + j) % 13) as f64 * 0.1);
            let a2 = Array2::<f64>::from_shape_fn((m, 7), |(i, j)| (i * j % 5) as f64);
            let b2 = Array2::<f64>::from_shape_fn((7, n), |(i, j)| (i + j) as f64 * 0.01);
            let shift = Array2::<f64>::from_shape_fn((m, n), |(i, j)| ((i + j) % 3) as f64);
            let epi = |cols: std::ops::Range<usize>,
                       rows: std::ops::Range<usize>,
                       mut blk: ArrayViewMut2<'_, f64>| {
                blk += &shift.slice(s![rows, cols]);
                blk.mapv_inplace(f64::tanh);
            };
            let products = [(a.view(), bt.t()), (a2.view(), b2.view())];
            let mut whole = Array2::<f64>::zeros((m, n));
            product_in_parts(1, &products, whole.view_mut(), &epi);
            let mut want = a.dot(&bt.t()) + a2.dot(&b2) + &shift;
            want.mapv_inplace(f64::tanh);
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(3)
                .build()
                .unwrap();
            let mut parts = Array2::<f64>::from_elem((m, n), f64::NAN);
            pool.install(|| product_in_parts(3, &products, parts.view_mut(), &epi));
            for (got, what) in [(&whole, "whole"), (&parts, "split")] {
                let err = (got - &want).iter().fold(0.0f64, |e, v| e.max(v.abs()));
                assert!(err <= 1e-12, "{what} {m}x{k}x{n}: {err}");
            }
        }
    }
}
