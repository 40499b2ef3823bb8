//! Every numeric flag is checked once, when the flags are parsed, against its entry in the
//! table of limits (`hms_system::limits`): NaN, negative and out-of-range values are refused
//! with the limit in the message (clap's exit status 2) before any file is read or written.
//! The values are those of the hostile-input probe of 815 cases, which found several of them
//! accepted: `--tolerance NaN` passing every `blender-check` and writing an unusable
//! baseline, `--tolerance -1`, `--smooth 2999` failing only after synthesis, `--mcep-floor
//! 1e308` (24 of 28 columns constant) and `--jobs-at-once 0`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

/// Runs `xtask` with `args`; returns the exit status and stderr.
fn run(args: &[&str]) -> (Option<i32>, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(args)
        .current_dir(std::env::temp_dir())
        .output()
        .unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// Each command with the flags it requires (none of these files exist: a refused flag must
/// stop the run before they are looked at).
fn command(name: &str) -> Vec<&'static str> {
    match name {
        "features" => vec!["features", "--wav", "no.wav", "--out", "no.npy"],
        "head-motion" => vec!["head-motion", "--input", "no.c3d", "--out", "no.npy"],
        "synth" => vec![
            "synth", "--model", "no-model", "--wav", "no.wav", "--out", "no.csv",
        ],
        "cca" => vec!["cca", "--a", "no-a.npy", "--b", "no-b.npy"],
        "simulate" => vec!["simulate", "--out", "no-corpus"],
        "experiment" => vec!["experiment", "dnn", "--corpus", "no-manifest.toml"],
        "train-inversion" => vec![
            "train-inversion",
            "--corpus",
            "no-manifest.toml",
            "--out",
            "no.inv",
        ],
        "blender-check" => vec!["blender-check", "--bvh", "no.bvh"],
        "bench" => vec!["bench", "nets"],
        other => panic!("{other}"),
    }
}

#[test]
fn every_numeric_flag_refuses_values_outside_its_limit() {
    // (command, flag, value, a piece of the limit the message must give)
    let cases: &[(&str, &str, &str, &str)] = &[
        ("features", "--mcep-floor", "1e308", "0..=0.001"),
        ("features", "--mcep-floor", "NaN", "0..=0.001"),
        ("features", "--mcep-floor", "-1", "0..=0.001"),
        ("features", "--channel", "70000", "0..=65534"),
        ("head-motion", "--rate", "NaN", "10..=1000 Hz"),
        ("head-motion", "--rate", "5", "10..=1000 Hz"),
        (
            "synth",
            "--smooth",
            "2999",
            "odd in 5..=1001 frames, or 0 (off)",
        ),
        ("synth", "--smooth", "12", "odd in 5..=1001"),
        ("synth", "--scale", "NaN", "0..=100"),
        ("synth", "--scale", "-1", "0..=100"),
        ("synth", "--rate", "0", "0.1..=10000 frames per second"),
        ("synth", "--rate", "inf", "0.1..=10000"),
        ("synth", "--chunk-seconds", "0.5", "1..=3600 s"),
        ("synth", "--blstm-halo-seconds", "-1", "0..=3600 s"),
        ("synth", "--blas-threads", "5000", "0..=1024"),
        ("synth", "--channel", "-1", "0..=65534"),
        ("cca", "--window", "2", "3..="),
        ("cca", "--hop", "0", "1..="),
        ("cca", "--rate", "NaN", "1..=10000 frames per second"),
        ("cca", "--rate", "-100", "1..=10000"),
        ("cca", "--columns", "0", "1..="),
        ("cca", "--bins", "0", "1..=100000"),
        ("cca", "--fd-window", "2000", "1..=1024 frames"),
        ("simulate", "--speakers", "0", "1..=100"),
        ("simulate", "--recordings", "2", "3..=100"),
        ("simulate", "--minutes", "NaN", "0.1..=30 minutes"),
        ("experiment", "--tolerance", "NaN", "0..=1"),
        ("experiment", "--tolerance", "-1", "0..=1"),
        ("experiment", "--jobs-at-once", "0", "1..=256"),
        ("experiment", "--blas-threads", "-1", "0..=1024"),
        ("train-inversion", "--epochs", "0", "1..=100000"),
        ("train-inversion", "--blas-threads", "NaN", "0..=1024"),
        ("blender-check", "--tolerance", "NaN", "0..=180 degrees"),
        ("blender-check", "--tolerance", "-1", "0..=180 degrees"),
        ("blender-check", "--timeout-s", "0", "1..=86400 s"),
        ("bench", "--repeats", "0", "1..=1000"),
    ];
    for (cmd, flag, value, limit) in cases {
        let mut args = command(cmd);
        let arg = format!("{flag}={value}");
        args.push(&arg);
        let (code, e) = run(&args);
        assert!(
            code == Some(2) && e.contains(flag) && e.contains(value) && e.contains(limit),
            "{cmd} {arg}: exit {code:?}: {e}"
        );
    }
}

#[test]
fn values_at_the_limits_pass_the_flags() {
    // Each of these gets past the flags and fails only on the missing input file (exit 1).
    for (cmd, flag, value) in [
        ("synth", "--smooth", "1001"),
        ("synth", "--smooth", "0"),
        ("synth", "--scale", "0"),
        ("features", "--mcep-floor", "0"),
        ("features", "--mcep-floor", "0.001"),
        ("experiment", "--tolerance", "0"),
        ("experiment", "--jobs-at-once", "1"),
        ("blender-check", "--tolerance", "0"),
    ] {
        let mut args = command(cmd);
        let arg = format!("{flag}={value}");
        args.push(&arg);
        let (code, e) = run(&args);
        assert!(
            code == Some(1) && e.contains("no"),
            "{cmd} {arg}: exit {code:?}: {e}"
        );
    }
}
