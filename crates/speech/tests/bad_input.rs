//! Bad input to the speech front-end: clear errors or documented, finite results; and the
//! resampler's pass-band and stop-band on synthetic tones.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;

use hms_speech::{read_wav, resample, Frontend, FrontendConfig, SpeechError, ENERGY_FLOOR};
use std::path::PathBuf;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hms-speech-bad-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn write_wav_i16(path: &PathBuf, rate: u32, channels: u16, frames: &[Vec<i16>]) {
    let spec = hound::WavSpec {
        channels,
        sample_rate: rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(path, spec).unwrap();
    for f in frames {
        for &s in f {
            w.write_sample(s).unwrap();
        }
    }
    w.finalize().unwrap();
}

#[test]
fn file_errors_name_the_file() {
    let empty = tmp("empty.wav");
    std::fs::write(&empty, b"").unwrap();
    let msg = read_wav(&empty, 0).unwrap_err().to_string();
    assert!(msg.contains("empty.wav"), "{msg}");
    let text = tmp("text.wav");
    std::fs::write(&text, b"this is not a RIFF file at all, just text").unwrap();
    let msg = read_wav(&text, 0).unwrap_err().to_string();
    assert!(
        msg.contains("text.wav") && msg.contains("not a valid WAV"),
        "{msg}"
    );
    let missing = tmp("missing.wav");
    assert!(read_wav(&missing, 0)
        .unwrap_err()
        .to_string()
        .contains("missing.wav"));
    // Truncated: a valid header whose data chunk is cut short.
    let good = tmp("good.wav");
    write_wav_i16(
        &good,
        16_000,
        1,
        &(0..2000)
            .map(|i| vec![(i % 100) as i16])
            .collect::<Vec<_>>(),
    );
    let bytes = std::fs::read(&good).unwrap();
    let cut = tmp("cut.wav");
    std::fs::write(&cut, &bytes[..bytes.len() - 1001]).unwrap();
    let msg = read_wav(&cut, 0).unwrap_err().to_string();
    assert!(
        msg.contains("cut.wav") && msg.contains("truncated"),
        "{msg}"
    );
}

#[test]
fn channels_formats_and_scaling() {
    // Three channels (speaker, partner, sync), as in the paper's recordings.
    let p = tmp("three.wav");
    write_wav_i16(
        &p,
        44_100,
        3,
        &(0..500)
            .map(|i| vec![16384, -8192, if i % 2 == 0 { 32767 } else { -32768 }])
            .collect::<Vec<_>>(),
    );
    let a = read_wav(&p, 1).unwrap();
    assert_eq!(
        (a.channels, a.channel, a.rate, a.samples.len()),
        (3, 1, 44_100, 500)
    );
    assert!(a.samples.iter().all(|&s| s == -0.25));
    assert_eq!(read_wav(&p, 0).unwrap().samples[0], 0.5);
    assert_eq!(read_wav(&p, 2).unwrap().samples[1], -1.0);
    let e = read_wav(&p, 3).unwrap_err();
    assert!(
        matches!(
            e,
            SpeechError::Channel {
                channel: 3,
                channels: 3,
                ..
            }
        ),
        "{e}"
    );
    // 24-bit and 32-bit float.
    for (bits, fmt) in [
        (24u16, hound::SampleFormat::Int),
        (32, hound::SampleFormat::Float),
        (8, hound::SampleFormat::Int),
    ] {
        let q = tmp(&format!("f{bits}.wav"));
        let spec = hound::WavSpec {
            channels: 1,
            sample_rate: 16_000,
            bits_per_sample: bits,
            sample_format: fmt,
        };
        let mut w = hound::WavWriter::create(&q, spec).unwrap();
        for _ in 0..10 {
            match (fmt, bits) {
                (hound::SampleFormat::Float, _) => w.write_sample(0.5f32).unwrap(),
                (_, 24) => w.write_sample(1i32 << 22).unwrap(),
                _ => w.write_sample(64i8).unwrap(),
            }
        }
        w.finalize().unwrap();
        let a = read_wav(&q, 0).unwrap();
        assert!(
            a.samples.iter().all(|&s| (s - 0.5).abs() < 1e-12),
            "{bits} bits: {:?}",
            &a.samples[..2]
        );
    }
    // NaN in a float file.
    let q = tmp("nan.wav");
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: 16_000,
        bits_per_sample: 32,
        sample_format: hound::SampleFormat::Float,
    };
    let mut w = hound::WavWriter::create(&q, spec).unwrap();
    for i in 0..100 {
        w.write_sample(if i == 42 { f32::NAN } else { 0.1 })
            .unwrap();
    }
    w.finalize().unwrap();
    let msg = read_wav(&q, 0).unwrap_err().to_string();
    assert!(msg.contains("nan.wav") && msg.contains("frame 42"), "{msg}");
}

#[test]
fn short_nonfinite_silent_and_clipped_audio() {
    let fe = Frontend::new(FrontendConfig::default()).unwrap();
    assert!(matches!(
        fe.extract(&vec![0.1; 399], 16_000),
        Err(SpeechError::TooShort {
            samples: 399,
            needed: 400,
            ..
        })
    ));
    let mut x = vec![0.1; 4000];
    x[1234] = f64::INFINITY;
    assert!(matches!(
        fe.extract(&x, 16_000),
        Err(SpeechError::NonFinite { index: 1234, .. })
    ));
    assert!(matches!(
        fe.extract(&x, 44_100),
        Err(SpeechError::NonFinite { index: 1234, .. })
    ));
    // Digital silence: finite with the default floor, voicing 0, energy at openSMILE's floor.
    let silence = vec![0.0; 16_000];
    let tr = fe.extract(&silence, 16_000).unwrap();
    assert!(tr.data().iter().all(|v| v.is_finite()));
    assert!(tr.data().column(12).iter().all(|&v| v == 0.0));
    assert!(tr
        .data()
        .column(13)
        .iter()
        .all(|&v| (v - ENERGY_FLOOR.ln()).abs() < 1e-9));
    assert!(tr.data().column(0).iter().all(|&v| v.abs() < 1e-6));
    // With the floor at 0 (exact SPTK), silence is SPTK's error, named with its frame.
    let mut cfg = FrontendConfig::default();
    cfg.mcep.floor = 0.0;
    let exact = Frontend::new(cfg).unwrap();
    let e = exact.extract(&silence, 16_000).unwrap_err();
    assert!(
        matches!(&e, SpeechError::AtFrame { frame: 0, source, .. } if matches!(**source, SpeechError::ZeroPeriodogram { .. })),
        "{e}"
    );
    assert!(e.to_string().contains("floor"));
    // Hard clipping: a full-scale square wave gives finite features.
    let square: Vec<f64> = (0..16_000)
        .map(|i| if (i / 40) % 2 == 0 { 1.0 } else { -1.0 })
        .collect();
    let tr = fe.extract(&square, 16_000).unwrap();
    assert!(tr.data().iter().all(|v| v.is_finite()));
    assert!(
        tr.data()
            .column(12)
            .iter()
            .skip(5)
            .take(80)
            .all(|&v| v > 0.9),
        "a square wave is voiced"
    );
}

fn rms(x: &[f64]) -> f64 {
    (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt()
}

#[test]
fn resampler_pass_band_and_stop_band() {
    let tone = |f: f64, rate: f64, n: usize| -> Vec<f64> {
        (0..n)
            .map(|i| (2.0 * std::f64::consts::PI * f * i as f64 / rate).sin() * 0.5)
            .collect()
    };
    let n = 44_100;
    // Pass band: 100 Hz .. 6 kHz keep their level to 0.1 dB (measured away from the ends).
    for f in [100.0, 1000.0, 4000.0, 6000.0] {
        let y = resample(&tone(f, 44_100.0, n), 44_100, 16_000).unwrap();
        assert_eq!(y.len(), 16_000);
        let gain_db = 20.0 * (rms(&y[2000..14_000]) / (0.5 / 2f64.sqrt())).log10();
        assert!(gain_db.abs() < 0.1, "{f} Hz: {gain_db} dB");
        // And the tone stays in place (delay compensated): its phase against the ideal 16 kHz
        // tone is within a quarter sample (16 us, far below the 10 ms hop).
        let w = 2.0 * std::f64::consts::PI * f / 16_000.0;
        let (mut ps, mut pc) = (0.0, 0.0);
        for (i, &v) in y.iter().enumerate().take(14_000).skip(2000) {
            ps += v * (w * i as f64).sin();
            pc += v * (w * i as f64).cos();
        }
        let delay_samples = -pc.atan2(ps) / w;
        assert!(
            delay_samples.abs() < 0.25,
            "{f} Hz: delay {delay_samples} samples"
        );
    }
    // Stop band: tones above the new Nyquist (8 kHz) must not alias into the output.
    for f in [9000.0, 12_000.0, 20_000.0] {
        let y = resample(&tone(f, 44_100.0, n), 44_100, 16_000).unwrap();
        let atten_db = 20.0 * (rms(&y[2000..14_000]) / (0.5 / 2f64.sqrt())).log10();
        assert!(atten_db < -60.0, "{f} Hz leaks at {atten_db} dB");
    }
}
