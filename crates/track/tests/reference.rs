//! hms-track against the SPTK 3.9 / openSMILE 3.0.1 / numpy reference outputs in `fixtures/speech`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_track::{contour_smoother, delta, moving_average, read_matrix_npy, DeltaWindow};
use ndarray::{s, Array2};
use std::path::PathBuf;

fn fixture(name: &str) -> Array2<f64> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../fixtures/speech")
        .join(name);
    read_matrix_npy(&p).expect("fixture")
}

fn max_abs_diff(a: &Array2<f64>, b: &Array2<f64>) -> f64 {
    assert_eq!(a.dim(), b.dim());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn delta_d_matches_sptk_delta_d() {
    // Reference: numpy reimplementation of SPTK `delta -d -0.5 0 0.5`, which matches the SPTK 3.9
    // binary to float32 precision (fixtures/speech/make_refs.py).
    let x = fixture("mcep_sptk_centered.npy");
    let want = fixture("mcep_sptk_centered_delta_d.npy");
    let got = delta(x.view(), &DeltaWindow::sptk_d()).unwrap();
    assert!(max_abs_diff(&got, &want) < 1e-13);

    let lld = fixture("lld_ma10_centered.npy");
    let want = fixture("lld_ma10_centered_delta_d.npy");
    let got = delta(lld.view(), &DeltaWindow::sptk_d()).unwrap();
    assert!(max_abs_diff(&got, &want) < 1e-13);
}

#[test]
fn regression_window_matches_sptk_delta_r2() {
    // SPTK `delta -r 1 2`: [-.2, -.1, 0, .1, .2].
    let w = DeltaWindow::regression(2).unwrap();
    let expect = [-0.2, -0.1, 0.0, 0.1, 0.2];
    for (a, b) in w.coeffs().iter().zip(expect) {
        assert!((a - b).abs() < 1e-15);
    }
    let x = fixture("mcep_sptk_centered.npy");
    let want = fixture("mcep_sptk_centered_delta_r2.npy");
    let got = delta(x.view(), &w).unwrap();
    assert!(max_abs_diff(&got, &want) < 1e-13);
}

#[test]
fn contour_smoother_matches_opensmile_sma() {
    // openSMILE 3.0.1 cContourSmoother smaWin=10, computed in float32: compare relatively at
    // float32 precision (measured worst case 2.2e-7; tolerance 4 float32 ulps).
    let lld = fixture("opensmile_lld.npy");
    let want = fixture("opensmile_sma11.npy");
    let got = contour_smoother(lld.view(), 10).unwrap();
    for (g, w) in got.iter().zip(&want) {
        assert!((g - w).abs() <= 4.8e-7 * w.abs().max(1e-6), "{g} vs {w}");
    }
}

#[test]
fn moving_averages_match_scipy_uniform_filter() {
    // scipy 1.17.1 uniform_filter1d(size=10, mode='nearest') and the trailing variant.
    let lld = fixture("opensmile_lld.npy").slice(s![.., 0..5]).to_owned();
    let centred = moving_average(lld.view(), 5, 4).unwrap();
    assert!(max_abs_diff(&centred, &fixture("lld_ma10_centered.npy")) < 1e-12);
    let trailing = moving_average(lld.view(), 9, 0).unwrap();
    assert!(max_abs_diff(&trailing, &fixture("lld_ma10_trailing.npy")) < 1e-12);
}
