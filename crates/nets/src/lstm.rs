//! LSTM and bidirectional LSTM layers with PyTorch's gate equations and gate order (i, f, g, o):
//! `i = s(W_ii x + b_ii + W_hi h + b_hi)`, `f` likewise, `g = tanh(...)`, `o = s(...)`,
//! `c' = f c + i g`, `h' = o tanh(c')`, zero initial state.
//!
//! Sequences come as a batch of `B` sequences of `T` frames in **time-major** rows (row
//! `t * B + b` is frame `t` of sequence `b`), so every time step is a contiguous block of `B`
//! rows. The input half of the gates is one GEMM over all steps; only the recurrent
//! `B x H @ H x 4H` product runs per step, into a buffer allocated before the loop.

use crate::float::Float;
use crate::par::mat_mul;
use ndarray::linalg::general_mat_mul;
use ndarray::{s, Array1, Array2, ArrayView2, Axis};

/// Sequences per batch from which the per-step recurrent products go through BLAS (every
/// BLAS thread on each product, the two directions one after the other) rather than the
/// single-threaded step kernel (the two directions at once, one per thread). Measured on a
/// 2-core AMD EPYC (Zen 1) with the Debian OpenBLAS 0.3.21, 256 cells: with 16 sequences
/// (training) BLAS is ~5% faster; with 1 sequence (inference over a whole recording) the
/// kernel is 2.7x faster.
pub const BLAS_STEP_MIN_BATCH: usize = 8;

/// The per-step product `C (+)= A B` (row-major contiguous): through BLAS for batches of
/// [`BLAS_STEP_MIN_BATCH`] or more rows, else the single-threaded kernel.
fn step_gemm<F: Float>(
    m: usize,
    k: usize,
    n: usize,
    a: &[F],
    b: &[F],
    accumulate: bool,
    c: &mut [F],
) {
    if m >= BLAS_STEP_MIN_BATCH {
        let views = (
            ArrayView2::from_shape((m, k), a),
            ArrayView2::from_shape((k, n), b),
            ndarray::ArrayViewMut2::from_shape((m, n), c),
        );
        if let (Ok(a), Ok(b), Ok(mut c)) = views {
            let beta = if accumulate { F::one() } else { F::zero() };
            general_mat_mul(F::one(), &a, &b, beta, &mut c);
            return;
        }
    }
    F::small_gemm(m, k, n, a, b, accumulate, c);
}

/// Runs `fa` and `fb` in parallel (rayon) when the batch is small enough for the step kernel
/// or BLAS is single-threaded ([`crate::set_single_threaded_blas`]), else one after the other
/// so that BLAS has every thread.
fn both<A: Send, B: Send>(
    batch: usize,
    fa: impl FnOnce() -> A + Send,
    fb: impl FnOnce() -> B + Send,
) -> (A, B) {
    if batch >= BLAS_STEP_MIN_BATCH && !crate::par::single_threaded_blas() {
        (fa(), fb())
    } else {
        rayon::join(fa, fb)
    }
}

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

    /// The input half of the gates for every row at once (one BLAS GEMM), both biases
    /// folded in: rows x 4H.
    fn project(&self, x: ArrayView2<'_, F>) -> Array2<F> {
        let bias = &self.b_ih + &self.b_hh;
        let mut gates = Array2::<F>::zeros((x.nrows(), 4 * self.hidden()));
        for mut r in gates.rows_mut() {
            r.assign(&bias);
        }
        mat_mul(
            F::one(),
            &x,
            &self.w_ih.t(),
            F::one(),
            &mut gates.view_mut(),
        );
        gates
    }

    /// The time loop of the forward pass over projected `gates` (rows x 4H, overwritten by
    /// the gate activations); the recurrent product of each step goes through [`step_gemm`].
    fn recur(
        &self,
        mut gates: Array2<F>,
        seq: SeqShape,
        reverse: bool,
        keep: bool,
    ) -> (Array2<F>, Option<LstmCache<F>>) {
        let h = self.hidden();
        let (t_len, b) = (seq.t, seq.b);
        let rows = seq.rows();
        let mut hs = Array2::<F>::zeros((rows, h));
        let mut cs = Array2::<F>::zeros((rows, h));
        let mut tcs = Array2::<F>::zeros((rows, h));
        let mut h_prev = vec![F::zero(); b * h];
        let mut c_prev = vec![F::zero(); b * h];
        // W_hh^T laid out contiguously once, so the per-step product needs no transpose.
        let w_hh_t = self.w_hh.t().as_standard_layout().into_owned();
        let (Some(w_t), Some(g_all), Some(h_all), Some(c_all), Some(tc_all)) = (
            w_hh_t.as_slice(),
            gates.as_slice_mut(),
            hs.as_slice_mut(),
            cs.as_slice_mut(),
            tcs.as_slice_mut(),
        ) else {
            // Owned arrays built above are always contiguous.
            return (Array2::zeros((rows, h)), None);
        };
        for step in 0..t_len {
            let t = if reverse { t_len - 1 - step } else { step };
            let r0 = t * b;
            let g_step = &mut g_all[r0 * 4 * h..(r0 + b) * 4 * h];
            if step > 0 {
                step_gemm(b, h, 4 * h, &h_prev, w_t, true, g_step);
            }
            for bi in 0..b {
                let g = &mut g_step[bi * 4 * h..(bi + 1) * 4 * h];
                let r = (r0 + bi) * h;
                let (c, tc, hv) = (
                    &mut c_all[r..r + h],
                    &mut tc_all[r..r + h],
                    &mut h_all[r..r + h],
                );
                let cp = &c_prev[bi * h..(bi + 1) * h];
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
            h_prev.copy_from_slice(&h_all[r0 * h..(r0 + b) * h]);
            c_prev.copy_from_slice(&c_all[r0 * h..(r0 + b) * h]);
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

    /// Runs the direction over `x` (rows x I, time-major) forwards in time, or backwards if
    /// `reverse`; returns the hidden states (rows x H) and, if `keep`, the cache.
    pub fn forward(
        &self,
        x: ArrayView2<'_, F>,
        seq: SeqShape,
        reverse: bool,
        keep: bool,
    ) -> (Array2<F>, Option<LstmCache<F>>) {
        self.recur(self.project(x), seq, reverse, keep)
    }

    /// The time loop of backpropagation through time, on the calling thread: returns the
    /// gate pre-activation gradients (rows x 4H) and the previous hidden state of every row
    /// (rows x H, zero at the first step), from which [`Lstm::param_grads`] forms the
    /// parameter and input gradients with BLAS.
    fn backprop_time(
        &self,
        seq: SeqShape,
        reverse: bool,
        hs: ArrayView2<'_, F>,
        cache: &LstmCache<F>,
        dh: ArrayView2<'_, F>,
    ) -> (Array2<F>, Array2<F>) {
        let h = self.hidden();
        let (t_len, b) = (seq.t, seq.b);
        let rows = seq.rows();
        let mut dg = Array2::<F>::zeros((rows, 4 * h));
        let mut dh_next = vec![F::zero(); b * h];
        let mut dc_next = vec![F::zero(); b * h];
        let mut h_prev_all = Array2::<F>::zeros((rows, h));
        let w_hh = self.w_hh.as_standard_layout();
        let zeros = vec![F::zero(); h];
        let one = F::one();
        let (Some(w), Some(dg_all)) = (w_hh.as_slice(), dg.as_slice_mut()) else {
            return (Array2::zeros((rows, 4 * h)), h_prev_all);
        };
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
                let cp_row = prev.map(|p| cache.c.row(p * b + bi));
                let cp: &[F] = match &cp_row {
                    Some(v) => match v.to_slice() {
                        Some(v) => v,
                        None => continue,
                    },
                    None => &zeros,
                };
                let (Some(g), Some(tc), Some(dhr)) = (
                    cache.gates.row(r).to_slice(),
                    cache.tc.row(r).to_slice(),
                    dh.row(r).to_slice(),
                ) else {
                    continue;
                };
                let dgr = &mut dg_all[r * 4 * h..(r + 1) * 4 * h];
                let dhn = &dh_next[bi * h..(bi + 1) * h];
                let dcn = &mut dc_next[bi * h..(bi + 1) * h];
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
            let dgs = &dg_all[r0 * 4 * h..(r0 + b) * 4 * h];
            step_gemm(b, 4 * h, h, dgs, w, false, &mut dh_next);
        }
        (dg, h_prev_all)
    }

    /// Parameter gradients from the gate gradients `dg` (BLAS GEMMs over all rows) into
    /// `grad`; the input gradient `dg W_ih` is added to `dx` if given.
    fn param_grads(
        &self,
        x: ArrayView2<'_, F>,
        dg: &Array2<F>,
        h_prev_all: &Array2<F>,
        grad: &mut Lstm<F>,
        dx: Option<&mut Array2<F>>,
    ) {
        let one = F::one();
        mat_mul(one, &dg.t(), &x, F::zero(), &mut grad.w_ih.view_mut());
        mat_mul(
            one,
            &dg.t(),
            &h_prev_all.view(),
            F::zero(),
            &mut grad.w_hh.view_mut(),
        );
        let db = dg.sum_axis(Axis(0));
        grad.b_ih.assign(&db);
        grad.b_hh.assign(&db);
        if let Some(dx) = dx {
            mat_mul(one, &dg.view(), &self.w_ih.view(), one, &mut dx.view_mut());
        }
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
        let (dg, h_prev_all) = self.backprop_time(seq, reverse, hs, cache, dh);
        let mut dx = need_dx.then(|| Array2::<F>::zeros((x.nrows(), x.ncols())));
        self.param_grads(x, &dg, &h_prev_all, grad, dx.as_mut());
        dx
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

    /// Forward pass: rows x I to rows x 2H. The input projections of both directions are
    /// BLAS GEMMs over all rows (every thread); then the two time loops run, at once on the
    /// single-threaded step kernel for small batches (see [`BLAS_STEP_MIN_BATCH`]).
    pub fn forward(
        &self,
        x: ArrayView2<'_, F>,
        seq: SeqShape,
        keep: bool,
    ) -> (Array2<F>, Option<BlstmCache<F>>) {
        let h = self.fwd.hidden();
        let (pf, pb) = (self.fwd.project(x), self.bwd.project(x));
        let ((hf, cf), (hb, cb)) = both(
            seq.b,
            || self.fwd.recur(pf, seq, false, keep),
            || self.bwd.recur(pb, seq, true, keep),
        );
        let mut out = Array2::<F>::zeros((seq.rows(), 2 * h));
        out.slice_mut(s![.., ..h]).assign(&hf);
        out.slice_mut(s![.., h..]).assign(&hb);
        let cache = match (cf, cb) {
            (Some(fwd), Some(bwd)) => Some(BlstmCache { fwd, bwd }),
            _ => None,
        };
        (out, cache)
    }

    /// Backward pass; `y` is the layer output, `dy` its gradient (rows x 2H). The two
    /// directions' time loops run as in the forward pass; the gradient GEMMs then use BLAS.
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
        let ((dgf, hpf), (dgb, hpb)) = both(
            seq.b,
            || {
                self.fwd.backprop_time(
                    seq,
                    false,
                    y.slice(s![.., ..h]),
                    &cache.fwd,
                    dy.slice(s![.., ..h]),
                )
            },
            || {
                self.bwd.backprop_time(
                    seq,
                    true,
                    y.slice(s![.., h..]),
                    &cache.bwd,
                    dy.slice(s![.., h..]),
                )
            },
        );
        let mut dx = need_dx.then(|| Array2::<F>::zeros((x.nrows(), x.ncols())));
        self.fwd
            .param_grads(x, &dgf, &hpf, &mut grad.fwd, dx.as_mut());
        self.bwd
            .param_grads(x, &dgb, &hpb, &mut grad.bwd, dx.as_mut());
        dx
    }
}
