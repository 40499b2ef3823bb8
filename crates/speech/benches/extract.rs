//! Criterion benchmark `extract_4min`: 4 minutes of 16 kHz speech (the CMU ARCTIC fixture
//! tiled) through the whole front-end. Anchors: pysptk 7.2 s for mcep alone, openSMILE 0.53 s
//! for energy + voicing on the Zen 4 machine of `refs/perf` (target <= 0.25 s, >= 30x pysptk);
//! rerun `refs/speech/bench_speed.py` on your machine for the side-by-side ratio.
//!
//! `read_wav_4min` reads 4 minutes of 44.1 kHz int16 (21 MB) with `read_wav` (RIFF chunk walk,
//! then hound), side by side with `read_wav_before_4min`: hound alone with the sample loop
//! `read_wav` had before (commit f5ae030).
#![allow(clippy::unwrap_used, missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion};
use hms_blas as _;
use hms_speech::{read_wav, Frontend, FrontendConfig};
use std::path::PathBuf;

fn bench(c: &mut Criterion) {
    let p =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/speech/arctic_a0007.wav");
    let a = read_wav(&p, 0).unwrap();
    let n = 4 * 60 * 16_000;
    let x: Vec<f64> = a.samples.iter().copied().cycle().take(n).collect();
    let fe = Frontend::new(FrontendConfig::default()).unwrap();
    let mut g = c.benchmark_group("speech");
    g.sample_size(10);
    g.bench_function("extract_4min", |b| {
        b.iter(|| fe.extract(&x, 16_000).unwrap().n_frames())
    });
    // 4 minutes at 44.1 kHz, int16 mono, written with hound.
    let wav = std::env::temp_dir().join(format!("hms-speech-bench-{}.wav", std::process::id()));
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: 44_100,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(&wav, spec).unwrap();
    for i in 0..4 * 60 * 44_100_usize {
        w.write_sample(((i * 37) % 20_000) as i16 - 10_000).unwrap();
    }
    w.finalize().unwrap();
    g.bench_function("read_wav_4min", |b| {
        b.iter(|| read_wav(&wav, 0).unwrap().samples.len())
    });
    g.bench_function("read_wav_before_4min", |b| {
        b.iter(|| {
            let mut r = hound::WavReader::open(&wav).unwrap();
            let channels = std::hint::black_box(r.spec().channels as usize);
            let mut v: Vec<f64> = Vec::with_capacity(r.duration() as usize);
            for (i, s) in r.samples::<i32>().enumerate() {
                let s = s.unwrap();
                if i % channels == 0 {
                    v.push(s as f64 / 32768.0);
                }
            }
            v.len()
        })
    });
    g.finish();
    let _ = std::fs::remove_file(&wav);
}

criterion_group!(benches, bench);
criterion_main!(benches);
