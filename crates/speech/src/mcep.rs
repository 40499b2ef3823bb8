//! Mel-cepstral analysis: a port of SPTK 3.x `mcep` (Newton-Raphson on the warped periodogram
//! with `freqt`, `frqtr` and `theq`), with SPTK's stopping rule and error cases.

use crate::error::{Result, SpeechError};
use realfft::{num_complex::Complex, ComplexToReal, RealFftPlanner, RealToComplex};
use std::sync::Arc;

/// Parameters of `mcep`, with SPTK's defaults except the order and alpha of the paper.
#[derive(Debug, Clone, Copy, PartialEq)]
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
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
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

/// `out = M x` for a row-major `M` of `out.len()` x `x.len()` (long rows): four rows at a
/// time share each load of `x`, two `wide::f64x4` accumulators per row. Multiplies and adds
/// separately (AMD Zen cores have separate multiply and add pipes). The AVX2 build is chosen
/// at run time (multiversion).
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn matvec_rows(m: &[f64], x: &[f64], out: &mut [f64]) {
    use wide::f64x4;
    const R: usize = 4;
    const L: usize = 8;
    let load = |v: &[f64], k: usize| f64x4::new([v[k], v[k + 1], v[k + 2], v[k + 3]]);
    let n = x.len();
    let main = n / L * L;
    let full = out.len() / R * R;
    let (out_main, out_rest) = out.split_at_mut(full);
    for (ob, mb) in out_main.chunks_exact_mut(R).zip(m.chunks_exact(R * n)) {
        let rows: [&[f64]; R] = [
            &mb[..n],
            &mb[n..2 * n],
            &mb[2 * n..3 * n],
            &mb[3 * n..4 * n],
        ];
        let mut acc = [[f64x4::ZERO; 2]; R];
        for k in (0..main).step_by(L) {
            let (x0, x1) = (load(x, k), load(x, k + 4));
            for (accr, row) in acc.iter_mut().zip(rows) {
                accr[0] += load(row, k) * x0;
                accr[1] += load(row, k + 4) * x1;
            }
        }
        for ((o, accr), row) in ob.iter_mut().zip(&acc).zip(rows) {
            *o = lanes_sum(accr) + tail_dot(&row[main..], &x[main..]);
        }
    }
    for (o, row) in out_rest.iter_mut().zip(m[full * n..].chunks_exact(n)) {
        let mut acc = [f64x4::ZERO; 2];
        for k in (0..main).step_by(L) {
            acc[0] += load(row, k) * load(x, k);
            acc[1] += load(row, k + 4) * load(x, k + 4);
        }
        *o = lanes_sum(&acc) + tail_dot(&row[main..], &x[main..]);
    }
}

/// The sum of two four-lane accumulators, pairwise.
#[inline(always)]
fn lanes_sum(a: &[wide::f64x4; 2]) -> f64 {
    let l = (a[0] + a[1]).to_array();
    (l[0] + l[1]) + (l[2] + l[3])
}

/// A plain dot product of the few values left after the lane blocks.
#[inline(always)]
fn tail_dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(p, q)| p * q).sum()
}

/// `out = M x` for a column-major `M` of `out.len()` x `x.len()` (short rows, long columns):
/// eight outputs at a time stay in two `wide::f64x4` accumulators while the columns stream
/// past, so each table entry is loaded once and `out` written once.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn matvec_cols(m: &[f64], x: &[f64], out: &mut [f64]) {
    use wide::f64x4;
    let load = |v: &[f64], k: usize| f64x4::new([v[k], v[k + 1], v[k + 2], v[k + 3]]);
    let n = out.len();
    let main = n / 8 * 8;
    for i in (0..main).step_by(8) {
        let mut acc = [f64x4::ZERO; 2];
        for (col, &xk) in m.chunks_exact(n).zip(x) {
            let s = f64x4::splat(xk);
            acc[0] += load(col, i) * s;
            acc[1] += load(col, i + 4) * s;
        }
        out[i..i + 4].copy_from_slice(&acc[0].to_array());
        out[i + 4..i + 8].copy_from_slice(&acc[1].to_array());
    }
    for (i, o) in out.iter_mut().enumerate().skip(main) {
        *o = m.chunks_exact(n).zip(x).map(|(col, &xk)| col[i] * xk).sum();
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
    let mut p: f64 = 1.0 / 6_227_020_800.0;
    for c in [
        1.0 / 479_001_600.0,
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = madd::<FMA>(p, r, c);
    }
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
    period: Vec<f64>,
    work: Work,
}

/// Per-analysis buffers, allocated once per analyser.
#[derive(Clone)]
struct Work {
    logp: Vec<f64>,
    c: Vec<f64>,
    al: Vec<f64>,
    re: Vec<f64>,
    ratio: Vec<f64>,
    rk: Vec<f64>,
    tt: Vec<f64>,
    hh: Vec<f64>,
    b: Vec<f64>,
    d: Vec<f64>,
    theq: Theq,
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
            re: vec![0.0; half + 1],
            ratio: vec![0.0; half + 1],
            rk: vec![0.0; 2 * m + 1],
            tt: vec![0.0; m + 1],
            hh: vec![0.0; 2 * m + 1],
            b: vec![0.0; m + 1],
            d: vec![0.0; m + 1],
            theq: Theq::new(m + 1),
        }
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
    /// An FFT length that is not even or smaller than `2 (order + 1)`, |alpha| >= 1, or
    /// iteration limits with `min_iter > max_iter` or `max_iter == 0`, a negative floor or
    /// threshold.
    pub fn new(cfg: McepConfig) -> Result<Self> {
        let bad = |name: &'static str, value: String, why: &'static str| {
            Err(SpeechError::Parameter { name, value, why })
        };
        if cfg.fft_len < 2 * (cfg.order + 1) || cfg.fft_len % 2 != 0 {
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
            period: vec![0.0; cfg.fft_len / 2 + 1],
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
        let n = self.cfg.fft_len;
        let m = self.cfg.order;
        let f2 = n / 2;
        if frame.len() > n {
            return Err(SpeechError::Parameter {
                name: "frame length",
                value: frame.len().to_string(),
                why: "must not exceed the FFT length",
            });
        }
        if mc.len() != m + 1 {
            return Err(SpeechError::Parameter {
                name: "mc length",
                value: mc.len().to_string(),
                why: "must be order + 1",
            });
        }
        // Periodogram |X|^2 + eps on bins 0..=N/2 (the rest mirrors them).
        self.buf[..frame.len()].copy_from_slice(frame);
        self.buf[frame.len()..].iter_mut().for_each(|v| *v = 0.0);
        self.fwd
            .process_with_scratch(&mut self.buf, &mut self.spec, &mut self.scratch_f)
            .map_err(|e| SpeechError::Fft(e.to_string()))?;
        for (p, s) in self.period.iter_mut().zip(&self.spec) {
            *p = s.re * s.re + s.im * s.im + self.cfg.floor;
        }
        if let Some(bin) = self.period.iter().position(|&p| p == 0.0) {
            return Err(SpeechError::ZeroPeriodogram { bin });
        }
        // Initial cepstrum: IFFT of the log periodogram, c[0] and c[N/2] halved, warped.
        let w = &mut self.work;
        ln_slice(&self.period, &mut w.logp);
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
        let tables = &*self.tables;
        matvec_rows(&tables.to_mel, &w.c, mc);
        let mut s = w.c[0];
        let m2 = 2 * m;
        let mut converged = false;
        let mut iterations = 0;
        for j in 1..=self.cfg.max_iter {
            iterations = j;
            // Log-magnitude model spectrum of the current estimate, the ratio P / |H|^2, and
            // its warped autocorrelation r(0..2m) (freqt, FFT, IFFT and frqtr as two matrices).
            matvec_cols(&tables.spec, mc, &mut w.re);
            spectrum_ratio(&self.period, &w.re, &mut w.ratio);
            // r(0) decides convergence; the other 2m orders are needed only if we go on.
            let h1 = w.ratio.len();
            let mut t = [0.0];
            matvec_rows(&tables.corr[..h1], &w.ratio, &mut t);
            let t = t[0];
            if j >= self.cfg.min_iter {
                if ((t - s) / t).abs() < self.cfg.threshold {
                    converged = true;
                    break;
                }
                s = t;
            }
            w.rk[0] = t;
            matvec_rows(&tables.corr[h1..], &w.ratio, &mut w.rk[1..]);
            let rk = &w.rk;
            for i in 0..=m {
                w.b[i] = rk[i] - w.al[i];
            }
            w.hh.copy_from_slice(rk);
            for i in (0..=m2).step_by(2) {
                w.hh[i] -= rk[0];
            }
            w.tt.copy_from_slice(&rk[..=m]);
            for i in (2..=m).step_by(2) {
                w.tt[i] += rk[0];
            }
            w.tt[0] += rk[0];
            w.theq
                .solve(&w.tt, &w.hh, &w.b, &mut w.d, self.cfg.min_det, j)?;
            for i in 0..=m {
                mc[i] += w.d[i];
            }
        }
        Ok(McepStatus {
            iterations,
            converged,
        })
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
        // matvec_rows / matvec_cols against a plain triple loop.
        let (r, c) = (25, 257);
        let m: Vec<f64> = (0..r * c)
            .map(|k| ((k * 7919) % 1000) as f64 / 1000.0 - 0.5)
            .collect();
        let x: Vec<f64> = (0..c).map(|k| (k as f64 * 0.1).sin()).collect();
        let mut y = vec![0.0; r];
        matvec_rows(&m, &x, &mut y);
        let mut yc = vec![0.0; c];
        let xr: Vec<f64> = (0..r).map(|k| (k as f64 * 0.3).cos()).collect();
        matvec_cols(&m, &xr, &mut yc);
        for i in 0..r {
            let slow: f64 = (0..c).map(|k| m[i * c + k] * x[k]).sum();
            assert!((y[i] - slow).abs() < 1e-12);
        }
        for i in 0..c {
            let slow: f64 = (0..r).map(|k| m[k * c + i] * xr[k]).sum();
            assert!((yc[i] - slow).abs() < 1e-12);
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
