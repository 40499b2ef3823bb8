//! `xtask blender-check` without Blender: a stand-in `blender` script writes the
//! dumps that used to crash or fool the check (an empty dump, NaN rotations, a wrong frame
//! rate), and the files that used to panic it (one channel, `Frame Time: 0`) are refused; the
//! temporary JSON never stays behind; a head that spun 10 turns passes (float32 precision of
//! its unwrapped angles), and a Blender that hangs is stopped after `--timeout-s`. Real
//! Blender runs are optional (`docs/CORPUS.md`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hms-xtask-bc-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const BVH: &str = "HIERARCHY\nROOT Head\n{\n\tOFFSET 0 0 0\n\tCHANNELS 3 Zrotation Xrotation Yrotation\n\tEnd Site\n\t{\n\t\tOFFSET 0 10 0\n\t}\n}\nMOTION\nFrames: 2\nFrame Time: 0.01\n0 0 0\n0 0 0\n";

/// A stand-in for Blender that writes `dump` where the check asks for it (the last argument).
fn fake_blender(dir: &Path, dump: &str) -> PathBuf {
    let p = dir.join("blender");
    std::fs::write(
        &p,
        format!("#!/bin/sh\nfor a; do out=\"$a\"; done\ncat > \"$out\" <<'EOF'\n{dump}\nEOF\n"),
    )
    .unwrap();
    Command::new("chmod").arg("+x").arg(&p).status().unwrap();
    p
}

fn check(bvh: &Path, blender: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(["blender-check", "--bvh"])
        .arg(bvh)
        .arg("--blender")
        .arg(blender)
        .output()
        .unwrap()
}

fn leftovers() -> Vec<String> {
    let pid_free: Vec<String> = std::fs::read_dir(std::env::temp_dir())
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|f| f.starts_with("hms-blender-"))
        .collect();
    pid_free
}

#[test]
fn bad_dumps_and_files_fail_cleanly_and_leave_nothing() {
    let d = tmp("dumps");
    let bvh = d.join("h.bvh");
    std::fs::write(&bvh, BVH).unwrap();
    let identity = "[[1,0,0],[0,1,0],[0,0,1]]";
    let good = format!(
        "{{\"fps\": 100.0, \"bones\": {{\"Head\": [{identity}, {identity}, {identity}]}}}}"
    );
    let o = check(&bvh, &fake_blender(&d, &good));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let before = leftovers();
    for (dump, needle) in [
        ("{\"fps\": 100.0, \"bones\": {}}", "no bones"),
        ("{\"fps\": 100.0, \"bones\": {\"Head\": []}}", "imported 0 frames"),
        ("{}", "no numeric fps"),
        ("not json", "not JSON"),
        (&format!("{{\"fps\": 100.0, \"bones\": {{\"Head\": [{identity}, [[NaN,0,0],[0,1,0],[0,0,1]]]}}}}"), "not JSON"),
        // Finite but absurd matrices: the products overflow and the difference is NaN, which
        // f64::max would have ignored.
        ("{\"fps\": 100.0, \"bones\": {\"Head\": [[[1e300,0,0],[0,1,0],[0,0,1]], [[1e300,0,0],[0,1,0],[0,0,1]]]}}", "non-finite"),
        (&format!("{{\"fps\": 24.0, \"bones\": {{\"Head\": [{identity}, {identity}]}}}}"), "24 fps"),
        (&format!("{{\"fps\": 100.0, \"bones\": {{\"Skull\": [{identity}, {identity}]}}}}"), "no bone \"Head\""),
        (&format!("{{\"fps\": 100.0, \"bones\": {{\"Head\": [{identity}, [[0,-1,0],[1,0,0],[0,0,1]]]}}}}"), "differs from the file by"),
    ] {
        let o = check(&bvh, &fake_blender(&d, dump));
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{dump}: {e}");
        assert!(e.contains(needle), "{dump}: {e}");
    }
    // Files the check used to panic on or pass: refused by the reader, naming file and line.
    for (text, needle) in [
        (
            BVH.replace("Frame Time: 0.01", "Frame Time: 0"),
            "Frame Time 0 must be a positive",
        ),
        (
            BVH.replace("0 0 0\n0 0 0\n", "0 nan 0\n0 0 0\n"),
            "not a finite number",
        ),
        (
            BVH.replace("Frames: 2", "Frames: 99999999999999"),
            "truncated",
        ),
        (
            BVH.replace("Frames: 2\n", "Frames: 0\n")
                .replace("0 0 0\n0 0 0\n", ""),
            "no frames to check",
        ),
    ] {
        let p = d.join("bad.bvh");
        std::fs::write(&p, &text).unwrap();
        let o = check(&p, &fake_blender(&d, &good));
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(
            o.status.code() == Some(1) && e.contains("bad.bvh") && e.contains(needle),
            "{needle}: {e}"
        );
    }
    // A one-channel file is a valid BVH: checked like any other (here against a dump that
    // turns the bone 5 degrees about Blender's Z, which is BVH Y).
    let one = BVH
        .replace(
            "CHANNELS 3 Zrotation Xrotation Yrotation",
            "CHANNELS 1 Yrotation",
        )
        .replace("0 0 0\n0 0 0\n", "0\n5\n");
    let p = d.join("one.bvh");
    std::fs::write(&p, one).unwrap();
    let (c, s) = (5f64.to_radians().cos(), 5f64.to_radians().sin());
    let turned = format!("[[{c},{},0],[{s},{c},0],[0,0,1]]", -s);
    let o = check(
        &p,
        &fake_blender(
            &d,
            &format!("{{\"fps\": 100.0, \"bones\": {{\"Head\": [{identity}, {turned}]}}}}"),
        ),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // No Blender at all: a clear error, nothing left.
    let o = check(&bvh, Path::new("/nonexistent/blender"));
    assert!(String::from_utf8_lossy(&o.stderr).contains("install Blender"));
    let after = leftovers();
    let new: Vec<&String> = after.iter().filter(|f| !before.contains(f)).collect();
    assert!(new.is_empty(), "left behind: {new:?}");
    std::fs::remove_dir_all(&d).unwrap();
}

/// Blender's rotation about its Z axis (BVH's Y) by `deg` as it computes it: the angle
/// converted to radians and kept in float32, its cosine and sine in float32.
fn blender_z_turn(deg: f64) -> String {
    let t = deg.to_radians() as f32;
    let (c, s) = (f64::from(t.cos()), f64::from(t.sin()));
    format!("[[{c},{},0],[{s},{c},0],[0,0,1]]", -s)
}

#[test]
fn a_head_that_spun_ten_turns_passes_its_own_check() {
    let d = tmp("spin");
    // The angle near 10 turns where float32 rounds the radians the most: the probe found
    // head-motion's BVH of such a head (3,596 degrees unwrapped) rejected against the
    // default tolerance of 1e-4 degrees.
    let err = |deg: f64| {
        (f64::from(deg.to_radians() as f32) - deg.to_radians())
            .abs()
            .to_degrees()
    };
    let deg = (0..1000)
        .map(|k| 3590.0 + k as f64 * 0.01)
        .max_by(|a, b| err(*a).total_cmp(&err(*b)))
        .unwrap();
    assert!(err(deg) > 1e-4, "{deg}: float32 error {} deg", err(deg));
    let bvh = d.join("spin.bvh");
    std::fs::write(
        &bvh,
        BVH.replace("0 0 0\n0 0 0\n", &format!("0 0 0\n0 0 {deg}\n")),
    )
    .unwrap();
    let identity = "[[1,0,0],[0,1,0],[0,0,1]]";
    let dump = |turn: &str| {
        format!("{{\"fps\": 100.0, \"bones\": {{\"Head\": [{identity}, {turn}, {turn}]}}}}")
    };
    let o = check(&bvh, &fake_blender(&d, &dump(&blender_z_turn(deg))));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The float32 allowance is no more than that: 0.01 degrees off still fails.
    let o = check(&bvh, &fake_blender(&d, &dump(&blender_z_turn(deg + 0.01))));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.code() == Some(1) && e.contains("differs from the file") && e.contains("float32"),
        "{e}"
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_blender_that_hangs_is_stopped_after_the_timeout() {
    let d = tmp("hang");
    let bvh = d.join("h.bvh");
    std::fs::write(&bvh, BVH).unwrap();
    let hang = d.join("blender");
    std::fs::write(&hang, "#!/bin/sh\nexec sleep 60\n").unwrap();
    Command::new("chmod").arg("+x").arg(&hang).status().unwrap();
    let started = std::time::Instant::now();
    let o = Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(["blender-check", "--timeout-s", "1", "--bvh"])
        .arg(&bvh)
        .arg("--blender")
        .arg(&hang)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.code() == Some(1) && e.contains("did not finish within --timeout-s 1"),
        "{e}"
    );
    assert!(
        started.elapsed().as_secs_f64() < 20.0,
        "{:?}",
        started.elapsed()
    );
    std::fs::remove_dir_all(&d).unwrap();
}
