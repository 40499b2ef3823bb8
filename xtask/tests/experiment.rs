//! Smoke test of the main job: `xtask experiment dnn-blstm-bn --quick` runs end to end on the
//! simulated corpus and writes results, models, synthesised motion and BVH files.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

#[test]
fn quick_experiment_runs_end_to_end() {
    let out = std::env::temp_dir().join(format!("hms-experiment-{}", std::process::id()));
    let status = Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args([
            "experiment",
            "dnn-blstm-bn",
            "--quick",
            "--epochs",
            "2",
            "--out",
        ])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let r: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(r["system"], "dnn-blstm-bn");
    for key in [
        "global_cca",
        "local_cca",
        "global_cca_post",
        "local_cca_post",
    ] {
        let v = r["mean"][key].as_f64().unwrap();
        assert!(v.is_finite() && (-1.0..=1.0).contains(&v), "{key} = {v}");
    }
    assert_eq!(r["speakers"].as_object().unwrap().len(), 3);
    for f in [
        "bottleneck.hmsnet",
        "spk1.hmsnet",
        "spk1_rec3_synth.npy",
        "spk1_rec3_synth.bvh",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
    let m = hms_nets::ModelFile::load(&out.join("spk2.hmsnet")).unwrap();
    assert_eq!(m.meta["system"], "dnn-blstm-bn");
    std::fs::remove_dir_all(&out).unwrap();
}
