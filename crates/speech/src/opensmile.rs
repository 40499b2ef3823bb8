//! Log energy and voicing probability exactly as openSMILE 3.0.1 computes them
//! (`cEnergy` LOG, `cPitchACF` voiceProb on the ACF of the Hamming-windowed power spectrum).

use crate::error::{Result, SpeechError};
use realfft::{num_complex::Complex, ComplexToReal, RealFftPlanner, RealToComplex};
use std::sync::Arc;

/// openSMILE's floor on the mean square of a frame (`cEnergy`): log energy of silence is
/// `ln(8.674676e-19) = -41.5887`.
pub const ENERGY_FLOOR: f64 = 8.674676e-19;

/// `cEnergy` LOG: `ln(max(sum(x^2) / N, 8.674676e-19))` of the unwindowed frame.
pub fn log_energy(frame: &[f64]) -> f64 {
    let n = frame.len().max(1) as f64;
    let ms = frame.iter().map(|v| v * v).sum::<f64>() / n;
    ms.max(ENERGY_FLOOR).ln()
}

/// `cEnergy` RMS: `sqrt(sum(x^2) / N)`.
pub fn rms_energy(frame: &[f64]) -> f64 {
    let n = frame.len().max(1) as f64;
    (frame.iter().map(|v| v * v).sum::<f64>() / n).sqrt()
}

/// openSMILE's ACF lag cut-off: `(int)(1 / (maxPitch * T))` with
/// `T = (float)(frame_s * fft / frame_len) / fft`: the frame period of the zero-padded frame is
/// stored as a float, so 0.032 s becomes 0.032000001 and the cut-off is 31 at 16 kHz, not 32.
pub fn acf_preskip(frame_len: usize, fft_len: usize, frame_seconds: f64, max_pitch: f64) -> usize {
    let padded = (frame_seconds * fft_len as f64 / frame_len as f64) as f32 as f64;
    let tsamp = padded / fft_len as f64;
    (1.0 / (max_pitch * tsamp)) as usize
}

/// A reusable voicing analyser (`cPitchACF` voiceProb). Cloning shares the FFT plans.
#[derive(Clone)]
pub struct Voicing {
    fft_len: usize,
    window: Vec<f64>,
    preskip: usize,
    fwd: Arc<dyn RealToComplex<f64>>,
    inv: Arc<dyn ComplexToReal<f64>>,
    buf: Vec<f64>,
    spec: Vec<Complex<f64>>,
    scratch_f: Vec<Complex<f64>>,
    scratch_i: Vec<Complex<f64>>,
}

impl std::fmt::Debug for Voicing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Voicing")
            .field("fft_len", &self.fft_len)
            .field("preskip", &self.preskip)
            .finish()
    }
}

impl Voicing {
    /// An analyser for frames of `frame_len` samples (Hamming-windowed, zero-padded to
    /// `fft_len`) at a frame duration of `frame_seconds`, with openSMILE's `maxPitch` 500 Hz.
    ///
    /// # Errors
    /// `fft_len` smaller than `frame_len` or odd.
    pub fn new(frame_len: usize, fft_len: usize, frame_seconds: f64) -> Result<Self> {
        if fft_len < frame_len || !fft_len.is_multiple_of(2) || frame_len < 2 {
            return Err(SpeechError::Parameter {
                name: "fft_len",
                value: fft_len.to_string(),
                why: "must be even and at least the frame length",
            });
        }
        let mut planner = RealFftPlanner::<f64>::new();
        let fwd = planner.plan_fft_forward(fft_len);
        let inv = planner.plan_fft_inverse(fft_len);
        Ok(Self {
            fft_len,
            window: crate::frame::hamming(frame_len),
            preskip: acf_preskip(frame_len, fft_len, frame_seconds, 500.0),
            buf: fwd.make_input_vec(),
            spec: fwd.make_output_vec(),
            scratch_f: fwd.make_scratch_vec(),
            scratch_i: inv.make_scratch_vec(),
            fwd,
            inv,
        })
    }

    /// The ACF lag cut-off in use.
    pub fn preskip(&self) -> usize {
        self.preskip
    }

    /// voiceProb of one unwindowed frame: the largest ACF peak beyond the cut-off over ACF(0),
    /// 0 for a silent frame.
    ///
    /// # Errors
    /// A frame of the wrong length, or an FFT failure.
    pub fn voice_prob(&mut self, frame: &[f64]) -> Result<f64> {
        if frame.len() != self.window.len() {
            return Err(SpeechError::Parameter {
                name: "frame length",
                value: frame.len().to_string(),
                why: "must equal the analyser's frame length",
            });
        }
        let n = self.fft_len;
        let len = frame.len();
        for (b, (&x, &w)) in self.buf.iter_mut().zip(frame.iter().zip(&self.window)) {
            *b = x * w;
        }
        self.buf[len..].iter_mut().for_each(|v| *v = 0.0);
        self.fwd
            .process_with_scratch(&mut self.buf, &mut self.spec, &mut self.scratch_f)
            .map_err(|e| SpeechError::Fft(e.to_string()))?;
        // Power spectrum, then its inverse real DFT (Ooura rdft convention: half weights at
        // 0 and N/2, no 1/N), magnitude, divided by N/2 + 1 bins.
        for s in self.spec.iter_mut() {
            *s = Complex::new(s.re * s.re + s.im * s.im, 0.0);
        }
        self.inv
            .process_with_scratch(&mut self.spec, &mut self.buf, &mut self.scratch_i)
            .map_err(|e| SpeechError::Fft(e.to_string()))?;
        // realfft's inverse gives P0 + P_{N/2}(-1)^k + 2 sum_j P_j cos(.) = 2 x Ooura's value.
        let bins = (n / 2 + 1) as f64;
        let acf = |k: usize, buf: &[f64]| (buf[k] * 0.5).abs() / bins;
        let len = n / 2;
        let a0 = acf(0, &self.buf);
        let mut max = acf(len - 1, &self.buf);
        let mut prev = acf(self.preskip.max(1) - 1, &self.buf);
        for i in self.preskip.max(1)..len {
            let ai = acf(i, &self.buf);
            if ai > max && prev < ai {
                max = ai;
            }
            prev = ai;
        }
        Ok(if a0 <= 0.0 { 0.0 } else { max / a0 })
    }
}
