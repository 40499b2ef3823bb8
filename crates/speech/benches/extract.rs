//! Criterion benchmark `extract_4min`: 4 minutes of 16 kHz speech (the CMU ARCTIC fixture
//! tiled) through the whole front-end. Anchors: pysptk 7.2 s for mcep alone, openSMILE 0.53 s
//! for energy + voicing on the Zen 4 machine of `refs/perf` (target <= 0.25 s, >= 30x pysptk);
//! rerun `refs/speech/bench_speed.py` on your machine for the side-by-side ratio.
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
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
