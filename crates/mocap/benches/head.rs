//! Criterion benchmark: 4 minutes at 100 Hz with 4 head markers (24,000 frames), marker set
//! to the 9 head-motion columns. Target <= 20 ms (the numpy/scipy reference takes seconds).
#![allow(clippy::unwrap_used, missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion};
use hms_blas as _;
use hms_mocap::{head_rotation, HeadConfig, MarkerSet, UpAxis};
use ndarray::Array3;

fn bench(c: &mut Criterion) {
    let local = [
        [90.0, 40.0, 0.0],
        [90.0, -40.0, 0.0],
        [-90.0, 45.0, 10.0],
        [-90.0, -45.0, 10.0],
    ];
    let n = 24_000;
    let mut pos = Array3::from_shape_fn((n, 4, 3), |(t, m, k)| {
        let tt = t as f64 / 100.0;
        let (yaw, pitch) = ((0.7 * tt).sin() * 0.5, (1.3 * tt).sin() * 0.2);
        let [x, y, z] = local[m];
        // pitch about y, then yaw about z, plus marker jitter.
        let (x1, z1) = (
            x * pitch.cos() + z * pitch.sin(),
            -x * pitch.sin() + z * pitch.cos(),
        );
        let (x2, y2) = (
            x1 * yaw.cos() - y * yaw.sin(),
            x1 * yaw.sin() + y * yaw.cos(),
        );
        let jitter = ((t * 31 + m * 7 + k * 3) % 17) as f64 * 0.01;
        [x2 + jitter, y2 - jitter, z1 + 1500.0 + jitter][k]
    });
    // Occlusions: one marker every 400 frames for 20 frames, and short full dropouts.
    for t in 0..n {
        if t % 400 < 20 {
            for k in 0..3 {
                pos[[t, t / 400 % 4, k]] = f64::NAN;
            }
        }
        if t % 1000 == 500 {
            for m in 0..2 {
                for k in 0..3 {
                    pos[[t, m, k]] = f64::NAN;
                }
            }
        }
    }
    let set = MarkerSet::new(
        pos,
        100.0,
        ["LF", "RF", "LB", "RB"].map(String::from).to_vec(),
        "mm",
    )
    .unwrap();
    let cfg = HeadConfig::new(
        &["LF", "RF", "LB", "RB"],
        &["LF", "RF"],
        &["LB", "RB"],
        UpAxis::Z,
    )
    .unwrap();
    c.bench_function("head_motion_24000x4", |b| {
        b.iter(|| {
            head_rotation(&set, &cfg)
                .unwrap()
                .head_track(100.0)
                .unwrap()
                .n_frames()
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
