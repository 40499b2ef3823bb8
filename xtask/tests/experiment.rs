//! The main job under CI: `xtask experiment SYSTEM --quick --baseline
//! fixtures/experiment/cca_baseline.json` for each of the four systems runs end to end on the
//! simulated corpus, writes results, models, synthesised motion and BVH files, and its mean
//! CCA scores stay within the baseline's tolerance (the CCA regression guard).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;
use std::sync::Mutex;

/// The tests here run one at a time: two experiments at once would oversubscribe a 2-core
/// machine and race to generate the shared simulated corpus.
static SERIAL: Mutex<()> = Mutex::new(());

fn run_system(system: &str, out: &Path, baseline: &Path) -> serde_json::Value {
    let output = Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(["experiment", system, "--quick", "--baseline"])
        .arg(baseline)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "experiment {system} failed:\n{stdout}\n{stderr}"
    );
    assert!(
        stdout.contains("CCA scores within the baseline"),
        "{stdout}"
    );
    serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap()
}

#[test]
fn four_systems_run_end_to_end_within_the_cca_baseline() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let baseline = root.join("fixtures/experiment/cca_baseline.json");
    let base = std::env::temp_dir().join(format!("hms-experiment-{}", std::process::id()));
    for system in ["dnn", "dnn-bn", "dnn-blstm", "dnn-blstm-bn"] {
        let out = base.join(system);
        let r = run_system(system, &out, &baseline);
        assert_eq!(r["system"], system);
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
        let mut files = vec!["spk1.hmsnet", "spk1_rec3_synth.npy", "spk1_rec3_synth.bvh"];
        if system.ends_with("-bn") {
            files.push("bottleneck.hmsnet");
        }
        for f in files {
            assert!(out.join(f).exists(), "{system}: {f}");
        }
        let m = hms_nets::ModelFile::load(&out.join("spk2.hmsnet")).unwrap();
        assert_eq!(m.meta["system"], system);
    }
    std::fs::remove_dir_all(&base).unwrap();
}

#[test]
fn a_baseline_above_the_scores_fails_the_run_and_keeps_the_results() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let base = std::env::temp_dir().join(format!("hms-experiment-fail-{}", std::process::id()));
    std::fs::create_dir_all(&base).unwrap();
    let baseline = base.join("impossible.json");
    std::fs::write(
        &baseline,
        r#"{"tolerance": 0.0, "settings": {"quick": true, "seed": 2016, "max_epochs": 1},
            "systems": {"dnn": {"global_cca": 0.99, "local_cca": 0.99, "global_cca_post": 0.99, "local_cca_post": 0.99}}}"#,
    )
    .unwrap();
    let out = base.join("dnn");
    let output = Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args([
            "experiment",
            "dnn",
            "--quick",
            "--epochs",
            "1",
            "--baseline",
        ])
        .arg(&baseline)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(stderr.contains("CCA regression"), "{stderr}");
    assert!(stderr.contains("impossible.json"), "{stderr}");
    // The results were written before the check.
    assert!(out.join("results.json").exists());
    std::fs::remove_dir_all(&base).unwrap();
}
