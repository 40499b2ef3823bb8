//! LSTM and bidirectional LSTM layers with PyTorch's gate equations and gate order (i, f, g, o):
//! `i = s(W_ii x + b_ii + W_hi h + b_hi)`, `f` likewise, `g = tanh(...)`, `o = s(...)`,
//! `c' = f c + i g`, `h' = o tanh(c')`, zero initial state.
//!
//! Sequences come as a batch of `B` sequences of `T` frames in **time-major** rows (row
//! `t * B + b` is frame `t` of sequence `b`), so every time step is a contiguous block of `B`
//! rows. The input half of the gates is one GEMM over all steps; only the recurrent
//! `B x H @ H x 4H` product runs per step, into a buffer allocated before the loop.

use crate::float::Float;
use ndarray::linalg::general_mat_mul;
use ndarray::{s, Array1, Array2, ArrayView2, Axis, Zip};

/// Shape of a batch of sequences in time-major rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SeqShape {
    /// Frames per sequence.
    pub t: usize,
    /// Sequences in the batch.
    pub b: usize,
}

impl SeqShape {
    /// `b` independent frames (feed-forward use): `t = 1`.
    pub fn frames(b: usize) -> Self {
        Self { t: 1, b }
    }

    /// Rows in the batch.
    pub fn rows(&self) -> usize {
        self.t * self.b
    }
}

/// One LSTM direction; names follow PyTorch (`weight_ih_l0`, ...).
#[derive(Debug, Clone, PartialEq)]
pub struct Lstm<F: Float> {
    /// Input weights, 4H x I.
    pub w_ih: Array2<F>,
    /// Recurrent weights, 4H x H.
    pub w_hh: Array2<F>,
    /// Input bias, 4H.
    pub b_ih: Array1<F>,
    /// Recurrent bias, 4H.
    pub b_hh: Array1<F>,
}

/// What the forward pass keeps for the backward pass.
#[derive(Debug, Clone)]
pub struct LstmCache<F: Float> {
    /// Gate activations `[i, f, g, o]` per row, rows x 4H.
    pub gates: Array2<F>,
    /// Cell states per row, rows x H.
    pub c: Array2<F>,
    /// `tanh` of the cell states, rows x H.
    pub tc: Array2<F>,
}

impl<F: Float> Lstm<F> {
    /// A zero direction with `inp` inputs and `h` cells.
    pub fn zeros(inp: usize, h: usize) -> Self {
        Self {
            w_ih: Array2::zeros((4 * h, inp)),
            w_hh: Array2::zeros((4 * h, h)),
            b_ih: Array1::zeros(4 * h),
            b_hh: Array1::zeros(4 * h),
        }
    }

    /// Cells per direction.
    pub fn hidden(&self) -> usize {
        self.w_hh.ncols()
    }

    /// Runs the direction over `x` (rows x I, time-major) forwards in time, or backwards if
    /// `reverse`; returns the hidden states (rows x H) and, if `keep`, the cache.
    pub fn forward(
        &self,
        x: ArrayView2<'_, F>,
        seq: SeqShape,
        reverse: bool,
        keep: bool,
    ) -> (Array2<F>, Option<LstmCache<F>>) {
        let h = self.hidden();
        let (t_len, b) = (seq.t, seq.b);
        let rows = seq.rows();
        // Input projection for every step at once, biases folded in.
        let bias = &self.b_ih + &self.b_hh;
        let mut gates = Array2::<F>::zeros((rows, 4 * h));
        for mut r in gates.rows_mut() {
            r.assign(&bias);
        }
        general_mat_mul(F::one(), &x, &self.w_ih.t(), F::one(), &mut gates);
        let mut hs = Array2::<F>::zeros((rows, h));
        let mut cs = Array2::<F>::zeros((rows, h));
        let mut tcs = Array2::<F>::zeros((rows, h));
        let mut h_prev = Array2::<F>::zeros((b, h));
        let mut c_prev = Array2::<F>::zeros((b, h));
        // W_hh^T laid out contiguously once, so the per-step product needs no transpose.
        let w_hh_t = self.w_hh.t().as_standard_layout().into_owned();
        for step in 0..t_len {
            let t = if reverse { t_len - 1 - step } else { step };
            let r0 = t * b;
            if step > 0 {
                let mut g = gates.slice_mut(s![r0..r0 + b, ..]);
                general_mat_mul(F::one(), &h_prev, &w_hh_t, F::one(), &mut g);
            }
            for bi in 0..b {
                let r = r0 + bi;
                let (Some(g), Some(c), Some(tc), Some(hv), Some(cp)) = (
                    gates.row_mut(r).into_slice(),
                    cs.row_mut(r).into_slice(),
                    tcs.row_mut(r).into_slice(),
                    hs.row_mut(r).into_slice(),
                    c_prev.row(bi).to_slice(),
                ) else {
                    continue;
                };
                let (gi, rest) = g.split_at_mut(h);
                let (gf, rest) = rest.split_at_mut(h);
                let (gg, go) = rest.split_at_mut(h);
                F::sigmoid_slice(gi);
                F::sigmoid_slice(gf);
                F::tanh_slice(gg);
                F::sigmoid_slice(go);
                for j in 0..h {
                    c[j] = gf[j] * cp[j] + gi[j] * gg[j];
                }
                tc.copy_from_slice(c);
                F::tanh_slice(tc);
                for j in 0..h {
                    hv[j] = go[j] * tc[j];
                }
            }
            h_prev.assign(&hs.slice(s![r0..r0 + b, ..]));
            c_prev.assign(&cs.slice(s![r0..r0 + b, ..]));
        }
        let cache = if keep {
            Some(LstmCache {
                gates,
                c: cs,
                tc: tcs,
            })
        } else {
            None
        };
        (hs, cache)
    }

    /// Backpropagation through time. `dh` is the loss gradient with respect to the hidden
    /// states (rows x H); `hs` the hidden states of the forward pass. Writes the parameter
    /// gradients into `grad` and returns the input gradient (rows x I) if `need_dx`.
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        x: ArrayView2<'_, F>,
        seq: SeqShape,
        reverse: bool,
        hs: ArrayView2<'_, F>,
        cache: &LstmCache<F>,
        dh: ArrayView2<'_, F>,
        grad: &mut Lstm<F>,
        need_dx: bool,
    ) -> Option<Array2<F>> {
        let h = self.hidden();
        let (t_len, b) = (seq.t, seq.b);
        let rows = seq.rows();
        let mut dg = Array2::<F>::zeros((rows, 4 * h));
        let mut dh_next = Array2::<F>::zeros((b, h));
        let mut dc_next = Array2::<F>::zeros((b, h));
        let mut h_prev_all = Array2::<F>::zeros((rows, h));
        let one = F::one();
        for step in (0..t_len).rev() {
            let t = if reverse { t_len - 1 - step } else { step };
            let prev = if step == 0 {
                None
            } else if reverse {
                Some(t + 1)
            } else {
                Some(t - 1)
            };
            let r0 = t * b;
            for bi in 0..b {
                let r = r0 + bi;
                let zeros;
                let cp: &[F] = match prev {
                    Some(p) => match cache.c.row(p * b + bi).to_slice() {
                        Some(v) => v,
                        None => continue,
                    },
                    None => {
                        zeros = vec![F::zero(); h];
                        &zeros
                    }
                };
                let (Some(g), Some(tc), Some(dhr), Some(dgr), Some(dhn), Some(dcn)) = (
                    cache.gates.row(r).to_slice(),
                    cache.tc.row(r).to_slice(),
                    dh.row(r).to_slice(),
                    dg.row_mut(r).into_slice(),
                    dh_next.row(bi).to_slice(),
                    dc_next.row_mut(bi).into_slice(),
                ) else {
                    continue;
                };
                let (gi, rest) = g.split_at(h);
                let (gf, rest) = rest.split_at(h);
                let (gg, go) = rest.split_at(h);
                let (di_, rest) = dgr.split_at_mut(h);
                let (df_, rest) = rest.split_at_mut(h);
                let (dg_, do_) = rest.split_at_mut(h);
                for j in 0..h {
                    let (i, f, g, o, tcj) = (gi[j], gf[j], gg[j], go[j], tc[j]);
                    let dhv = dhr[j] + dhn[j];
                    let dc = dcn[j] + dhv * o * (one - tcj * tcj);
                    dcn[j] = dc * f;
                    di_[j] = dc * g * i * (one - i);
                    df_[j] = dc * cp[j] * f * (one - f);
                    dg_[j] = dc * i * (one - g * g);
                    do_[j] = dhv * tcj * o * (one - o);
                }
                if let Some(p) = prev {
                    h_prev_all.row_mut(r).assign(&hs.row(p * b + bi));
                }
            }
            let dgs = dg.slice(s![r0..r0 + b, ..]);
            general_mat_mul(one, &dgs, &self.w_hh, F::zero(), &mut dh_next);
        }
        general_mat_mul(one, &dg.t(), &x, F::zero(), &mut grad.w_ih);
        general_mat_mul(one, &dg.t(), &h_prev_all, F::zero(), &mut grad.w_hh);
        let db = dg.sum_axis(Axis(0));
        grad.b_ih.assign(&db);
        grad.b_hh.assign(&db);
        if need_dx {
            Some(dg.dot(&self.w_ih))
        } else {
            None
        }
    }
}

/// A bidirectional LSTM layer: outputs `[forward h_t, backward h_t]` per frame (forward first).
#[derive(Debug, Clone, PartialEq)]
pub struct Blstm<F: Float> {
    /// The forward-in-time direction (`*_l0`).
    pub fwd: Lstm<F>,
    /// The backward-in-time direction (`*_l0_reverse`).
    pub bwd: Lstm<F>,
}

/// Forward-pass state of a BLSTM layer.
#[derive(Debug, Clone)]
pub struct BlstmCache<F: Float> {
    /// Forward direction.
    pub fwd: LstmCache<F>,
    /// Backward direction.
    pub bwd: LstmCache<F>,
}

impl<F: Float> Blstm<F> {
    /// A zero layer.
    pub fn zeros(inp: usize, h: usize) -> Self {
        Self {
            fwd: Lstm::zeros(inp, h),
            bwd: Lstm::zeros(inp, h),
        }
    }

    /// Forward pass: rows x I to rows x 2H.
    pub fn forward(
        &self,
        x: ArrayView2<'_, F>,
        seq: SeqShape,
        keep: bool,
    ) -> (Array2<F>, Option<BlstmCache<F>>) {
        let h = self.fwd.hidden();
        // Training (keep): the directions run one after the other so that BLAS can use every
        // thread for each GEMM; inference: in parallel, since its per-step products are
        // matrix-vector products that BLAS runs on one thread.
        let ((hf, cf), (hb, cb)) = if keep {
            (
                self.fwd.forward(x, seq, false, keep),
                self.bwd.forward(x, seq, true, keep),
            )
        } else {
            rayon::join(
                || self.fwd.forward(x, seq, false, keep),
                || self.bwd.forward(x, seq, true, keep),
            )
        };
        let mut out = Array2::<F>::zeros((seq.rows(), 2 * h));
        out.slice_mut(s![.., ..h]).assign(&hf);
        out.slice_mut(s![.., h..]).assign(&hb);
        let cache = match (cf, cb) {
            (Some(fwd), Some(bwd)) => Some(BlstmCache { fwd, bwd }),
            _ => None,
        };
        (out, cache)
    }

    /// Backward pass; `y` is the layer output, `dy` its gradient (rows x 2H).
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        x: ArrayView2<'_, F>,
        seq: SeqShape,
        y: ArrayView2<'_, F>,
        cache: &BlstmCache<F>,
        dy: ArrayView2<'_, F>,
        grad: &mut Blstm<F>,
        need_dx: bool,
    ) -> Option<Array2<F>> {
        let h = self.fwd.hidden();
        let (gf, gb) = (&mut grad.fwd, &mut grad.bwd);
        let dxf = self.fwd.backward(
            x,
            seq,
            false,
            y.slice(s![.., ..h]),
            &cache.fwd,
            dy.slice(s![.., ..h]),
            gf,
            need_dx,
        );
        let dxb = self.bwd.backward(
            x,
            seq,
            true,
            y.slice(s![.., h..]),
            &cache.bwd,
            dy.slice(s![.., h..]),
            gb,
            need_dx,
        );
        match (dxf, dxb) {
            (Some(a), Some(b)) => {
                let mut d = a;
                Zip::from(&mut d).and(&b).for_each(|p, &q| *p += q);
                Some(d)
            }
            _ => None,
        }
    }
}
