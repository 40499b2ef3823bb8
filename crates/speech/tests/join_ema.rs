//! `join_ema` gives exactly the 52 columns of `extract_with_ema`, so acoustic features can be
//! extracted once and joined with measured or estimated EMA later.
#![allow(clippy::unwrap_used)]

use hms_blas as _;
use hms_speech::{join_ema, Frontend, FrontendConfig, EMA_COLUMNS};
use hms_track::Track;
use ndarray::Array2;

#[test]
fn join_ema_equals_extraction_with_ema() {
    let x: Vec<f64> = (0..16_000)
        .map(|i| {
            let t = i as f64 / 16_000.0;
            0.3 * (2.0 * std::f64::consts::PI * 140.0 * t).sin() * (3.0 * t).sin()
                + 0.01 * ((i * 7919) % 101) as f64 / 101.0
        })
        .collect();
    let fe = Frontend::new(FrontendConfig::default()).unwrap();
    let acoustic = fe.extract(&x, 16_000).unwrap();
    let n = acoustic.n_frames();
    let ema = Track::new(
        Array2::from_shape_fn((n, 12), |(t, j)| ((t * (j + 1)) as f64 * 0.01).sin()),
        100.0,
        (0..12).map(|j| format!("coil{j}")).collect(),
    )
    .unwrap();
    let joined = join_ema(&acoustic, &ema).unwrap();
    let direct = fe.extract_with_ema(&x, 16_000, Some(&ema)).unwrap();
    assert_eq!(joined.names(), direct.names());
    assert_eq!(joined.data(), direct.data());
    assert_eq!(joined.names()[14], EMA_COLUMNS[0]);
    // Wrong shapes are errors, not panics.
    assert!(join_ema(&ema, &ema).is_err());
    let short = ema.slice_frames(0..n - 1).unwrap();
    assert!(join_ema(&acoustic, &short).is_err());
}
