//! The simulated talker corpus: speech from a source-filter talker whose articulators are the
//! EMA ground truth, head motion driven by its prosody, written in the real formats
//! (multichannel 44.1 kHz WAV, C3D at 100 Hz with 4 head markers and/or a full-body-style BVH
//! skeleton, or an SMPL-X `.npz`; EMA `.npy`) with a manifest, so it reads back through the same path as real data.
//! Deterministic for a seed. `docs/CORPUS.md` describes the model.
//!
//! The corpus is written into a temporary folder beside `out` and renamed into place when
//! complete: an interrupted run never leaves a half corpus at `out` (its temporary folder is
//! removed by the next run), and an existing non-empty `out` is refused unless `force` is set.

use crate::error::{Result, SimError};
use hms_mocap::npz::{write_npz, NpzValue};
use hms_mocap::rotation::{apply, from_euler, from_pitch_yaw_roll, mul, transpose, Mat3};
use hms_mocap::{
    matrix_to_rotvec, write_c3d, Bvh, BvhChannel, BvhJoint, MarkerSet, Processor, Storage,
    SMPLX_JOINTS,
};
use hms_track::Track;
use ndarray::{Array2, Array3};
use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};

/// Audio rate of the simulated recordings (the paper's recordings were 44.1 kHz).
pub const SIM_AUDIO_RATE: u32 = 44_100;
/// Control and mocap rate.
const RATE: f64 = 100.0;
/// Head markers in the head frame (mm; X forward, Y left, Z up, origin at the rotation centre).
const HEAD_MARKERS: [(&str, [f64; 3]); 4] = [
    ("LFHD", [80.0, 55.0, 60.0]),
    ("RFHD", [80.0, -55.0, 60.0]),
    ("LBHD", [-90.0, 60.0, 50.0]),
    ("RBHD", [-90.0, -60.0, 50.0]),
];
/// Standard deviation of the optical marker noise in mm, of the first talkers
/// ([`SimTalkers::V1`]).
pub const MARKER_NOISE_MM: f64 = 0.3;
/// Standard deviation of the marker noise of the calibrated talkers ([`SimTalkers::V2`]), in
/// mm: twice the static variability (below 0.025 mm, with a mean absolute error of 0.15 mm)
/// that Merriaux et al. (2017, "A Study of Vicon System Positioning Performance", Sensors
/// 17(7):1591) measured for an optical system, allowing for markers on a moving head.
pub const MARKER_NOISE_V2_MM: f64 = 0.05;

/// Size of the simulated corpus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    /// Seed of every random choice.
    pub seed: u64,
    /// Speakers (3).
    pub speakers: usize,
    /// Recordings per speaker (4: 2 train, 1 valid, 1 test).
    pub recordings: usize,
    /// Minutes per recording (4).
    pub minutes: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            seed: 2016,
            speakers: 3,
            recordings: 4,
            minutes: 4.0,
        }
    }
}

/// Per-speaker voice and motion style.
#[derive(Debug, Clone, Copy)]
struct Speaker {
    f0: f64,
    f0_range: f64,
    syl_rate: f64,
    formant_scale: f64,
    nod_gain: f64,
    turn_gain: f64,
    tilt_gain: f64,
    accent_prob: f64,
}

impl Speaker {
    fn draw(rng: &mut StdRng) -> Self {
        Self {
            f0: rng.gen_range(95.0..210.0),
            f0_range: rng.gen_range(2.0..5.0),
            syl_rate: rng.gen_range(3.5..5.5),
            formant_scale: rng.gen_range(0.88..1.12),
            nod_gain: rng.gen_range(3.0..8.0),
            turn_gain: rng.gen_range(4.0..12.0),
            tilt_gain: rng.gen_range(2.0..6.0),
            accent_prob: rng.gen_range(0.15..0.3),
        }
    }
}

/// The 100 Hz control signals of one talker.
struct Control {
    energy: Vec<f64>,
    voiced: Vec<f64>,
    f0: Vec<f64>,
    speaking: Vec<bool>,
    /// (frame, strength) of pitch accents.
    accents: Vec<(f64, f64)>,
    /// Frames at which phrases start.
    phrases: Vec<usize>,
    /// 12 articulator coordinates (mm), frames x 12.
    ema: Array2<f64>,
}

/// An Ornstein-Uhlenbeck process sampled at 100 Hz: `sd` stationary deviation, `tau` seconds.
fn ou(rng: &mut StdRng, n: usize, sd: f64, tau: f64) -> Vec<f64> {
    let a = (-1.0 / (tau * RATE)).exp();
    let e = Normal::new(0.0, sd * (1.0 - a * a).sqrt())
        .unwrap_or_else(|_| Normal::new(0.0, 1.0).expect("unit normal"));
    let mut x = vec![0.0; n];
    for t in 1..n {
        x[t] = a * x[t - 1] + e.sample(rng);
    }
    x
}

/// A smooth random process at 100 Hz: white noise through two first-order low-passes of time
/// constant `tau` seconds (its spectrum falls as f^-4 above 1 / (2 pi tau), as a real head's
/// does), scaled to the stationary deviation `sd`.
fn smooth_ou(rng: &mut StdRng, n: usize, sd: f64, tau: f64) -> Vec<f64> {
    let a = (-1.0 / (tau * RATE)).exp();
    // y = (1 - a) e / (1 - a z^-1)^2: var(y) = (1 - a)^2 var(e) (1 + a^2) / (1 - a^2)^3.
    let gain = (1.0 - a) * ((1.0 + a * a) / (1.0 - a * a).powi(3)).sqrt();
    let e =
        Normal::new(0.0, sd / gain).unwrap_or_else(|_| Normal::new(0.0, 1.0).expect("unit normal"));
    let (mut x1, mut x2) = (0.0, 0.0);
    let mut out = vec![0.0; n];
    // Started from its stationary state's scale by running in for 5 time constants.
    let warm = (5.0 * tau * RATE) as usize;
    for t in 0..warm + n {
        x1 = a * x1 + e.sample(rng);
        x2 = a * x2 + (1.0 - a) * x1;
        if t >= warm {
            out[t - warm] = x2;
        }
    }
    out
}

fn control(rng: &mut StdRng, spk: &Speaker, n: usize, listening_first: bool) -> Control {
    let mut energy = vec![0.0; n];
    let mut voiced = vec![0.0; n];
    let mut f0 = vec![spk.f0; n];
    let mut speaking = vec![false; n];
    let mut accents = Vec::new();
    let mut phrases = Vec::new();
    let mut open = vec![0.0; n];
    let mut t = (RATE * 1.0) as usize; // one quiet second for the mocap reference pose
    let mut talk = !listening_first;
    while t < n {
        let turn = if talk {
            rng.gen_range(4.0..10.0)
        } else {
            rng.gen_range(1.5..5.0)
        };
        let end = (t + (turn * RATE) as usize).min(n);
        if talk {
            let mut p = t;
            while p < end {
                let plen = ((rng.gen_range(1.2..3.0) * RATE) as usize).min(end - p);
                phrases.push(p);
                let mut s = p;
                let mut first = true;
                while s + 5 < p + plen {
                    let slen = ((RATE / spk.syl_rate) * rng.gen_range(0.7..1.3)) as usize;
                    let slen = slen.max(8).min(p + plen - s);
                    let accent = rng.gen_bool(if first { 0.6 } else { spk.accent_prob });
                    let strength = if accent { rng.gen_range(0.5..1.0) } else { 0.0 };
                    if accent {
                        accents.push(((s + slen / 2) as f64, strength));
                    }
                    let unvoiced_onset = rng.gen_bool(0.4);
                    for k in 0..slen {
                        let tt = s + k;
                        let ph = k as f64 / slen as f64;
                        let env = (PI * ph).sin().powf(0.7);
                        energy[tt] = env * (1.0 + 0.8 * strength);
                        open[tt] = env;
                        voiced[tt] = if unvoiced_onset && ph < 0.25 {
                            0.0
                        } else {
                            1.0
                        };
                        // Declination over the phrase plus the accent bump, in semitones.
                        let decl = spk.f0_range * (0.5 - (tt - p) as f64 / plen as f64);
                        let bump = 3.0 * strength * (PI * ph).sin();
                        f0[tt] = spk.f0 * 2f64.powf((decl + bump) / 12.0);
                        speaking[tt] = true;
                    }
                    first = false;
                    s += slen;
                }
                p += plen + (rng.gen_range(0.15..0.4) * RATE) as usize;
            }
        }
        t = end;
        talk = !talk;
    }
    // Articulators (mm): jaw and lips follow the syllable opening; tongue moves smoothly.
    let mut ema = Array2::<f64>::zeros((n, 12));
    let noise: Vec<Vec<f64>> = (0..12).map(|_| ou(rng, n, 1.5, 0.15)).collect();
    let neutral = [
        5.0, 12.0, 5.0, -12.0, 0.0, -20.0, -10.0, 5.0, -30.0, 8.0, -45.0, 6.0,
    ];
    for tt in 0..n {
        let o = open[tt];
        let row = [
            noise[0][tt],
            2.0 * o,
            noise[2][tt],
            -8.0 * o,
            0.5 * noise[4][tt],
            -10.0 * o,
            2.0 * noise[6][tt],
            -4.0 * o + noise[7][tt],
            3.0 * noise[8][tt],
            -3.0 * o + noise[9][tt],
            3.0 * noise[10][tt],
            -2.0 * o + noise[11][tt],
        ];
        for k in 0..12 {
            ema[[tt, k]] = neutral[k] + row[k];
        }
    }
    Control {
        energy,
        voiced,
        f0,
        speaking,
        accents,
        phrases,
        ema,
    }
}

/// Source-filter synthesis at 44.1 kHz from 100 Hz control signals: a glottal pulse train
/// (f0, with spectral tilt) or noise, through three time-varying formant resonators whose
/// frequencies follow the articulators.
fn synthesise(rng: &mut StdRng, c: &Control, spk: &Speaker, n_samples: usize) -> Vec<f64> {
    let fs = SIM_AUDIO_RATE as f64;
    let n = c.energy.len();
    // Per-frame resonator coefficients.
    let coeffs: Vec<[(f64, f64, f64); 3]> = (0..n)
        .map(|t| {
            let e = c.ema.row(t);
            let open = ((e[5] + 20.0) / -10.0).clamp(0.0, 1.5);
            let front = ((e[8] + 30.0) / 6.0).clamp(-1.5, 1.5);
            let tip = (e[7] - 5.0) / 4.0;
            let f = [
                (300.0 + 450.0 * open) * spk.formant_scale,
                (1300.0 + 350.0 * front - 150.0 * open) * spk.formant_scale,
                (2500.0 + 200.0 * tip) * spk.formant_scale,
            ];
            let bw = [90.0, 130.0, 200.0];
            let mut out = [(0.0, 0.0, 0.0); 3];
            for k in 0..3 {
                let r = (-PI * bw[k] / fs).exp();
                let th = 2.0 * PI * f[k] / fs;
                out[k] = (2.0 * r * th.cos(), -r * r, 1.0 - r);
            }
            out
        })
        .collect();
    let noise =
        Normal::new(0.0, 1.0).unwrap_or_else(|_| Normal::new(0.0, 1.0).expect("unit normal"));
    let mut y = vec![0.0; n_samples];
    let mut phase = 0.0;
    let mut tilt = 0.0;
    let mut st = [[0.0f64; 2]; 3];
    for (i, out) in y.iter_mut().enumerate() {
        let pos = i as f64 / fs * RATE;
        let t0 = (pos.floor() as usize).min(n - 1);
        let t1 = (t0 + 1).min(n - 1);
        let w = pos - t0 as f64;
        let lerp = |v: &[f64]| v[t0] * (1.0 - w) + v[t1] * w;
        let amp = lerp(&c.energy).max(0.0).sqrt();
        let v = lerp(&c.voiced);
        let f0 = lerp(&c.f0);
        phase += f0 / fs;
        let pulse = if phase >= 1.0 {
            phase -= 1.0;
            1.0
        } else {
            0.0
        };
        tilt = 0.9 * tilt + 0.1 * pulse * 40.0;
        let src = v * tilt + (1.0 - v) * 0.6 * noise.sample(rng) + 0.02 * noise.sample(rng);
        let mut x = src * amp;
        for k in 0..3 {
            let (a1, a2, g) = {
                let (p, q) = (coeffs[t0][k], coeffs[t1][k]);
                (
                    p.0 * (1.0 - w) + q.0 * w,
                    p.1 * (1.0 - w) + q.1 * w,
                    p.2 * (1.0 - w) + q.2 * w,
                )
            };
            let yk = g * x + a1 * st[k][0] + a2 * st[k][1];
            st[k][1] = st[k][0];
            st[k][0] = yk;
            x = yk;
        }
        *out = x;
    }
    y
}

/// Head angles (degrees, frames x 3: pitch, yaw, roll) and the part of them the speech
/// determines.
struct HeadMotion {
    /// The head angles.
    angles: Array2<f64>,
    /// Their conditional mean given the speech (the control signals): the nods at the pitch
    /// accents, the expected shake at each phrase start (a shake's probability times its
    /// shape; the turn targets are zero-mean and independent of the speech), and the tilt
    /// with the pitch level. No predictor of the angles from the speech correlates with them
    /// better, so its scores are the ceiling of every system's.
    speech: Array2<f64>,
}

/// Probability that a phrase starts with a head shake.
const SHAKE_PROB: f64 = 0.1;

/// Adds `gain * strength * shape` of a nod at every accent to `pitch`: it starts 0.25 s before
/// the accent, peaks 0.1 s after it and ends 0.6 s after.
fn add_nods(pitch: &mut [f64], accents: &[(f64, f64)], gain: f64) {
    let n = pitch.len();
    for &(ta, s) in accents {
        let lo = (ta - 25.0).max(0.0) as usize;
        let hi = ((ta + 60.0) as usize).min(n);
        for (t, p) in pitch.iter_mut().enumerate().take(hi).skip(lo) {
            let tau = (t as f64 - ta) / RATE;
            let k = if tau < 0.1 {
                0.5 * (1.0 - (PI * (tau + 0.25) / 0.35).cos())
            } else {
                0.5 * (1.0 + (PI * (tau - 0.1) / 0.5).cos())
            };
            *p += gain * s * k;
        }
    }
}

/// Adds a 0.8 s, 2.5 Hz head shake of amplitude `amp` at every frame of `starts` to `yaw`.
fn add_shakes(yaw: &mut [f64], starts: &[usize], amp: f64) {
    let n = yaw.len();
    for &s in starts {
        for k in 0..80usize.min(n - s) {
            let hann = 0.5 * (1.0 - (2.0 * PI * k as f64 / 80.0).cos());
            yaw[s + k] += amp * hann * (2.0 * PI * 2.5 * k as f64 / RATE).sin();
        }
    }
}

/// Phrase-level turns (a critically damped approach, time constant `turn_time` s, to a new
/// zero-mean target of deviation `turn_sd` at each phrase start) and the phrases that start
/// with a shake.
fn turns(rng: &mut StdRng, c: &Control, turn_sd: f64, turn_time: f64) -> (Vec<f64>, Vec<usize>) {
    let n = c.energy.len();
    let mut yaw = vec![0.0; n];
    let mut target = 0.0;
    let (mut y, mut dy) = (0.0, 0.0);
    let omega = 1.0 / turn_time;
    let mut next = c.phrases.iter().peekable();
    let mut shakes: Vec<usize> = Vec::new();
    for (t, out) in yaw.iter_mut().enumerate() {
        if next.peek().map(|&&p| p == t).unwrap_or(false) {
            next.next();
            target = Normal::new(0.0, turn_sd)
                .map(|d| d.sample(rng))
                .unwrap_or(0.0);
            if rng.gen_bool(SHAKE_PROB) {
                shakes.push(t);
            }
        }
        let acc = omega * omega * (target - y) - 2.0 * omega * dy;
        dy += acc / RATE;
        y += dy / RATE;
        *out = y;
    }
    (yaw, shakes)
}

/// Tilt with the pitch level (log f0 relative to the speaker's, smoothed over 0.5 s while
/// voiced), `gain` degrees per octave.
fn tilt(c: &Control, spk: &Speaker, gain: f64) -> Vec<f64> {
    let mut roll = vec![0.0; c.energy.len()];
    let mut level = 0.0;
    for (t, r) in roll.iter_mut().enumerate() {
        if c.voiced[t] > 0.5 && c.energy[t] > 0.05 {
            let l = (c.f0[t] / spk.f0).log2();
            level += (l - level) * (1.0 / (0.5 * RATE));
        }
        *r = gain * level;
    }
    roll
}

/// The first second is the neutral reference pose: the motion ramps in over its second half.
fn ramp(t: usize) -> f64 {
    let calm = RATE as usize;
    if t < calm / 2 {
        0.0
    } else {
        ((t - calm / 2) as f64 / (calm / 2) as f64).min(1.0)
    }
}

/// The speech-determined part of the motion ([`HeadMotion::speech`]): nods of `nod_gain`, the
/// expected shake of amplitude `shake` at every phrase start, and `roll`.
fn speech_part(c: &Control, nod_gain: f64, shake: f64, roll: &[f64]) -> Array2<f64> {
    let n = c.energy.len();
    let mut nods = vec![0.0; n];
    add_nods(&mut nods, &c.accents, nod_gain);
    let mut shakes = vec![0.0; n];
    add_shakes(&mut shakes, &c.phrases, SHAKE_PROB * shake);
    let mut out = Array2::<f64>::zeros((n, 3));
    for t in 0..n {
        out[[t, 0]] = ramp(t) * nods[t];
        out[[t, 1]] = ramp(t) * shakes[t];
        out[[t, 2]] = ramp(t) * roll[t];
    }
    out
}

/// Head angles of the first talkers ([`SimTalkers::V1`]), driven by the prosody.
fn head_motion(rng: &mut StdRng, c: &Control, spk: &Speaker) -> HeadMotion {
    let n = c.energy.len();
    let mut pitch = ou(rng, n, 2.0, 3.0);
    let yaw_noise = ou(rng, n, 1.0, 1.0);
    let roll_noise = ou(rng, n, 0.8, 1.0);
    let idle = ou(rng, n, 0.5, 0.5);
    add_nods(&mut pitch, &c.accents, spk.nod_gain);
    let (mut yaw, shakes) = turns(rng, c, spk.turn_gain, 0.4);
    add_shakes(&mut yaw, &shakes, 4.0);
    let roll = tilt(c, spk, spk.tilt_gain * 6.0);
    let mut out = Array2::<f64>::zeros((n, 3));
    for t in 0..n {
        let listen = if c.speaking[t] { 0.0 } else { 1.0 };
        out[[t, 0]] = ramp(t) * (pitch[t] + listen * idle[t]);
        out[[t, 1]] = ramp(t) * (yaw[t] + yaw_noise[t]);
        out[[t, 2]] = ramp(t) * (roll[t] + roll_noise[t]);
    }
    HeadMotion {
        angles: out,
        speech: speech_part(c, spk.nod_gain, 4.0, &roll),
    }
}

/// Head angles of the calibrated talkers ([`SimTalkers::V2`]): the first talkers' prosodic
/// drive (nods at accents, phrase-level turns and shakes, tilt with the pitch level) at real
/// amplitudes, plus smooth motion of the talker's own on every angle, in speech and in pauses
/// alike (more of it while listening). The gains are calibrated against the ZEGGS take
/// (`docs/CORPUS.md`).
fn head_motion_v2(rng: &mut StdRng, c: &Control, spk: &Speaker) -> HeadMotion {
    let n = c.energy.len();
    let mut pitch = smooth_ou(rng, n, V2.pitch_own, V2.pitch_tau);
    let yaw_own = smooth_ou(rng, n, V2.yaw_own, V2.yaw_tau);
    let roll_own = smooth_ou(rng, n, V2.roll_own, V2.roll_tau);
    let idle = smooth_ou(rng, n, V2.idle, V2.idle_tau);
    add_nods(&mut pitch, &c.accents, V2.nod * spk.nod_gain);
    let (mut yaw, shakes) = turns(rng, c, V2.turn * spk.turn_gain, V2.turn_time);
    add_shakes(&mut yaw, &shakes, V2.shake);
    let roll = tilt(c, spk, V2.tilt * spk.tilt_gain * 6.0);
    let mut out = Array2::<f64>::zeros((n, 3));
    for t in 0..n {
        let listen = if c.speaking[t] { V2.idle_speaking } else { 1.0 };
        out[[t, 0]] = ramp(t) * (pitch[t] + listen * idle[t]);
        out[[t, 1]] = ramp(t) * (yaw[t] + yaw_own[t]);
        out[[t, 2]] = ramp(t) * (roll[t] + roll_own[t]);
    }
    HeadMotion {
        angles: out,
        speech: speech_part(c, V2.nod * spk.nod_gain, V2.shake, &roll),
    }
}

/// The calibrated talkers' gains ([`head_motion_v2`]): deviations in degrees, times in
/// seconds, multipliers of the first talkers' drive.
struct V2Gains {
    pitch_own: f64,
    pitch_tau: f64,
    yaw_own: f64,
    yaw_tau: f64,
    roll_own: f64,
    roll_tau: f64,
    idle: f64,
    idle_tau: f64,
    idle_speaking: f64,
    nod: f64,
    turn: f64,
    turn_time: f64,
    shake: f64,
    tilt: f64,
}

const V2: V2Gains = V2Gains {
    pitch_own: 5.5,
    pitch_tau: 0.6,
    yaw_own: 5.0,
    yaw_tau: 0.45,
    roll_own: 3.0,
    roll_tau: 0.7,
    idle: 2.0,
    idle_tau: 0.5,
    idle_speaking: 0.5,
    nod: 2.2,
    turn: 2.0,
    turn_time: 0.15,
    shake: 8.0,
    tilt: 2.5,
};

/// Marker trajectories (mm) from head angles, with body sway, marker noise and occlusions.
fn markers(
    rng: &mut StdRng,
    angles: &Array2<f64>,
    prefix: &str,
    noise_mm: f64,
) -> Result<MarkerSet> {
    let n = angles.nrows();
    let sway = [
        ou(rng, n, 15.0, 2.0),
        ou(rng, n, 15.0, 2.0),
        ou(rng, n, 5.0, 2.0),
    ];
    let noise = Normal::new(0.0, noise_mm).map_err(|e| SimError::Parameter {
        name: "noise",
        value: e.to_string(),
        why: "normal",
    })?;
    let mut pos = Array3::<f64>::zeros((n, 4, 3));
    for t in 0..n {
        let r = from_pitch_yaw_roll(
            angles[[t, 0]].to_radians(),
            angles[[t, 1]].to_radians(),
            angles[[t, 2]].to_radians(),
        );
        let ramp = if t < RATE as usize { 0.0 } else { 1.0 };
        let centre = [
            ramp * sway[0][t],
            ramp * sway[1][t],
            1550.0 + ramp * sway[2][t],
        ];
        for (m, (_, p)) in HEAD_MARKERS.iter().enumerate() {
            let q = apply(&r, p);
            for k in 0..3 {
                pos[[t, m, k]] = centre[k] + q[k] + noise.sample(rng);
            }
        }
    }
    // Occlusions, away from the first and last second: single markers (fitted from 3),
    // and pairs (SLERP-filled).
    let (lo, hi) = (RATE as usize * 2, n.saturating_sub(RATE as usize * 2));
    if hi > lo + 100 {
        let singles = (n as f64 / (20.0 * RATE)).ceil() as usize * 4;
        let pairs = (n as f64 / (60.0 * RATE)).ceil() as usize;
        for g in 0..singles + pairs {
            let len = if g < singles {
                rng.gen_range(5..60)
            } else {
                rng.gen_range(5..20)
            };
            let start = rng.gen_range(lo..hi - len);
            let first = rng.gen_range(0..4);
            let which: Vec<usize> = if g < singles {
                vec![first]
            } else {
                vec![first, (first + 1) % 4]
            };
            for t in start..start + len {
                for &m in &which {
                    for k in 0..3 {
                        pos[[t, m, k]] = f64::NAN;
                    }
                }
            }
        }
    }
    let labels = HEAD_MARKERS
        .iter()
        .map(|(l, _)| format!("{prefix}:{l}"))
        .collect();
    MarkerSet::new(pos, RATE, labels, "mm").map_err(|e| SimError::Parameter {
        name: "markers",
        value: e.to_string(),
        why: "internal",
    })
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> SimError {
    SimError::Io {
        path: path.to_path_buf(),
        detail: e.to_string(),
    }
}

fn write_wav(path: &Path, channels: &[Vec<f64>]) -> Result<()> {
    let spec = hound::WavSpec {
        channels: channels.len() as u16,
        sample_rate: SIM_AUDIO_RATE,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let tmp = path.with_extension("wav.tmp");
    let mut w = hound::WavWriter::create(&tmp, spec).map_err(|e| io_err(path, e))?;
    let n = channels.iter().map(Vec::len).min().unwrap_or(0);
    for i in 0..n {
        for ch in channels {
            let s = (ch[i] * 32767.0).round().clamp(-32768.0, 32767.0) as i16;
            w.write_sample(s).map_err(|e| io_err(path, e))?;
        }
    }
    w.finalize().map_err(|e| io_err(path, e))?;
    std::fs::rename(&tmp, path).map_err(|e| io_err(path, e))
}

fn normalise(x: &mut [f64], peak: f64) {
    let m = x.iter().fold(0.0_f64, |a, &v| a.max(v.abs()));
    if m > 0.0 {
        x.iter_mut().for_each(|v| *v *= peak / m);
    }
}

/// What [`simulate`] wrote.
#[derive(Debug, Clone)]
pub struct SimReport {
    /// The manifest (`manifest.toml`: markers for C3D or both, the skeleton for BVH only).
    pub manifest: PathBuf,
    /// `manifest_bvh.toml`, the same corpus with the BVH skeletons, when both were written.
    pub bvh_manifest: Option<PathBuf>,
    /// Recording ids.
    pub recordings: Vec<String>,
}

/// Which head-motion files [`simulate_with`] writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SimMocap {
    /// C3D with 4 head markers (the default).
    #[default]
    C3d,
    /// A full-body-style BVH skeleton (Hips, Spine, Neck, Head; body sway on the root).
    Bvh,
    /// Both, with a manifest for each.
    Both,
    /// An SMPL-X `.npz` archive (BEAT2's layout, Y up; body sway on the pelvis and spine).
    Smplx,
}

/// Which model of head motion the simulated talkers follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SimTalkers {
    /// The first talkers (before the calibration; `--sim-version 1`): a linear filter of
    /// prosody with little motion of their own, 2-4 times less than a real talker, and 0.3 mm
    /// of marker noise.
    V1,
    /// Talkers calibrated against a real one (the ZEGGS take, `docs/CORPUS.md`): the same
    /// prosodic drive at real amplitudes, smooth motion of their own in speech and pauses
    /// (second-order processes, whose spectra fall as a real head's do), and marker noise at
    /// the level of optical capture ([`MARKER_NOISE_V2_MM`]). The default.
    #[default]
    V2,
}

/// How [`simulate_with`] writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SimOptions {
    /// Head-motion files.
    pub mocap: SimMocap,
    /// Replace an existing non-empty output folder (otherwise refused).
    pub force: bool,
    /// The talkers' model of head motion.
    pub talkers: SimTalkers,
}

/// Longest recording [`simulate`] writes, in minutes (each recording's three audio channels
/// are held in memory: 30 minutes are about 1.9 GB per recording being written).
pub const SIM_MAX_MINUTES: f64 = 30.0;
/// Most speakers and most recordings per speaker.
pub const SIM_MAX_COUNT: usize = 100;

/// BVH joints of the simulated skeleton: name, offset (cm) and channels.
const SKELETON: [(&str, [f64; 3], &[BvhChannel]); 4] = {
    use BvhChannel::*;
    [
        (
            "Hips",
            [0.0, 0.0, 0.0],
            &[
                Xposition, Yposition, Zposition, Zrotation, Xrotation, Yrotation,
            ],
        ),
        (
            "Spine",
            [0.0, 10.0, 0.0],
            &[Zrotation, Yrotation, Xrotation],
        ),
        ("Neck", [0.0, 45.0, 2.0], &[Yrotation, Xrotation, Zrotation]),
        ("Head", [0.0, 10.0, 1.0], &[Zrotation, Xrotation, Yrotation]),
    ]
};

/// A full-body-style BVH (centimetres, 100 Hz) whose Head joint's global orientation is the
/// generator's head angles: the body sways on the root (turning, leaning, moving), spine and
/// neck bend, and the head's local rotation makes up the rest. The head frame of the design
/// maps to the BVH world as forward = +Z, left = +X, up = +Y.
fn skeleton(rng: &mut StdRng, angles: &Array2<f64>, path: &Path) -> Result<Bvh> {
    const M: Mat3 = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]];
    let n = angles.nrows();
    let deg = |sd: f64, tau: f64, rng: &mut StdRng| -> Vec<f64> {
        ou(rng, n, sd, tau)
            .into_iter()
            .map(f64::to_radians)
            .collect()
    };
    let (yaw, lean, side) = (deg(6.0, 3.0, rng), deg(2.0, 2.0, rng), deg(1.5, 2.0, rng));
    let (sx, sz) = (ou(rng, n, 1.5, 2.0), ou(rng, n, 1.5, 2.0));
    let (bend, twist) = (deg(3.0, 1.5, rng), deg(2.0, 1.5, rng));
    let (nod, tilt) = (deg(4.0, 1.0, rng), deg(2.0, 1.0, rng));
    let joints: Vec<BvhJoint> = SKELETON
        .iter()
        .enumerate()
        .map(|(j, (name, offset, ch))| BvhJoint {
            name: name.to_string(),
            parent: j.checked_sub(1),
            offset: *offset,
            channels: Some(ch.to_vec()),
            first_column: 0,
            line: 0,
        })
        .collect();
    let mut rots: Vec<Vec<Mat3>> = (0..4).map(|_| Vec::with_capacity(n)).collect();
    let mut trans = vec![vec![[0.0; 3]; n]; 4];
    for t in 0..n {
        let root = from_euler([1, 0, 2], [yaw[t], lean[t], side[t]]);
        let spine = from_euler([0, 1, 2], [bend[t], twist[t], 0.0]);
        let neck = from_euler([0, 2, 1], [nod[t], tilt[t], 0.0]);
        let r = from_pitch_yaw_roll(
            angles[[t, 0]].to_radians(),
            angles[[t, 1]].to_radians(),
            angles[[t, 2]].to_radians(),
        );
        let head_world = mul(&mul(&M, &r), &transpose(&M));
        let parent = mul(&mul(&root, &spine), &neck);
        for (j, rot) in [root, spine, neck, mul(&transpose(&parent), &head_world)]
            .into_iter()
            .enumerate()
        {
            rots[j].push(rot);
        }
        trans[0][t] = [sx[t], 95.0, sz[t]];
    }
    Bvh::from_local_poses(path, joints, 1.0 / RATE, &rots, &trans).map_err(|e| io_err(path, e))
}

/// The SMPL-X joints between the pelvis and the head, with the OU deviation (degrees) and time
/// constant (s) of their own seeded motion about each axis.
const SMPLX_CHAIN: [(usize, f64, f64); 5] = [
    (0, 4.0, 3.0),
    (3, 2.0, 1.5),
    (6, 1.5, 1.5),
    (9, 1.5, 1.5),
    (12, 3.0, 1.0),
];

/// An SMPL-X archive (100 Hz, Y up, BEAT2's keys) whose head joint's global orientation is the
/// generator's head angles: the pelvis, spine1-3 and neck move on their own seeded streams,
/// the head's local rotation makes up the rest, and every other joint holds a small seeded
/// rest pose. The model's rest pose faces +Z with +Y up, so the head frame of the design maps
/// to the world as forward = +Z, left = +X, up = +Y. Also written: `trans`, `betas`, and the
/// string keys `gender` and `model`, which readers must step over.
fn smplx_archive(rng: &mut StdRng, angles: &Array2<f64>, path: &Path) -> Result<()> {
    const M: Mat3 = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]];
    let n = angles.nrows();
    let joints = SMPLX_JOINTS.len();
    let mut poses = vec![0.0; n * joints * 3];
    // Chain joints: three OU streams each, in radians.
    let chain: Vec<(usize, [Vec<f64>; 3])> = SMPLX_CHAIN
        .iter()
        .map(|&(j, sd, tau)| {
            let mut axis = || -> Vec<f64> {
                ou(rng, n, sd, tau)
                    .into_iter()
                    .map(f64::to_radians)
                    .collect()
            };
            (j, [axis(), axis(), axis()])
        })
        .collect();
    // Every other joint but the head: a fixed rest pose of a few degrees.
    let rest = Normal::new(0.0, 5f64.to_radians()).map_err(|e| io_err(path, e))?;
    let mut fixed = vec![[0.0; 3]; joints];
    for (j, f) in fixed.iter_mut().enumerate() {
        if j != 15 && !SMPLX_CHAIN.iter().any(|c| c.0 == j) {
            *f = [rest.sample(rng), rest.sample(rng), rest.sample(rng)];
        }
    }
    let trans: Vec<f64> = {
        let (x, z) = (ou(rng, n, 0.015, 2.0), ou(rng, n, 0.015, 2.0));
        (0..n).flat_map(|t| [x[t], 0.95, z[t]]).collect()
    };
    for t in 0..n {
        let row = &mut poses[t * joints * 3..(t + 1) * joints * 3];
        for (j, f) in fixed.iter().enumerate() {
            row[3 * j..3 * j + 3].copy_from_slice(f);
        }
        let mut parent = hms_mocap::rotation::IDENTITY;
        for (j, v) in &chain {
            let rv = [v[0][t], v[1][t], v[2][t]];
            row[3 * j..3 * j + 3].copy_from_slice(&rv);
            parent = mul(&parent, &hms_mocap::rotvec_to_matrix(rv));
        }
        let r = from_pitch_yaw_roll(
            angles[[t, 0]].to_radians(),
            angles[[t, 1]].to_radians(),
            angles[[t, 2]].to_radians(),
        );
        let head_world = mul(&mul(&M, &r), &transpose(&M));
        let local = matrix_to_rotvec(&mul(&transpose(&parent), &head_world));
        row[45..48].copy_from_slice(&local);
    }
    write_npz(
        path,
        &[
            (
                "betas",
                NpzValue::F64 {
                    shape: vec![300],
                    data: vec![0.0; 300],
                },
            ),
            (
                "poses",
                NpzValue::F64 {
                    shape: vec![n, joints * 3],
                    data: poses,
                },
            ),
            (
                "trans",
                NpzValue::F64 {
                    shape: vec![n, 3],
                    data: trans,
                },
            ),
            ("model", NpzValue::Str("smplx2020".into())),
            ("gender", NpzValue::Str("neutral".into())),
            (
                "mocap_frame_rate",
                NpzValue::F64 {
                    shape: vec![],
                    data: vec![RATE],
                },
            ),
        ],
    )
    .map_err(|e| io_err(path, e))
}

/// Whether process `pid` is running (Linux `/proc`; elsewhere every process counts as alive).
fn alive(pid: u32) -> bool {
    let proc = Path::new("/proc");
    !proc.is_dir() || proc.join(pid.to_string()).exists()
}

/// Removes the temporary folders killed runs left beside `out` (`.NAME.hms-tmp-PID`,
/// `.NAME.hms-old-PID` whose process is gone).
fn sweep(out: &Path, parent: &Path, name: &str) {
    let Ok(entries) = std::fs::read_dir(parent) else {
        return;
    };
    for e in entries.flatten() {
        let f = e.file_name().to_string_lossy().into_owned();
        for marker in [format!(".{name}.hms-tmp-"), format!(".{name}.hms-old-")] {
            let Some(rest) = f.strip_prefix(&marker) else {
                continue;
            };
            let Ok(pid) = rest.parse::<u32>() else {
                continue;
            };
            if pid == std::process::id() || alive(pid) {
                continue;
            }
            if marker.contains("hms-old") && !out.exists() {
                // A --force run died between moving the old corpus aside and renaming the new
                // one in: the old corpus goes back.
                let _ = std::fs::rename(e.path(), out);
            } else {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
    }
}

/// Removes a temporary folder when dropped (every error path of [`simulate_with`]).
struct TempDir(Option<PathBuf>);

impl Drop for TempDir {
    fn drop(&mut self) {
        if let Some(d) = self.0.take() {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}

/// [`simulate_with`] with the default options: C3D markers, an existing non-empty `out`
/// refused.
///
/// # Errors
/// As [`simulate_with`].
pub fn simulate(out: &Path, cfg: &SimConfig) -> Result<SimReport> {
    simulate_with(out, cfg, &SimOptions::default())
}

/// Writes a complete simulated corpus into `out`: `manifest.toml`, `audio/<id>.wav` (3
/// channels at 44.1 kHz: the speaker, a dialogue partner, a sync pulse), `mocap/<id>.c3d`
/// (4 head markers at 100 Hz, mm) and/or `mocap/<id>.bvh` (a Hips-Spine-Neck-Head skeleton at
/// 100 Hz, cm, body sway on the root), or `mocap/<id>.npz` with [`SimMocap::Smplx`] (SMPL-X
/// poses at 100 Hz, Y up), `ema/<id>.npy` (12 articulator columns at 100 Hz) and
/// `truth/<id>_head.npy` (the generator's pitch, yaw, roll, free of marker noise) with
/// `truth/<id>_head_speech.npy` (their speech-determined part, the ceiling of the scores), both
/// named in the manifest (`head_truth`, `head_speech`). Per speaker the last recording
/// is the test one, the one before it validation, the rest training. With
/// [`SimMocap::Both`], `manifest.toml` uses the C3D files and `manifest_bvh.toml` the BVH.
///
/// The corpus appears at `out` complete or not at all (see the module docs).
///
/// # Errors
/// Fewer than 3 or more than [`SIM_MAX_COUNT`] recordings per speaker, no speakers or more
/// than [`SIM_MAX_COUNT`], minutes outside 0.1..=[`SIM_MAX_MINUTES`], an existing non-empty
/// `out` without `force`, or I/O errors.
pub fn simulate_with(out: &Path, cfg: &SimConfig, opts: &SimOptions) -> Result<SimReport> {
    if cfg.speakers == 0 || cfg.recordings < 3 {
        return Err(SimError::Parameter {
            name: "speakers/recordings",
            value: format!("{} x {}", cfg.speakers, cfg.recordings),
            why: "need at least 1 speaker with 3 recordings (train, valid, test)",
        });
    }
    if cfg.speakers > SIM_MAX_COUNT || cfg.recordings > SIM_MAX_COUNT {
        return Err(SimError::Parameter {
            name: "speakers/recordings",
            value: format!("{} x {}", cfg.speakers, cfg.recordings),
            why: "at most 100 speakers and 100 recordings per speaker",
        });
    }
    if !(cfg.minutes.is_finite() && (0.1..=SIM_MAX_MINUTES).contains(&cfg.minutes)) {
        return Err(SimError::Parameter {
            name: "minutes",
            value: cfg.minutes.to_string(),
            why: "must lie in 0.1..=30 minutes per recording",
        });
    }
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .filter(|n| n != "..")
        .ok_or_else(|| io_err(out, "the output folder needs a name"))?;
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).map_err(|e| io_err(&parent, e))?;
    sweep(out, &parent, &name);
    let existing = match std::fs::read_dir(out) {
        Ok(mut d) => Some(d.next().is_some()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => return Err(io_err(out, e)),
    };
    if existing == Some(true) && !opts.force {
        return Err(SimError::Io {
            path: out.to_path_buf(),
            detail:
                "the folder exists and is not empty; remove it, or replace it with simulate --force"
                    .into(),
        });
    }
    let pid = std::process::id();
    let tmp = parent.join(format!(".{name}.hms-tmp-{pid}"));
    let _ = std::fs::remove_dir_all(&tmp);
    let guard = TempDir(Some(tmp.clone()));
    let ids = write_corpus(&tmp, cfg, opts.mocap, opts.talkers)?;
    // Into place: an empty `out` is removed first, a non-empty one (force) moved aside and
    // deleted only once the new corpus is in.
    let old = parent.join(format!(".{name}.hms-old-{pid}"));
    match existing {
        Some(true) => std::fs::rename(out, &old).map_err(|e| io_err(out, e))?,
        Some(false) => std::fs::remove_dir(out).map_err(|e| io_err(out, e))?,
        None => {}
    }
    if let Err(e) = std::fs::rename(&tmp, out) {
        if existing == Some(true) {
            let _ = std::fs::rename(&old, out);
        }
        return Err(io_err(out, e));
    }
    drop(guard);
    if existing == Some(true) {
        let _ = std::fs::remove_dir_all(&old);
    }
    let both = opts.mocap == SimMocap::Both;
    Ok(SimReport {
        manifest: out.join("manifest.toml"),
        bvh_manifest: both.then(|| out.join("manifest_bvh.toml")),
        recordings: ids,
    })
}

/// Writes every file of the corpus into `out` (a fresh folder); returns the recording ids.
fn write_corpus(
    out: &Path,
    cfg: &SimConfig,
    mocap: SimMocap,
    talkers: SimTalkers,
) -> Result<Vec<String>> {
    for d in ["audio", "mocap", "ema", "truth"] {
        std::fs::create_dir_all(out.join(d)).map_err(|e| io_err(&out.join(d), e))?;
    }
    let (c3d, bvh) = match mocap {
        SimMocap::C3d => (true, false),
        SimMocap::Bvh => (false, true),
        SimMocap::Both => (true, true),
        SimMocap::Smplx => (false, false),
    };
    let smplx = mocap == SimMocap::Smplx;
    let jobs: Vec<(usize, usize)> = (0..cfg.speakers)
        .flat_map(|s| (0..cfg.recordings).map(move |r| (s, r)))
        .collect();
    let ids: Vec<String> = jobs
        .iter()
        .map(|&(s, r)| format!("spk{}_rec{}", s + 1, r + 1))
        .collect();
    jobs.par_iter()
        .zip(&ids)
        .try_for_each(|(&(s, r), id)| -> Result<()> {
            let mut srng =
                StdRng::seed_from_u64(cfg.seed.wrapping_mul(1_000_003).wrapping_add(s as u64));
            let spk = Speaker::draw(&mut srng);
            let partner = Speaker::draw(&mut srng);
            let stream =
                cfg.seed ^ ((s as u64) << 32 | r as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            let mut rng = StdRng::seed_from_u64(stream);
            let n = (cfg.minutes * 60.0 * RATE) as usize;
            let n_samples = (cfg.minutes * 60.0 * SIM_AUDIO_RATE as f64) as usize;
            let c = control(&mut rng, &spk, n, false);
            let cp = control(&mut rng, &partner, n, true);
            let mut voice = synthesise(&mut rng, &c, &spk, n_samples);
            let mut other = synthesise(&mut rng, &cp, &partner, n_samples);
            normalise(&mut voice, 0.5);
            normalise(&mut other, 0.3);
            let sync: Vec<f64> = (0..n_samples)
                .map(|i| {
                    let t = i as f64 / SIM_AUDIO_RATE as f64;
                    if t.fract() < 0.01 {
                        0.5 * (2.0 * PI * 1000.0 * t).sin()
                    } else {
                        0.0
                    }
                })
                .collect();
            write_wav(&out.join(format!("audio/{id}.wav")), &[voice, other, sync])?;
            let HeadMotion { angles, speech } = match talkers {
                SimTalkers::V1 => head_motion(&mut rng, &c, &spk),
                SimTalkers::V2 => head_motion_v2(&mut rng, &c, &spk),
            };
            if c3d {
                let noise = match talkers {
                    SimTalkers::V1 => MARKER_NOISE_MM,
                    SimTalkers::V2 => MARKER_NOISE_V2_MM,
                };
                let set = markers(&mut rng, &angles, &format!("Spk{}", s + 1), noise)?;
                let p = out.join(format!("mocap/{id}.c3d"));
                write_c3d(&p, &set, Storage::Float, Processor::Intel).map_err(|e| io_err(&p, e))?;
            }
            if bvh {
                // Its own stream, so that the C3D files of a seed do not depend on the mode.
                let mut brng = StdRng::seed_from_u64(stream ^ 0x5EED_B0D1_E5CA_FF01);
                let p = out.join(format!("mocap/{id}.bvh"));
                skeleton(&mut brng, &angles, &p)?
                    .write(&p, 6)
                    .map_err(|e| io_err(&p, e))?;
            }
            if smplx {
                // Its own stream too: the other files of a seed stay as they are.
                let mut xrng = StdRng::seed_from_u64(stream ^ 0x5EED_5A1F_0C0D_E003);
                smplx_archive(&mut xrng, &angles, &out.join(format!("mocap/{id}.npz")))?;
            }
            let ema = Track::new(c.ema.clone(), RATE, hms_speech::EMA_COLUMNS.to_vec())
                .map_err(|e| io_err(out, e))?;
            let p = out.join(format!("ema/{id}.npy"));
            ema.write_npy(&p, serde_json::Map::new())
                .map_err(|e| io_err(&p, e))?;
            for (data, file) in [(angles, "head"), (speech, "head_speech")] {
                let track = Track::new(data, RATE, vec!["pitch", "yaw", "roll"])
                    .map_err(|e| io_err(out, e))?;
                let p = out.join(format!("truth/{id}_{file}.npy"));
                track
                    .write_npy(&p, serde_json::Map::new())
                    .map_err(|e| io_err(&p, e))?;
            }
            Ok(())
        })?;
    let manifest = |bvh: bool, smplx: bool| {
        // The first talkers' corpora keep their name, so that their results stay comparable.
        let (version, prefix) = match talkers {
            SimTalkers::V1 => (1, "simulated"),
            SimTalkers::V2 => (2, "simulated-v2"),
        };
        let mut toml = format!(
            "# Simulated talker corpus (hmsynth), talkers version {version}, seed {}\nname = \"{prefix}-{}\"\n",
            cfg.seed, cfg.seed
        );
        for (&(s, r), id) in jobs.iter().zip(&ids) {
            let split = if r + 1 == cfg.recordings {
                "test"
            } else if r + 2 == cfg.recordings {
                "valid"
            } else {
                "train"
            };
            let head = if smplx {
                format!("mocap = \"mocap/{id}.npz\"\njoint = \"head\"\nup = \"y\"\n")
            } else if bvh {
                format!("mocap = \"mocap/{id}.bvh\"\njoint = \"Head\"\n")
            } else {
                format!("mocap = \"mocap/{id}.c3d\"\nmarkers = [\"LFHD\", \"RFHD\", \"LBHD\", \"RBHD\"]\nfront = [\"LFHD\", \"RFHD\"]\nback = [\"LBHD\", \"RBHD\"]\nup = \"z\"\n")
            };
            toml.push_str(&format!(
                "\n[[recording]]\nid = \"{id}\"\nspeaker = \"spk{}\"\nsplit = \"{split}\"\naudio = \"audio/{id}.wav\"\nchannel = 0\n{head}ema = \"ema/{id}.npy\"\nhead_truth = \"truth/{id}_head.npy\"\nhead_speech = \"truth/{id}_head_speech.npy\"\noffset = 0.0\n",
                s + 1
            ));
        }
        toml
    };
    let mut files = vec![("manifest.toml", manifest(bvh && !c3d, smplx))];
    if c3d && bvh {
        files.push(("manifest_bvh.toml", manifest(true, false)));
    }
    for (name, text) in files {
        let p = out.join(name);
        hms_track::write_atomic(&p, |w| std::io::Write::write_all(w, text.as_bytes()))
            .map_err(|e| io_err(&p, e))?;
    }
    Ok(ids)
}
