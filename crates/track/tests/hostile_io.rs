//! Hostile `.npy` files, sidecars and output paths: every reader returns an error or a valid
//! result, never panics, and never makes a single allocation above 256 MiB (this test binary's
//! allocator refuses those, which aborts the binary, so a regression cannot pass silently);
//! the output set keeps earlier files whole and leaves no temporaries.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_track::{
    check_writable, read_matrix_npy, sidecar_path, temporaries_of, write_matrix_npy, Normaliser,
    OutputSet, Track, TrackError,
};
use ndarray::{array, Array2};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};
use std::path::{Path, PathBuf};

/// Largest single allocation this test binary allows.
const CAP: usize = 256 << 20;

/// This test binary's allocator: single allocations above `CAP` are refused (the process then
/// aborts, failing the run); it records the largest request and each thread's peak.
#[global_allocator]
static ALLOC: hms_testkit::CappedAllocator = hms_testkit::CappedAllocator::new(CAP);

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hms-track-hostile-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A `.npy` file with the given header dict text and data bytes (version 1.0).
fn npy(dict: &str, data: &[u8]) -> Vec<u8> {
    let mut h = dict.as_bytes().to_vec();
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(b' ');
    }
    h.push(b'\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(h.len() as u16).to_le_bytes());
    out.extend_from_slice(&h);
    out.extend_from_slice(data);
    out
}

fn f8(shape: &str, fortran: bool, descr: &str) -> String {
    format!(
        "{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}",
        if fortran { "True" } else { "False" }
    )
}

fn le(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn err_of(bytes: &[u8], d: &Path) -> String {
    let p = d.join("x.npy");
    std::fs::write(&p, bytes).unwrap();
    read_matrix_npy(&p).unwrap_err().to_string()
}

#[test]
fn header_sizes_are_checked_against_the_file_before_allocating() {
    let d = dir("sizes");
    let data = le(&[1.0; 12]);
    // The issue's case: a header claiming 10^11 x 10^5 values on a 224-byte file.
    let msg = err_of(&npy(&f8("(100000000000, 100000)", false, "<f8"), &data), &d);
    assert!(
        msg.contains("x.npy") && msg.contains("truncated") && msg.contains("100000000000 x 100000"),
        "{msg}"
    );
    // Products that overflow 64 bits, a 4 GiB header length, a header nested 30,000 deep.
    let msg = err_of(
        &npy(&f8("(4611686018427387904, 4)", false, "<f8"), &data),
        &d,
    );
    assert!(msg.contains("overflows"), "{msg}");
    let mut long = npy(&f8("(3, 4)", false, "<f8"), &data).to_vec();
    long[6] = 2;
    long.splice(8..10, 0xffff_fff0u32.to_le_bytes());
    assert!(err_of(&long, &d).contains("exceeds the 10000-byte limit"));
    let deep = format!("{}{}", "(".repeat(4000), ")".repeat(4000));
    assert!(err_of(&npy(&deep, &data), &d).contains("nested deeper"));
    // Sizes that disagree with the data, and a file that is not .npy at all.
    assert!(err_of(&npy(&f8("(3, 4)", false, "<f8"), &data[..90]), &d).contains("truncated"));
    let mut more = data.clone();
    more.extend_from_slice(&[0; 8]);
    assert!(err_of(&npy(&f8("(3, 4)", false, "<f8"), &more), &d).contains("extra bytes"));
    assert!(err_of(b"\x93NUMPY", &d).contains("too short"));
    assert!(err_of(b"PK\x03\x04 a zip file", &d).contains("magic"));
    for (shape, want) in [("(12,)", "1-D"), ("(2, 3, 2)", "3-D"), ("()", "0-D")] {
        let msg = err_of(&npy(&f8(shape, false, "<f8"), &data), &d);
        assert!(msg.contains(want), "{shape}: {msg}");
    }
    for descr in ["<f4", "<i8", "|u1"] {
        let msg = err_of(&npy(&f8("(3, 4)", false, descr), &data), &d);
        assert!(msg.contains(descr), "{msg}");
    }
    assert!(hms_testkit::largest() <= CAP);
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn byte_orders_layouts_and_versions_read_like_numpy() {
    let d = dir("layouts");
    let x = Array2::from_shape_fn((3, 4), |(i, j)| (i * 10 + j) as f64 + 0.5);
    let c_order: Vec<f64> = x.iter().copied().collect();
    let f_order: Vec<f64> = x.t().iter().copied().collect();
    let p = d.join("m.npy");
    let check = |bytes: Vec<u8>| {
        std::fs::write(&p, bytes).unwrap();
        assert_eq!(read_matrix_npy(&p).unwrap(), x);
    };
    check(npy(&f8("(3, 4)", false, "<f8"), &le(&c_order)));
    check(npy(&f8("(3, 4)", true, "<f8"), &le(&f_order)));
    let be: Vec<u8> = c_order.iter().flat_map(|v| v.to_be_bytes()).collect();
    check(npy(&f8("(3, 4)", false, ">f8"), &be));
    // Version 2.0 (a u32 header length), as numpy writes for long headers.
    let mut v2 = npy(&f8("(3, 4)", false, "<f8"), &le(&c_order));
    v2[6] = 2;
    let hlen = u16::from_le_bytes([v2[8], v2[9]]) as u32;
    v2.splice(8..10, hlen.to_le_bytes());
    check(v2);
    // And what this crate writes reads back.
    write_matrix_npy(&p, &x).unwrap();
    assert_eq!(read_matrix_npy(&p).unwrap(), x);
    std::fs::remove_dir_all(&d).unwrap();
}

/// A mutation of `base`: a truncation, bit flips, an extreme 32-bit field or inserted junk.
fn mutate(base: &[u8], kind: u8, at: usize, val: u32, flips: &[u16]) -> Vec<u8> {
    let mut b = base.to_vec();
    let n = b.len().max(1);
    match kind % 4 {
        0 => b.truncate(at % n),
        1 => {
            for &f in flips {
                let i = f as usize % n.min(160);
                b[i] ^= 1 << (f % 8);
            }
        }
        2 => {
            let i = (at % n.min(160)).min(b.len().saturating_sub(4));
            let v = [0, 1, 0x7fff_ffff, u32::MAX, 0x8000_0000, val][(val % 6) as usize];
            b[i..i + 4].copy_from_slice(&v.to_le_bytes());
        }
        _ => {
            let i = at % n;
            b.splice(i..i, (0..(val % 48) as u8).map(|k| k.wrapping_mul(37)));
        }
    }
    b
}

fn seeded(cases: u32, seed: u64) -> Config {
    Config {
        cases,
        rng_seed: RngSeed::Fixed(seed),
        failure_persistence: None,
        ..Config::default()
    }
}

proptest! {
    #![proptest_config(seeded(256, 0x6e70_7931))]

    /// Mutated matrices and sidecars: an error or a valid track, no panic, bounded memory.
    #[test]
    fn mutated_npy_and_sidecars_never_panic(
        kind in 0u8..4, at in 0usize..4000, val in any::<u32>(),
        flips in proptest::collection::vec(any::<u16>(), 1..5), side in any::<bool>(),
    ) {
        let d = std::env::temp_dir().join(format!("hms-track-mut-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join(format!("m{}.npy", at % 7));
        let t = Track::new(
            Array2::from_shape_fn((40, 3), |(i, j)| (i as f64 * 0.1 + j as f64).sin()),
            100.0,
            vec!["pitch", "yaw", "roll"],
        ).unwrap();
        t.write_npy(&p, serde_json::Map::new()).unwrap();
        let target = if side { sidecar_path(&p) } else { p.clone() };
        let bytes = std::fs::read(&target).unwrap();
        std::fs::write(&target, mutate(&bytes, kind, at, val, &flips)).unwrap();
        match Track::read_npy(&p) {
            Ok((back, meta)) => {
                prop_assert_eq!(back.n_frames(), meta.frames);
                prop_assert!(back.data().iter().all(|v| v.is_finite()));
            }
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(msg.contains(".npy") || msg.contains(".json"), "{}", msg);
                prop_assert!(msg.len() < 600, "{}", msg);
            }
        }
        let _ = read_matrix_npy(&p);
        prop_assert!(hms_testkit::largest() <= CAP);
    }
}

#[test]
fn a_new_matrix_beside_an_old_sidecar_is_refused() {
    let d = dir("pair");
    let a = Track::new(array![[1.0, 2.0], [3.0, 4.0]], 100.0, vec!["p", "q"]).unwrap();
    let b = Track::new(array![[5.0, 6.0], [7.0, 8.0]], 100.0, vec!["p", "q"]).unwrap();
    let (pa, pb) = (d.join("a.npy"), d.join("b.npy"));
    a.write_npy(&pa, serde_json::Map::new()).unwrap();
    b.write_npy(&pb, serde_json::Map::new()).unwrap();
    // What a run killed between its two renames leaves: b's matrix beside a's sidecar.
    std::fs::copy(&pb, &pa).unwrap();
    let msg = Track::read_npy(&pa).unwrap_err().to_string();
    assert!(
        msg.contains("a.json") && msg.contains("another version of") && msg.contains("a.npy"),
        "{msg}"
    );
    // A sidecar written before hashes existed is read with the shape check alone.
    let legacy = r#"{"columns": ["p", "q"], "rate": 100.0, "start": 0.0, "frames": 2}"#;
    std::fs::write(sidecar_path(&pa), legacy).unwrap();
    assert_eq!(Track::read_npy(&pa).unwrap().0, b);
    // Non-finite values in a track file name the file.
    let nan = d.join("nan.npy");
    std::fs::write(
        &nan,
        npy(&f8("(2, 2)", false, "<f8"), &le(&[1.0, f64::NAN, 0.0, 0.0])),
    )
    .unwrap();
    std::fs::write(sidecar_path(&nan), legacy).unwrap();
    let msg = Track::read_npy(&nan).unwrap_err().to_string();
    assert!(
        msg.contains("nan.npy") && msg.contains("\"q\"") && msg.contains("frame 0"),
        "{msg}"
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn output_paths_that_collide_are_refused_before_anything_is_written() {
    let d = dir("collide");
    let t = Track::new(array![[1.0], [2.0]], 100.0, vec!["x"]).unwrap();
    // A matrix path whose sidecar is itself (features --out X.json).
    let e = t
        .write_npy(&d.join("X.json"), serde_json::Map::new())
        .unwrap_err();
    assert!(matches!(e, TrackError::Output { .. }), "{e}");
    assert!(e.to_string().contains("X.json") && e.to_string().contains(".npy name"));
    assert_eq!(std::fs::read_dir(&d).unwrap().count(), 0, "nothing written");
    // An output that is an input, also through a symbolic or a hard link.
    let input = d.join("in.wav");
    std::fs::write(&input, b"input").unwrap();
    let mut set = OutputSet::new();
    set.protect(&input).unwrap();
    assert!(set.reserve(&input).is_err());
    assert!(set.reserve(&d.join(".").join("in.wav")).is_err());
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink(&input, d.join("sym.wav")).unwrap();
        std::fs::hard_link(&input, d.join("hard.wav")).unwrap();
        assert!(set.reserve(&d.join("sym.wav")).is_err());
        assert!(set.reserve(&d.join("hard.wav")).is_err());
    }
    // The same target twice, a folder, a missing folder.
    set.reserve(&d.join("o.npy")).unwrap();
    assert!(set.reserve(&d.join("o.npy")).is_err());
    assert!(set.reserve(&d).is_err());
    let e = set.reserve(&d.join("missing/o.npy")).unwrap_err();
    assert!(e.to_string().contains("missing"), "{e}");
    // A device is never replaced by a file (as root, `--out /dev/null` would have).
    #[cfg(unix)]
    assert!(OutputSet::new().reserve(Path::new("/dev/null")).is_err());
    // Committing a reserved but unwritten target replaces nothing.
    assert!(set.commit().is_err());
    assert_eq!(std::fs::read(&input).unwrap(), b"input");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_failing_part_leaves_every_earlier_file_whole_and_no_temporaries() {
    let d = dir("unit");
    let (p1, p2) = (d.join("one.txt"), d.join("two.txt"));
    std::fs::write(&p1, b"old one").unwrap();
    std::fs::write(&p2, b"old two").unwrap();
    let mut set = OutputSet::new();
    set.stage_bytes(&p1, b"new one").unwrap();
    let e = set
        .stage(&p2, |_| Err(std::io::Error::other("disk full")))
        .unwrap_err();
    assert!(e.to_string().contains("two.txt") && e.to_string().contains("disk full"));
    drop(set);
    assert_eq!(std::fs::read(&p1).unwrap(), b"old one");
    assert_eq!(std::fs::read(&p2).unwrap(), b"old two");
    assert!(temporaries_of(&p1).is_empty() && temporaries_of(&p2).is_empty());
    // A committed set replaces both, in order, and leaves nothing else.
    let mut set = OutputSet::new();
    set.stage_bytes(&p1, b"new one").unwrap();
    set.stage_bytes(&p2, b"new two").unwrap();
    assert_eq!(temporaries_of(&p1).len(), 1);
    set.commit().unwrap();
    assert_eq!(std::fs::read(&p2).unwrap(), b"new two");
    assert_eq!(std::fs::read_dir(&d).unwrap().count(), 2);
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn the_writability_check_leaves_nothing_and_names_the_target() {
    let d = dir("probe");
    let p = d.join("motion.csv");
    std::fs::write(&p, b"earlier result").unwrap();
    check_writable(&p).unwrap();
    // The target is untouched and no temporary stays.
    assert_eq!(std::fs::read(&p).unwrap(), b"earlier result");
    assert_eq!(std::fs::read_dir(&d).unwrap().count(), 1);
    let missing = d.join("no-such-folder/motion.csv");
    let e = check_writable(&missing).unwrap_err().to_string();
    assert!(e.contains("no-such-folder/motion.csv"), "{e}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn temporaries_of_dead_processes_are_swept_by_the_next_write() {
    let d = dir("sweep");
    let p = d.join("feat.npy");
    // No process has this id (Linux's pid_max is at most 2^22); pid 1 always runs.
    let dead = d.join(".feat.npy.4000000000-0.hms-tmp");
    let live = d.join(".feat.npy.1-0.hms-tmp");
    std::fs::write(&dead, b"left by a killed run").unwrap();
    std::fs::write(&live, b"another process, still writing").unwrap();
    write_matrix_npy(&p, &array![[1.0]]).unwrap();
    if cfg!(target_os = "linux") {
        assert!(!dead.exists());
    }
    assert!(live.exists());
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn deserialised_tracks_and_normalisers_keep_their_invariants() {
    let t = Track::new(array![[1.0, 2.0]], 100.0, vec!["a", "b"]).unwrap();
    let json = serde_json::to_string(&t).unwrap();
    assert_eq!(serde_json::from_str::<Track>(&json).unwrap(), t);
    for bad in [
        json.replace("\"b\"", "\"a\""),
        json.replace("100.0", "-1.0"),
        json.replace("[\"a\",\"b\"]", "[\"a\"]"),
    ] {
        assert!(serde_json::from_str::<Track>(&bad).is_err(), "{bad}");
    }
    let n = Normaliser::fit(&[
        &Track::new(array![[1.0, 2.0], [3.0, 5.0]], 100.0, vec!["a", "b"]).unwrap(),
    ])
    .unwrap();
    let json = serde_json::to_string(&n).unwrap();
    assert_eq!(serde_json::from_str::<Normaliser>(&json).unwrap(), n);
    // Before: a model file with one mean too few passed, then panicked in broadcasting.
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let mut short = v.clone();
    short["mean"] = serde_json::json!([2.0]);
    let e = serde_json::from_value::<Normaliser>(short).unwrap_err();
    assert!(e.to_string().contains("2 names but 1 means"), "{e}");
    let mut zero = v;
    zero["std"] = serde_json::json!([1.0, 0.0]);
    assert!(serde_json::from_value::<Normaliser>(zero).is_err());
}

#[test]
fn name_mismatches_are_short_and_specific() {
    // 708 stacked names (the *-bn input) against 656: the message stays a line.
    let names = |n: usize| {
        (0..n)
            .map(|i| format!("feature{i}@-20"))
            .collect::<Vec<_>>()
    };
    let wide = Track::new(Array2::zeros((2, 708)), 100.0, names(708)).unwrap();
    let narrow = Track::new(Array2::zeros((2, 656)), 100.0, names(656)).unwrap();
    let msg = Normaliser::fit(&[&wide, &narrow]).unwrap_err().to_string();
    assert!(
        msg.len() < 200 && msg.contains("656") && msg.contains("708"),
        "{msg}"
    );
    let n = Normaliser::fit(&[&wide]).unwrap();
    let msg = n.apply(&narrow).unwrap_err().to_string();
    assert!(msg.len() < 250 && msg.contains("feature656@-20"), "{msg}");
    let msg = wide.select(&["nope"]).unwrap_err().to_string();
    assert!(msg.len() < 200 && msg.contains("708 columns"), "{msg}");
}
