//! The simulated corpus with BVH skeletons: manifest -> loading -> head track on
//! BVH input matches the generator's truth; the C3D files do not depend on the mode.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)]

use hms_blas as _;
use hms_corpus::{load_corpus, LoadConfig, Manifest};
use hms_sim::{simulate, simulate_with, SimConfig, SimMocap, SimOptions};
use hms_track::Track;
use std::path::PathBuf;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hms-bvhcorpus-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

const SMALL: SimConfig = SimConfig {
    seed: 11,
    speakers: 1,
    recordings: 3,
    minutes: 0.3,
};

#[test]
fn bvh_corpus_head_tracks_match_the_truth_and_the_markers() {
    let dir = tmp("both");
    let rep = simulate_with(
        &dir,
        &SMALL,
        &SimOptions {
            mocap: SimMocap::Both,
            force: false,
            ..Default::default()
        },
    )
    .unwrap();
    let bvh_manifest = rep.bvh_manifest.clone().unwrap();
    let text = std::fs::read_to_string(&bvh_manifest).unwrap();
    assert!(text.contains("joint = \"Head\"") && !text.contains("markers"));
    let mb = Manifest::load(&bvh_manifest).unwrap();
    assert!(mb.warnings.is_empty(), "{:?}", mb.warnings);
    assert_eq!(mb.recordings[0].joint.as_deref(), Some("Head"));
    let mc = Manifest::load(&rep.manifest).unwrap();
    let cfg = LoadConfig::default();
    let from_bvh = load_corpus(&mb, &cfg).unwrap();
    let from_c3d = load_corpus(&mc, &cfg).unwrap();
    for (b, c) in from_bvh.iter().zip(&from_c3d) {
        let (truth, _) = Track::read_npy(&dir.join(format!("truth/{}_head.npy", b.id))).unwrap();
        let off = ((b.head.start() - truth.start()) * 100.0).round() as usize;
        let (mut worst, mut worst_c3d) = (0.0_f64, 0.0_f64);
        for t in 0..b.head.n_frames() {
            for k in 0..3 {
                worst = worst.max((b.head.data()[[t, k]] - truth.data()[[t + off, k]]).abs());
                worst_c3d = worst_c3d.max((b.head.data()[[t, k]] - c.head.data()[[t, k]]).abs());
            }
        }
        eprintln!(
            "{}: BVH head vs truth max {worst:.2e} deg, vs C3D markers max {worst_c3d:.3} deg",
            b.id
        );
        // Six decimals per channel over a four-joint chain: about 1e-5 degrees.
        assert!(worst < 1e-4, "{}: {worst}", b.id);
        // Marker noise and gap filling: within the marker path's own error of the truth.
        assert!(worst_c3d < 1.5, "{}: {worst_c3d}", b.id);
        assert_eq!(b.head.n_frames(), c.head.n_frames());
        assert_eq!(b.speech, c.speech);
    }
    // The C3D files of a seed are the same with or without the BVH files.
    let only = tmp("c3d");
    simulate(&only, &SMALL).unwrap();
    for f in [
        "mocap/spk1_rec2.c3d",
        "manifest.toml",
        "audio/spk1_rec1.wav",
        "truth/spk1_rec3_head.npy",
    ] {
        assert_eq!(
            std::fs::read(dir.join(f)).unwrap(),
            std::fs::read(only.join(f)).unwrap(),
            "{f}"
        );
    }
    // BVH only: manifest.toml names the skeletons.
    let bvh_only = tmp("bvh");
    let r = simulate_with(
        &bvh_only,
        &SMALL,
        &SimOptions {
            mocap: SimMocap::Bvh,
            force: false,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(r.bvh_manifest.is_none());
    assert!(std::fs::read_to_string(&r.manifest)
        .unwrap()
        .contains("spk1_rec1.bvh"));
    assert!(!bvh_only.join("mocap/spk1_rec1.c3d").exists());
    assert_eq!(
        std::fs::read(bvh_only.join("mocap/spk1_rec1.bvh")).unwrap(),
        std::fs::read(dir.join("mocap/spk1_rec1.bvh")).unwrap()
    );
    for d in [dir, only, bvh_only] {
        std::fs::remove_dir_all(d).unwrap();
    }
}
