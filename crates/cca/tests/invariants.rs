//! Invariants kept when deserialised or built by hand, and limits on sizes that would
//! otherwise ask for gigabytes: typed errors, never panics or aborts.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;

use hms_cca::{
    frechet_distance, global_cca, hellinger_histograms, local_cca, motion_stats, CcaError,
    LocalCcaConfig, MAX_BINS,
};
use ndarray::Array2;

fn motion(n: usize, phase: f64) -> Array2<f64> {
    Array2::from_shape_fn((n, 3), |(t, j)| {
        ((t as f64) * 0.031 * (j + 1) as f64 + phase).sin() + ((t * 7 + j) % 5) as f64 * 0.01
    })
}

#[test]
fn local_cca_config_is_validated_when_deserialised() {
    let ok: LocalCcaConfig = serde_json::from_str(r#"{"window": 300, "hop": 1}"#).unwrap();
    assert_eq!(ok, LocalCcaConfig::default());
    for bad in [r#"{"window": 2, "hop": 1}"#, r#"{"window": 300, "hop": 0}"#] {
        let e = serde_json::from_str::<LocalCcaConfig>(bad).unwrap_err();
        assert!(e.to_string().contains("invalid parameter"), "{e}");
    }
}

#[test]
fn inconsistent_coefficients_are_an_error_not_a_panic() {
    let (x, y) = (motion(400, 0.0), motion(400, 0.9));
    let g = global_cca(&x, &y).unwrap();
    g.check().unwrap();
    // One correlation more than A and B have columns: indexing A would panic.
    let mut more = g.clone();
    more.correlations = ndarray::array![0.9, 0.8, 0.7, 0.6];
    let e = local_cca(&x, &y, &more, &LocalCcaConfig::default()).unwrap_err();
    assert!(matches!(e, CcaError::Inconsistent { .. }), "{e}");
    let mut means = g.clone();
    means.x_mean = ndarray::array![0.0];
    assert!(local_cca(&x, &y, &means, &LocalCcaConfig::default()).is_err());
    let mut nan = g;
    nan.a[[0, 0]] = f64::NAN;
    assert!(local_cca(&x, &y, &nan, &LocalCcaConfig::default()).is_err());
}

#[test]
fn sizes_and_rates_that_ask_for_gigabytes_are_refused() {
    let (x, y) = (motion(400, 0.0), motion(400, 0.9));
    // `cca --bins 1e9` allocated three 8 GB vectors.
    let e = hellinger_histograms(x.view(), y.view(), 100.0, 1, 1_000_000_000, None).unwrap_err();
    assert!(e.to_string().contains("bins = 1000000000"), "{e}");
    assert!(hellinger_histograms(x.view(), y.view(), 100.0, 1, MAX_BINS, None).is_ok());
    // A Fréchet window whose Gaussians would have 3 million dimensions.
    let e = frechet_distance(x.view(), y.view(), 1_000_000, 1).unwrap_err();
    assert!(e.to_string().contains("at most 1024"), "{e}");
    assert!(frechet_distance(x.view(), y.view(), 342, 1).is_err());
    assert!(frechet_distance(x.view(), y.view(), 30, 1).is_ok());
    for rate in [0.0, 0.5, 1e9, f64::NAN, f64::INFINITY, -100.0] {
        let e = motion_stats(x.view(), rate).unwrap_err();
        assert!(e.to_string().contains("1..=10000"), "{rate}: {e}");
    }
    assert!(motion_stats(x.view(), 1.0).is_ok() && motion_stats(x.view(), 10_000.0).is_ok());
}

#[test]
fn columns_of_wildly_different_scale_are_named_as_such() {
    let x = motion(400, 0.0);
    // One column in 1e39: the others look negligible next to it, but are not dependent.
    let mut y = motion(400, 0.9);
    y.column_mut(2).mapv_inplace(|v| v * 1e39);
    let e = global_cca(&x, &y).unwrap_err();
    assert!(
        matches!(
            e,
            CcaError::Scale {
                which: "Y",
                column: 0,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("rescale"), "{e}");
    // Values whose squares overflow.
    y.column_mut(2).mapv_inplace(|v| v * 1e120);
    let e = global_cca(&x, &y).unwrap_err();
    assert!(
        matches!(
            e,
            CcaError::Overflow {
                which: "Y",
                column: 2
            }
        ),
        "{e}"
    );
}
