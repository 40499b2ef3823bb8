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

/// The frequency warpings of one configuration as matrices. `freqt` and `frqtr` are linear,
/// so each is tabulated once (by running SPTK's recursion on unit vectors) and applied as a
/// matrix-vector product: the same map, without the recursions' long dependency chains.
#[derive(Debug)]
struct WarpTables {
    /// (order + 1) x (N/2 + 1): linear cepstrum -> mel-cepstrum (`freqt`, alpha).
    to_mel: Vec<f64>,
    /// (N/2 + 1) x (order + 1): mel-cepstrum -> linear cepstrum (`freqt`, -alpha).
    to_lin: Vec<f64>,
    /// (2 order + 1) x (N/2 + 1): `frqtr` with alpha.
    rtr: Vec<f64>,
}

impl WarpTables {
    fn new(order: usize, half: usize, a: f64) -> Self {
        let (m1, h1, r1) = (order + 1, half + 1, 2 * order + 1);
        let mut to_mel = vec![0.0; m1 * h1];
        let mut rtr = vec![0.0; r1 * h1];
        let mut unit = vec![0.0; h1];
        let mut col_m = vec![0.0; m1];
        let mut col_r = vec![0.0; r1];
        for k in 0..h1 {
            unit.iter_mut().for_each(|v| *v = 0.0);
            unit[k] = 1.0;
            freqt(&unit, &mut col_m, a);
            frqtr(&unit, &mut col_r, a);
            for i in 0..m1 {
                to_mel[i * h1 + k] = col_m[i];
            }
            for i in 0..r1 {
                rtr[i * h1 + k] = col_r[i];
            }
        }
        let mut to_lin = vec![0.0; h1 * m1];
        let mut unit = vec![0.0; m1];
        let mut col = vec![0.0; h1];
        for k in 0..m1 {
            unit.iter_mut().for_each(|v| *v = 0.0);
            unit[k] = 1.0;
            freqt(&unit, &mut col, -a);
            for i in 0..h1 {
                to_lin[i * m1 + k] = col[i];
            }
        }
        Self {
            to_mel,
            to_lin,
            rtr,
        }
    }
}

/// `out = M x` for a row-major `M` of `out.len()` x `x.len()`.
fn matvec(m: &[f64], x: &[f64], out: &mut [f64]) {
    let n = x.len();
    for (o, row) in out.iter_mut().zip(m.chunks_exact(n)) {
        let mut acc = [0.0_f64; 4];
        let rc = row.chunks_exact(4);
        let xc = x.chunks_exact(4);
        let (rr, xr) = (rc.remainder(), xc.remainder());
        for (r4, x4) in rc.zip(xc) {
            for l in 0..4 {
                acc[l] += r4[l] * x4[l];
            }
        }
        let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
        for (a, b) in rr.iter().zip(xr) {
            s += a * b;
        }
        *o = s;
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
        Ok(Self {
            cfg,
            buf: fwd.make_input_vec(),
            spec: fwd.make_output_vec(),
            fwd,
            inv,
            scratch_f,
            scratch_i,
            period: vec![0.0; cfg.fft_len / 2 + 1],
            tables: Arc::new(WarpTables::new(cfg.order, cfg.fft_len / 2, cfg.alpha)),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &McepConfig {
        &self.cfg
    }

    /// `Re FFT(x)` of a real sequence given by its first `len` values (zeros after), for bins
    /// `0..=N/2`, into `out`.
    fn fft_real_part(&mut self, x: &[f64], out: &mut [f64]) -> Result<()> {
        self.buf.iter_mut().for_each(|v| *v = 0.0);
        self.buf[..x.len()].copy_from_slice(x);
        self.fwd
            .process_with_scratch(&mut self.buf, &mut self.spec, &mut self.scratch_f)
            .map_err(|e| SpeechError::Fft(e.to_string()))?;
        for (o, s) in out.iter_mut().zip(&self.spec) {
            *o = s.re;
        }
        Ok(())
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
        let a = self.cfg.alpha;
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
        self.buf.iter_mut().for_each(|v| *v = 0.0);
        self.buf[..frame.len()].copy_from_slice(frame);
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
        let logp: Vec<f64> = self.period.iter().map(|p| p.ln()).collect();
        let mut c = vec![0.0; f2 + 1];
        self.inverse_symmetric(&logp, &mut c)?;
        c[0] /= 2.0;
        c[f2] /= 2.0;
        let tables = Arc::clone(&self.tables);
        matvec(&tables.to_mel, &c, mc);
        let mut s = c[0];

        let al: Vec<f64> = (0..=m)
            .scan(1.0, |acc, i| {
                let v = *acc;
                *acc *= -a;
                let _ = i;
                Some(v)
            })
            .collect();
        let m2 = 2 * m;
        let mut lin = vec![0.0; f2 + 1];
        let mut re = vec![0.0; f2 + 1];
        let mut ratio = vec![0.0; f2 + 1];
        let mut r = vec![0.0; f2 + 1];
        let mut rk = vec![0.0; m2 + 1];
        let mut tt = vec![0.0; m + 1];
        let mut hh = vec![0.0; m2 + 1];
        let mut b = vec![0.0; m + 1];
        let mut d = vec![0.0; m + 1];
        let mut solver = Theq::new(m + 1);
        let mut converged = false;
        let mut iterations = 0;
        for j in 1..=self.cfg.max_iter {
            iterations = j;
            // Linear cepstrum of the current estimate, then the spectrum ratio P / |H|^2.
            matvec(&tables.to_lin, mc, &mut lin);
            self.fft_real_part(&lin, &mut re)?;
            for i in 0..=f2 {
                ratio[i] = self.period[i] / (re[i] + re[i]).exp();
            }
            self.inverse_symmetric(&ratio, &mut r)?;
            matvec(&tables.rtr, &r, &mut rk);
            let t = rk[0];
            if j >= self.cfg.min_iter {
                if ((t - s) / t).abs() < self.cfg.threshold {
                    converged = true;
                    break;
                }
                s = t;
            }
            for i in 0..=m {
                b[i] = rk[i] - al[i];
            }
            hh.copy_from_slice(&rk);
            for i in (0..=m2).step_by(2) {
                hh[i] -= rk[0];
            }
            tt.copy_from_slice(&rk[..=m]);
            for i in (2..=m).step_by(2) {
                tt[i] += rk[0];
            }
            tt[0] += rk[0];
            solver.solve(&tt, &hh, &b, &mut d, self.cfg.min_det, j)?;
            for i in 0..=m {
                mc[i] += d[i];
            }
        }
        Ok(McepStatus {
            iterations,
            converged,
        })
    }

    /// `(1/N) sum_i x_i cos(2 pi i k / N)` for a real even sequence given by bins `0..=N/2`.
    fn inverse_symmetric(&mut self, half: &[f64], out: &mut [f64]) -> Result<()> {
        let n = self.cfg.fft_len as f64;
        for (s, &v) in self.spec.iter_mut().zip(half) {
            *s = Complex::new(v, 0.0);
        }
        self.inv
            .process_with_scratch(&mut self.spec, &mut self.buf, &mut self.scratch_i)
            .map_err(|e| SpeechError::Fft(e.to_string()))?;
        for (o, &v) in out.iter_mut().zip(&self.buf) {
            *o = v / n;
        }
        Ok(())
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
