//! `xtask head-motion` as a user meets it (issues 14 and 15): BVH input and the round trip
//! through the BVH it writes, reader warnings on the terminal and in the sidecar, bounded
//! rates, and its outputs written as one unit: a failing part keeps the earlier results, and
//! a run killed at random points leaves the old or the new complete set, never a mix; the
//! next run removes what the killed one left.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)]

use hms_blas as _;
use hms_mocap::{write_c3d, MarkerSet, Processor, Storage};
use ndarray::Array3;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hms-xtask-hm-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Four head markers turning and nodding for `frames` frames at 100 Hz.
fn markers(path: &Path, frames: usize) {
    let local = [
        [90.0, 40.0, 0.0],
        [90.0, -40.0, 0.0],
        [-90.0, 45.0, 10.0],
        [-90.0, -45.0, 10.0],
    ];
    let pos = Array3::from_shape_fn((frames, 4, 3), |(t, m, k)| {
        let a = (20.0 * (t as f64 * 0.01).sin()).to_radians();
        let b = (10.0 * (t as f64 * 0.013).sin()).to_radians();
        let [x, y, z] = local[m];
        let (x, z) = (x * b.cos() + z * b.sin(), -x * b.sin() + z * b.cos());
        [
            x * a.cos() - y * a.sin(),
            x * a.sin() + y * a.cos(),
            z + 1500.0,
        ][k]
    });
    let set = MarkerSet::new(
        pos,
        100.0,
        ["LF", "RF", "LB", "RB"].map(String::from).to_vec(),
        "mm",
    )
    .unwrap();
    write_c3d(path, &set, Storage::Float, Processor::Intel).unwrap();
}

fn xtask(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(args)
        .output()
        .unwrap()
}

fn hm(input: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut a = vec![
        "head-motion".to_string(),
        "--input".into(),
        input.display().to_string(),
        "--markers".into(),
        "LF,RF,LB,RB".into(),
        "--front".into(),
        "LF,RF".into(),
        "--back".into(),
        "LB,RB".into(),
        "--out".into(),
        out.display().to_string(),
    ];
    a.extend(extra.iter().map(|s| s.to_string()));
    let refs: Vec<&str> = a.iter().map(String::as_str).collect();
    xtask(&refs)
}

fn npy_data(path: &Path) -> Vec<f64> {
    hms_track::Track::read_npy(path)
        .unwrap()
        .0
        .data()
        .iter()
        .copied()
        .collect()
}

fn temporaries(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|f| {
            f.contains(".hms-tmp-")
                || f.contains(".hms-old-")
                || f.contains(".tmp-")
                || f.contains(".hms-commit-")
        })
        .collect()
}

#[test]
fn bvh_input_round_trip_warnings_and_rates() {
    let d = tmp("bvh");
    let c3d = d.join("m.c3d");
    markers(&c3d, 600);
    let (out, bvh) = (d.join("h.npy"), d.join("h.bvh"));
    let o = hm(
        &c3d,
        &out,
        &["--rate", "60", "--bvh", bvh.to_str().unwrap()],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The BVH it wrote, read back as a skeleton, gives the same angles.
    let back = d.join("b.npy");
    let o = xtask(&[
        "head-motion",
        "--input",
        bvh.to_str().unwrap(),
        "--joint",
        "Head",
        "--rate",
        "60",
        "--out",
        back.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (a, b) = (npy_data(&out), npy_data(&back));
    assert_eq!(a.len(), b.len());
    let worst = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(worst < 1e-6, "{worst}");
    let side: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("b.json")).unwrap()).unwrap();
    assert_eq!(side["extra"]["chain"], serde_json::json!(["Head"]));
    // Marker flags for a BVH and a joint for a marker file: clear errors.
    let o = hm(&bvh, &d.join("x.npy"), &[]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--joint"));
    let o = xtask(&[
        "head-motion",
        "--input",
        bvh.to_str().unwrap(),
        "--joint",
        "Skull",
        "--out",
        d.join("x.npy").to_str().unwrap(),
    ]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        o.status.code() == Some(1) && e.contains("h.bvh") && e.contains("the joints are: Head"),
        "{e}"
    );
    // A C3D whose header's last frame disagrees (the Optotrak case): read, and warned about
    // on the terminal and in the sidecar.
    let mut bytes = std::fs::read(&c3d).unwrap();
    bytes[8..10].copy_from_slice(&1149u16.to_le_bytes());
    let odd = d.join("optotrak.c3d");
    std::fs::write(&odd, &bytes).unwrap();
    let o = hm(&odd, &d.join("o.npy"), &[]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{e}");
    assert!(
        e.contains("warning: ") && e.contains("frame counts disagree"),
        "{e}"
    );
    let side: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("o.json")).unwrap()).unwrap();
    assert!(side["extra"]["warnings"][0]
        .as_str()
        .unwrap()
        .contains("POINT:FRAMES = 600"));
    // Rates outside 10..=1000 Hz, refused with the flags (clap's exit status 2), before
    // anything is read or written.
    for r in ["1e9", "1e-30", "0", "-1", "NaN"] {
        let o = hm(&c3d, &d.join("r.npy"), &[&format!("--rate={r}")]);
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(
            o.status.code() == Some(2) && e.contains("--rate") && e.contains("10..=1000 Hz"),
            "{r}: {e}"
        );
    }
    assert!(!d.join("r.npy").exists());
    assert!(temporaries(&d).is_empty(), "{:?}", temporaries(&d));
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_failing_part_keeps_the_earlier_results() {
    let d = tmp("unit");
    let c3d = d.join("m.c3d");
    markers(&c3d, 300);
    let out = d.join("h.npy");
    assert!(hm(&c3d, &out, &[]).status.success());
    let (npy, json) = (
        std::fs::read(&out).unwrap(),
        std::fs::read(d.join("h.json")).unwrap(),
    );
    // The BVH cannot be written: nothing is replaced, nothing is left.
    let o = hm(
        &c3d,
        &out,
        &[
            "--rate",
            "50",
            "--bvh",
            d.join("no/such/dir/h.bvh").to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(1));
    assert_eq!(std::fs::read(&out).unwrap(), npy);
    assert_eq!(std::fs::read(d.join("h.json")).unwrap(), json);
    assert!(temporaries(&d).is_empty(), "{:?}", temporaries(&d));
    // --bvh naming --out's sidecar is refused.
    let o = hm(&c3d, &out, &["--bvh", d.join("h.json").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert_eq!(std::fs::read(d.join("h.json")).unwrap(), json);
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn killed_runs_leave_old_or_new_never_a_mix() {
    let d = tmp("kill");
    let c3d = d.join("big.c3d");
    markers(&c3d, 60_000);
    let (out, side, bvh) = (d.join("h.npy"), d.join("h.json"), d.join("h.bvh"));
    let read = || [&out, &side, &bvh].map(|p| std::fs::read(p).ok());
    let bvh_s = bvh.to_str().unwrap().to_string();
    assert!(hm(&c3d, &out, &["--rate", "100", "--bvh", &bvh_s])
        .status
        .success());
    let old = read();
    let t0 = std::time::Instant::now();
    assert!(hm(&c3d, &out, &["--rate", "50", "--bvh", &bvh_s])
        .status
        .success());
    let dur = t0.elapsed().as_secs_f64();
    let new = read();
    assert_ne!(old, new);
    // A fixed-seed xorshift for the kill times.
    let mut state: u64 = 0x2545_F491_4F6C_DD1D;
    let mut uniform = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let (mut mixed, mut left, mut killed_with_temps) = (0, 0, 0);
    let runs = 20;
    for _ in 0..runs {
        for (p, c) in [&out, &side, &bvh].iter().zip(&old) {
            std::fs::write(p, c.as_ref().unwrap()).unwrap();
        }
        let mut child = Command::new(env!("CARGO_BIN_EXE_xtask"))
            .args([
                "head-motion",
                "--input",
                c3d.to_str().unwrap(),
                "--markers",
                "LF,RF,LB,RB",
                "--front",
                "LF,RF",
                "--back",
                "LB,RB",
                "--out",
                out.to_str().unwrap(),
                "--rate",
                "50",
                "--bvh",
                &bvh_s,
            ])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_secs_f64(uniform() * dur * 1.1));
        let _ = child.kill();
        let _ = child.wait();
        // Right after the kill each output is its old content, its new one, or (killed
        // between the renames of the commit) moved aside: never a part of a file.
        let got = read();
        for (k, g) in got.iter().enumerate() {
            assert!(
                g.is_none() || *g == old[k] || *g == new[k],
                "output {k} is neither old nor new"
            );
        }
        killed_with_temps += usize::from(!temporaries(&d).is_empty());
        // The next run (here one that fails early, on a bad joint flag) sweeps the leftovers.
        let _ = failing_next_run(&c3d, &out, &bvh);
        if !temporaries(&d).is_empty() {
            left += 1;
            eprintln!("left: {:?}", temporaries(&d));
        }
        // Once the next run has started, the outputs are all old or all new: a commit cut
        // short between its renames was finished from its journal.
        let swept = read();
        if swept != old && swept != new {
            mixed += 1;
        }
    }
    eprintln!("head-motion: {runs} runs killed at random points, {mixed} mixed results, {killed_with_temps} left temporaries when killed, {left} still after the next run");
    assert_eq!(mixed, 0);
    assert_eq!(left, 0);
    std::fs::remove_dir_all(&d).unwrap();
}

/// A head-motion run writing `out` and `bvh` that fails early (on a bad joint flag for a
/// marker file), after sweeping what killed runs left beside them.
fn failing_next_run(c3d: &Path, out: &Path, bvh: &Path) -> Output {
    xtask(&[
        "head-motion",
        "--input",
        c3d.to_str().unwrap(),
        "--joint",
        "Head",
        "--out",
        out.to_str().unwrap(),
        "--bvh",
        bvh.to_str().unwrap(),
    ])
}

/// The process id of a process that has ended.
fn dead_pid() -> u32 {
    let mut c = Command::new("true").spawn().unwrap();
    let pid = c.id();
    c.wait().unwrap();
    pid
}

#[test]
fn a_commit_cut_short_between_its_renames_is_finished_by_the_next_run() {
    let d = tmp("journal");
    let c3d = d.join("m.c3d");
    markers(&c3d, 500);
    let (out, side, bvh) = (d.join("h.npy"), d.join("h.json"), d.join("h.bvh"));
    let bvh_s = bvh.to_str().unwrap().to_string();
    let read = || [&out, &side, &bvh].map(|p| std::fs::read(p).unwrap());
    assert!(hm(&c3d, &out, &["--rate", "50", "--bvh", &bvh_s])
        .status
        .success());
    let new = read();
    assert!(hm(&c3d, &out, &["--rate", "100", "--bvh", &bvh_s])
        .status
        .success());
    let old = read();
    assert_ne!(old, new);
    let next = || failing_next_run(&c3d, &out, &bvh);
    // What a run killed right after renaming its matrix into place leaves: the matrix new,
    // the sidecar and the BVH moved aside, their new contents still under temporary names,
    // and the journal of the renames beside every output.
    let pid = dead_pid();
    let temps = [
        d.join(format!(".h.hms-tmp-{pid}.npy")),
        d.join(format!(".h.hms-tmp-{pid}.json")),
        d.join(format!(".h.hms-tmp-{pid}.bvh")),
    ];
    let dests = [&out, &side, &bvh];
    std::fs::write(&out, &new[0]).unwrap();
    for k in 1..3 {
        std::fs::write(
            d.join(format!(".h.{}.hms-old-{pid}", ["npy", "json", "bvh"][k])),
            &old[k],
        )
        .unwrap();
        std::fs::remove_file(dests[k]).unwrap();
        std::fs::write(&temps[k], &new[k]).unwrap();
    }
    let pairs: Vec<(&PathBuf, &PathBuf)> = temps.iter().zip(dests).collect();
    let journal = serde_json::to_vec(&pairs).unwrap();
    for name in ["h.npy", "h.json", "h.bvh"] {
        std::fs::write(d.join(format!(".{name}.hms-commit-{pid}")), &journal).unwrap();
    }
    assert_eq!(next().status.code(), Some(1));
    assert!(read() == new, "the cut commit was not finished");
    assert!(temporaries(&d).is_empty(), "{:?}", temporaries(&d));
    // A journal cut short while being written (nothing moved yet): the earlier results
    // stay, and the temporaries and the journal go.
    let pid = dead_pid();
    for (k, ext) in ["npy", "json", "bvh"].iter().enumerate() {
        std::fs::write(d.join(format!(".h.hms-tmp-{pid}.{ext}")), &old[k]).unwrap();
    }
    std::fs::write(d.join(format!(".h.npy.hms-commit-{pid}")), b"[[\"/tm").unwrap();
    assert_eq!(next().status.code(), Some(1));
    assert!(read() == new, "the earlier results were not kept");
    assert!(temporaries(&d).is_empty(), "{:?}", temporaries(&d));
    std::fs::remove_dir_all(&d).unwrap();
}
