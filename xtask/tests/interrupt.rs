//! Interrupted runs: `xtask features` is killed (SIGKILL) after seeded random delays while it
//! overwrites an earlier result. Afterwards the output paths hold the old complete pair or the
//! new complete pair; a mix (possible only if the kill lands between the two renames, a
//! window of microseconds) must be refused by `Track::read_npy`; and no temporary file
//! survives the next successful run.
//!
//! `HMS_XTASK_BIN` runs it against another build, to count before / after (then it reports
//! instead of asserting); `HMS_INTERRUPT_TRIALS` changes the number of kills (default 24).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

fn bin() -> PathBuf {
    std::env::var_os("HMS_XTASK_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_xtask")))
}

/// A 16 kHz int16 WAV of `seconds` of a buzz whose pitch depends on `f0`.
fn wav(path: &Path, seconds: f64, f0: f64) {
    let n = (seconds * 16_000.0) as usize;
    let data: Vec<u8> = (0..n)
        .flat_map(|i| {
            let t = i as f64 / 16_000.0;
            let v = 6000.0 * (2.0 * std::f64::consts::PI * f0 * t).sin()
                + 1500.0 * (2.0 * std::f64::consts::PI * 3.1 * f0 * t).sin() * (t * 1.7).sin();
            (v as i16).to_le_bytes()
        })
        .collect();
    let mut b = b"RIFF".to_vec();
    b.extend_from_slice(&(36 + data.len() as u32).to_le_bytes());
    b.extend_from_slice(b"WAVEfmt ");
    b.extend_from_slice(&16u32.to_le_bytes());
    for v in [1u16, 1] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    b.extend_from_slice(&16_000u32.to_le_bytes());
    b.extend_from_slice(&32_000u32.to_le_bytes());
    for v in [2u16, 16] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    b.extend_from_slice(b"data");
    b.extend_from_slice(&(data.len() as u32).to_le_bytes());
    b.extend_from_slice(&data);
    std::fs::write(path, b).unwrap();
}

fn features(dir: &Path, wav: &str) -> Command {
    let mut c = Command::new(bin());
    c.current_dir(dir)
        .args(["features", "--wav", wav, "--out", "out.npy"])
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    c
}

type Pair = (Vec<u8>, Vec<u8>);

fn pair(dir: &Path) -> Option<Pair> {
    Some((
        std::fs::read(dir.join("out.npy")).ok()?,
        std::fs::read(dir.join("out.json")).ok()?,
    ))
}

fn temporaries(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.') || n.contains("tmp"))
        .collect()
}

#[derive(Default, Debug)]
struct Counts {
    old: usize,
    new: usize,
    detected_mix: usize,
    silent_mix: usize,
    broken: usize,
    trials_leaving_temporaries: usize,
}

#[test]
fn killed_features_runs_leave_the_old_or_the_new_result_never_a_mix() {
    let dir = std::env::temp_dir().join(format!("hms-interrupt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    wav(&dir.join("a.wav"), 12.0, 140.0);
    wav(&dir.join("b.wav"), 12.0, 210.0);
    // The two complete results, and how long a full run takes.
    assert!(features(&dir, "a.wav").status().unwrap().success());
    let old = pair(&dir).unwrap();
    let mut runs: Vec<_> = (0..3)
        .map(|_| {
            let started = Instant::now();
            assert!(features(&dir, "b.wav").status().unwrap().success());
            started.elapsed()
        })
        .collect();
    runs.sort();
    let full = runs[1];
    let new = pair(&dir).unwrap();
    assert_ne!(old, new);
    let trials: usize = std::env::var("HMS_INTERRUPT_TRIALS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(24);
    let mut state = 0x1234_5678_9abc_def0u64;
    let mut uniform = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut c = Counts::default();
    let mut k = 0;
    // Until both outcomes were seen (at most 12 extra kills: a machine whose load changes
    // can make the measured run time a poor guide).
    while k < trials || ((c.old == 0 || c.new == 0) && k < trials + 12) {
        std::fs::write(dir.join("out.npy"), &old.0).unwrap();
        std::fs::write(dir.join("out.json"), &old.1).unwrap();
        // Half the kills anywhere in the run, half near its end, where the files are written.
        let f = if k >= trials {
            if c.old == 0 {
                0.0
            } else {
                3.0
            }
        } else if k % 2 == 0 {
            uniform() * 1.5
        } else {
            0.6 + 0.8 * uniform()
        };
        k += 1;
        let before = temporaries(&dir);
        let mut child = features(&dir, "b.wav").spawn().unwrap();
        std::thread::sleep(full.mul_f64(f));
        let _ = child.kill();
        let _ = child.wait();
        if temporaries(&dir).iter().any(|t| !before.contains(t)) {
            c.trials_leaving_temporaries += 1;
        }
        if std::env::var_os("HMS_INTERRUPT_VERBOSE").is_some() {
            println!(
                "trial {k}: kill at {:.0} ms, same as old {}, new {}",
                full.as_secs_f64() * 1e3 * f,
                pair(&dir) == Some(old.clone()),
                pair(&dir) == Some(new.clone())
            );
        }
        match pair(&dir) {
            Some(p) if p == old => c.old += 1,
            Some(p) if p == new => c.new += 1,
            Some((npy, json))
                if (npy == new.0 && json == old.1) || (npy == old.0 && json == new.1) =>
            {
                match hms_track::Track::read_npy(&dir.join("out.npy")) {
                    Err(_) => c.detected_mix += 1,
                    Ok(_) => c.silent_mix += 1,
                }
            }
            _ => c.broken += 1,
        }
    }
    // The next successful run removes what the killed runs left behind.
    assert!(features(&dir, "b.wav").status().unwrap().success());
    let left = temporaries(&dir);
    println!(
        "binary {}: full run {:.0} ms, {k} kills: {c:?}; temporaries after the next run: {left:?}",
        bin().display(),
        full.as_secs_f64() * 1e3
    );
    let _ = std::fs::remove_dir_all(&dir);
    if std::env::var_os("HMS_XTASK_BIN").is_none() {
        assert_eq!(c.old + c.new + c.detected_mix, k, "{c:?}");
        assert!(
            c.old > 0 && c.new > 0,
            "the kills should land before and after: {c:?}"
        );
        assert!(left.is_empty(), "{left:?}");
    }
}

/// A run that fails after its output was reserved (here: audio too short to analyse) leaves
/// the earlier pair untouched and no temporaries.
#[test]
fn a_failing_run_leaves_the_earlier_result_whole() {
    let dir = std::env::temp_dir().join(format!("hms-interrupt-fail-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    wav(&dir.join("a.wav"), 1.0, 140.0);
    assert!(features(&dir, "a.wav").status().unwrap().success());
    let old = pair(&dir).unwrap();
    // Too short to analyse: the run fails after the output was reserved.
    wav(&dir.join("short.wav"), 0.01, 140.0);
    assert!(!features(&dir, "short.wav").status().unwrap().success());
    assert_eq!(pair(&dir).unwrap(), old);
    assert!(temporaries(&dir).is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}
