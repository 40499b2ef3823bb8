//! Property tests on hostile input (issue 14): the C3D, Motive CSV, TRC and BVH readers, and
//! the head pipeline after them, are fed mutated valid files (truncations, bit flips, header
//! and parameter fields replaced by extreme values) and must return an error that names the
//! file or a valid result: never a panic, and never more memory than the file can justify.
//!
//! This test binary's global allocator refuses any single allocation above 512 MiB (the
//! process then aborts with "memory allocation of N bytes failed", failing the run) and
//! tracks the live bytes per thread, so that each case's peak is checked against a bound
//! proportional to the input. Case counts are fixed (seeded), so the suite stays fast.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)]

use hms_blas as _;
use hms_mocap::{
    head_rotation, parse_bvh, parse_c3d, read_motive_csv, read_trc, write_c3d, BvhHeadConfig,
    HeadConfig, MarkerSet, Processor, Storage, UpAxis,
};
use ndarray::Array3;
use rand::{rngs::StdRng, Rng, SeedableRng};
use std::path::{Path, PathBuf};

/// This test binary's allocator: single allocations above 512 MiB are refused (the process then
/// aborts, failing the run); it records the largest request and each thread's peak.
#[global_allocator]
static ALLOC: hms_testkit::CappedAllocator = hms_testkit::CappedAllocator::new(512 << 20);

/// Runs `f` and returns its result and the peak of live bytes above the start.
fn measured<T>(f: impl FnOnce() -> T) -> (T, usize) {
    hms_testkit::peak_during(f)
}

#[derive(Default)]
struct Tally {
    cases: usize,
    ok: usize,
    errors: usize,
    panics: Vec<String>,
    unclear: Vec<String>,
    memory: Vec<String>,
}

impl Tally {
    /// One case: `run` must not panic, its error must name `file`, its peak memory must stay
    /// under `budget` bytes.
    fn case(
        &mut self,
        label: String,
        file: &str,
        budget: usize,
        run: impl FnOnce() -> Result<(), String>,
    ) {
        self.cases += 1;
        let (res, peak) = measured(|| std::panic::catch_unwind(std::panic::AssertUnwindSafe(run)));
        match res {
            Err(_) => self.panics.push(label.clone()),
            Ok(Ok(())) => self.ok += 1,
            Ok(Err(m)) => {
                self.errors += 1;
                if !m.contains(file) {
                    self.unclear.push(format!("{label}: {m}"));
                }
            }
        }
        if peak > budget {
            self.memory
                .push(format!("{label}: peak {peak} bytes > budget {budget}"));
        }
    }

    fn check(&self, what: &str) {
        eprintln!(
            "{what}: {} cases, {} valid, {} errors, {} panics, {} unclear messages, {} over the memory budget",
            self.cases,
            self.ok,
            self.errors,
            self.panics.len(),
            self.unclear.len(),
            self.memory.len()
        );
        assert!(
            self.panics.is_empty(),
            "{what}: panics in {:?}",
            self.panics
        );
        assert!(
            self.unclear.is_empty(),
            "{what}: messages without the file: {:#?}",
            self.unclear
        );
        assert!(self.memory.is_empty(), "{what}: {:#?}", self.memory);
        assert_eq!(hms_testkit::refused(), 0);
    }
}

fn cfg() -> HeadConfig {
    HeadConfig::new(
        &["LF", "RF", "LB", "RB"],
        &["LF", "RF"],
        &["LB", "RB"],
        UpAxis::Z,
    )
    .unwrap()
}

fn tennis_cfg() -> HeadConfig {
    HeadConfig::new(
        &["LFHD", "RFHD", "LBHD", "RBHD"],
        &["LFHD", "RFHD"],
        &["LBHD", "RBHD"],
        UpAxis::Z,
    )
    .unwrap()
}

/// The head pipeline after a reader: rotation and the 100 Hz track (errors are fine).
fn pipeline(set: &MarkerSet, cfg: &HeadConfig, file: &str) -> Result<(), String> {
    if let Ok(h) = head_rotation(set, cfg) {
        let _ = h.head_track(100.0);
    }
    let _ = file;
    Ok(())
}

fn small_c3d(proc: Processor, storage: Storage, frames: usize) -> Vec<u8> {
    let local = [
        [90.0, 40.0, 0.0],
        [90.0, -40.0, 0.0],
        [-90.0, 45.0, 10.0],
        [-90.0, -45.0, 10.0],
    ];
    let pos = Array3::from_shape_fn((frames, 4, 3), |(t, m, k)| {
        let a = (t as f64 * 0.3).to_radians();
        let [x, y, z] = local[m];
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
    let path = scratch().join(format!(
        "small-{proc:?}-{}.c3d",
        matches!(storage, Storage::Float)
    ));
    write_c3d(&path, &set, storage, proc).unwrap();
    std::fs::read(path).unwrap()
}

fn scratch() -> PathBuf {
    let d = std::env::temp_dir().join(format!("hms-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Byte offsets of every parameter's data in a C3D file (Intel byte order), with its type.
fn param_slots(b: &[u8]) -> Vec<(usize, i8, usize)> {
    let mut out = Vec::new();
    let start = (b[0] as usize - 1) * 512;
    let mut pos = start + 4;
    while pos + 4 < b.len() {
        let len = (b[pos] as i8).unsigned_abs() as usize;
        let id = b[pos + 1] as i8;
        if len == 0 || id == 0 || pos + 4 + len > b.len() {
            break;
        }
        let off = pos + 2 + len;
        let next = i16::from_le_bytes([b[off], b[off + 1]]);
        if id > 0 && off + 4 < b.len() {
            let ty = b[off + 2] as i8;
            let nd = b[off + 3] as usize;
            out.push((off + 4 + nd, ty, nd));
        }
        if next <= 0 {
            break;
        }
        pos = off + next as usize;
    }
    out
}

const EXTREME_U16: [u16; 6] = [0, 1, 2, 0x7FFF, 0x8000, 0xFFFF];
const EXTREME_F32: [f32; 9] = [
    0.0,
    -0.0,
    1e-30,
    -1e-30,
    3e38,
    -3e38,
    f32::NAN,
    f32::INFINITY,
    -1.0,
];

fn mutate(rng: &mut StdRng, base: &[u8], k: usize) -> (String, Vec<u8>) {
    let mut b = base.to_vec();
    match k % 4 {
        0 => {
            let n = rng.gen_range(0..b.len());
            b.truncate(n);
            (format!("truncate {n}"), b)
        }
        1 => {
            let lim = b.len().min(8192);
            let flips = rng.gen_range(1..9);
            for _ in 0..flips {
                let i = rng.gen_range(0..lim);
                b[i] ^= 1 << rng.gen_range(0..8);
            }
            (format!("{flips} flips"), b)
        }
        2 => {
            let n = rng.gen_range(1..4);
            for _ in 0..n {
                let i = rng.gen_range(0..b.len());
                b[i] = rng.gen();
            }
            (format!("{n} random bytes"), b)
        }
        _ => {
            // A header word.
            let w = rng.gen_range(1..13usize);
            let v = EXTREME_U16[rng.gen_range(0..EXTREME_U16.len())];
            b[2 * (w - 1)..2 * w].copy_from_slice(&v.to_le_bytes());
            (format!("header word {w} = {v}"), b)
        }
    }
}

#[test]
fn c3d_reader_survives_mutated_files() {
    let mut t = Tally::default();
    let mut rng = StdRng::seed_from_u64(14);
    let tennis = std::fs::read(
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../../fixtures/mocap/kinematics_tennis_serve.c3d"),
    )
    .unwrap();
    let mut bases: Vec<(&str, Vec<u8>, HeadConfig)> = vec![("tennis.c3d", tennis, tennis_cfg())];
    for proc in [Processor::Intel, Processor::Dec, Processor::Mips] {
        for storage in [Storage::Float, Storage::Int16 { scale: 0.1 }] {
            bases.push(("small.c3d", small_c3d(proc, storage, 150), cfg()));
        }
    }
    for (name, base, hc) in &bases {
        let path = Path::new(name);
        let rounds = if *name == "tennis.c3d" { 120 } else { 50 };
        for k in 0..rounds {
            let (label, bytes) = mutate(&mut rng, base, k);
            let budget = 256 * base.len() + (64 << 20);
            t.case(format!("{name} {label}"), name, budget, || {
                let set = parse_c3d(&bytes, path).map_err(|e| e.to_string())?;
                pipeline(&set, hc, name)
            });
        }
        // Every parameter's value replaced by extreme values.
        for (slot, ty, nd) in param_slots(base) {
            let values: Vec<Vec<u8>> = match ty {
                2 => EXTREME_U16
                    .iter()
                    .map(|v| v.to_le_bytes().to_vec())
                    .collect(),
                4 => EXTREME_F32
                    .iter()
                    .map(|v| v.to_le_bytes().to_vec())
                    .collect(),
                _ => vec![vec![0], vec![255], vec![b' ']],
            };
            for v in values {
                if slot + v.len() > base.len() {
                    continue;
                }
                let mut b = base.clone();
                b[slot..slot + v.len()].copy_from_slice(&v);
                t.case(
                    format!("{name} param at {slot} (type {ty}, {nd} dims) = {v:?}"),
                    name,
                    256 * base.len() + (64 << 20),
                    || {
                        let set = parse_c3d(&b, path).map_err(|e| e.to_string())?;
                        pipeline(&set, hc, name)
                    },
                );
                // The dimension and type bytes too.
                let mut b = base.clone();
                b[slot - nd - 1] = 255;
                if nd > 0 {
                    b[slot - nd] = 255;
                }
                t.case(
                    format!("{name} dims at {slot} = 255"),
                    name,
                    256 * base.len() + (64 << 20),
                    || {
                        let set = parse_c3d(&b, path).map_err(|e| e.to_string())?;
                        pipeline(&set, hc, name)
                    },
                );
            }
        }
    }
    t.check("C3D");
}

fn write(name: &str, bytes: &[u8]) -> PathBuf {
    let p = scratch().join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn head_rows(frames: usize) -> Vec<[f64; 12]> {
    let local = [
        [90.0, 40.0, 0.0],
        [90.0, -40.0, 0.0],
        [-90.0, 45.0, 10.0],
        [-90.0, -45.0, 10.0],
    ];
    (0..frames)
        .map(|t| {
            let a = (t as f64 * 0.2).to_radians();
            let mut v = [0.0; 12];
            for (m, [x, y, z]) in local.iter().enumerate() {
                v[3 * m] = x * a.cos() - y * a.sin();
                v[3 * m + 1] = z + 1500.0;
                v[3 * m + 2] = x * a.sin() + y * a.cos();
            }
            v
        })
        .collect()
}

fn csv_text(rate: &str) -> String {
    let mut s = format!("Format Version,1.23,Take Name,t,Capture Frame Rate,{rate},Export Frame Rate,{rate},Rotation Type,Quaternion,Length Units,Millimeters,Coordinate Space,Global\n\n,Type,Marker,Marker,Marker,Marker,Marker,Marker,Marker,Marker,Marker,Marker,Marker,Marker\n,Name,S:LF,S:LF,S:LF,S:RF,S:RF,S:RF,S:LB,S:LB,S:LB,S:RB,S:RB,S:RB\n,ID,1,1,1,2,2,2,3,3,3,4,4,4\n,,Position,Position,Position,Position,Position,Position,Position,Position,Position,Position,Position,Position\nFrame,Time (Seconds),X,Y,Z,X,Y,Z,X,Y,Z,X,Y,Z\n");
    for (t, v) in head_rows(150).iter().enumerate() {
        s += &format!("{t},{:.6},", t as f64 / 100.0);
        s += &v
            .iter()
            .map(|x| format!("{x:.4}"))
            .collect::<Vec<_>>()
            .join(",");
        s += "\n";
    }
    s
}

fn trc_text(rate: &str, frames: &str, markers: &str) -> String {
    let mut s = format!("PathFileType\t4\t(X/Y/Z)\tx.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n{rate}\t{rate}\t{frames}\t{markers}\tmm\t{rate}\t1\t{frames}\nFrame#\tTime\tLF\t\t\tRF\t\t\tLB\t\t\tRB\t\t\n\t\tX1\tY1\tZ1\tX2\tY2\tZ2\tX3\tY3\tZ3\tX4\tY4\tZ4\n\n");
    for (t, v) in head_rows(150).iter().enumerate() {
        s += &format!("{}\t{:.4}\t", t + 1, t as f64 / 100.0);
        s += &v
            .iter()
            .map(|x| format!("{x:.4}"))
            .collect::<Vec<_>>()
            .join("\t");
        s += "\n";
    }
    s
}

const EXTREME_TEXT: [&str; 12] = [
    "1e-30",
    "0",
    "-1",
    "NaN",
    "inf",
    "1e308",
    "99999999999999",
    "18446744073709551616",
    "",
    "abc",
    "4.5",
    "-0",
];

#[test]
fn text_readers_survive_mutated_files() {
    let mut t = Tally::default();
    let mut rng = StdRng::seed_from_u64(15);
    let hc = HeadConfig::new(
        &["LF", "RF", "LB", "RB"],
        &["LF", "RF"],
        &["LB", "RB"],
        UpAxis::Y,
    )
    .unwrap();
    for (kind, base) in [
        ("csv", csv_text("100.000000")),
        ("trc", trc_text("100.00", "150", "4")),
    ] {
        let base = base.into_bytes();
        for k in 0..120 {
            let (label, bytes) = mutate(&mut rng, &base, if k % 4 == 3 { 1 } else { k });
            let name = format!("m{k}.{kind}");
            let p = write(&name, &bytes);
            t.case(
                format!("{kind} {label}"),
                &name,
                256 * base.len() + (64 << 20),
                || {
                    let set = if kind == "csv" {
                        read_motive_csv(&p)
                    } else {
                        read_trc(&p)
                    }
                    .map_err(|e| e.to_string())?;
                    pipeline(&set, &hc, &name)
                },
            );
        }
        for v in EXTREME_TEXT {
            let cases: Vec<(String, String)> = if kind == "csv" {
                vec![(format!("rate={v}"), csv_text(v))]
            } else {
                vec![
                    (format!("rate={v}"), trc_text(v, "150", "4")),
                    (format!("frames={v}"), trc_text("100", v, "4")),
                    (format!("markers={v}"), trc_text("100", "150", v)),
                ]
            };
            for (label, text) in cases {
                let name = format!("x-{}.{kind}", label.replace(['=', '.'], "_"));
                let p = write(&name, text.as_bytes());
                t.case(
                    format!("{kind} {label}"),
                    &name,
                    256 * text.len() + (64 << 20),
                    || {
                        let set = if kind == "csv" {
                            read_motive_csv(&p)
                        } else {
                            read_trc(&p)
                        }
                        .map_err(|e| e.to_string())?;
                        pipeline(&set, &hc, &name)
                    },
                );
            }
        }
    }
    t.check("Motive CSV and TRC");
}

fn bvh_text(frames_line: &str, frame_time: &str) -> String {
    let mut s = format!("HIERARCHY\nROOT Hips\n{{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n\tJOINT Neck\n\t{{\n\t\tOFFSET 0 50 0\n\t\tCHANNELS 3 Yrotation Xrotation Zrotation\n\t\tJOINT Head\n\t\t{{\n\t\t\tOFFSET 0 10 0\n\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n\t\t\tEnd Site\n\t\t\t{{\n\t\t\t\tOFFSET 0 10 0\n\t\t\t}}\n\t\t}}\n\t}}\n}}\nMOTION\nFrames: {frames_line}\nFrame Time: {frame_time}\n");
    for f in 0..120 {
        let a = f as f64 * 0.3;
        s += &format!(
            "0 95 0 {:.4} {:.4} 0 {:.4} 0 0 {:.4} {:.4} {:.4}\n",
            a * 0.1,
            a * 0.05,
            a * 0.2,
            a,
            -a * 0.5,
            a * 0.3
        );
    }
    s
}

#[test]
fn bvh_reader_survives_mutated_files() {
    let mut t = Tally::default();
    let mut rng = StdRng::seed_from_u64(16);
    let base = bvh_text("120", "0.008333").into_bytes();
    let cfgs = [
        BvhHeadConfig::new("Head"),
        BvhHeadConfig {
            relative_to: Some("Neck".into()),
            ..BvhHeadConfig::new("Head")
        },
    ];
    let run = |bytes: &[u8], name: &str| -> Result<(), String> {
        let text = String::from_utf8_lossy(bytes);
        let b = parse_bvh(&text, Path::new(name)).map_err(|e| e.to_string())?;
        for c in &cfgs {
            if let Ok(h) = b.head_rotation(c) {
                let _ = h.head_track(100.0);
            }
        }
        Ok(())
    };
    for k in 0..300 {
        let (label, bytes) = mutate(&mut rng, &base, if k % 4 == 3 { 2 } else { k });
        t.case(
            format!("bvh {label}"),
            "m.bvh",
            256 * base.len() + (64 << 20),
            || run(&bytes, "m.bvh"),
        );
    }
    for v in EXTREME_TEXT {
        for (label, text) in [
            (format!("Frames: {v}"), bvh_text(v, "0.01")),
            (format!("Frame Time: {v}"), bvh_text("120", v)),
        ] {
            t.case(
                format!("bvh {label}"),
                "x.bvh",
                256 * text.len() + (64 << 20),
                || run(text.as_bytes(), "x.bvh"),
            );
        }
    }
    // Structure: deep nesting, braces only, a huge CHANNELS count, a very long line.
    let deep = format!(
        "HIERARCHY\n{}MOTION\nFrames: 1\nFrame Time: 0.01\n",
        "ROOT A\n{\nCHANNELS 1 Xrotation\n".to_string()
            + &"JOINT B\n{\nCHANNELS 1 Xrotation\n".repeat(5000)
            + &"}\n".repeat(5001)
    );
    let odd = [
        deep,
        format!("HIERARCHY\n{}\nMOTION\n", "{".repeat(100_000)),
        "HIERARCHY\nROOT A\n{\nCHANNELS 99999999999999999999 Xrotation\n}\nMOTION\n".to_string(),
        format!("HIERARCHY\nROOT A\n{{\nCHANNELS 1 Xrotation\n}}\nMOTION\nFrames: 1\nFrame Time: 0.01\n{}\n", "1 ".repeat(200_000)),
    ];
    for (i, text) in odd.iter().enumerate() {
        t.case(
            format!("bvh structure {i}"),
            "s.bvh",
            256 * text.len() + (64 << 20),
            || run(text.as_bytes(), "s.bvh"),
        );
    }
    t.check("BVH");
}
