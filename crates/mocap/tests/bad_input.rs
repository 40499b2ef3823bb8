//! Bad input to the mocap crate, the C3D writer in every processor/storage variant, and the
//! Motive CSV and TRC readers on files made here.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;
use hms_mocap::{
    head_rotation, parse_c3d, read_c3d, read_markers, read_motive_csv, read_trc, write_c3d,
    HeadConfig, MarkerSet, MocapError, Processor, Storage, UpAxis,
};
use ndarray::Array3;
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hms-mocap-bad-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn tennis() -> Vec<u8> {
    std::fs::read(
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../../fixtures/mocap/kinematics_tennis_serve.c3d"),
    )
    .unwrap()
}

fn head_set(frames: usize) -> MarkerSet {
    let local = [
        [90.0, 40.0, 0.0],
        [90.0, -40.0, 0.0],
        [-90.0, 45.0, 10.0],
        [-90.0, -45.0, 10.0],
    ];
    let pos = Array3::from_shape_fn((frames, 4, 3), |(t, m, k)| {
        let a = (t as f64 * 0.2).to_radians();
        let [x, y, z] = local[m];
        [
            x * a.cos() - y * a.sin() + 10.0,
            x * a.sin() + y * a.cos() - 20.0,
            z + 1500.0,
        ][k]
    });
    MarkerSet::new(
        pos,
        100.0,
        ["LF", "RF", "LB", "RB"].map(String::from).to_vec(),
        "mm",
    )
    .unwrap()
}

fn cfg() -> HeadConfig {
    HeadConfig::new(
        &["LF", "RF", "LB", "RB"],
        &["LF", "RF"],
        &["LB", "RB"],
        UpAxis::Z,
    )
    .unwrap()
}

#[test]
fn broken_c3d_files_are_named_errors() {
    let good = tennis();
    let p = Path::new("x.c3d");
    let msg = parse_c3d(&good[..good.len() / 2], p)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("x.c3d") && msg.contains("truncated"), "{msg}");
    let msg = parse_c3d(&good[..300], p).unwrap_err().to_string();
    assert!(msg.contains("truncated"), "{msg}");
    let mut bad = good.clone();
    bad[1] = 0x51;
    let msg = parse_c3d(&bad, p).unwrap_err().to_string();
    assert!(msg.contains("0x51") && msg.contains("0x50"), "{msg}");
    let mut bad = good.clone();
    let pstart = (good[0] as usize - 1) * 512;
    bad[pstart + 3] = 99;
    let msg = parse_c3d(&bad, p).unwrap_err().to_string();
    assert!(msg.contains("processor type 99"), "{msg}");
    let missing = read_c3d(Path::new("/nonexistent/none.c3d"))
        .unwrap_err()
        .to_string();
    assert!(missing.contains("none.c3d"));
    assert!(read_markers(Path::new("a.xyz"))
        .unwrap_err()
        .to_string()
        .contains("extension"));
}

#[test]
fn marker_and_configuration_errors() {
    let set = read_c3d(
        &PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../../fixtures/mocap/kinematics_tennis_serve.c3d"),
    )
    .unwrap();
    let e = set.select(&["LFHD", "NOSE"]).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("\"NOSE\"") && msg.contains("Derrick:LFHD") && msg.contains("Derrick:RBHD"),
        "{msg}"
    );
    assert!(set.select(&["lfhd"]).is_ok(), "case-insensitive fallback");
    assert!(matches!(
        HeadConfig::new(&["A", "B"], &["A"], &["B"], UpAxis::Z),
        Err(MocapError::TooFewMarkers { got: 2 })
    ));
    assert!(HeadConfig::new(&["A", "B", "C"], &["D"], &["B"], UpAxis::Z).is_err());
    assert!(HeadConfig::new(&["A", "B", "A"], &["A"], &["B"], UpAxis::Z).is_err());
}

#[test]
fn occlusion_collinearity_and_nan() {
    // Every frame occluded for one marker -> no reference pose.
    let mut s = head_set(50);
    for t in 0..50 {
        for k in 0..3 {
            s.positions[[t, 2, k]] = f64::NAN;
        }
    }
    assert!(matches!(
        head_rotation(&s, &cfg()),
        Err(MocapError::NoReference { .. })
    ));
    // Collinear markers.
    let pos = Array3::from_shape_fn((20, 3, 3), |(_, m, k)| [m as f64 * 50.0, 0.0, 1500.0][k]);
    let line =
        MarkerSet::new(pos, 100.0, ["A", "B", "C"].map(String::from).to_vec(), "mm").unwrap();
    let c = HeadConfig::new(&["A", "B", "C"], &["A"], &["C"], UpAxis::Z).unwrap();
    assert!(matches!(
        head_rotation(&line, &c),
        Err(MocapError::Collinear { .. })
    ));
    // NaN or inf in one coordinate makes the marker missing in that frame; the gap is filled.
    let mut s = head_set(60);
    s.positions[[30, 0, 1]] = f64::INFINITY;
    s.positions[[31, 1, 2]] = f64::NAN;
    s.positions[[31, 0, 0]] = f64::NAN;
    let s = MarkerSet::new(s.positions, 100.0, s.labels, "mm").unwrap();
    assert!(!s.is_valid(30, 0));
    let h = head_rotation(&s, &cfg()).unwrap();
    assert_eq!(h.counts().fitted_subset, 1);
    assert_eq!(h.counts().slerp_filled, 1);
    // A missing start is trimmed, never extrapolated.
    let mut s = head_set(60);
    for t in 0..10 {
        for m in 0..2 {
            for k in 0..3 {
                s.positions[[t, m, k]] = f64::NAN;
            }
        }
    }
    let h = head_rotation(&s, &cfg()).unwrap();
    assert_eq!(h.span(), Some((10, 60)));
    let tr = h.head_track(100.0).unwrap();
    assert_eq!(tr.n_frames(), 50);
    assert!((tr.start() - 0.1).abs() < 1e-12);
    // Bad rates.
    assert!(MarkerSet::new(Array3::zeros((2, 1, 3)), 0.0, vec!["a".into()], "mm").is_err());
    assert!(h.head_track(-1.0).is_err());
}

#[test]
fn resampling_50_to_100_hz_by_slerp() {
    // Yaw grows linearly, so SLERP midpoints are exact.
    let local = [
        [90.0, 40.0, 0.0],
        [90.0, -40.0, 0.0],
        [-90.0, 45.0, 10.0],
        [-90.0, -45.0, 10.0],
    ];
    let pos = Array3::from_shape_fn((100, 4, 3), |(t, m, k)| {
        let a = (t as f64 * 0.5).to_radians();
        let [x, y, z] = local[m];
        [x * a.cos() - y * a.sin(), x * a.sin() + y * a.cos(), z][k]
    });
    let s = MarkerSet::new(
        pos,
        50.0,
        ["LF", "RF", "LB", "RB"].map(String::from).to_vec(),
        "mm",
    )
    .unwrap();
    let h = head_rotation(&s, &cfg()).unwrap();
    let tr = h.head_track(100.0).unwrap();
    assert_eq!(tr.n_frames(), 199);
    for k in 0..199 {
        assert!(
            (tr.data()[[k, 1]] - 0.25 * k as f64).abs() < 1e-9,
            "frame {k}"
        );
        assert!(tr.data()[[k, 0]].abs() < 1e-9 && tr.data()[[k, 2]].abs() < 1e-9);
    }
    // d_yaw is the per-frame slope, dd_yaw ~ 0 inside.
    assert!((tr.data()[[50, 4]] - 0.25).abs() < 1e-9);
    assert!(tr.data()[[50, 7]].abs() < 1e-9);
    assert_eq!(tr.names()[8], "dd_roll");
}

#[test]
fn c3d_writer_round_trips_in_every_variant() {
    let mut s = head_set(30);
    for k in 0..3 {
        s.positions[[7, 2, k]] = f64::NAN;
    }
    for proc in [Processor::Intel, Processor::Dec, Processor::Mips] {
        for storage in [Storage::Float, Storage::Int16 { scale: 0.1 }] {
            let p = tmp(&format!(
                "w-{proc:?}-{}.c3d",
                matches!(storage, Storage::Float)
            ));
            write_c3d(&p, &s, storage, proc).unwrap();
            let back = read_c3d(&p).unwrap();
            assert_eq!(back.labels, s.labels);
            assert_eq!(back.rate, 100.0);
            let tol = match storage {
                Storage::Float => 1e-3, // float32 at ~1.5 m
                Storage::Int16 { scale } => scale as f64 / 2.0 + 1e-9,
            };
            for (a, b) in back.positions.iter().zip(s.positions.iter()) {
                assert_eq!(a.is_nan(), b.is_nan(), "{proc:?} {storage:?}");
                if !a.is_nan() {
                    assert!((a - b).abs() <= tol, "{proc:?} {storage:?}: {a} vs {b}");
                }
            }
        }
    }
}

#[test]
fn motive_csv_and_trc_readers() {
    let csv = tmp("take.csv");
    std::fs::write(
        &csv,
        "Format Version,1.23,Take Name,t,Capture Frame Rate,120.000000,Export Frame Rate,120.000000,Rotation Type,Quaternion,Length Units,Meters,Coordinate Space,Global\n\
         \n\
         ,Type,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Marker,Marker,Marker,Marker,Marker,Marker\n\
         ,Name,Head,Head,Head,Head,Sub:LF,Sub:LF,Sub:LF,Sub:RF,Sub:RF,Sub:RF\n\
         ,ID,\"1\",\"1\",\"1\",\"1\",\"A1,B\",\"A1,B\",\"A1,B\",2,2,2\n\
         ,,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Position,Position,Position\n\
         Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,X,Y,Z\n\
         0,0.000000,0,0,0,1,0.1,0.2,1.5,0.3,0.4,1.6\n\
         1,0.008333,0,0,0,1,,,,0.31,0.41,1.61\n",
    )
    .unwrap();
    let s = read_motive_csv(&csv).unwrap();
    assert_eq!(s.labels, ["Sub:LF", "Sub:RF"]);
    assert_eq!((s.n_frames(), s.rate), (2, 120.0));
    assert!((s.positions[[0, 0, 2]] - 1500.0).abs() < 1e-9);
    assert!(!s.is_valid(1, 0) && s.is_valid(1, 1));
    assert_eq!(s.index_of("RF").unwrap(), 1);
    let bad = tmp("bad.csv");
    std::fs::write(&bad, "Format Version,1.23,Export Frame Rate,100,Length Units,Millimeters\n,Type,Marker,Marker,Marker\n,Name,A,A,A\n,,Position,Position,Position\nFrame,Time,X,Y,Z\n0,0,1,x,3\n").unwrap();
    let msg = read_motive_csv(&bad).unwrap_err().to_string();
    assert!(msg.contains("line 6") && msg.contains("\"x\""), "{msg}");

    let trc = tmp("walk.trc");
    std::fs::write(
        &trc,
        "PathFileType\t4\t(X/Y/Z)\twalk.trc\n\
         DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n\
         60.00\t60.00\t2\t2\tm\t60.00\t1\t2\n\
         Frame#\tTime\tLFHD\t\t\tRFHD\t\t\n\
         \t\tX1\tY1\tZ1\tX2\tY2\tZ2\n\
         \n\
         1\t0.000\t0.1\t1.6\t0.2\t0.3\t1.6\t0.2\n\
         2\t0.017\tNaN\tNaN\tNaN\t0.3\t1.61\t0.2\n",
    )
    .unwrap();
    let t = read_trc(&trc).unwrap();
    assert_eq!(t.labels, ["LFHD", "RFHD"]);
    assert_eq!((t.n_frames(), t.rate), (2, 60.0));
    assert!((t.positions[[0, 0, 1]] - 1600.0).abs() < 1e-9);
    assert!(!t.is_valid(1, 0));
    let nottrc = tmp("x.trc");
    std::fs::write(&nottrc, "hello\n").unwrap();
    assert!(read_trc(&nottrc)
        .unwrap_err()
        .to_string()
        .contains("PathFileType"));
}

#[test]
fn motive_csv_with_a_byte_order_mark_and_absurd_rates() {
    let body = ",Type,Marker,Marker,Marker\n,Name,A,A,A\n,,Position,Position,Position\nFrame,Time,X,Y,Z\n0,0,1,2,3\n1,0.01,1,2,3\n";
    let csv = tmp("bom.csv");
    std::fs::write(
        &csv,
        format!(
            "\u{feff}Format Version,1.23,Export Frame Rate,100,Length Units,Millimeters\n{body}"
        ),
    )
    .unwrap();
    let s = read_motive_csv(&csv).unwrap();
    assert_eq!((s.n_frames(), s.labels[0].as_str()), (2, "A"));
    for rate in ["1e-30", "0", "-1", "NaN", "inf", "1e308", "99999999999999"] {
        let p = tmp(&format!("rate{rate}.csv"));
        std::fs::write(
            &p,
            format!(
                "Format Version,1.23,Export Frame Rate,{rate},Length Units,Millimeters\n{body}"
            ),
        )
        .unwrap();
        let msg = read_motive_csv(&p).unwrap_err().to_string();
        assert!(
            msg.contains(&format!("rate{rate}.csv")) && msg.contains("Export Frame Rate"),
            "{msg}"
        );
        let t = tmp(&format!("rate{rate}.trc"));
        std::fs::write(
            &t,
            format!("PathFileType\t4\t(X/Y/Z)\tx.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n{rate}\t{rate}\t1\t1\tmm\t{rate}\t1\t1\nFrame#\tTime\tA\t\t\n\t\tX1\tY1\tZ1\n1\t0\t1\t2\t3\n"),
        )
        .unwrap();
        let msg = read_trc(&t).unwrap_err().to_string();
        assert!(
            msg.contains(&format!("rate{rate}.trc")) && msg.contains("DataRate"),
            "{msg}"
        );
    }
}

#[test]
fn head_config_keeps_its_invariants_when_deserialised() {
    let good = serde_json::to_string(&cfg()).unwrap();
    let back: HeadConfig = serde_json::from_str(&good).unwrap();
    assert_eq!(back, cfg());
    for bad in [
        r#"{"markers":["A","B"],"front":["A"],"back":["B"],"up":"Z"}"#,
        r#"{"markers":["A","B","C"],"front":["D"],"back":["B"],"up":"Z"}"#,
        r#"{"markers":["A","B","A"],"front":["A"],"back":["B"],"up":"Z"}"#,
        r#"{"markers":["A","B","C"],"front":[],"back":["B"],"up":"Z"}"#,
        r#"{"markers":["A","B","C"],"front":["A"],"back":["B"],"up":"Z","rigidity_tol_mm":-1}"#,
        r#"{"markers":["A","B","C"],"front":["A"],"back":["B"],"up":"Z","collinear_tol":2}"#,
        r#"{"markers":["A","B","C"],"front":["A"],"back":["B"],"up":"Z","colinear_tol":0.1}"#,
    ] {
        assert!(serde_json::from_str::<HeadConfig>(bad).is_err(), "{bad}");
    }
    // The tolerances are public: head_rotation checks them again.
    let mut c = cfg();
    c.rigidity_tol_mm = f64::NAN;
    assert!(matches!(
        head_rotation(&head_set(20), &c),
        Err(MocapError::Parameter {
            name: "rigidity_tol_mm",
            ..
        })
    ));
}

#[test]
fn output_rates_are_bounded() {
    let h = head_rotation(&head_set(50), &cfg()).unwrap();
    for r in [1e9, 1e-30, 0.0, -1.0, f64::NAN, f64::INFINITY, 5.0, 2000.0] {
        let e = h.head_track(r).unwrap_err().to_string();
        assert!(e.contains("10..1000 Hz"), "{r}: {e}");
    }
    assert_eq!(h.head_track(1000.0).unwrap().n_frames(), 491);
}
