//! The files a command reads besides its main inputs (a baseline, a `results.json`, a
//! PyTorch record file) are opened as regular files only: a FIFO would block the command
//! forever and a link to `/dev/zero` would read without end. Each is refused at once with
//! the path and "not a regular file", and nothing is written.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hms-xtask-inputs-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs xtask with `args`, killing it after 60 s (a blocked read would otherwise hang the
/// test); returns (exit success, stderr).
fn run(args: &[&str]) -> (bool, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            panic!("xtask {args:?} blocked on its input");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let o = child.wait_with_output().unwrap();
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[cfg(unix)]
#[test]
fn side_inputs_that_are_not_regular_files_are_refused_at_once() {
    let d = tmp("side");
    let zero = d.join("results.json");
    std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
    let (ok, e) = run(&["report", zero.to_str().unwrap(), "--no-plots"]);
    assert!(!ok && e.contains("not a regular file"), "{e}");
    assert!(!d.join("results.md").exists());
    let fifo = d.join("baseline.json");
    let made = Command::new("mkfifo").arg(&fifo).status();
    if made.is_ok_and(|s| s.success()) {
        let out = d.join("run");
        let (ok, e) = run(&[
            "experiment",
            "dnn",
            "--quick",
            "--baseline",
            fifo.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(!ok && e.contains("not a regular file"), "{e}");
        assert!(!out.join("results.json").exists());
        let (ok, e) = run(&["bench", "nets", "--torch", fifo.to_str().unwrap()]);
        assert!(!ok && e.contains("not a regular file"), "{e}");
    }
    std::fs::remove_dir_all(&d).unwrap();
}
