//! Criterion benchmark: reading a 24,000 x 52 float64 `.npy` (one 4-minute recording's speech
//! features with EMA, 10 MB) with this crate's bounded reader, which also hashes the file
//! (SHA-256) for the sidecar check, side by side with `ndarray-npy`'s unbounded reader; and a
//! whole `Track::read_npy` (matrix, sidecar, hash check, validation) and `write_npy` (staged,
//! synced, renamed as one unit).
#![allow(clippy::unwrap_used, missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion};
use hms_track::{read_matrix_npy, Track};
use ndarray::Array2;
use ndarray_npy::ReadNpyExt;

fn bench(c: &mut Criterion) {
    let dir = std::env::temp_dir().join(format!("hms-track-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("feat.npy");
    let x = Array2::from_shape_fn((24_000, 52), |(t, j)| ((t * 52 + j) as f64 * 1e-3).sin());
    let track = Track::with_prefix(x, 100.0, "c").unwrap();
    track.write_npy(&path, serde_json::Map::new()).unwrap();
    c.bench_function("read_matrix_npy_24000x52", |b| {
        b.iter(|| read_matrix_npy(&path).unwrap().nrows())
    });
    c.bench_function("ndarray_npy_read_24000x52", |b| {
        b.iter(|| {
            let f = std::io::BufReader::new(std::fs::File::open(&path).unwrap());
            Array2::<f64>::read_npy(f).unwrap().nrows()
        })
    });
    c.bench_function("track_read_npy_24000x52", |b| {
        b.iter(|| Track::read_npy(&path).unwrap().0.n_frames())
    });
    c.bench_function("track_write_npy_24000x52", |b| {
        b.iter(|| track.write_npy(&path, serde_json::Map::new()).unwrap())
    });
    std::fs::remove_dir_all(&dir).unwrap();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench
}
criterion_main!(benches);
