//! Mel-cepstral analysis: a port of SPTK 3.x `mcep` (Newton-Raphson on the warped periodogram
//! with `freqt`, `frqtr` and `theq`), with SPTK's stopping rule and error cases.

use crate::error::{Result, SpeechError};
use realfft::{num_complex::Complex, ComplexToReal, RealFftPlanner, RealToComplex};
use std::sync::Arc;

/// Parameters of `mcep`, with SPTK's defaults except the order and alpha of the paper.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct McepConfig {
    /// Order `m`: `m + 1` coefficients c0..cm are computed.
    pub order: usize,
    /// All-pass constant alpha (0.42 approximates the mel scale at 16 kHz).
    pub alpha: f64,
    /// FFT length (the frame is zero-padded to it).
    pub fft_len: usize,
    /// First iteration at which convergence is checked (SPTK `-i`, default 2).
    pub min_iter: usize,
    /// Maximum number of iterations (SPTK `-j`, default 30).
    pub max_iter: usize,
    /// Convergence threshold on the relative change of r(0) (SPTK `-d`, default 0.001).
    pub threshold: f64,
    /// Smallest allowed |determinant| of a 2x2 block in `theq` (SPTK `-f`, default 1e-6).
    pub min_det: f64,
    /// Value added to every periodogram bin (SPTK `-e`); 0 is SPTK's default and fails on
    /// digital silence.
    pub floor: f64,
}

/// The largest FFT length [`Mcep::new`] accepts (a frame is 400 samples; 8192 is 16 times
/// SPTK's 512). Checked before anything is allocated, so a configuration read from a file
/// cannot ask for gigabytes.
pub const MAX_FFT_LEN: usize = 8192;
/// The largest mel-cepstral order [`Mcep::new`] accepts (SPTK's recipes use 12 to 60).
pub const MAX_ORDER: usize = 64;
/// The largest iteration limit [`Mcep::new`] accepts (SPTK's default is 30).
pub const MAX_ITER: usize = 1000;

impl Default for McepConfig {
    /// Order 12, alpha 0.42, FFT 512, SPTK's iteration defaults, floor 0 (exact SPTK).
    fn default() -> Self {
        Self {
            order: 12,
            alpha: 0.42,
            fft_len: 512,
            min_iter: 2,
            max_iter: 30,
            threshold: 1e-3,
            min_det: 1e-6,
            floor: 0.0,
        }
    }
}

/// How an analysis ended (SPTK reports non-convergence only as a return code).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct McepStatus {
    /// Iterations run.
    pub iterations: usize,
    /// Whether the stopping rule was met before `max_iter`.
    pub converged: bool,
}

/// The linear maps of one configuration, tabulated once (by running SPTK's own recursions
/// and the FFTs on unit vectors) and applied as matrix-vector products.
///
/// Every step of SPTK's Newton iteration between the two nonlinear ones (`exp` of the model
/// spectrum, the solve) is linear, so each chain collapses into one matrix:
/// - `spec`: mel-cepstrum -> `freqt(-alpha)` -> `Re FFT` = the log-magnitude model spectrum
///   on bins `0..=N/2` ((N/2 + 1) x (m + 1), stored column by column);
/// - `corr`: spectrum ratio on bins `0..=N/2` -> inverse FFT -> `frqtr(alpha)` = the warped
///   autocorrelation r(0..2m) ((2m + 1) x (N/2 + 1), row by row);
/// - `to_mel`: the initial `freqt(alpha)` of the linear cepstrum ((m + 1) x (N/2 + 1)).
///
/// The maps are the same as SPTK's; only the order of the floating-point sums changes (the
/// reference tests agree with pysptk to about 1e-13).
#[derive(Debug)]
struct WarpTables {
    to_mel: Vec<f64>,
    spec: Vec<f64>,
    corr: Vec<f64>,
}

/// Frames that [`Mcep::analyse_many`] iterates side by side: each load of a warping table
/// serves all of them (the tables, 78 KiB together, do not fit a 32 KiB L1 cache, so one frame
/// at a time is bound by cache bandwidth, not arithmetic).
const SLOTS: usize = 4;
// `by_count!` (lib.rs) hands the kernels groups of up to four vectors.
const _: () = assert!(SLOTS <= 4);

/// Marks a slot of [`Slots`] that holds no frame.
const FREE: usize = usize::MAX;

/// The frames in flight in [`Mcep::analyse_many`]: which frame each slot holds ([`FREE`] for
/// none), its iteration count and last convergence measure, the next frame to start, and the
/// first frame that failed.
struct Slots {
    frame_of: [usize; SLOTS],
    iter: [usize; SLOTS],
    s: [f64; SLOTS],
    next: usize,
    failed: Option<(usize, SpeechError)>,
}

impl Slots {
    /// All slots free, no frame started.
    fn new() -> Self {
        Self {
            frame_of: [FREE; SLOTS],
            iter: [0; SLOTS],
            s: [0.0; SLOTS],
            next: 0,
            failed: None,
        }
    }

    /// Records frame `t`'s error unless an earlier frame's is recorded already.
    fn fail(&mut self, t: usize, e: SpeechError) {
        if self.failed.as_ref().is_none_or(|(f, _)| t < *f) {
            self.failed = Some((t, e));
        }
    }

    /// The slots holding a frame, in slot order: the first `n` entries of the array.
    fn active(&self) -> ([usize; SLOTS], usize) {
        let mut active = [0usize; SLOTS];
        let mut n_active = 0;
        for (k, &t) in self.frame_of.iter().enumerate() {
            if t != FREE {
                active[n_active] = k;
                n_active += 1;
            }
        }
        (active, n_active)
    }
}

/// Four values of `v` from `k` as a `wide::f64x4`.
#[inline(always)]
fn load4(v: &[f64], k: usize) -> wide::f64x4 {
    wide::f64x4::new([v[k], v[k + 1], v[k + 2], v[k + 3]])
}

/// `out[i * ostride + ooff + r] = (M x_i)[r]` for each `i` in `idx`, where `M` is row-major
/// with rows of `n` and `x_i = xs[i * n..][..n]`: each row of `M` is loaded once for all the
/// vectors. AVX2+FMA intrinsics where the CPU has them (`simd.rs`), else `wide`.
fn rows_many(
    m: &[f64],
    n: usize,
    xs: &[f64],
    idx: &[usize],
    out: &mut [f64],
    ostride: usize,
    ooff: usize,
) {
    #[cfg(target_arch = "x86_64")]
    if crate::simd::rows_many(m, n, xs, idx, out, ostride, ooff) {
        return;
    }
    rows_many_portable(m, n, xs, idx, out, ostride, ooff);
}

/// [`rows_many`] on `wide` vectors, for CPUs without AVX2+FMA (and the tests).
fn rows_many_portable(
    m: &[f64],
    n: usize,
    xs: &[f64],
    idx: &[usize],
    out: &mut [f64],
    ostride: usize,
    ooff: usize,
) {
    by_count!(idx, |g| rows_kernel(m, n, xs, g, out, ostride, ooff));
}

/// The body of [`rows_many`] for `N` vectors. Per vector the sums run in the same order
/// whatever `N` is (four lanes, the lanes pairwise, then the tail), so a frame's result does
/// not depend on which frames share its pass.
#[inline(always)]
fn rows_kernel<const N: usize>(
    m: &[f64],
    n: usize,
    xs: &[f64],
    idx: [usize; N],
    out: &mut [f64],
    ostride: usize,
    ooff: usize,
) {
    if n == 0 {
        return;
    }
    let x: [&[f64]; N] = std::array::from_fn(|s| &xs[idx[s] * n..idx[s] * n + n]);
    let main = n / 4 * 4;
    for (r, row) in m.chunks_exact(n).enumerate() {
        let mut acc = [wide::f64x4::ZERO; N];
        for k in (0..main).step_by(4) {
            let t = load4(row, k);
            for (a, xv) in acc.iter_mut().zip(x) {
                *a += t * load4(xv, k);
            }
        }
        for ((a, xv), &i) in acc.iter().zip(x).zip(&idx) {
            let l = a.to_array();
            out[i * ostride + ooff + r] =
                ((l[0] + l[1]) + (l[2] + l[3])) + tail_dot(&row[main..], &xv[main..]);
        }
    }
}

/// A plain dot product of the few values left after the lane blocks.
#[inline(always)]
fn tail_dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(p, q)| p * q).sum()
}

/// `out[i * h..][..h] = M x_i` for each `i` in `idx`, where `M` is `h` x `xs_len` stored
/// column by column (short rows, long columns) and `x_i = xs[i * xs_len..][..xs_len]`: four
/// outputs of every vector stay in registers while the columns stream past, so each table
/// entry is loaded once per pass and each output written once. AVX2+FMA intrinsics where the
/// CPU has them (`simd.rs`), else `wide`.
fn cols_many(m: &[f64], h: usize, xs: &[f64], xs_len: usize, idx: &[usize], out: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if crate::simd::cols_many(m, h, xs, xs_len, idx, out) {
        return;
    }
    cols_many_portable(m, h, xs, xs_len, idx, out);
}

/// [`cols_many`] on `wide` vectors, for CPUs without AVX2+FMA (and the tests).
fn cols_many_portable(
    m: &[f64],
    h: usize,
    xs: &[f64],
    xs_len: usize,
    idx: &[usize],
    out: &mut [f64],
) {
    by_count!(idx, |g| cols_kernel(m, h, xs, xs_len, g, out));
}

/// The body of [`cols_many`] for `N` vectors (per vector, the same sums in the same order).
#[inline(always)]
fn cols_kernel<const N: usize>(
    m: &[f64],
    h: usize,
    xs: &[f64],
    xs_len: usize,
    idx: [usize; N],
    out: &mut [f64],
) {
    if h == 0 {
        return;
    }
    let x: [&[f64]; N] = std::array::from_fn(|s| &xs[idx[s] * xs_len..idx[s] * xs_len + xs_len]);
    let main = h / 4 * 4;
    for i in (0..main).step_by(4) {
        let mut acc = [wide::f64x4::ZERO; N];
        for (kk, col) in m.chunks_exact(h).enumerate() {
            let t = load4(col, i);
            for (a, xv) in acc.iter_mut().zip(x) {
                *a += t * wide::f64x4::splat(xv[kk]);
            }
        }
        for (a, &v) in acc.iter().zip(&idx) {
            out[v * h + i..v * h + i + 4].copy_from_slice(&a.to_array());
        }
    }
    for i in main..h {
        for (xv, &v) in x.iter().zip(&idx) {
            out[v * h + i] = m
                .chunks_exact(h)
                .zip(*xv)
                .map(|(col, &xk)| col[i] * xk)
                .sum();
        }
    }
}

/// `exp(x)` for `|x| <= 700` in a branch-free form the compiler vectorises: `x = k ln 2 + r`
/// (Cody-Waite, two-part ln 2), `exp(r)` by its Taylor series to degree 13 (truncation error
/// below 1e-17 for `|r| <= ln 2 / 2`), `2^k` by building the exponent bits.
#[inline(always)]
fn exp_lane<const FMA: bool>(x: f64) -> f64 {
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    const LN2_HI: f64 = 0.693_145_751_953_125;
    const LN2_LO: f64 = 1.428_606_820_309_417_2e-6;
    const SHIFTER: f64 = 6_755_399_441_055_744.0; // 1.5 * 2^52: rounds to an integer
    let x = x.clamp(-700.0, 700.0);
    let t = x * LOG2E + SHIFTER;
    let kf = t - SHIFTER;
    let r = (x - kf * LN2_HI) - kf * LN2_LO;
    // The Taylor polynomial of degree 13 by Estrin's scheme (pairs, then powers r^2, r^4,
    // r^8): the loop over bins is bound by this chain's latency, which Horner's rule makes 13
    // multiply-adds deep and this makes 6.
    let f = madd::<FMA>;
    let r2 = r * r;
    let r4 = r2 * r2;
    let r8 = r4 * r4;
    let q0 = r + 1.0;
    let q1 = f(r, 1.0 / 6.0, 0.5);
    let q2 = f(r, 1.0 / 120.0, 1.0 / 24.0);
    let q3 = f(r, 1.0 / 5_040.0, 1.0 / 720.0);
    let q4 = f(r, 1.0 / 362_880.0, 1.0 / 40_320.0);
    let q5 = f(r, 1.0 / 39_916_800.0, 1.0 / 3_628_800.0);
    let q6 = f(r, 1.0 / 6_227_020_800.0, 1.0 / 479_001_600.0);
    let s0 = f(q1, r2, q0);
    let s1 = f(q3, r2, q2);
    let s2 = f(q5, r2, q4);
    let u0 = f(s1, r4, s0);
    let u1 = f(q6, r4, s2);
    let p = f(u1, r8, u0);
    // The low bits of t hold k (two's complement); add the bias and move it to the exponent.
    let k = t.to_bits().wrapping_sub(SHIFTER.to_bits()) as i64;
    let scale = f64::from_bits(((k + 1023) as u64) << 52);
    p * scale
}

/// `ln(x)` for positive normal `x` in a branch-free, vectorisable form: `x = m 2^e` with
/// `m` in `[sqrt(1/2), sqrt(2))`, `ln m = 2 atanh(s)`, `s = (m - 1) / (m + 1)`, the odd series
/// to `s^23` (truncation error below 1e-19 for `|s| <= 0.172`).
#[inline(always)]
fn ln_lane<const FMA: bool>(x: f64) -> f64 {
    const MANT: u64 = (1u64 << 52) - 1;
    let bits = x.to_bits();
    let e = ((bits >> 52) & 0x7ff) as i64 - 1023;
    let m = f64::from_bits((bits & MANT) | (1023u64 << 52));
    let big = m > std::f64::consts::SQRT_2;
    let m = if big { m * 0.5 } else { m };
    let e = (e + i64::from(big)) as f64;
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let mut p: f64 = 1.0 / 23.0;
    for c in [
        1.0 / 21.0,
        1.0 / 19.0,
        1.0 / 17.0,
        1.0 / 15.0,
        1.0 / 13.0,
        1.0 / 11.0,
        1.0 / 9.0,
        1.0 / 7.0,
        1.0 / 5.0,
        1.0 / 3.0,
        1.0,
    ] {
        p = madd::<FMA>(p, s2, c);
    }
    e * std::f64::consts::LN_2 + 2.0 * s * p
}

/// `out_i = ln(x_i)`: the vector form for positive normal values, libm otherwise.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn ln_slice(x: &[f64], out: &mut [f64]) {
    if multiversion::target::target_cfg_f!(target_feature = "fma") {
        for (o, &v) in out.iter_mut().zip(x) {
            *o = ln_lane::<true>(v);
        }
    } else {
        for (o, &v) in out.iter_mut().zip(x) {
            *o = ln_lane::<false>(v);
        }
    }
    for (o, &v) in out.iter_mut().zip(x) {
        if !(f64::MIN_POSITIVE..f64::INFINITY).contains(&v) {
            *o = v.ln();
        }
    }
}

/// `ratio_i = P_i / exp(2 e_i)`, computed as `P_i exp(-2 e_i)` (a multiply, not a divide),
/// vectorised by the compiler (AVX2+FMA where available).
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn spectrum_ratio(period: &[f64], e: &[f64], ratio: &mut [f64]) {
    if multiversion::target::target_cfg_f!(target_feature = "fma") {
        for ((r, &p), &x) in ratio.iter_mut().zip(period).zip(e) {
            *r = p * exp_lane::<true>(-(x + x));
        }
    } else {
        for ((r, &p), &x) in ratio.iter_mut().zip(period).zip(e) {
            *r = p * exp_lane::<false>(-(x + x));
        }
    }
}

/// `a b + c`, fused where the caller was compiled with FMA (one rounding), else a multiply
/// and an add (`mul_add` without hardware FMA would call libm's slow software fma).
#[inline(always)]
fn madd<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// `Re FFT` (bins `0..=N/2`) of a real sequence given by its first values, zeros after.
fn fft_re(
    plan: &Arc<dyn RealToComplex<f64>>,
    x: &[f64],
    buf: &mut [f64],
    spec: &mut [Complex<f64>],
    scratch: &mut [Complex<f64>],
    out: &mut [f64],
) -> Result<()> {
    buf.iter_mut().for_each(|v| *v = 0.0);
    buf[..x.len()].copy_from_slice(x);
    plan.process_with_scratch(buf, spec, scratch)
        .map_err(|e| SpeechError::Fft(e.to_string()))?;
    for (o, s) in out.iter_mut().zip(spec.iter()) {
        *o = s.re;
    }
    Ok(())
}

/// `(1/N) sum_i x_i cos(2 pi i k / N)` for a real even sequence given by bins `0..=N/2`.
fn inverse_even(
    plan: &Arc<dyn ComplexToReal<f64>>,
    half: &[f64],
    spec: &mut [Complex<f64>],
    buf: &mut [f64],
    scratch: &mut [Complex<f64>],
    out: &mut [f64],
) -> Result<()> {
    let n = buf.len() as f64;
    for (s, &v) in spec.iter_mut().zip(half) {
        *s = Complex::new(v, 0.0);
    }
    plan.process_with_scratch(spec, buf, scratch)
        .map_err(|e| SpeechError::Fft(e.to_string()))?;
    for (o, &v) in out.iter_mut().zip(buf.iter()) {
        *o = v / n;
    }
    Ok(())
}

impl WarpTables {
    fn new(
        cfg: &McepConfig,
        fwd: &Arc<dyn RealToComplex<f64>>,
        inv: &Arc<dyn ComplexToReal<f64>>,
    ) -> Result<Self> {
        let m1 = cfg.order + 1;
        let h1 = cfg.fft_len / 2 + 1;
        let r1 = 2 * cfg.order + 1;
        let a = cfg.alpha;
        let mut buf = fwd.make_input_vec();
        let mut spec = fwd.make_output_vec();
        let mut sf = fwd.make_scratch_vec();
        let mut si = inv.make_scratch_vec();
        // to_mel: freqt(alpha) of unit linear cepstra.
        let mut to_mel = vec![0.0; m1 * h1];
        let mut unit = vec![0.0; h1];
        let mut col_m = vec![0.0; m1];
        for k in 0..h1 {
            unit.iter_mut().for_each(|v| *v = 0.0);
            unit[k] = 1.0;
            freqt(&unit, &mut col_m, a);
            for i in 0..m1 {
                to_mel[i * h1 + k] = col_m[i];
            }
        }
        // spec: Re FFT(freqt(-alpha) e_k), column k contiguous.
        let mut spec_t = vec![0.0; h1 * m1];
        let mut unit_m = vec![0.0; m1];
        let mut lin = vec![0.0; h1];
        for k in 0..m1 {
            unit_m.iter_mut().for_each(|v| *v = 0.0);
            unit_m[k] = 1.0;
            freqt(&unit_m, &mut lin, -a);
            let col = &mut spec_t[k * h1..(k + 1) * h1];
            fft_re(fwd, &lin, &mut buf, &mut spec, &mut sf, col)?;
        }
        // corr: frqtr(alpha)(inverse_even(e_i)), stored row by row.
        let mut corr = vec![0.0; r1 * h1];
        let mut r = vec![0.0; h1];
        let mut col_r = vec![0.0; r1];
        let mut full = vec![0.0; cfg.fft_len];
        for i in 0..h1 {
            unit.iter_mut().for_each(|v| *v = 0.0);
            unit[i] = 1.0;
            inverse_even(inv, &unit, &mut spec, &mut full, &mut si, &mut r)?;
            frqtr(&r, &mut col_r, a);
            for k in 0..r1 {
                corr[k * h1 + i] = col_r[k];
            }
        }
        Ok(Self {
            to_mel,
            spec: spec_t,
            corr,
        })
    }
}

/// A reusable mel-cepstrum analyser: FFT plans, the linear warping maps and scratch buffers.
/// Cloning shares the plans and tables, so one analyser per thread is cheap.
#[derive(Clone)]
pub struct Mcep {
    cfg: McepConfig,
    tables: Arc<WarpTables>,
    fwd: Arc<dyn RealToComplex<f64>>,
    inv: Arc<dyn ComplexToReal<f64>>,
    buf: Vec<f64>,
    spec: Vec<Complex<f64>>,
    scratch_f: Vec<Complex<f64>>,
    scratch_i: Vec<Complex<f64>>,
    work: Work,
}

/// Per-analysis buffers, allocated once per analyser; the per-frame ones hold [`SLOTS`]
/// frames side by side.
#[derive(Clone)]
struct Work {
    logp: Vec<f64>,
    c: Vec<f64>,
    al: Vec<f64>,
    tt: Vec<f64>,
    hh: Vec<f64>,
    b: Vec<f64>,
    d: Vec<f64>,
    theq: Theq,
    /// Periodogram of each slot's frame (bins 0..=N/2).
    period: Vec<f64>,
    /// Current mel-cepstrum estimate of each slot.
    mc: Vec<f64>,
    /// Log-magnitude model spectrum of each slot.
    re: Vec<f64>,
    /// Periodogram over model power spectrum of each slot.
    ratio: Vec<f64>,
    /// Warped autocorrelation r(0..2m) of each slot.
    rk: Vec<f64>,
}

impl Work {
    fn new(m: usize, half: usize, a: f64) -> Self {
        // 1, (-a), (-a)^2, ..., (-a)^m
        let mut al = vec![1.0; m + 1];
        for i in 1..=m {
            al[i] = -a * al[i - 1];
        }
        Self {
            logp: vec![0.0; half + 1],
            c: vec![0.0; half + 1],
            al,
            tt: vec![0.0; m + 1],
            hh: vec![0.0; 2 * m + 1],
            b: vec![0.0; m + 1],
            d: vec![0.0; m + 1],
            theq: Theq::new(m + 1),
            period: vec![0.0; SLOTS * (half + 1)],
            mc: vec![0.0; SLOTS * (m + 1)],
            re: vec![0.0; SLOTS * (half + 1)],
            ratio: vec![0.0; SLOTS * (half + 1)],
            rk: vec![0.0; SLOTS * (2 * m + 1)],
        }
    }

    /// The Newton update of slot `k` from its r(0..2m): solve `(T + H) d = r - (-a)^i` by
    /// `theq`, then `mc += d`.
    fn newton_step(&mut self, k: usize, m: usize, min_det: f64, iteration: usize) -> Result<()> {
        let r1 = 2 * m + 1;
        let rk = &self.rk[k * r1..(k + 1) * r1];
        for i in 0..=m {
            self.b[i] = rk[i] - self.al[i];
        }
        self.hh.copy_from_slice(rk);
        for i in (0..r1).step_by(2) {
            self.hh[i] -= rk[0];
        }
        self.tt.copy_from_slice(&rk[..=m]);
        for i in (2..=m).step_by(2) {
            self.tt[i] += rk[0];
        }
        self.tt[0] += rk[0];
        self.theq
            .solve(&self.tt, &self.hh, &self.b, &mut self.d, min_det, iteration)?;
        for (c, d) in self.mc[k * (m + 1)..(k + 1) * (m + 1)]
            .iter_mut()
            .zip(&self.d)
        {
            *c += d;
        }
        Ok(())
    }
}

impl std::fmt::Debug for Mcep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mcep").field("cfg", &self.cfg).finish()
    }
}

impl Mcep {
    /// Plans an analyser.
    ///
    /// # Errors
    /// An order above [`MAX_ORDER`], an FFT length above [`MAX_FFT_LEN`], not even or smaller
    /// than `2 (order + 1)`, |alpha| >= 1, `max_iter` above [`MAX_ITER`], or
    /// iteration limits with `min_iter > max_iter` or `max_iter == 0`, a negative floor or
    /// threshold.
    pub fn new(cfg: McepConfig) -> Result<Self> {
        let bad = |name: &'static str, value: String, why: &'static str| {
            Err(SpeechError::Parameter { name, value, why })
        };
        if cfg.order > MAX_ORDER {
            return bad(
                "order",
                cfg.order.to_string(),
                "must be at most 64 (MAX_ORDER)",
            );
        }
        if cfg.fft_len > MAX_FFT_LEN {
            return bad(
                "fft_len",
                cfg.fft_len.to_string(),
                "must be at most 8192 (MAX_FFT_LEN)",
            );
        }
        if cfg.max_iter > MAX_ITER {
            return bad(
                "max_iter",
                cfg.max_iter.to_string(),
                "must be at most 1000 (MAX_ITER)",
            );
        }
        let least = cfg.order.checked_add(1).and_then(|n| n.checked_mul(2));
        if least.is_none_or(|least| cfg.fft_len < least) || !cfg.fft_len.is_multiple_of(2) {
            return bad(
                "fft_len",
                cfg.fft_len.to_string(),
                "must be even and >= 2 (order + 1)",
            );
        }
        if cfg.alpha.is_nan() || cfg.alpha.abs() >= 1.0 {
            return bad("alpha", cfg.alpha.to_string(), "must satisfy |alpha| < 1");
        }
        if cfg.max_iter == 0 || cfg.min_iter > cfg.max_iter {
            return bad(
                "max_iter",
                cfg.max_iter.to_string(),
                "must be >= 1 and >= min_iter",
            );
        }
        if !(cfg.floor >= 0.0 && cfg.floor.is_finite()) {
            return bad(
                "floor",
                cfg.floor.to_string(),
                "the periodogram floor must be finite and >= 0",
            );
        }
        if cfg.threshold.is_nan() || cfg.threshold < 0.0 {
            return bad("threshold", cfg.threshold.to_string(), "must be >= 0");
        }
        let mut planner = RealFftPlanner::<f64>::new();
        let fwd = planner.plan_fft_forward(cfg.fft_len);
        let inv = planner.plan_fft_inverse(cfg.fft_len);
        let scratch_f = fwd.make_scratch_vec();
        let scratch_i = inv.make_scratch_vec();
        let (fwd_c, inv_c) = (Arc::clone(&fwd), Arc::clone(&inv));
        Ok(Self {
            cfg,
            buf: fwd.make_input_vec(),
            spec: fwd.make_output_vec(),
            fwd,
            inv,
            scratch_f,
            scratch_i,
            work: Work::new(cfg.order, cfg.fft_len / 2, cfg.alpha),
            tables: Arc::new(WarpTables::new(&cfg, &fwd_c, &inv_c)?),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &McepConfig {
        &self.cfg
    }

    /// Mel-cepstrum c0..cm of one windowed frame (`frame.len() <= fft_len`, zero-padded),
    /// written to `mc` (length `order + 1`).
    ///
    /// # Errors
    /// A frame longer than the FFT, a wrong `mc` length, a periodogram bin that is exactly 0
    /// (SPTK: "periodogram has '0'"; set a floor), or a singular 2x2 block in `theq`.
    pub fn analyse(&mut self, frame: &[f64], mc: &mut [f64]) -> Result<McepStatus> {
        let mut status = [McepStatus::default()];
        self.analyse_many(frame, frame.len(), mc, &mut status)
            .map_err(|(_, e)| e)?;
        Ok(status[0])
    }

    /// Mel-cepstra of many windowed frames at once: `frames` holds `status.len()` frames of
    /// `frame_len` samples each, one after the other; frame `t`'s c0..cm go to
    /// `mc[t * (order + 1)..][..order + 1]` and its status to `status[t]`.
    ///
    /// The result of every frame is exactly what [`Mcep::analyse`] gives it: frames are
    /// iterated side by side (four at a time, a finished frame's place taken by the next)
    /// only to share the loads of the warping tables, and each frame's sums run in the same
    /// order either way.
    ///
    /// # Errors
    /// The index of the first failing frame with its error (as for [`Mcep::analyse`]), or
    /// index 0 with a parameter error for mismatched lengths. On error the contents of `mc`
    /// and `status` are unspecified.
    pub fn analyse_many(
        &mut self,
        frames: &[f64],
        frame_len: usize,
        mc: &mut [f64],
        status: &mut [McepStatus],
    ) -> std::result::Result<(), (usize, SpeechError)> {
        let count = status.len();
        self.check_many(frames, frame_len, mc, count)?;
        let mut slots = Slots::new();
        loop {
            self.fill_slots(&mut slots, frames, frame_len, count);
            let (active, n_active) = slots.active();
            if n_active == 0 {
                break;
            }
            self.iterate_slots(&mut slots, &active[..n_active], mc, status);
        }
        match slots.failed {
            Some(f) => Err(f),
            None => Ok(()),
        }
    }

    /// Checks the lengths [`Mcep::analyse_many`] is given for `count` frames; a mismatch is
    /// a parameter error with index 0.
    fn check_many(
        &self,
        frames: &[f64],
        frame_len: usize,
        mc: &[f64],
        count: usize,
    ) -> std::result::Result<(), (usize, SpeechError)> {
        let m1 = self.cfg.order + 1;
        let param = |name: &'static str, value: usize, why: &'static str| {
            Err((
                0,
                SpeechError::Parameter {
                    name,
                    value: value.to_string(),
                    why,
                },
            ))
        };
        if frame_len > self.cfg.fft_len {
            return param("frame length", frame_len, "must not exceed the FFT length");
        }
        if frames.len() != count * frame_len {
            return param(
                "frames length",
                frames.len(),
                "must be the number of frames times the frame length",
            );
        }
        if mc.len() != count * m1 {
            return param("mc length", mc.len(), "must be (order + 1) per frame");
        }
        Ok(())
    }

    /// Gives every free slot the next of the `count` frames (none after a failure: later
    /// frames cannot be the first to fail, but the frames in flight still can).
    fn fill_slots(&mut self, slots: &mut Slots, frames: &[f64], frame_len: usize, count: usize) {
        for k in 0..SLOTS {
            while slots.frame_of[k] == FREE && slots.failed.is_none() && slots.next < count {
                let t = slots.next;
                slots.next += 1;
                match self.start(k, &frames[t * frame_len..(t + 1) * frame_len]) {
                    Ok(s0) => {
                        slots.frame_of[k] = t;
                        slots.iter[k] = 0;
                        slots.s[k] = s0;
                    }
                    Err(e) => slots.fail(t, e),
                }
            }
        }
    }

    /// One iteration of every frame in the `active` slots: the convergence test on r(0), then
    /// a Newton step for those that go on; a finished frame's mel-cepstrum and status are
    /// written to `mc` and `status` and its slot freed.
    fn iterate_slots(
        &mut self,
        slots: &mut Slots,
        active: &[usize],
        mc: &mut [f64],
        status: &mut [McepStatus],
    ) {
        let m = self.cfg.order;
        let (m1, h1, r1) = (m + 1, self.cfg.fft_len / 2 + 1, 2 * m + 1);
        let tables = &*self.tables;
        let w = &mut self.work;
        // Log-magnitude model spectrum of the current estimates, the ratios P / |H|^2, and
        // their warped autocorrelation r(0) (freqt, FFT, IFFT and frqtr as two matrices).
        cols_many(&tables.spec, h1, &w.mc, m1, active, &mut w.re);
        for &k in active {
            let b = k * h1..(k + 1) * h1;
            spectrum_ratio(&w.period[b.clone()], &w.re[b.clone()], &mut w.ratio[b]);
        }
        rows_many(&tables.corr[..h1], h1, &w.ratio, active, &mut w.rk, r1, 0);
        // r(0) decides convergence (SPTK's rule); the other 2m orders only if we go on.
        let mut go = [0usize; SLOTS];
        let mut n_go = 0;
        for &k in active {
            slots.iter[k] += 1;
            let (j, t) = (slots.iter[k], w.rk[k * r1]);
            if j >= self.cfg.min_iter {
                if ((t - slots.s[k]) / t).abs() < self.cfg.threshold {
                    let f = slots.frame_of[k];
                    mc[f * m1..(f + 1) * m1].copy_from_slice(&w.mc[k * m1..(k + 1) * m1]);
                    status[f] = McepStatus {
                        iterations: j,
                        converged: true,
                    };
                    slots.frame_of[k] = FREE;
                    continue;
                }
                slots.s[k] = t;
            }
            go[n_go] = k;
            n_go += 1;
        }
        let go = &go[..n_go];
        rows_many(&tables.corr[h1..], h1, &w.ratio, go, &mut w.rk, r1, 1);
        for &k in go {
            let (f, j) = (slots.frame_of[k], slots.iter[k]);
            if let Err(e) = w.newton_step(k, m, self.cfg.min_det, j) {
                slots.fail(f, e);
                slots.frame_of[k] = FREE;
            } else if j == self.cfg.max_iter {
                mc[f * m1..(f + 1) * m1].copy_from_slice(&w.mc[k * m1..(k + 1) * m1]);
                status[f] = McepStatus {
                    iterations: j,
                    converged: false,
                };
                slots.frame_of[k] = FREE;
            }
        }
    }

    /// Puts a frame into slot `k`: its periodogram and the initial estimate (the IFFT of the
    /// log periodogram with c[0] and c[N/2] halved, warped by `freqt(alpha)`). Returns c[0]
    /// of the linear cepstrum, SPTK's first value of the convergence measure.
    fn start(&mut self, k: usize, frame: &[f64]) -> Result<f64> {
        let m1 = self.cfg.order + 1;
        let f2 = self.cfg.fft_len / 2;
        let h1 = f2 + 1;
        // Periodogram |X|^2 + eps on bins 0..=N/2 (the rest mirrors them).
        self.buf[..frame.len()].copy_from_slice(frame);
        self.buf[frame.len()..].iter_mut().for_each(|v| *v = 0.0);
        self.fwd
            .process_with_scratch(&mut self.buf, &mut self.spec, &mut self.scratch_f)
            .map_err(|e| SpeechError::Fft(e.to_string()))?;
        let w = &mut self.work;
        let period = &mut w.period[k * h1..(k + 1) * h1];
        for (p, s) in period.iter_mut().zip(&self.spec) {
            *p = s.re * s.re + s.im * s.im + self.cfg.floor;
        }
        if let Some(bin) = period.iter().position(|&p| p == 0.0) {
            return Err(SpeechError::ZeroPeriodogram { bin });
        }
        ln_slice(period, &mut w.logp);
        inverse_even(
            &self.inv,
            &w.logp,
            &mut self.spec,
            &mut self.buf,
            &mut self.scratch_i,
            &mut w.c,
        )?;
        w.c[0] /= 2.0;
        w.c[f2] /= 2.0;
        rows_many(&self.tables.to_mel, h1, &w.c, &[0], &mut w.d, m1, 0);
        w.mc[k * m1..(k + 1) * m1].copy_from_slice(&w.d);
        Ok(w.c[0])
    }
}

/// SPTK `freqt`: frequency transformation of cepstrum `c1` (orders 0..m1) to `c2`
/// (orders 0..m2) with all-pass constant `a`.
pub fn freqt(c1: &[f64], c2: &mut [f64], a: f64) {
    let m2 = c2.len() - 1;
    let b = 1.0 - a * a;
    let mut g = vec![0.0; m2 + 1];
    let mut d = vec![0.0; m2 + 1];
    for i in (0..c1.len()).rev() {
        d[0] = g[0];
        g[0] = c1[i] + a * d[0];
        if m2 >= 1 {
            d[1] = g[1];
            g[1] = b * d[0] + a * d[1];
        }
        for j in 2..=m2 {
            d[j] = g[j];
            g[j] = d[j - 1] + a * (d[j] - g[j - 1]);
        }
    }
    c2.copy_from_slice(&g);
}

/// SPTK `frqtr` (inside `mcep.c`): the transformation that maps the autocorrelation-like
/// sequence `c1` (orders 0..m1) to the warped domain `c2` (orders 0..m2).
pub fn frqtr(c1: &[f64], c2: &mut [f64], a: f64) {
    let m2 = c2.len() - 1;
    let mut g = vec![0.0; m2 + 1];
    let mut d = vec![0.0; m2 + 1];
    for i in (0..c1.len()).rev() {
        d[0] = g[0];
        g[0] = c1[i];
        for j in 1..=m2 {
            d[j] = g[j];
            g[j] = d[j - 1] + a * (d[j] - g[j - 1]);
        }
    }
    c2.copy_from_slice(&g);
}

/// SPTK `theq`: solves `(T + H) a = b` for a symmetric Toeplitz `T` (first row `t`) plus a
/// Hankel `H` (`h[i + j]`), by the 2x2-block Levinson recursion of Merchant & Parks (1982),
/// failing where a 2x2 block is (nearly) singular, as SPTK does.
#[derive(Clone)]
struct Theq {
    n: usize,
    r: Vec<[f64; 4]>,
    x: Vec<[f64; 4]>,
    xx: Vec<[f64; 4]>,
    p: Vec<[f64; 2]>,
}

fn mv_mul(x: &[f64; 4], y: &[f64; 2]) -> [f64; 2] {
    [x[0] * y[0] + x[1] * y[1], x[2] * y[0] + x[3] * y[1]]
}

fn mm_mul(x: &[f64; 4], y: &[f64; 4]) -> [f64; 4] {
    [
        x[0] * y[0] + x[1] * y[2],
        x[0] * y[1] + x[1] * y[3],
        x[2] * y[0] + x[3] * y[2],
        x[2] * y[1] + x[3] * y[3],
    ]
}

fn crstrns(y: &[f64; 4]) -> [f64; 4] {
    [y[3], y[2], y[1], y[0]]
}

impl Theq {
    fn new(n: usize) -> Self {
        Self {
            n,
            r: vec![[0.0; 4]; n],
            x: vec![[0.0; 4]; n],
            xx: vec![[0.0; 4]; n],
            p: vec![[0.0; 2]; n],
        }
    }

    fn inverse(y: &[f64; 4], eps: f64, iteration: usize) -> Result<[f64; 4]> {
        let det = y[0] * y[3] - y[1] * y[2];
        if det.abs() <= eps {
            return Err(SpeechError::SingularTheq { det, iteration });
        }
        Ok([y[3] / det, -y[1] / det, -y[2] / det, y[0] / det])
    }

    fn solve(
        &mut self,
        t: &[f64],
        h: &[f64],
        b: &[f64],
        out: &mut [f64],
        eps: f64,
        iteration: usize,
    ) -> Result<()> {
        let n = self.n;
        for i in 0..n {
            self.r[i] = [t[i], h[n - 1 + i], h[n - 1 - i], t[i]];
            self.x[i] = [0.0; 4];
            self.xx[i] = [0.0; 4];
            self.p[i] = [0.0; 2];
        }
        self.x[0] = [1.0, 0.0, 0.0, 1.0];
        let inv0 = Self::inverse(&self.r[0], eps, iteration)?;
        self.p[0] = mv_mul(&inv0, &[b[0], b[n - 1]]);
        let mut vx = self.r[0];
        for i in 1..n {
            // ex = sum_j r[i-j] x[j];  ep = sum_j r[i-j] p[j]
            let mut ex = [0.0; 4];
            let mut ep = [0.0; 2];
            for j in 0..i {
                let tm = mm_mul(&self.r[i - j], &self.x[j]);
                for k in 0..4 {
                    ex[k] += tm[k];
                }
                let tv = mv_mul(&self.r[i - j], &self.p[j]);
                ep[0] += tv[0];
                ep[1] += tv[1];
            }
            let s = Self::inverse(&crstrns(&vx), eps, iteration)?;
            let bx = mm_mul(&s, &ex);
            for j in 1..i {
                let sm = mm_mul(&crstrns(&self.xx[i - j]), &bx);
                for k in 0..4 {
                    self.x[j][k] -= sm[k];
                }
            }
            for j in 1..i {
                self.xx[j] = self.x[j];
            }
            let nb = [-bx[0], -bx[1], -bx[2], -bx[3]];
            self.x[i] = nb;
            self.xx[i] = nb;
            let sv = mm_mul(&crstrns(&ex), &bx);
            for k in 0..4 {
                vx[k] -= sv[k];
            }
            let tg = [b[i] - ep[0], b[n - 1 - i] - ep[1]];
            let u = Self::inverse(&crstrns(&vx), eps, iteration)?;
            let g = mv_mul(&u, &tg);
            for j in 0..i {
                let sp = mv_mul(&crstrns(&self.x[i - j]), &g);
                self.p[j][0] += sp[0];
                self.p[j][1] += sp[1];
            }
            self.p[i] = g;
        }
        for i in 0..n {
            out[i] = self.p[i][0];
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vector_log_matches_libm() {
        let xs: Vec<f64> = (0..4000)
            .map(|i| 10f64.powf(-300.0 + 0.15 * i as f64) * (1.0 + 0.37 * (i % 7) as f64))
            .collect();
        let mut out = vec![0.0; xs.len()];
        ln_slice(&xs, &mut out);
        for (x, l) in xs.iter().zip(&out) {
            let want = x.ln();
            assert!(
                (l - want).abs() <= 4.0 * f64::EPSILON * want.abs().max(1.0),
                "ln({x}) = {l}, libm {want}"
            );
        }
        let mut o = [0.0; 3];
        ln_slice(&[0.0, 1e-320, 1.0], &mut o);
        assert_eq!(o[0], f64::NEG_INFINITY);
        assert!((o[1] - 1e-320f64.ln()).abs() < 1e-12);
        assert_eq!(o[2], 0.0);
    }

    #[test]
    fn fast_kernels_match_slow_references() {
        // spectrum_ratio (wide's vector exp) against libm, over the range the iteration sees.
        let n = 257;
        let e: Vec<f64> = (0..n)
            .map(|i| -30.0 + 60.0 * i as f64 / (n - 1) as f64)
            .collect();
        let p: Vec<f64> = (0..n).map(|i| 1e-6 + i as f64).collect();
        let mut fast = vec![0.0; n];
        spectrum_ratio(&p, &e, &mut fast);
        for i in 0..n {
            let slow = p[i] / (e[i] + e[i]).exp();
            assert!(
                (fast[i] - slow).abs() <= 4.0 * f64::EPSILON * slow.abs(),
                "bin {i}"
            );
        }
        // rows_many / cols_many (AVX2+FMA where this CPU has it) and their portable forms
        // against a plain triple loop, for 1 to 6 vectors (groups of up to SLOTS), in any
        // slot order; a vector's result must not depend on its company.
        type Rows = fn(&[f64], usize, &[f64], &[usize], &mut [f64], usize, usize);
        type Cols = fn(&[f64], usize, &[f64], usize, &[usize], &mut [f64]);
        let impls: [(Rows, Cols); 2] = [
            (rows_many, cols_many),
            (rows_many_portable, cols_many_portable),
        ];
        // Table sizes that exercise the 3-row / 12-output blocks and every tail.
        for (r, c) in [(25, 257), (13, 257), (1, 257), (7, 10), (2, 3)] {
            let m: Vec<f64> = (0..r * c)
                .map(|k| ((k * 7919) % 1000) as f64 / 1000.0 - 0.5)
                .collect();
            let nv = 6;
            let xs: Vec<f64> = (0..nv * c).map(|k| (k as f64 * 0.1).sin()).collect();
            let xr: Vec<f64> = (0..nv * r).map(|k| (k as f64 * 0.3).cos()).collect();
            for (rows_f, cols_f) in impls {
                let mut alone_rows = vec![0.0; nv * r];
                let mut alone_cols = vec![0.0; nv * c];
                for v in 0..nv {
                    rows_f(&m, c, &xs, &[v], &mut alone_rows, r, 0);
                    cols_f(&m, c, &xr, r, &[v], &mut alone_cols);
                }
                for v in 0..nv {
                    for i in 0..r {
                        let slow: f64 = (0..c).map(|k| m[i * c + k] * xs[v * c + k]).sum();
                        assert!((alone_rows[v * r + i] - slow).abs() < 1e-12, "{r}x{c}");
                    }
                    for i in 0..c {
                        let slow: f64 = (0..r).map(|k| m[k * c + i] * xr[v * r + k]).sum();
                        assert!((alone_cols[v * c + i] - slow).abs() < 1e-12, "{r}x{c}");
                    }
                }
                for idx in [vec![5, 0, 3], vec![1, 2, 3, 4, 5, 0], vec![4, 1]] {
                    let mut rows = vec![f64::NAN; nv * r];
                    let mut cols = vec![f64::NAN; nv * c];
                    rows_f(&m, c, &xs, &idx, &mut rows, r, 0);
                    cols_f(&m, c, &xr, r, &idx, &mut cols);
                    for &v in &idx {
                        assert_eq!(rows[v * r..(v + 1) * r], alone_rows[v * r..(v + 1) * r]);
                        assert_eq!(cols[v * c..(v + 1) * c], alone_cols[v * c..(v + 1) * c]);
                    }
                }
            }
        }
    }

    #[test]
    fn theq_solves_toeplitz_plus_hankel() {
        // A diagonally dominant T + H system, checked by multiplying back.
        let n = 6;
        let t: Vec<f64> = (0..n)
            .map(|i| if i == 0 { 10.0 } else { 1.0 / (i as f64 + 1.0) })
            .collect();
        let h: Vec<f64> = (0..2 * n - 1)
            .map(|i| 0.3 * ((i as f64) * 0.7).sin())
            .collect();
        let b: Vec<f64> = (0..n).map(|i| i as f64 - 2.0).collect();
        let mut a = vec![0.0; n];
        Theq::new(n).solve(&t, &h, &b, &mut a, 1e-6, 1).unwrap();
        for i in 0..n {
            let mut s = 0.0;
            for j in 0..n {
                s += (t[i.abs_diff(j)] + h[i + j]) * a[j];
            }
            assert!((s - b[i]).abs() < 1e-12, "row {i}: {s} vs {}", b[i]);
        }
    }

    #[test]
    fn freqt_with_zero_alpha_is_identity_and_inverts() {
        let c: Vec<f64> = (0..13).map(|i| 1.0 / (i as f64 + 1.0)).collect();
        let mut out = vec![0.0; 13];
        freqt(&c, &mut out, 0.0);
        for (a, b) in c.iter().zip(&out) {
            assert!((a - b).abs() < 1e-15);
        }
        // Warping to many orders and back recovers the original.
        let mut wide = vec![0.0; 400];
        freqt(&c, &mut wide, 0.42);
        let mut back = vec![0.0; 13];
        freqt(&wide, &mut back, -0.42);
        for (a, b) in c.iter().zip(&back) {
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        }
    }
}
