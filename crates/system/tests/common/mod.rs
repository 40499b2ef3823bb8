//! What the hms-system test binaries share: a fresh temporary folder, a simulated corpus,
//! and a bundle's manifest without its alive models.
// Each test binary uses its own part of this module.
#![allow(dead_code)]

use hms_corpus::{load_corpus, LoadConfig, LoadedRecording, Manifest};
use hms_sim::{simulate, SimConfig};
use std::path::{Path, PathBuf};

/// An empty folder `<temp>/<prefix>-<pid>-<name>`, emptied if a run before left it.
pub(crate) fn tmp(prefix: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("{prefix}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The tiny corpus: 2 speakers, 3 recordings each of 12 s, seed 11.
pub(crate) fn tiny() -> SimConfig {
    SimConfig {
        seed: 11,
        speakers: 2,
        recordings: 3,
        minutes: 0.2,
    }
}

/// The corpus `cfg` simulated under `dir` and loaded, with its manifest.
pub(crate) fn simulated(dir: &Path, cfg: &SimConfig) -> (Manifest, Vec<LoadedRecording>) {
    let rep = simulate(dir, cfg).unwrap();
    let m = Manifest::load(&rep.manifest).unwrap();
    let corpus = load_corpus(&m, &LoadConfig::default()).unwrap();
    (m, corpus)
}

/// Removes every `alive` entry from bundle `p`'s manifest.
#[allow(dead_code)]
pub(crate) fn drop_alive(p: &Path) {
    let m = p.join("manifest.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&m).unwrap()).unwrap();
    for (_, e) in v["speakers"].as_object_mut().unwrap() {
        e.as_object_mut().unwrap().remove("alive");
    }
    std::fs::write(&m, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
}
