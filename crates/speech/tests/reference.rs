//! hms-speech against pysptk 1.0.1 (SPTK C code) and openSMILE 3.0.1 reference outputs for
//! CMU ARCTIC `arctic_a0007.wav` (`fixtures/speech`, made by `fixtures/speech/make_refs.py`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;

use hms_speech::{
    blackman_sptk, centred_count, centred_frame, log_energy, read_wav, resample, Frontend,
    FrontendConfig, Mcep, McepConfig, McepStatus, SpeechError, Voicing, FRAME_LEN, HOP,
};
use hms_track::{contour_smoother, delta, read_matrix_npy, DeltaWindow};
use ndarray::{s, Array2};
use std::path::PathBuf;

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/speech")
}

fn npy(name: &str) -> Array2<f64> {
    read_matrix_npy(&dir().join(name)).unwrap()
}

fn wav() -> Vec<f64> {
    let a = read_wav(&dir().join("arctic_a0007.wav"), 0).unwrap();
    assert_eq!((a.rate, a.channels, a.samples.len()), (16_000, 1, 64_000));
    a.samples
}

fn mcep_frames(x: &[f64], frames: &[Vec<f64>]) -> (Array2<f64>, usize) {
    let _ = x;
    let w = blackman_sptk(FRAME_LEN);
    let mut m = Mcep::new(McepConfig::default()).unwrap();
    let mut out = Array2::<f64>::zeros((frames.len(), 13));
    let mut unconverged = 0;
    for (t, f) in frames.iter().enumerate() {
        let windowed: Vec<f64> = f.iter().zip(&w).map(|(a, b)| a * b).collect();
        let mut mc = vec![0.0; 13];
        let st = m.analyse(&windowed, &mut mc).unwrap();
        unconverged += usize::from(!st.converged);
        out.row_mut(t).assign(&ndarray::Array1::from(mc));
    }
    (out, unconverged)
}

fn max_abs(a: &Array2<f64>, b: &Array2<f64>) -> f64 {
    assert_eq!(a.dim(), b.dim());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn mcep_matches_pysptk_on_centred_frames() {
    let x = wav();
    let t_len = centred_count(x.len(), HOP);
    let frames: Vec<Vec<f64>> = (0..t_len)
        .map(|t| {
            let mut f = vec![0.0; FRAME_LEN];
            centred_frame(&x, t, FRAME_LEN, HOP, &mut f);
            f
        })
        .collect();
    let (got, _) = mcep_frames(&x, &frames);
    let want = npy("mcep_sptk_centered.npy");
    let err = max_abs(&got, &want);
    eprintln!("mcep centred max abs error {err:e}");
    assert!(err <= 1e-6, "max abs error {err}");
}

#[test]
fn mcep_matches_pysptk_on_left_frames() {
    let x = wav();
    let frames: Vec<Vec<f64>> = (0..398)
        .map(|t| x[160 * t..160 * t + 400].to_vec())
        .collect();
    let (got, _) = mcep_frames(&x, &frames);
    let err = max_abs(&got, &npy("mcep_left.npy"));
    eprintln!("mcep left max abs error {err:e}");
    assert!(err <= 1e-6, "max abs error {err}");
}

#[test]
fn energy_and_voicing_match_opensmile() {
    let x = wav();
    let lld = npy("opensmile_lld.npy");
    let mut v = Voicing::new(FRAME_LEN, 512, 0.025).unwrap();
    assert_eq!(v.preskip(), 31);
    // openSMILE scales int16 by 1/32767, we by 1/32768: log energy differs by 2 ln(32768/32767).
    let shift = 2.0 * (32768.0_f64 / 32767.0).ln();
    let mut ours = Array2::<f64>::zeros((398, 2));
    let (mut e_err, mut v_err) = (0.0_f64, 0.0_f64);
    for t in 0..398 {
        let f = &x[160 * t..160 * t + 400];
        let e = log_energy(f) + shift;
        let p = v.voice_prob(f).unwrap();
        e_err = e_err.max((e - lld[[t, 1]]).abs());
        v_err = v_err.max((p - lld[[t, 4]]).abs());
        ours[[t, 0]] = e;
        ours[[t, 1]] = p;
    }
    eprintln!("energy max abs error {e_err:e}, voiceProb {v_err:e}");
    assert!(e_err <= 1e-5 && v_err <= 1e-5);
    // Smoothed with cContourSmoother smaWin=10 against openSMILE's own _sma output.
    let sm = contour_smoother(ours.view(), 10).unwrap();
    let sma = npy("opensmile_sma11.npy");
    let mut err = 0.0_f64;
    for t in 0..398 {
        err = err
            .max((sm[[t, 0]] - sma[[t, 1]]).abs())
            .max((sm[[t, 1]] - sma[[t, 4]]).abs());
    }
    eprintln!("smoothed max abs error {err:e}");
    assert!(err <= 1e-5);
}

#[test]
fn frontend_columns_and_deltas() {
    let x = wav();
    let mut cfg = FrontendConfig::default();
    cfg.mcep.floor = 0.0;
    let fe = Frontend::new(cfg).unwrap();
    let tr = fe.extract(&x, 16_000).unwrap();
    assert_eq!((tr.n_frames(), tr.n_dims()), (400, 28));
    assert_eq!(tr.names()[0], "mcep1");
    assert_eq!(tr.names()[13], "energy");
    assert_eq!(tr.names()[14], "d_mcep1");
    let want = npy("mcep_sptk_centered.npy");
    let got = tr.data().slice(s![.., 0..12]).to_owned();
    assert!(max_abs(&got, &want.slice(s![.., 1..13]).to_owned()) <= 1e-6);
    // The mcep deltas equal SPTK delta -d of the reference mcep.
    let dref = npy("mcep_sptk_centered_delta_d.npy");
    assert!(
        max_abs(
            &tr.data().slice(s![.., 14..26]).to_owned(),
            &dref.slice(s![.., 1..13]).to_owned()
        ) <= 2e-6
    );
    // The voicing/energy deltas are SPTK delta -d of the smoothed columns.
    let d = delta(tr.data().slice(s![.., 12..14]), &DeltaWindow::sptk_d()).unwrap();
    assert!(max_abs(&d, &tr.data().slice(s![.., 26..28]).to_owned()) < 1e-12);
}

#[test]
fn default_floor_barely_moves_speech_frames() {
    let x = wav();
    let exact = npy("mcep_sptk_centered.npy");
    let fe = Frontend::new(FrontendConfig::default()).unwrap();
    let tr = fe.extract(&x, 16_000).unwrap();
    let got = tr.data().slice(s![.., 0..12]).to_owned();
    let err = max_abs(&got, &exact.slice(s![.., 1..13]).to_owned());
    eprintln!(
        "floor {:e}: c1..c12 max abs change {err:e}",
        hms_speech::DEFAULT_MCEP_FLOOR
    );
    assert!(err < 1e-4, "{err}");
}

#[test]
fn resampled_from_44k1_matches_16k() {
    // Upsample the 16 kHz file to 44.1 kHz (made here), run the front-end on that: it resamples
    // back to 16 kHz. The two passes through the anti-aliasing low-pass remove the top of the
    // band (its transition region lies just below 8 kHz), so the mel-cepstra cannot agree to
    // rounding; we bound the difference as a mel-cepstral distortion,
    // MCD = (10 / ln 10) sqrt(2 sum_k dc_k^2) dB over c1..c12. 1 dB MCD is the usual
    // threshold below which two spectral envelopes count as the same in speech synthesis
    // evaluations; we require a mean below 0.5 dB and every frame below 2 dB.
    let x = wav();
    let up = resample(&x, 16_000, 44_100).unwrap();
    assert_eq!(
        up.len(),
        (64_000.0_f64 * 44_100.0 / 16_000.0).round() as usize
    );
    let fe = Frontend::new(FrontendConfig::default()).unwrap();
    let a = fe.extract(&x, 16_000).unwrap();
    let b = fe.extract(&up, 44_100).unwrap();
    assert_eq!(a.n_frames(), b.n_frames());
    let k = 10.0 / std::f64::consts::LN_10;
    let mut mcd = Vec::with_capacity(a.n_frames());
    for t in 0..a.n_frames() {
        let sq: f64 = (0..12)
            .map(|j| (a.data()[[t, j]] - b.data()[[t, j]]).powi(2))
            .sum();
        mcd.push(k * (2.0 * sq).sqrt());
    }
    let mean = mcd.iter().sum::<f64>() / mcd.len() as f64;
    let worst = mcd.iter().copied().fold(0.0, f64::max);
    eprintln!("44.1 kHz round trip: MCD mean {mean:.3} dB, worst frame {worst:.3} dB");
    assert!(
        mean < 0.5 && worst < 2.0,
        "MCD mean {mean} dB, worst {worst} dB"
    );
}

#[test]
fn many_frames_at_once_equal_one_at_a_time() {
    // analyse_many iterates frames side by side; every frame must get exactly (bit for bit)
    // what analyse gives it alone, with the same iteration count, converged or not.
    let x = wav();
    let w = blackman_sptk(FRAME_LEN);
    let t_len = centred_count(x.len(), HOP);
    let mut frames = vec![0.0; t_len * FRAME_LEN];
    let mut f = vec![0.0; FRAME_LEN];
    for t in 0..t_len {
        centred_frame(&x, t, FRAME_LEN, HOP, &mut f);
        for (k, (a, b)) in f.iter().zip(&w).enumerate() {
            frames[t * FRAME_LEN + k] = a * b;
        }
    }
    for max_iter in [30, 4] {
        let cfg = McepConfig {
            max_iter,
            ..McepConfig::default()
        };
        let mut m = Mcep::new(cfg).unwrap();
        let mut many = vec![0.0; t_len * 13];
        let mut st = vec![McepStatus::default(); t_len];
        m.analyse_many(&frames, FRAME_LEN, &mut many, &mut st)
            .unwrap();
        let mut unconverged = 0;
        for t in 0..t_len {
            let mut one = vec![0.0; 13];
            let s1 = m
                .analyse(&frames[t * FRAME_LEN..(t + 1) * FRAME_LEN], &mut one)
                .unwrap();
            assert_eq!(s1, st[t], "frame {t}");
            assert_eq!(one, many[t * 13..(t + 1) * 13], "frame {t}");
            unconverged += usize::from(!s1.converged);
        }
        // SPTK needs 4 to 7 iterations on this file: the cap of 4 leaves some unconverged.
        assert_eq!(unconverged > 0, max_iter == 4, "max_iter {max_iter}");
    }
    // Digital silence in frames 57 and 200 (exact SPTK, no floor): the first is reported.
    for z in [57, 200] {
        frames[z * FRAME_LEN..(z + 1) * FRAME_LEN].fill(0.0);
    }
    let mut m = Mcep::new(McepConfig::default()).unwrap();
    let mut many = vec![0.0; t_len * 13];
    let mut st = vec![McepStatus::default(); t_len];
    let (at, err) = m
        .analyse_many(&frames, FRAME_LEN, &mut many, &mut st)
        .unwrap_err();
    assert_eq!(at, 57);
    assert!(matches!(err, SpeechError::ZeroPeriodogram { .. }), "{err}");
    // Mismatched lengths are parameter errors, not panics.
    let e = m
        .analyse_many(
            &frames[..FRAME_LEN * 3 - 1],
            FRAME_LEN,
            &mut many[..39],
            &mut st[..3],
        )
        .unwrap_err();
    assert!(e.1.to_string().contains("frames length"), "{}", e.1);
    let e = m
        .analyse_many(
            &frames[..FRAME_LEN * 3],
            FRAME_LEN,
            &mut many[..38],
            &mut st[..3],
        )
        .unwrap_err();
    assert!(e.1.to_string().contains("mc length"), "{}", e.1);
}
