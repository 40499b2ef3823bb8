//! hms-post against numpy 2.4.6 / scipy 1.17.1 golden values (`fixtures/cca/cca_golden.json`)
//! and the scipy `savgol_coeffs` values in `fixtures/speech/refs.json`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;
use hms_post::{Edge, PostError, SavitzkyGolay, VarianceRescaler};
use ndarray::{s, Array2};
use proptest::prelude::*;
use serde_json::Value;
use std::path::PathBuf;

fn json(rel: &str) -> Value {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../fixtures")
        .join(rel);
    serde_json::from_slice(&std::fs::read(p).expect("fixture")).expect("json")
}

fn matrix(v: &Value) -> Array2<f64> {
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

fn max_abs(a: &Array2<f64>, b: &Array2<f64>) -> f64 {
    assert_eq!(a.dim(), b.dim());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn variance_rescaling_matches_numpy() {
    let g = json("cca/cca_golden.json");
    let y = matrix(&g["Y"]);
    let train = matrix(&g["train"]);
    let got = VarianceRescaler::fit(train.view())
        .unwrap()
        .apply(y.view())
        .unwrap();
    assert!(max_abs(&got, &matrix(&g["variance_rescaled_Y"])) <= 1e-12);
}

#[test]
fn savgol_both_edge_modes_match_scipy() {
    let g = json("cca/cca_golden.json");
    let y = matrix(&g["Y"]);
    let sg = SavitzkyGolay::new(11, 3).unwrap();
    let interp = sg.apply(y.view(), Edge::Interp).unwrap();
    assert!(max_abs(&interp, &matrix(&g["savgol11_p3_interp_Y"])) <= 1e-12);
    let nearest = sg.apply(y.view(), Edge::Nearest).unwrap();
    assert!(max_abs(&nearest, &matrix(&g["savgol11_p3_nearest_Y"])) <= 1e-12);
}

#[test]
fn savgol_on_speech_lld_matches_scipy() {
    // scipy 1.17.1 savgol_filter(lld[:, :5], 11, 3, axis=0) on the openSMILE fixture.
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/speech");
    let read = |n: &str| -> Array2<f64> { hms_track::read_matrix_npy(&dir.join(n)).unwrap() };
    let lld = read("opensmile_lld.npy").slice(s![.., 0..5]).to_owned();
    let sg = SavitzkyGolay::new(11, 3).unwrap();
    let scale = lld.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    for (mode, file) in [
        (Edge::Interp, "lld_savgol11_p3_interp.npy"),
        (Edge::Nearest, "lld_savgol11_p3_nearest.npy"),
    ] {
        let got = sg.apply(lld.view(), mode).unwrap();
        assert!(
            max_abs(&got, &read(file)) <= 1e-12 * scale.max(1.0),
            "{mode:?}"
        );
    }
}

#[test]
fn savgol_coefficients_match_scipy() {
    let r = json("speech/refs.json");
    for w in [5usize, 7, 9, 11] {
        let want: Vec<f64> = r["savgol_coeffs_polyorder3"][w.to_string()]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let got = SavitzkyGolay::new(w, 3).unwrap().coeffs();
        for (a, b) in got.iter().zip(&want) {
            assert!((a - b).abs() < 1e-14, "w={w}: {a} vs {b}");
        }
    }
}

proptest! {
    #[test]
    fn savgol_reproduces_polynomials_of_its_order(a in -5.0..5.0f64, b in -1.0..1.0f64, c in -0.1..0.1f64, d in -0.01..0.01f64, n in 11usize..60) {
        let x = Array2::from_shape_fn((n, 1), |(t, _)| {
            let t = t as f64 - 20.0;
            a + b * t + c * t * t + d * t * t * t
        });
        let y = SavitzkyGolay::new(11, 3).unwrap().apply(x.view(), Edge::Interp).unwrap();
        prop_assert!(max_abs(&x, &y) < 1e-9 * (1.0 + x.iter().fold(0.0_f64, |m, v| m.max(v.abs()))));
    }

    #[test]
    fn rescaled_std_equals_training_std(seed in 1u64..1000) {
        let mut s = seed;
        let mut next = move || { s = s.wrapping_mul(6364136223846793005).wrapping_add(1); (s >> 11) as f64 / (1u64 << 53) as f64 };
        let train = Array2::from_shape_fn((300, 3), |_| next() * 10.0);
        let y = Array2::from_shape_fn((200, 3), |_| next());
        let r = VarianceRescaler::fit(train.view()).unwrap();
        let z = r.apply(y.view()).unwrap();
        for j in 0..3 {
            prop_assert!((z.column(j).std(0.0) - r.train_std()[j]).abs() < 1e-10);
            prop_assert!((z.column(j).mean().unwrap() - y.column(j).mean().unwrap()).abs() < 1e-10);
        }
    }
}

#[test]
fn errors_name_the_problem() {
    assert!(matches!(
        SavitzkyGolay::new(10, 3),
        Err(PostError::Parameter {
            name: "window",
            value: 10,
            ..
        })
    ));
    assert!(matches!(
        SavitzkyGolay::new(5, 5),
        Err(PostError::Parameter { name: "order", .. })
    ));
    let short = Array2::<f64>::zeros((5, 3));
    assert!(matches!(
        SavitzkyGolay::new(11, 3)
            .unwrap()
            .apply(short.view(), Edge::Interp),
        Err(PostError::TooShort {
            needed: 11,
            got: 5,
            ..
        })
    ));
    assert!(SavitzkyGolay::new(11, 3)
        .unwrap()
        .apply(short.view(), Edge::Nearest)
        .is_ok());
    let flat = Array2::from_elem((50, 3), 1.0);
    let r = VarianceRescaler::from_std(ndarray::arr1(&[1.0, 2.0, 3.0])).unwrap();
    assert!(matches!(
        r.apply(flat.view()),
        Err(PostError::Constant { column: 0, .. })
    ));
    assert!(matches!(
        VarianceRescaler::fit(flat.view()),
        Err(PostError::Constant { .. })
    ));
    assert!(matches!(
        r.apply(Array2::<f64>::zeros((50, 2)).view()),
        Err(PostError::Columns {
            expected: 3,
            got: 2,
            ..
        })
    ));
    let mut nan = Array2::from_shape_fn((50, 3), |(t, j)| (t * j) as f64);
    nan[[3, 1]] = f64::NAN;
    let msg = r.apply(nan.view()).unwrap_err().to_string();
    assert!(msg.contains("frame 3") && msg.contains("column 1"), "{msg}");
}
