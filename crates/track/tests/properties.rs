//! Property and error tests of hms-track: identities that must hold for any data.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_track::{align, contour_smoother, delta, DeltaWindow, Normaliser, Track, TrackError};
use ndarray::{array, Array2};
use proptest::prelude::*;

fn matrix(rows: usize, cols: usize) -> impl Strategy<Value = Array2<f64>> {
    proptest::collection::vec(-1e3..1e3f64, rows * cols)
        .prop_map(move |v| Array2::from_shape_vec((rows, cols), v).unwrap())
}

proptest! {
    #[test]
    fn normalise_then_invert_is_identity(x in (1usize..40, 1usize..6).prop_flat_map(|(r, c)| matrix(r, c))) {
        let t = Track::with_prefix(x.clone(), 100.0, "c").unwrap();
        let n = Normaliser::fit(&[&t]).unwrap();
        let z = n.apply(&t).unwrap();
        let back = n.invert(&z).unwrap();
        for (a, b) in back.data().iter().zip(x.iter()) {
            prop_assert!((a - b).abs() <= 1e-9 * (1.0 + b.abs()));
        }
    }

    #[test]
    fn normalising_to_f32_in_one_pass_equals_normalising_then_rounding(x in (1usize..40, 1usize..6).prop_flat_map(|(r, c)| matrix(r, c))) {
        let t = Track::with_prefix(x, 100.0, "c").unwrap();
        let n = Normaliser::fit(&[&t]).unwrap();
        let two_steps = n.apply(&t).unwrap().data().mapv(|v| v as f32);
        prop_assert_eq!(n.apply_f32(&t).unwrap(), two_steps);
        let other = Track::with_prefix(t.data().clone(), 100.0, "d").unwrap();
        prop_assert!(n.apply_f32(&other).is_err());
    }

    #[test]
    fn the_row_forms_equal_the_matrix_forms_bit_for_bit(x in (1usize..40, 1usize..6).prop_flat_map(|(r, c)| matrix(r, c))) {
        let t = Track::with_prefix(x.clone(), 100.0, "c").unwrap();
        let n = Normaliser::fit(&[&t]).unwrap();
        let whole = n.apply_f32(&t).unwrap();
        let back = n.invert_matrix(whole.mapv(f64::from).view()).unwrap();
        let c = x.ncols();
        let mut row = vec![0.0f32; c];
        let mut out = vec![0.0f64; c];
        for (i, r) in x.rows().into_iter().enumerate() {
            n.apply_row_f32(&r.to_vec(), &mut row).unwrap();
            prop_assert_eq!(row.clone(), whole.row(i).to_vec());
            n.invert_row_f32(&row, &mut out).unwrap();
            prop_assert_eq!(out.clone(), back.row(i).to_vec());
            // A prefix of the columns, as the live synthesiser takes pitch, yaw and roll.
            let mut first = vec![0.0f64; 1];
            n.invert_row_f32(&row, &mut first).unwrap();
            prop_assert_eq!(first[0], out[0]);
        }
        // Rows of another width are refused, and so is an output wider than the row.
        prop_assert!(n.apply_row_f32(&vec![0.0; c + 1], &mut vec![0.0; c + 1]).is_err());
        prop_assert!(n.apply_row_f32(&vec![0.0; c], &mut vec![0.0; c + 1]).is_err());
        prop_assert!(n.invert_row_f32(&vec![0.0; c + 1], &mut out).is_err());
        prop_assert!(n.invert_row_f32(&row, &mut vec![0.0; c + 1]).is_err());
    }

    #[test]
    fn normalised_training_data_has_zero_mean_unit_std(x in (2usize..40, 1usize..5).prop_flat_map(|(r, c)| matrix(r, c))) {
        let t = Track::with_prefix(x, 100.0, "c").unwrap();
        let n = Normaliser::fit(&[&t]).unwrap();
        let z = n.apply(&t).unwrap();
        let constant = n.constant_columns();
        for (j, col) in z.data().columns().into_iter().enumerate() {
            let m = col.mean().unwrap();
            prop_assert!(m.abs() < 1e-9);
            if !constant.contains(&t.names()[j].as_str()) {
                prop_assert!((col.std(0.0) - 1.0).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn delta_of_a_ramp_is_its_slope(len in 3usize..60, slope in -50.0..50.0f64, offset in -10.0..10.0f64) {
        let x = Array2::from_shape_fn((len, 1), |(t, _)| offset + slope * t as f64);
        let d = delta(x.view(), &DeltaWindow::sptk_d()).unwrap();
        // Interior frames see the slope; the clamped edges see half of it.
        for t in 1..len - 1 {
            prop_assert!((d[[t, 0]] - slope).abs() < 1e-9 * (1.0 + slope.abs()));
        }
        prop_assert!((d[[0, 0]] - slope / 2.0).abs() < 1e-9 * (1.0 + slope.abs()));
        let r = delta(x.view(), &DeltaWindow::regression(2).unwrap()).unwrap();
        for t in 2..len.saturating_sub(2) {
            prop_assert!((r[[t, 0]] - slope).abs() < 1e-9 * (1.0 + slope.abs()));
        }
        let acc = delta(x.view(), &DeltaWindow::acceleration()).unwrap();
        for t in 1..len - 1 {
            prop_assert!(acc[[t, 0]].abs() < 1e-9 * (1.0 + slope.abs() * len as f64));
        }
    }

    #[test]
    fn smoothing_keeps_constants_and_bounds(x in (1usize..50, 1usize..4).prop_flat_map(|(r, c)| matrix(r, c)), win in 1usize..15) {
        let y = contour_smoother(x.view(), win).unwrap();
        for (j, col) in y.columns().into_iter().enumerate() {
            let lo = x.column(j).iter().copied().fold(f64::INFINITY, f64::min);
            let hi = x.column(j).iter().copied().fold(f64::NEG_INFINITY, f64::max);
            for &v in col { prop_assert!(v >= lo - 1e-9 && v <= hi + 1e-9); }
        }
        let c = Array2::from_elem(x.dim(), 3.25);
        let yc = contour_smoother(c.view(), win).unwrap();
        prop_assert!(yc.iter().all(|&v| (v - 3.25).abs() < 1e-12));
    }
}

#[test]
fn construction_rejects_bad_input() {
    let x = array![[1.0, 2.0]];
    assert!(matches!(
        Track::new(x.clone(), 0.0, vec!["a", "b"]),
        Err(TrackError::BadRate { .. })
    ));
    assert!(matches!(
        Track::new(x.clone(), f64::NAN, vec!["a", "b"]),
        Err(TrackError::BadRate { .. })
    ));
    assert!(matches!(
        Track::new(x.clone(), 100.0, vec!["a"]),
        Err(TrackError::NameCount {
            names: 1,
            columns: 2
        })
    ));
    assert!(matches!(
        Track::new(x.clone(), 100.0, vec!["a", "a"]),
        Err(TrackError::DuplicateName { .. })
    ));
    assert!(matches!(
        Track::new(x.clone(), 100.0, vec!["a", ""]),
        Err(TrackError::EmptyName { index: 1 })
    ));
    let err = Track::new(array![[1.0, f64::NAN]], 100.0, vec!["a", "b"]).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("\"b\"") && msg.contains("frame 0") && msg.contains("NaN"),
        "{msg}"
    );
    let t = Track::new(x, 100.0, vec!["a", "b"]).unwrap();
    let msg = t.select(&["c"]).unwrap_err().to_string();
    assert!(msg.contains("\"c\"") && msg.contains("a, b"), "{msg}");
    assert!(DeltaWindow::new(vec![1.0, 2.0]).is_err());
    assert!(delta(Array2::<f64>::zeros((0, 2)).view(), &DeltaWindow::sptk_d()).is_err());
}

#[test]
fn select_slice_concat() {
    let a = Track::new(
        array![[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]],
        100.0,
        vec!["x", "y"],
    )
    .unwrap();
    let b = Track::new(array![[7.0], [8.0], [9.0]], 100.0, vec!["z"]).unwrap();
    let c = Track::concat(&[&a, &b]).unwrap();
    assert_eq!(c.names(), ["x", "y", "z"]);
    assert_eq!(c.data().row(2).to_vec(), vec![5.0, 6.0, 9.0]);
    let sel = c.select(&["z", "x"]).unwrap();
    assert_eq!(sel.data().row(0).to_vec(), vec![7.0, 1.0]);
    let sl = c.slice_frames(1..3).unwrap();
    assert_eq!(sl.n_frames(), 2);
    assert!((sl.start() - 0.01).abs() < 1e-15);
    assert!(matches!(
        c.slice_frames(2..5),
        Err(TrackError::FrameRange { .. })
    ));
    // Concatenation needs one grid and distinct names.
    let short = Track::new(array![[1.0]], 100.0, vec!["w"]).unwrap();
    assert!(matches!(
        Track::concat(&[&a, &short]),
        Err(TrackError::GridMismatch { .. })
    ));
    assert!(matches!(
        Track::concat(&[&a, &a]),
        Err(TrackError::DuplicateName { .. })
    ));
}

/// A track computed in memory and the same track read back from a `.npy` must give the same
/// arithmetic downstream, so every constructor leaves the matrix row-major. Before this held,
/// `concat` (through `ndarray::concatenate` along the columns) built column-major features on
/// a fresh run and the feature cache gave row-major ones on the next: the two runs' head
/// motion was 2e-14 deg apart, and one window near the local CCA's degenerate-variance limit
/// moved a resumed run's local CCA by 1.1e-6 on a fresh clone.
#[test]
fn every_constructor_leaves_the_matrix_row_major() {
    use ndarray::ShapeBuilder;
    let f_order = Array2::from_shape_vec((4, 3).f(), (0..12).map(f64::from).collect()).unwrap();
    assert!(!f_order.is_standard_layout());
    let a = Track::new(f_order.clone(), 100.0, vec!["x", "y", "z"]).unwrap();
    assert!(a.data().is_standard_layout());
    assert_eq!(a.data(), &f_order);
    let b = Track::with_prefix(f_order.slice(ndarray::s![.., ..1]).to_owned(), 100.0, "w").unwrap();
    let c = Track::concat(&[&a, &b]).unwrap();
    assert!(c.data().is_standard_layout());
    assert_eq!(c.data().row(1).to_vec(), vec![1.0, 5.0, 9.0, 1.0]);
    for t in [
        c.select(&["z", "x"]).unwrap(),
        c.slice_frames(1..3).unwrap(),
        c.with_data(Array2::from_shape_vec((4, 4).f(), vec![0.5; 16]).unwrap())
            .unwrap(),
    ] {
        assert!(t.data().is_standard_layout(), "{:?}", t.data().strides());
    }
    let json = serde_json::to_string(&a).unwrap();
    let back: Track = serde_json::from_str(&json).unwrap();
    assert_eq!(back.data().strides(), a.data().strides());
}

#[test]
fn align_trims_to_common_span_and_reports_amounts() {
    let a = Track::with_start(
        Array2::from_shape_fn((10, 1), |(t, _)| t as f64),
        100.0,
        0.0,
        vec!["a"],
    )
    .unwrap();
    // b starts 3 frames later and ends 1 frame after a.
    let b = Track::with_start(
        Array2::from_shape_fn((8, 1), |(t, _)| 100.0 + t as f64),
        100.0,
        0.03,
        vec!["b"],
    )
    .unwrap();
    let al = align(&[&a, &b]).unwrap();
    assert_eq!(al.trimmed, vec![(3, 0), (0, 1)]);
    assert_eq!(al.tracks[0].n_frames(), 7);
    assert_eq!(al.tracks[0].data()[[0, 0]], 3.0);
    assert_eq!(al.tracks[1].data()[[0, 0]], 100.0);
    assert!(al.tracks[0].same_grid(&al.tracks[1]));
    let joined = Track::concat(&[&al.tracks[0], &al.tracks[1]]).unwrap();
    assert_eq!(joined.n_dims(), 2);
    // Off-grid offsets, other rates and disjoint spans are errors.
    let off = Track::with_start(Array2::zeros((5, 1)), 100.0, 0.005, vec!["o"]).unwrap();
    assert!(matches!(
        align(&[&a, &off]),
        Err(TrackError::GridMismatch { .. })
    ));
    let fast = Track::new(Array2::zeros((5, 1)), 120.0, vec!["f"]).unwrap();
    assert!(matches!(
        align(&[&a, &fast]),
        Err(TrackError::GridMismatch { .. })
    ));
    let late = Track::with_start(Array2::zeros((5, 1)), 100.0, 1.0, vec!["l"]).unwrap();
    assert!(matches!(
        align(&[&a, &late]),
        Err(TrackError::NoOverlap { .. })
    ));
}

#[test]
fn constant_columns_normalise_to_zero_and_mismatch_is_an_error() {
    let t = Track::new(
        array![[1.0, 5.0], [2.0, 5.0], [3.0, 5.0]],
        100.0,
        vec!["v", "k"],
    )
    .unwrap();
    let n = Normaliser::fit(&[&t]).unwrap();
    assert_eq!(n.constant_columns(), vec!["k"]);
    let z = n.apply(&t).unwrap();
    assert!(z.data().column(1).iter().all(|&v| v == 0.0));
    let other = Track::new(array![[1.0, 5.0]], 100.0, vec!["v", "q"]).unwrap();
    assert!(matches!(
        n.apply(&other),
        Err(TrackError::Normaliser { .. })
    ));
    let json = serde_json::to_string(&n).unwrap();
    let back: Normaliser = serde_json::from_str(&json).unwrap();
    assert_eq!(back, n);
}

#[test]
fn npy_round_trip_with_sidecar_and_errors() {
    let dir = std::env::temp_dir().join(format!("hms-track-io-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("t.npy");
    let t =
        Track::with_start(array![[1.5, -2.0], [3.0, 4.25]], 100.0, 0.5, vec!["p", "q"]).unwrap();
    let mut extra = serde_json::Map::new();
    extra.insert("tool".into(), serde_json::json!("test"));
    t.write_npy(&path, extra).unwrap();
    let (back, meta) = Track::read_npy(&path).unwrap();
    assert_eq!(back, t);
    assert_eq!(meta.extra["tool"], "test");
    // A truncated matrix is an error that names the file.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 5]).unwrap();
    let msg = Track::read_npy(&path).unwrap_err().to_string();
    assert!(msg.contains("t.npy"), "{msg}");
    // A sidecar that disagrees with the matrix is an error naming the sidecar.
    std::fs::write(&path, &bytes).unwrap();
    let side = hms_track::sidecar_path(&path);
    let text = std::fs::read_to_string(&side)
        .unwrap()
        .replace("\"frames\": 2", "\"frames\": 3");
    std::fs::write(&side, text).unwrap();
    let msg = Track::read_npy(&path).unwrap_err().to_string();
    assert!(msg.contains("t.json") && msg.contains("3 frames"), "{msg}");
    std::fs::remove_dir_all(&dir).unwrap();
}
