//! hms-cca against numpy 2.4.6 / scipy 1.17.1 golden values (`fixtures/cca/cca_golden.json`,
//! made by `fixtures/cca/make_refs.py`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;
use hms_cca::{global_cca, local_cca, LocalCcaConfig};
use ndarray::Array2;
use serde_json::Value;
use std::path::PathBuf;

fn golden() -> Value {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/cca/cca_golden.json");
    serde_json::from_slice(&std::fs::read(p).expect("fixture")).expect("json")
}

pub(crate) fn matrix(v: &Value) -> Array2<f64> {
    let shape: Vec<usize> = v["shape"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_u64().unwrap() as usize)
        .collect();
    let data: Vec<f64> = v["data"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|row| row.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
        .collect();
    Array2::from_shape_vec((shape[0], shape[1]), data).unwrap()
}

#[test]
fn global_cca_matches_numpy() {
    let g = golden();
    let x = matrix(&g["X"]);
    let y = matrix(&g["Y"]);
    let cca = global_cca(&x, &y).unwrap();
    let want: Vec<f64> = g["canonical_correlations"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for (a, b) in cca.correlations.iter().zip(&want) {
        assert!((a - b).abs() <= 1e-10, "{a} vs {b}");
    }
    assert!((cca.mean() - g["global_cca_mean"].as_f64().unwrap()).abs() <= 1e-10);
    assert!((cca.first() - g["global_cca_first"].as_f64().unwrap()).abs() <= 1e-10);
    // Coefficients: unique up to a joint sign flip per pair, so compare magnitudes.
    let a = matrix(&g["A"]);
    let b = matrix(&g["B"]);
    for (got, want) in [(&cca.a, &a), (&cca.b, &b)] {
        assert_eq!(got.dim(), want.dim());
        for (p, q) in got.iter().zip(want.iter()) {
            assert!((p.abs() - q.abs()).abs() <= 1e-8, "{p} vs {q}");
        }
    }
    // The flips are joint: A_i and B_i flip together.
    for i in 0..3 {
        let sa = cca.a.column(i).dot(&a.column(i)).signum();
        let sb = cca.b.column(i).dot(&b.column(i)).signum();
        assert_eq!(sa, sb);
    }
}

#[test]
fn local_cca_matches_numpy_for_hop_1_and_300() {
    let g = golden();
    let x = matrix(&g["X"]);
    let y = matrix(&g["Y"]);
    let cca = global_cca(&x, &y).unwrap();
    for (hop, key) in [(1, "local_cca_n300_hop1"), (300, "local_cca_n300_hop300")] {
        let l = local_cca(&x, &y, &cca, &LocalCcaConfig::new(300, hop).unwrap()).unwrap();
        let want = g[key].as_f64().unwrap();
        let nw = g[format!("{key}_windows")].as_u64().unwrap() as usize;
        assert_eq!(l.n_windows(), nw);
        assert!(
            (l.score - want).abs() <= 1e-10,
            "hop {hop}: {} vs {want}",
            l.score
        );
        assert_eq!(l.degenerate_windows, 0);
    }
}

#[test]
fn identity_check_is_all_ones() {
    let g = golden();
    let x = matrix(&g["X"]);
    let cca = global_cca(&x, &x).unwrap();
    for &s in &cca.correlations {
        assert!((s - 1.0).abs() < 1e-12);
    }
}
