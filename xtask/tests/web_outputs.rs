//! `web build` and `web test` replace only folders they wrote: a foreign non-empty `--out` or
//! `--work` is refused before anything is removed, and an output inside the bundle it reads
//! is refused by the output guard. (The page itself is tested in a browser by `web test`.)
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Output;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hms-xweb-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn xtask(args: &[&str]) -> Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(args)
        .output()
        .unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn refused(o: &Output, needles: &[&str]) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "succeeded: {err}");
    for n in needles {
        assert!(err.contains(n), "{n:?} not in: {err}");
    }
}

#[test]
fn a_foreign_folder_is_never_emptied() {
    let d = tmp("foreign");
    let out = d.join("mine");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("thesis.tex"), b"years of work").unwrap();
    let bundle = d.join("bundle");
    std::fs::create_dir_all(&bundle).unwrap();
    let o = xtask(&["web", "build", "--bundle", s(&bundle), "--out", s(&out)]);
    refused(
        &o,
        &[
            "--out",
            "was not written by `cargo xtask web`",
            "nothing was removed",
        ],
    );
    assert_eq!(
        std::fs::read(out.join("thesis.tex")).unwrap(),
        b"years of work"
    );
    // The same for the browser test's work folder, refused before any training.
    let o = xtask(&["web", "test", "--chromium", "/bin/sh", "--work", s(&out)]);
    refused(&o, &["--work", "nothing was removed"]);
    assert_eq!(
        std::fs::read(out.join("thesis.tex")).unwrap(),
        b"years of work"
    );
    // An empty folder, or one a run marked as its own, is replaced; an absent one made. The
    // bundle is checked next (this one is not a bundle), so nothing is built.
    let empty = d.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let o = xtask(&["web", "build", "--bundle", s(&bundle), "--out", s(&empty)]);
    refused(&o, &["--bundle", "not a system bundle folder"]);
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn an_output_inside_the_bundle_is_refused() {
    let d = tmp("inside");
    let bundle = d.join("bundle");
    std::fs::create_dir_all(&bundle).unwrap();
    std::fs::write(bundle.join("manifest.json"), b"{}").unwrap();
    let o = xtask(&[
        "web",
        "build",
        "--bundle",
        s(&bundle),
        "--out",
        s(&bundle.join("site")),
    ]);
    refused(&o, &["--out", "--bundle"]);
    assert!(!bundle.join("site").exists());
    // The bundle folder itself as the output.
    let o = xtask(&["web", "build", "--bundle", s(&bundle), "--out", s(&bundle)]);
    refused(&o, &["--out", "--bundle"]);
    assert_eq!(std::fs::read(bundle.join("manifest.json")).unwrap(), b"{}");
    std::fs::remove_dir_all(&d).unwrap();
}
