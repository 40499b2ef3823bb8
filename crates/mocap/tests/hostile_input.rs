//! The hostile-input probe's mocap cases: declared frame counts that disagree with the rows
//! of a TRC, a truncated last row, BVH angles of 1e17 degrees, markers at 1e-30 of the unit,
//! a marker both in front and at the back, and inputs that are not regular files.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_mocap::{
    head_rotation, parse_bvh, read_bvh, read_c3d, read_trc, HeadConfig, MarkerSet, UpAxis,
};
use ndarray::Array3;
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hms-mocap-hostile-input-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

/// A TRC of two markers declaring `declared` frames and holding `rows` rows.
fn trc(declared: &str, rows: usize) -> String {
    let mut s = format!(
        "PathFileType\t4\t(X/Y/Z)\tx.trc\n\
         DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n\
         100\t100\t{declared}\t2\tmm\t100\t1\t{declared}\n\
         Frame#\tTime\tA\t\t\tB\t\t\n\
         \t\tX1\tY1\tZ1\tX2\tY2\tZ2\n\n"
    );
    for t in 0..rows {
        s += &format!(
            "{}\t{:.2}\t1.0\t2.0\t3.0\t4.0\t5.0\t6.0\n",
            t + 1,
            t as f64 / 100.0
        );
    }
    s
}

fn read_trc_text(name: &str, text: &str) -> hms_mocap::Result<MarkerSet> {
    let p = tmp(name);
    std::fs::write(&p, text).unwrap();
    read_trc(&p)
}

#[test]
fn trc_num_frames_is_checked_like_bvh_frames() {
    // The probe: NumFrames 1000, 2^63 or 10 declared with 500 rows read all 500, no warning.
    for declared in ["1000", "9223372036854775808"] {
        let e = read_trc_text("more.trc", &trc(declared, 500))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("truncated")
                && e.contains(&format!("NumFrames is {declared}"))
                && e.contains("500 rows"),
            "{e}"
        );
    }
    let set = read_trc_text("fewer.trc", &trc("10", 500)).unwrap();
    assert_eq!(set.n_frames(), 10);
    assert_eq!(set.warnings.len(), 1, "{:?}", set.warnings);
    assert!(
        set.warnings[0].contains("490 row(s) after the 10 frames"),
        "{:?}",
        set.warnings
    );
    let set = read_trc_text("exact.trc", &trc("500", 500)).unwrap();
    assert_eq!((set.n_frames(), set.warnings.len()), (500, 0));
    let e = read_trc_text("nan.trc", &trc("many", 5))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("NumFrames \"many\" is not a whole number"),
        "{e}"
    );
}

#[test]
fn a_truncated_last_trc_row_is_an_error_not_a_missing_frame() {
    let mut text = trc("3", 3);
    // Cut the file in the middle of the last row's second marker.
    let cut = text.rfind("\t5.0").unwrap();
    text.truncate(cut);
    let e = read_trc_text("cut.trc", &text).unwrap_err().to_string();
    assert!(
        e.contains("line 9") && e.contains("truncated") && e.contains("of its 8 fields"),
        "{e}"
    );
    // The same row complete but for its missing markers (empty fields, line end) is a frame
    // with the markers missing, as before.
    let mut text = trc("3", 2);
    text += "3\t0.02\t1.0\t2.0\t3.0\n";
    let set = read_trc_text("short-row.trc", &text).unwrap();
    assert!(set.is_valid(2, 0) && !set.is_valid(2, 1));
}

fn bvh(values: &str) -> String {
    format!(
        "HIERARCHY\nROOT Head\n{{\n\tOFFSET 0 0 0\n\tCHANNELS 3 Zrotation Xrotation Yrotation\n\tEnd Site\n\t{{\n\t\tOFFSET 0 10 0\n\t}}\n}}\nMOTION\nFrames: 2\nFrame Time: 0.01\n0 0 0\n{values}\n"
    )
}

#[test]
fn bvh_angles_beyond_a_million_degrees_are_errors() {
    // The probe's 1e17 degrees was accepted.
    for v in ["1e17 0 0", "0 -1e17 0", "0 0 1000001"] {
        let e = parse_bvh(&bvh(v), Path::new("big.bvh"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("line 15") && e.contains("degrees") && e.contains("Head"),
            "{v}: {e}"
        );
    }
    assert!(parse_bvh(&bvh("720 -1e6 359.5"), Path::new("ok.bvh")).is_ok());
}

#[test]
fn a_marker_in_front_and_at_the_back_is_an_error() {
    let e = HeadConfig::new(&["A", "B", "C"], &["A"], &["A", "B"], UpAxis::Z)
        .unwrap_err()
        .to_string();
    assert!(e.contains("\"A\"") || e.contains("= A"), "{e}");
    assert!(e.contains("both in front and at the back"), "{e}");
}

/// Four head markers, rigid over 20 frames, at `scale` millimetres per unit of the layout.
fn head_markers(scale: f64) -> MarkerSet {
    let layout = [
        [80.0, 40.0, 0.0],
        [80.0, -40.0, 0.0],
        [-60.0, 50.0, 10.0],
        [-60.0, -50.0, 10.0],
    ];
    let mut x = Array3::zeros((20, 4, 3));
    for t in 0..20 {
        for (m, p) in layout.iter().enumerate() {
            for k in 0..3 {
                x[[t, m, k]] = p[k] * scale + if k == 1 { t as f64 * 0.1 * scale } else { 0.0 };
            }
        }
    }
    MarkerSet::new(
        x,
        100.0,
        vec!["LF".into(), "RF".into(), "LB".into(), "RB".into()],
        "mm",
    )
    .unwrap()
}

#[test]
fn markers_at_implausible_scales_get_a_clear_error() {
    // The probe: markers at 1e-30 of the unit were "front-back direction is vertical".
    let cfg = HeadConfig::new(
        &["LF", "RF", "LB", "RB"],
        &["LF", "RF"],
        &["LB", "RB"],
        UpAxis::Z,
    )
    .unwrap();
    assert!(head_rotation(&head_markers(1.0), &cfg).is_ok());
    for scale in [1e-30, 1e-9, 1e12] {
        let e = head_rotation(&head_markers(scale), &cfg)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("units") && !e.contains("vertical"),
            "{scale}: {e}"
        );
    }
}

#[cfg(unix)]
#[test]
fn fifos_and_devices_are_refused_without_blocking() {
    // The probe: a FIFO named as a mocap file hung, a symlink to /dev/zero read gigabytes.
    let fifo = tmp("a-fifo.trc");
    let _ = std::fs::remove_file(&fifo);
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    let zero = tmp("zero-link.c3d");
    let _ = std::fs::remove_file(&zero);
    std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
    let e = read_c3d(&zero).unwrap_err().to_string();
    assert!(
        e.contains("not a regular file") && e.contains("zero-link.c3d"),
        "{e}"
    );
    let e = read_bvh(&zero).unwrap_err().to_string();
    assert!(e.contains("not a regular file"), "{e}");
    if made.is_ok_and(|s| s.success()) {
        let e = read_trc(&fifo).unwrap_err().to_string();
        assert!(e.contains("not a regular file (a FIFO or pipe)"), "{e}");
    }
}
