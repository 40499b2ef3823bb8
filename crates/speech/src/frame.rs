//! Framing on the 100 Hz grid and the analysis windows (SPTK Blackman, Hamming).

/// Samples per frame at 16 kHz (25 ms).
pub const FRAME_LEN: usize = 400;
/// Hop at 16 kHz (10 ms).
pub const HOP: usize = 160;
/// The analysis sample rate.
pub const RATE: u32 = 16_000;

/// Number of centred frames of a signal of `n` samples: `ceil(n / hop)` (SPTK `frame`).
pub fn centred_count(n: usize, hop: usize) -> usize {
    n.div_ceil(hop)
}

/// Centred frame `t`: samples `[hop t - len/2, hop t + len/2)`, zero outside the signal.
pub fn centred_frame(x: &[f64], t: usize, len: usize, hop: usize, out: &mut [f64]) {
    let start = (t * hop) as i64 - (len / 2) as i64;
    for (k, o) in out.iter_mut().enumerate().take(len) {
        let i = start + k as i64;
        *o = if i >= 0 && (i as usize) < x.len() {
            x[i as usize]
        } else {
            0.0
        };
    }
}

/// Number of openSMILE (left-aligned, complete) frames: `(n - len) / hop + 1`, 0 if `n < len`.
pub fn left_count(n: usize, len: usize, hop: usize) -> usize {
    if n < len {
        0
    } else {
        (n - len) / hop + 1
    }
}

/// SPTK `window -w 0 -n 1`: Blackman `0.42 - 0.5 cos(2 pi i/(N-1)) + 0.08 cos(4 pi i/(N-1))`,
/// divided by `sqrt(sum w^2)` (power normalisation).
pub fn blackman_sptk(len: usize) -> Vec<f64> {
    let d = (len.max(2) - 1) as f64;
    let w: Vec<f64> = (0..len)
        .map(|i| {
            let x = i as f64 / d;
            0.42 - 0.5 * (2.0 * std::f64::consts::PI * x).cos()
                + 0.08 * (4.0 * std::f64::consts::PI * x).cos()
        })
        .collect();
    let norm = w.iter().map(|v| v * v).sum::<f64>().sqrt();
    w.into_iter().map(|v| v / norm).collect()
}

/// openSMILE's Hamming window `0.54 - 0.46 cos(2 pi i / (N - 1))`.
pub fn hamming(len: usize) -> Vec<f64> {
    let d = (len.max(2) - 1) as f64;
    (0..len)
        .map(|i| 0.54 - 0.46 * (2.0 * std::f64::consts::PI * i as f64 / d).cos())
        .collect()
}
