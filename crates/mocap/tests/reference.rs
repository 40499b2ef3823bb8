//! hms-mocap against the numpy 2.4.6 / scipy 1.17.1 / ezc3d 1.7.2 references of
//! `fixtures/mocap/make_refs.py` on two real OptiTrack C3D files.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)]

use hms_blas as _;
use hms_mocap::rotation::{angle_between, from_zxy, Mat3};
use hms_mocap::{
    bvh_to_head, head_rotation, read_bvh, read_c3d, write_bvh, FrameStatus, HeadConfig, MarkerSet,
    UpAxis,
};
use ndarray::{Array1, Array2, Array3};
use ndarray_npy::read_npy;
use std::path::PathBuf;

fn fx(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../fixtures/mocap")
        .join(rel)
}

struct Trial {
    file: &'static str,
    out: &'static str,
    markers: &'static [&'static str],
    front: &'static [&'static str],
    back: &'static [&'static str],
    blank: &'static [(&'static str, usize, usize)],
}

const TENNIS: Trial = Trial {
    file: "kinematics_tennis_serve.c3d",
    out: "tennis_serve",
    markers: &["LFHD", "RFHD", "LBHD", "RBHD"],
    front: &["LFHD", "RFHD"],
    back: &["LBHD", "RBHD"],
    blank: &[],
};
const BASKET: Trial = Trial {
    file: "kinematics_basket_sprint.c3d",
    out: "basket_sprint",
    markers: &["Forehead", "TempleL", "EarL"],
    front: &["Forehead"],
    back: &["EarL"],
    blank: &[],
};
const GAPS: Trial = Trial {
    file: "kinematics_tennis_serve.c3d",
    out: "tennis_serve_synthgaps",
    markers: &["LFHD", "RFHD", "LBHD", "RBHD"],
    front: &["LFHD", "RFHD"],
    back: &["LBHD", "RBHD"],
    blank: &[("RBHD", 200, 230), ("LFHD", 400, 410), ("RFHD", 400, 410)],
};

fn load(trial: &Trial) -> MarkerSet {
    let all = read_c3d(&fx(trial.file)).unwrap();
    let mut set = all.select(trial.markers).unwrap();
    for &(m, a, b) in trial.blank {
        let j = trial.markers.iter().position(|x| *x == m).unwrap();
        for t in a..b {
            for k in 0..3 {
                set.positions[[t, j, k]] = f64::NAN;
            }
        }
    }
    set
}

fn mat(a: &Array3<f64>, t: usize) -> Mat3 {
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = a[[t, i, j]];
        }
    }
    m
}

#[test]
fn c3d_reader_matches_ezc3d() {
    for trial in [&TENNIS, &BASKET] {
        let set = load(trial);
        let want: Array3<f64> = read_npy(fx(&format!("out/{}/markers_mm.npy", trial.out))).unwrap();
        assert_eq!(set.positions.dim(), want.dim(), "{}", trial.out);
        let mut worst = 0.0_f64;
        for (a, b) in set.positions.iter().zip(want.iter()) {
            assert_eq!(
                a.is_nan(),
                b.is_nan(),
                "{}: missing mask differs",
                trial.out
            );
            if !a.is_nan() {
                worst = worst.max((a - b).abs());
            }
        }
        assert!(worst <= 1e-9, "{}: {worst} mm", trial.out);
    }
    let t = read_c3d(&fx(TENNIS.file)).unwrap();
    assert_eq!((t.n_frames(), t.n_markers(), t.rate), (1092, 39, 50.0));
    assert_eq!(t.source_units, "m");
    assert!(t.labels.iter().any(|l| l == "Derrick:LFHD"));
}

fn check_trial(trial: &Trial) {
    let set = load(trial);
    let cfg = HeadConfig::new(trial.markers, trial.front, trial.back, UpAxis::Z).unwrap();
    let head = head_rotation(&set, &cfg).unwrap();
    let dir = format!("out/{}/", trial.out);
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(fx(&format!("{dir}meta.json"))).unwrap()).unwrap();
    assert_eq!(
        head.reference_frame as u64,
        meta["reference_frame"].as_u64().unwrap()
    );
    assert_eq!(
        head.first_fully_visible as u64,
        meta["first_fully_visible_frame"].as_u64().unwrap()
    );
    let status: Array1<i8> = read_npy(fx(&format!("{dir}status.npy"))).unwrap();
    let ours: Vec<i8> = head.status.iter().map(|&s| s as i8).collect();
    assert_eq!(ours, status.to_vec(), "{}: status per frame", trial.out);
    let c = head.counts();
    assert_eq!(
        c.fitted_all as u64,
        meta["counts"]["fitted_all"].as_u64().unwrap()
    );
    assert_eq!(
        c.slerp_filled as u64,
        meta["counts"]["slerp_filled"].as_u64().unwrap()
    );
    // Heading axes.
    let a: Array2<f64> = read_npy(fx(&format!("{dir}heading_axes_lab.npy"))).unwrap();
    for i in 0..3 {
        for j in 0..3 {
            assert!((head.heading_axes[i][j] - a[[i, j]]).abs() < 1e-12);
        }
    }
    // Rotations: every fitted, subset-fitted and SLERP-filled frame within 1e-6 degrees.
    let rh: Array3<f64> = read_npy(fx(&format!("{dir}rot_head.npy"))).unwrap();
    let mut worst = [0.0_f64; 3];
    for t in 0..set.n_frames() {
        if let Some(r) = head.rot_head(t) {
            let k = head.status[t] as usize;
            worst[k] = worst[k].max(angle_between(&r, &mat(&rh, t)).to_degrees());
        } else {
            assert!(rh[[t, 0, 0]].is_nan());
        }
    }
    eprintln!(
        "{}: max rotation error (fitted, subset, filled) = {worst:?} deg",
        trial.out
    );
    assert!(worst.iter().all(|&w| w < 1e-6), "{}: {worst:?}", trial.out);
    // Fit RMS like numpy.
    let rms: Array1<f64> = read_npy(fx(&format!("{dir}fit_rms_mm.npy"))).unwrap();
    let rig: Array1<f64> = read_npy(fx(&format!("{dir}rigidity_dev_mm.npy"))).unwrap();
    for t in 0..set.n_frames() {
        assert_eq!(head.fit_rms_mm[t].is_nan(), rms[t].is_nan());
        if !rms[t].is_nan() {
            assert!((head.fit_rms_mm[t] - rms[t]).abs() < 1e-9);
        }
        if !rig[t].is_nan() {
            assert!((head.rigidity_dev_mm[t] - rig[t]).abs() < 1e-9);
        }
    }
    // Euler angles of every frame with a rotation.
    let eul: Array2<f64> = read_npy(fx(&format!("{dir}euler_deg.npy"))).unwrap();
    let (a0, _) = head.span().unwrap();
    let ours = head.euler_deg();
    let mut worst_e = 0.0_f64;
    for (i, e) in ours.iter().enumerate() {
        for k in 0..3 {
            worst_e = worst_e.max((e[k] - eul[[a0 + i, k]]).abs());
        }
    }
    eprintln!("{}: max Euler error {worst_e:e} deg", trial.out);
    assert!(worst_e < 1e-6);
}

#[test]
fn tennis_serve_matches_reference() {
    check_trial(&TENNIS);
}

#[test]
fn basket_sprint_matches_reference() {
    check_trial(&BASKET);
}

#[test]
fn synthetic_gaps_match_reference() {
    check_trial(&GAPS);
}

#[test]
fn bvh_round_trip_and_reference_bvh() {
    let set = load(&TENNIS);
    let cfg = HeadConfig::new(TENNIS.markers, TENNIS.front, TENNIS.back, UpAxis::Z).unwrap();
    let head = head_rotation(&set, &cfg).unwrap();
    let rots: Vec<Mat3> = (0..set.n_frames())
        .map(|t| head.rot_head(t).unwrap())
        .collect();
    let path = std::env::temp_dir().join(format!("hms-mocap-{}.bvh", std::process::id()));
    write_bvh(&path, "Head", &rots, 50.0).unwrap();
    let back = read_bvh(&path).unwrap();
    assert_eq!(back.n_frames(), rots.len());
    assert!((back.frame_time - 0.02).abs() < 1e-15);
    assert_eq!(back.rate, 50.0);
    let rb: Vec<Mat3> = back
        .global_rotations(0)
        .unwrap()
        .iter()
        .map(bvh_to_head)
        .collect();
    let worst = rots
        .iter()
        .zip(&rb)
        .map(|(a, b)| angle_between(a, b).to_degrees())
        .fold(0.0, f64::max);
    eprintln!("BVH round trip: {worst:e} deg");
    assert!(worst < 1e-6);
    // Our channels agree with the reference BVH (written by make_refs.py with 6 decimals).
    let reference = read_bvh(&fx("out/tennis_serve/head_zxy.bvh")).unwrap();
    assert_eq!(reference.joints[0].channels, back.joints[0].channels);
    let worst = reference
        .motion
        .rows()
        .into_iter()
        .zip(&rots)
        .map(|(f, r)| {
            let rr = bvh_to_head(&from_zxy(
                f[0].to_radians(),
                f[1].to_radians(),
                f[2].to_radians(),
            ));
            angle_between(&rr, r).to_degrees()
        })
        .fold(0.0, f64::max);
    assert!(worst < 2e-6, "{worst}");
    std::fs::remove_file(&path).unwrap();
    let _ = FrameStatus::Fitted;
}
