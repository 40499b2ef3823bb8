//! Criterion benchmark: global + local CCA (hop 1, window 300) on 24,000 x 3 vs 24,000 x 3,
//! the size of one 4-minute recording at 100 Hz. Target: <= 5 ms (numpy global CCA ~3 ms).
#![allow(clippy::unwrap_used, missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion};
use hms_blas as _;
use hms_cca::{global_cca, local_cca, LocalCcaConfig};
use ndarray::Array2;

fn data(n: usize, seed: u64) -> Array2<f64> {
    // A deterministic smooth signal with some noise (LCG), no RNG crate needed.
    let mut s = seed;
    let mut next = move || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    };
    let mut x = Array2::<f64>::zeros((n, 3));
    for t in 1..n {
        for j in 0..3 {
            x[[t, j]] = 0.97 * x[[t - 1, j]] + next();
        }
    }
    x
}

fn bench(c: &mut Criterion) {
    let x = data(24_000, 1);
    let y = data(24_000, 2) + &x.mapv(|v| v * 0.5);
    let cfg = LocalCcaConfig::new(300, 1).unwrap();
    c.bench_function("cca_global_local_24000x3", |b| {
        b.iter(|| {
            let g = global_cca(&x, &y).unwrap();
            local_cca(&x, &y, &g, &cfg).unwrap().score
        })
    });
    c.bench_function("cca_global_24000x3", |b| {
        b.iter(|| global_cca(&x, &y).unwrap().mean())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
