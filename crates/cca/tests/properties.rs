//! Properties of CCA and the metrics that hold for any data, and the error cases.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;
use hms_cca::{
    frechet_distance, global_cca, hellinger_histograms, local_cca, motion_stats, CcaError,
    LocalCcaConfig,
};
use ndarray::{array, Array2, Axis};
use proptest::prelude::*;
use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::StandardNormal;

fn noise(seed: u64, n: usize, d: usize) -> Array2<f64> {
    let mut rng = StdRng::seed_from_u64(seed);
    // AR(1) noise, smooth like head motion.
    let mut x = Array2::<f64>::zeros((n, d));
    for t in 0..n {
        for j in 0..d {
            let e: f64 = rng.sample(StandardNormal);
            x[[t, j]] = if t == 0 { e } else { 0.95 * x[[t - 1, j]] + e };
        }
    }
    x
}

/// Slow, obviously correct local CCA: Pearson correlation window by window.
fn local_cca_naive(
    x: &Array2<f64>,
    y: &Array2<f64>,
    a: &Array2<f64>,
    b: &Array2<f64>,
    w: usize,
    hop: usize,
) -> f64 {
    let u = x.dot(a);
    let v = y.dot(b);
    let mut scores = Vec::new();
    let mut t = 0;
    while t + w <= x.nrows() {
        let mut r = 0.0;
        for i in 0..a.ncols() {
            let uu = u.slice(ndarray::s![t..t + w, i]);
            let vv = v.slice(ndarray::s![t..t + w, i]);
            let (mu, mv) = (uu.mean().unwrap(), vv.mean().unwrap());
            let cov: f64 = uu
                .iter()
                .zip(vv.iter())
                .map(|(p, q)| (p - mu) * (q - mv))
                .sum();
            let su: f64 = uu.iter().map(|p| (p - mu) * (p - mu)).sum();
            let sv: f64 = vv.iter().map(|q| (q - mv) * (q - mv)).sum();
            r += cov / (su * sv).sqrt();
        }
        scores.push(r / a.ncols() as f64);
        t += hop;
    }
    scores.iter().sum::<f64>() / scores.len() as f64
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn correlations_in_unit_interval_and_variates_unit_variance(seed in 0u64..1000, p in 1usize..5, q in 1usize..5) {
        let x = noise(seed, 500, p);
        let y = noise(seed + 7, 500, q).mapv(|v| v * 0.5) + &x.sum_axis(Axis(1)).insert_axis(Axis(1));
        let c = global_cca(&x, &y).unwrap();
        prop_assert_eq!(c.n_pairs(), p.min(q));
        for w in c.correlations.windows(2) { prop_assert!(w[0] >= w[1]); }
        for &s in &c.correlations { prop_assert!((0.0..=1.0).contains(&s)); }
        let u = (&x - &c.x_mean).dot(&c.a);
        let v = (&y - &c.y_mean).dot(&c.b);
        for i in 0..c.n_pairs() {
            prop_assert!((u.column(i).var(1.0) - 1.0).abs() < 1e-9);
            prop_assert!((v.column(i).var(1.0) - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn invariant_to_affine_transforms(seed in 0u64..1000) {
        let x = noise(seed, 600, 3);
        let y = noise(seed + 1, 600, 3) + &x.mapv(|v| v.tanh());
        let c0 = global_cca(&x, &y).unwrap();
        let m = array![[2.0, 0.3, -1.0], [0.1, -1.5, 0.2], [0.4, 0.0, 0.9]];
        let x2 = x.dot(&m) + &array![10.0, -3.0, 7.0];
        let y2 = y.mapv(|v| -4.0 * v + 2.0);
        let c1 = global_cca(&x2, &y2).unwrap();
        for (a, b) in c0.correlations.iter().zip(&c1.correlations) { prop_assert!((a - b).abs() < 1e-9); }
        let cfg = LocalCcaConfig::new(300, 7).unwrap();
        let l0 = local_cca(&x, &y, &c0, &cfg).unwrap();
        let l1 = local_cca(&x2, &y2, &c1, &cfg).unwrap();
        prop_assert!((l0.score - l1.score).abs() < 1e-9);
    }

    #[test]
    fn running_sum_local_cca_equals_naive(seed in 0u64..1000, hop in 1usize..40) {
        let x = noise(seed, 900, 3);
        let y = noise(seed + 3, 900, 3) * 0.7 + &x;
        let c = global_cca(&x, &y).unwrap();
        let l = local_cca(&x, &y, &c, &LocalCcaConfig::new(300, hop).unwrap()).unwrap();
        let naive = local_cca_naive(&x, &y, &c.a, &c.b, 300, hop);
        prop_assert!((l.score - naive).abs() < 1e-11, "{} vs {}", l.score, naive);
    }
}

#[test]
fn cca_of_x_with_itself_is_all_ones() {
    let x = noise(5, 800, 3);
    let c = global_cca(&x, &x).unwrap();
    assert!(c.correlations.iter().all(|&s| (s - 1.0).abs() < 1e-12));
    let l = local_cca(&x, &x, &c, &LocalCcaConfig::default()).unwrap();
    assert!((l.score - 1.0).abs() < 1e-9);
}

#[test]
fn bad_inputs_are_named_errors() {
    let x = noise(1, 400, 3);
    let mut y = noise(2, 400, 3);
    // A constant column.
    y.column_mut(1).fill(4.0);
    let e = global_cca(&x, &y).unwrap_err();
    assert!(
        matches!(
            e,
            CcaError::RankDeficient {
                which: "Y",
                column: 1,
                ..
            }
        ),
        "{e}"
    );
    // A collinear column.
    let mut y2 = noise(2, 400, 3);
    let c0 = y2.column(0).to_owned();
    y2.column_mut(2).assign(&(&c0 * 3.0));
    assert!(matches!(
        global_cca(&x, &y2),
        Err(CcaError::RankDeficient {
            which: "Y",
            column: 2,
            ..
        })
    ));
    // NaN.
    let mut xn = x.clone();
    xn[[17, 2]] = f64::NAN;
    let msg = global_cca(&xn, &noise(2, 400, 3)).unwrap_err().to_string();
    assert!(
        msg.contains("frame 17") && msg.contains("column 2"),
        "{msg}"
    );
    // Length mismatch and too short.
    assert!(matches!(
        global_cca(&x, &noise(2, 399, 3)),
        Err(CcaError::LengthMismatch { .. })
    ));
    assert!(matches!(
        global_cca(&noise(1, 4, 3), &noise(2, 4, 3)),
        Err(CcaError::TooShort { .. })
    ));
    let c = global_cca(&x, &noise(2, 400, 3)).unwrap();
    assert!(matches!(
        local_cca(
            &x.slice(ndarray::s![..200, ..]),
            &x.slice(ndarray::s![..200, ..]),
            &c,
            &LocalCcaConfig::default()
        ),
        Err(CcaError::TooShort { .. })
    ));
    assert!(LocalCcaConfig::new(300, 0).is_err());
    assert!(LocalCcaConfig::new(2, 1).is_err());
}

#[test]
fn constant_window_counts_as_degenerate() {
    let mut x = noise(3, 1200, 1);
    let mut y = noise(4, 1200, 1) + &x;
    // A stretch of 400 frames where both are frozen.
    for t in 400..800 {
        x[[t, 0]] = 1.0;
        y[[t, 0]] = 2.0;
    }
    let c = global_cca(&x, &y).unwrap();
    let l = local_cca(&x, &y, &c, &LocalCcaConfig::new(300, 1).unwrap()).unwrap();
    assert_eq!(l.degenerate_windows, 101); // starts 400..=500
    assert!(l.score.is_finite());
}

#[test]
fn motion_stats_of_known_signals() {
    // A linear ramp at 2 units per frame, 100 Hz: speed 200/s, no acceleration or jerk.
    let x = Array2::from_shape_fn((50, 1), |(t, _)| 2.0 * t as f64);
    let s = motion_stats(x.view(), 100.0).unwrap();
    assert!((s.mean_velocity - 200.0).abs() < 1e-9);
    assert!(s.mean_acceleration.abs() < 1e-9 && s.mean_jerk.abs() < 1e-9);
    // A parabola t^2/2 per frame: acceleration 1 per frame^2 = 1e4 per s^2; 2-D magnitudes add.
    let p = Array2::from_shape_fn(
        (50, 2),
        |(t, j)| if j == 0 { 0.5 * (t * t) as f64 } else { 0.0 },
    );
    let s = motion_stats(p.view(), 100.0).unwrap();
    assert!((s.mean_acceleration - 1e4).abs() < 1e-6);
    assert!(motion_stats(p.view(), 0.0).is_err());
    assert!(motion_stats(p.slice(ndarray::s![..3, ..]), 100.0).is_err());
}

#[test]
fn hellinger_is_zero_for_same_and_one_for_disjoint() {
    let x = noise(9, 1000, 3);
    let h = hellinger_histograms(x.view(), x.view(), 100.0, 1, 40, None).unwrap();
    assert!(h.hellinger.abs() < 1e-7);
    assert!((h.original.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    let slow = Array2::from_shape_fn((100, 1), |(t, _)| 0.01 * t as f64);
    let fast = Array2::from_shape_fn((100, 1), |(t, _)| 1.0 * t as f64);
    let h = hellinger_histograms(slow.view(), fast.view(), 100.0, 1, 10, None).unwrap();
    assert!((h.hellinger - 1.0).abs() < 1e-12);
}

#[test]
fn frechet_distance_closed_forms() {
    let x = noise(11, 2000, 3);
    assert!(frechet_distance(x.view(), x.view(), 10, 1).unwrap() < 1e-8);
    // A shift by c in every value moves every window mean by c: FD = window * dims * c^2.
    let shifted = x.mapv(|v| v + 0.5);
    let fd = frechet_distance(x.view(), shifted.view(), 10, 1).unwrap();
    assert!((fd - 10.0 * 3.0 * 0.25).abs() < 1e-8, "{fd}");
    // One-dimensional, window 1: FD = (m1 - m2)^2 + (s1 - s2)^2.
    let a = noise(12, 3000, 1);
    let b = noise(13, 3000, 1).mapv(|v| 2.0 * v + 1.0);
    let (ma, mb) = (a.mean().unwrap(), b.mean().unwrap());
    let (sa, sb) = (a.column(0).std(1.0), b.column(0).std(1.0));
    let want = (ma - mb).powi(2) + (sa - sb).powi(2);
    let fd = frechet_distance(a.view(), b.view(), 1, 1).unwrap();
    assert!((fd - want).abs() < 1e-8 * want.max(1.0), "{fd} vs {want}");
    assert!(frechet_distance(x.view(), x.slice(ndarray::s![.., ..2]), 10, 1).is_err());
    assert!(frechet_distance(x.view(), x.slice(ndarray::s![..10, ..]), 10, 1).is_err());
}
