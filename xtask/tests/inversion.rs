//! `xtask train-inversion` and `xtask features --inversion` end to end on a small simulated
//! corpus, with EMA as `.npy` and as EST files, and their refusals: EMA shorter than the audio,
//! an EST file with a non-numeric value, a model trained for other front-end settings, a file
//! that is not a model. Nothing partial is written on failure.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_track::{ByteOrder, EstFormat, EstTrack, Track};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn xtask(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(args)
        .output()
        .unwrap()
}

fn text(o: &Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A 1-speaker, 3-recording, 12-second simulated corpus in a fresh folder.
fn corpus(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hms-xinv-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let o = xtask(&[
        "simulate",
        "--out",
        s(&dir),
        "--speakers",
        "1",
        "--recordings",
        "3",
        "--minutes",
        "0.2",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    dir
}

/// Rewrites the manifest so that recording `id` takes its EMA from `file`.
fn point_ema(dir: &Path, id: &str, file: &str) {
    let m = dir.join("manifest.toml");
    let t = std::fs::read_to_string(&m).unwrap();
    let t = t.replace(
        &format!("ema = \"ema/{id}.npy\""),
        &format!("ema = \"{file}\""),
    );
    std::fs::write(&m, t).unwrap();
}

const MNGU0: [&str; 12] = [
    "upperlip_py",
    "upperlip_pz",
    "lowerlip_py",
    "lowerlip_pz",
    "jaw_py",
    "jaw_pz",
    "T1_py",
    "T1_pz",
    "T2_py",
    "T2_pz",
    "T3_py",
    "T3_pz",
];

/// The recording's true EMA, resampled by repetition to 200 Hz, as an MNGU0-style EST file.
fn est_from_npy(dir: &Path, id: &str, frames: Option<usize>, format: EstFormat) -> String {
    let (t, _) = Track::read_npy(&dir.join(format!("ema/{id}.npy"))).unwrap();
    let n = frames.unwrap_or(t.n_frames());
    let data = ndarray::Array2::from_shape_fn((2 * n, 12), |(i, c)| t.data()[[i / 2, c]]);
    let times = (0..2 * n).map(|i| i as f64 / 200.0).collect();
    let est = EstTrack::new(times, data, MNGU0.iter().map(|s| s.to_string()).collect()).unwrap();
    let file = format!("ema/{id}.ema");
    hms_track::write_est(&dir.join(&file), &est, format).unwrap();
    file
}

#[test]
fn trains_and_extracts_52_columns_with_npy_and_est_ema() {
    let dir = corpus("ok");
    // The training recording's EMA as binary EST at 200 Hz, MNGU0 channel names.
    let file = est_from_npy(
        &dir,
        "spk1_rec1",
        None,
        EstFormat::Binary(ByteOrder::Little),
    );
    point_ema(&dir, "spk1_rec1", &file);
    let model = dir.join("out/model.hmsinv");
    let o = xtask(&[
        "train-inversion",
        "--corpus",
        s(&dir.join("manifest.toml")),
        "--out",
        s(&model),
        "--quick",
        "--epochs",
        "2",
    ]);
    let out = text(&o);
    assert!(o.status.success(), "{out}");
    assert!(out.contains("[dnn] epoch  1: train RMSE"), "{out}");
    assert!(out.contains("[blstm] epoch  2:"), "{out}");
    assert!(out.contains("test ("), "{out}");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(model.with_extension("json")).unwrap()).unwrap();
    let rmse = report["test"]["rmse"].as_f64().unwrap();
    assert!(rmse.is_finite() && rmse > 0.0, "{rmse}");
    assert_eq!(report["report"]["candidates"].as_array().unwrap().len(), 2);
    // 52 columns for new audio.
    let f = dir.join("f.npy");
    let o = xtask(&[
        "features",
        "--wav",
        s(&dir.join("audio/spk1_rec3.wav")),
        "--inversion",
        s(&model),
        "--out",
        s(&f),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let (t, meta) = Track::read_npy(&f).unwrap();
    assert_eq!(t.n_dims(), 52);
    assert_eq!(t.n_frames(), 1200);
    let names = t.names();
    assert_eq!(
        (
            &*names[13],
            &*names[14],
            &*names[25],
            &*names[26],
            &*names[40],
            &*names[51]
        ),
        (
            "energy",
            "ema_ul_x",
            "ema_td_y",
            "d_mcep1",
            "d_ema_ul_x",
            "d_ema_td_y"
        )
    );
    assert!(meta.extra["inversion"]["model"].is_string());

    // Other front-end settings: refused, naming both; nothing written.
    let g = dir.join("g.npy");
    let o = xtask(&[
        "features",
        "--wav",
        s(&dir.join("audio/spk1_rec3.wav")),
        "--inversion",
        s(&model),
        "--mcep-floor",
        "0.001",
        "--out",
        s(&g),
    ]);
    let out = text(&o);
    assert!(!o.status.success());
    assert!(
        out.contains("mcep.floor (model 1e-12, given 0.001)"),
        "{out}"
    );
    assert!(!g.exists() && !g.with_extension("json").exists());
    // Not a model.
    let o = xtask(&[
        "features",
        "--wav",
        s(&dir.join("audio/spk1_rec3.wav")),
        "--inversion",
        s(&dir.join("manifest.toml")),
        "--out",
        s(&g),
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("not an hmsynth inversion model"));
    assert!(!g.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn short_or_broken_ema_is_refused_and_nothing_is_written() {
    let dir = corpus("bad");
    let model = dir.join("model.hmsinv");
    let run = |dir: &Path| {
        xtask(&[
            "train-inversion",
            "--corpus",
            s(&dir.join("manifest.toml")),
            "--out",
            s(&model),
            "--quick",
            "--epochs",
            "1",
        ])
    };
    // 8 of 12 seconds of EMA.
    let file = est_from_npy(&dir, "spk1_rec2", Some(800), EstFormat::Ascii);
    point_ema(&dir, "spk1_rec2", &file);
    let o = run(&dir);
    let out = text(&o);
    assert!(!o.status.success());
    assert!(
        out.contains("spk1_rec2")
            && out.contains("covers 0.000..8.000 s (8.000 s) but the audio lasts 12.000 s"),
        "{out}"
    );
    assert!(!model.exists() && !model.with_extension("json").exists());
    // A non-numeric value in an ASCII EST file, named with its frame and channel.
    let file = est_from_npy(&dir, "spk1_rec2", None, EstFormat::Ascii);
    let p = dir.join(&file);
    let t = std::fs::read_to_string(&p).unwrap();
    let mut lines: Vec<String> = t.lines().map(String::from).collect();
    let first = lines.iter().position(|l| l == "EST_Header_End").unwrap() + 1;
    lines[first + 3] = lines[first + 3].replacen('\t', "\tx", 2);
    std::fs::write(&p, lines.join("\n") + "\n").unwrap();
    let o = run(&dir);
    let out = text(&o);
    assert!(!o.status.success());
    assert!(
        out.contains("spk1_rec2.ema") && out.contains("frame 3"),
        "{out}"
    );
    assert!(!model.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}
