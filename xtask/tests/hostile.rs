//! Hostile input to `xtask features` and `xtask cca`: crafted and mutated WAV / `.npy` files
//! and absurd flags, each run as its own process under a 3 GiB address-space limit, counted as
//! crashes (panic, abort, signal, timeout), unclear messages (an error that names neither the
//! offending file nor the flag, or runs past 1,500 characters), and lost or partial files (an
//! earlier result changed by a failing run, an input overwritten, temporaries left behind, a
//! success whose outputs do not read back as one pair).
//!
//! The full census is ignored (about 280 processes; a few seconds now, minutes before):
//! `cargo test -p xtask --release --test hostile -- --ignored --nocapture`; set
//! `HMS_XTASK_BIN` to run it against another build of the binary (e.g. an older one, for a
//! before / after count). A fast subset of the crashes found runs in CI (`crash_regressions`).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> PathBuf {
    std::env::var_os("HMS_XTASK_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_xtask")))
}

fn scratch(name: &str) -> PathBuf {
    static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let d = std::env::temp_dir().join(format!("hms-hostile-{}-{n}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A deterministic generator (splitmix64), so every mutation is reproducible.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

// ---------------------------------------------------------------- WAV building

/// One RIFF chunk: id, payload, and (optionally) a length field that lies.
struct Chunk {
    id: [u8; 4],
    body: Vec<u8>,
    declared: Option<u32>,
    pad: bool,
}

fn chunk(id: &[u8; 4], body: Vec<u8>) -> Chunk {
    Chunk {
        id: *id,
        body,
        declared: None,
        pad: true,
    }
}

fn riff(chunks: &[Chunk]) -> Vec<u8> {
    let mut out = b"RIFF\0\0\0\0WAVE".to_vec();
    for c in chunks {
        out.extend_from_slice(&c.id);
        let len = c.declared.unwrap_or(c.body.len() as u32);
        out.extend_from_slice(&len.to_le_bytes());
        out.extend_from_slice(&c.body);
        if c.pad && c.body.len() % 2 == 1 {
            out.push(0);
        }
    }
    let riff_len = (out.len() - 8) as u32;
    out[4..8].copy_from_slice(&riff_len.to_le_bytes());
    out
}

fn fmt_body(format: u16, channels: u16, rate: u32, bits: u16) -> Vec<u8> {
    let block = channels.wrapping_mul(bits.div_ceil(8));
    let mut b = Vec::new();
    b.extend_from_slice(&format.to_le_bytes());
    b.extend_from_slice(&channels.to_le_bytes());
    b.extend_from_slice(&rate.to_le_bytes());
    b.extend_from_slice(&rate.wrapping_mul(block as u32).to_le_bytes());
    b.extend_from_slice(&block.to_le_bytes());
    b.extend_from_slice(&bits.to_le_bytes());
    b
}

/// `n` frames of a 200 Hz buzz, int16, `channels` channels.
fn pcm16(n: usize, channels: usize, rate: u32) -> Vec<u8> {
    let mut b = Vec::with_capacity(n * channels * 2);
    for i in 0..n {
        let v = (8000.0 * (2.0 * std::f64::consts::PI * 200.0 * i as f64 / rate as f64).sin()
            + 500.0 * ((i * 7919) % 97) as f64 / 97.0) as i16;
        for _ in 0..channels {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    b
}

fn valid_wav(frames: usize) -> Vec<u8> {
    riff(&[
        chunk(b"fmt ", fmt_body(1, 1, 16_000, 16)),
        chunk(b"data", pcm16(frames, 1, 16_000)),
    ])
}

fn float_wav(values: &[f32]) -> Vec<u8> {
    let data: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    riff(&[
        chunk(b"fmt ", fmt_body(3, 1, 16_000, 32)),
        chunk(b"data", data),
    ])
}

// ---------------------------------------------------------------- NPY building

fn npy_bytes(descr: &str, fortran: bool, shape: &str, data: &[u8], version: u8) -> Vec<u8> {
    let dict = format!(
        "{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}",
        if fortran { "True" } else { "False" }
    );
    let pre = if version == 1 { 10 } else { 12 };
    let mut h = dict.into_bytes();
    while (pre + h.len() + 1) % 64 != 0 {
        h.push(b' ');
    }
    h.push(b'\n');
    let mut out = b"\x93NUMPY".to_vec();
    out.push(version);
    out.push(0);
    if version == 1 {
        out.extend_from_slice(&(h.len() as u16).to_le_bytes());
    } else {
        out.extend_from_slice(&(h.len() as u32).to_le_bytes());
    }
    out.extend_from_slice(&h);
    out.extend_from_slice(data);
    out
}

fn motion(rows: usize, cols: usize, phase: f64) -> Vec<f64> {
    (0..rows * cols)
        .map(|k| {
            let (t, j) = (k / cols, k % cols);
            ((t as f64) * 0.037 * (j + 1) as f64 + phase).sin() * 5.0
                + ((t * 31 + j * 7) % 13) as f64 * 0.05
        })
        .collect()
}

fn f64_bytes(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn motion_npy(rows: usize, cols: usize, phase: f64) -> Vec<u8> {
    npy_bytes(
        "<f8",
        false,
        &format!("({rows}, {cols})"),
        &f64_bytes(&motion(rows, cols, phase)),
        1,
    )
}

fn sidecar(rows: usize, cols: usize, rate: f64) -> Vec<u8> {
    let names: Vec<String> = ["pitch", "yaw", "roll", "a", "b", "c"]
        .iter()
        .take(cols)
        .map(|s| s.to_string())
        .collect();
    serde_json::to_vec(
        &serde_json::json!({"columns": names, "rate": rate, "start": 0.0, "frames": rows}),
    )
    .unwrap()
}

// ---------------------------------------------------------------- running and judging

#[derive(Default, Debug, Clone, Copy)]
struct Tally {
    cases: usize,
    ok: usize,
    clean_errors: usize,
    crashes: usize,
    unclear: usize,
    partial: usize,
}

struct Ran {
    code: Option<i32>,
    timed_out: bool,
    stderr: String,
}

fn run(args: &[OsString], cwd: &Path) -> Ran {
    let mut cmd = Command::new("prlimit");
    cmd.arg(format!("--as={}", 3u64 << 30))
        .arg("--")
        .arg(bin())
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .env_remove("RUST_LIB_BACKTRACE")
        .current_dir(cwd)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    let mut child = cmd.spawn().expect("spawn prlimit + xtask");
    let deadline = Instant::now() + Duration::from_secs(90);
    let mut timed_out = false;
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            timed_out = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let out = child.wait_with_output().unwrap();
    Ran {
        code: out.status.code(),
        timed_out,
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

fn snapshot(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .filter(|e| e.path().is_file())
                .map(|e| {
                    (
                        e.file_name().to_string_lossy().into_owned(),
                        std::fs::read(e.path()).unwrap_or_default(),
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// One case: the arguments, the files it reads (which must survive), the outputs it may
/// write, the words one of which a clear error must contain, and how to check a success.
struct Case {
    name: String,
    args: Vec<OsString>,
    dir: PathBuf,
    inputs: Vec<&'static str>,
    outputs: Vec<PathBuf>,
    names: Vec<String>,
    check_ok: fn(&Case) -> bool,
}

fn judge(case: &Case, tally: &mut Tally, log: &mut Vec<String>) {
    let before = snapshot(&case.dir);
    let ran = run(&case.args, &case.dir);
    let after = snapshot(&case.dir);
    tally.cases += 1;
    let mut verdict = Vec::new();
    let crashed = ran.timed_out || !matches!(ran.code, Some(0) | Some(1) | Some(2));
    if crashed {
        tally.crashes += 1;
        verdict.push(format!(
            "CRASH code {:?} timeout {}",
            ran.code, ran.timed_out
        ));
    }
    let outputs: Vec<String> = case
        .outputs
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    let mut partial = false;
    // Nothing but the declared outputs may appear or change.
    for (name, bytes) in &after {
        let old = before.iter().find(|(n, _)| n == name);
        let changed = old.map(|(_, b)| b != bytes).unwrap_or(true);
        let input = case.inputs.contains(&name.as_str());
        if changed && (input || !outputs.contains(name) || ran.code != Some(0)) {
            partial = true;
            verdict.push(format!("file {name} changed or appeared"));
        }
    }
    for (name, _) in &before {
        if !after.iter().any(|(n, _)| n == name) {
            partial = true;
            verdict.push(format!("file {name} vanished"));
        }
    }
    if ran.code == Some(0) {
        if !(case.check_ok)(case) {
            partial = true;
            verdict.push("success, but the outputs do not read back".into());
        }
        tally.ok += 1;
    } else if !crashed {
        let clear = ran.stderr.len() <= 1500 && case.names.iter().any(|n| ran.stderr.contains(n));
        if clear {
            tally.clean_errors += 1;
        } else {
            tally.unclear += 1;
            verdict.push(format!("UNCLEAR ({} chars)", ran.stderr.len()));
        }
    }
    if partial {
        tally.partial += 1;
    }
    if std::env::var_os("HMS_HOSTILE_VERBOSE").is_some() {
        let last: String = ran
            .stderr
            .lines()
            .last()
            .unwrap_or("")
            .chars()
            .take(200)
            .collect();
        log.push(format!("{}: code {:?} | {last}", case.name, ran.code));
    } else if !verdict.is_empty() {
        let first: String = ran
            .stderr
            .lines()
            .last()
            .unwrap_or("")
            .chars()
            .take(160)
            .collect();
        log.push(format!("{}: {} | {}", case.name, verdict.join("; "), first));
    }
}

fn features_ok(case: &Case) -> bool {
    let npy = &case.outputs[0];
    if case.outputs.len() < 2 || case.outputs[0] == case.outputs[1] {
        return false;
    }
    match hms_track::Track::read_npy(npy) {
        Ok((t, _)) => t.n_dims() == 28,
        Err(_) => false,
    }
}

fn cca_ok(case: &Case) -> bool {
    std::fs::read(&case.outputs[0])
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .map(|v| v["global_cca"]["mean"].is_f64())
        .unwrap_or(false)
}

/// A `features` case: `wav` is written to `in.wav` (or used as is when `None`), an earlier
/// complete result sits at the output path, and `extra` flags follow.
fn features_case(
    name: &str,
    wav: Option<&[u8]>,
    out_name: &str,
    extra: &[&str],
    old: &(Vec<u8>, Vec<u8>),
) -> Case {
    let dir = scratch(&format!("f-{name}"));
    if let Some(w) = wav {
        std::fs::write(dir.join("in.wav"), w).unwrap();
    }
    let out = dir.join(out_name);
    let side = out.with_extension("json");
    if out.parent().is_some_and(|p| p.is_dir()) && out_name != "in.wav" {
        if out != side {
            std::fs::write(&out, &old.0).unwrap();
        }
        std::fs::write(&side, &old.1).unwrap();
    }
    let mut args: Vec<OsString> = vec!["features".into(), "--wav".into(), "in.wav".into()];
    args.push("--out".into());
    args.push(out_name.into());
    args.extend(extra.iter().map(OsString::from));
    let mut names = vec!["in.wav".to_string(), out_name.to_string()];
    names.extend(
        extra
            .iter()
            .filter(|e| e.starts_with("--"))
            .map(|e| e.trim_start_matches("--").to_string()),
    );
    Case {
        name: format!("features/{name}"),
        args,
        dir,
        inputs: vec!["in.wav"],
        outputs: vec![out, side],
        names,
        check_ok: features_ok,
    }
}

/// A `cca` case on `a.npy` / `b.npy` (with optional sidecars) and `extra` flags; an earlier
/// report sits at `report.json`.
fn cca_case(
    name: &str,
    a: &[u8],
    b: &[u8],
    sidecars: Option<(&[u8], &[u8])>,
    extra: &[&str],
) -> Case {
    let dir = scratch(&format!("c-{name}"));
    std::fs::write(dir.join("a.npy"), a).unwrap();
    std::fs::write(dir.join("b.npy"), b).unwrap();
    if let Some((sa, sb)) = sidecars {
        std::fs::write(dir.join("a.json"), sa).unwrap();
        std::fs::write(dir.join("b.json"), sb).unwrap();
    }
    let out_name = extra
        .iter()
        .position(|e| *e == "--out")
        .map(|i| extra[i + 1].to_string());
    let mut args: Vec<OsString> = ["cca", "--a", "a.npy", "--b", "b.npy"]
        .iter()
        .map(OsString::from)
        .collect();
    args.extend(extra.iter().map(OsString::from));
    let out_name = match out_name {
        Some(o) => o,
        None => {
            args.push("--out".into());
            args.push("report.json".into());
            "report.json".into()
        }
    };
    if out_name == "report.json" {
        std::fs::write(dir.join("report.json"), b"{\"earlier\": true}").unwrap();
    }
    let mut names = vec!["a.npy".to_string(), "b.npy".to_string(), out_name.clone()];
    names.extend(["a.json", "b.json"].map(String::from));
    names.extend(
        extra
            .iter()
            .filter(|e| e.starts_with("--"))
            .map(|e| e.trim_start_matches("--").to_string()),
    );
    Case {
        name: format!("cca/{name}"),
        args,
        dir: dir.clone(),
        inputs: vec!["a.npy", "b.npy", "a.json", "b.json"],
        outputs: vec![dir.join(out_name)],
        names,
        check_ok: cca_ok,
    }
}

fn mutate(rng: &mut Rng, base: &[u8], header: usize) -> (String, Vec<u8>) {
    let mut b = base.to_vec();
    match rng.below(4) {
        0 => {
            let cut = rng.below(b.len());
            b.truncate(cut);
            (format!("truncate@{cut}"), b)
        }
        1 => {
            let flips = 1 + rng.below(4);
            let mut at = Vec::new();
            for _ in 0..flips {
                let i = rng.below(header.min(b.len()));
                b[i] ^= 1 << rng.below(8);
                at.push(i);
            }
            (format!("bitflip@{at:?}"), b)
        }
        2 => {
            let i = rng.below(header.min(b.len()).saturating_sub(4)) & !3;
            let v = [0u32, 1, 0x7fff_ffff, 0xffff_ffff, 0x8000_0000, 0xffff_fff0][rng.below(6)];
            b[i..i + 4].copy_from_slice(&v.to_le_bytes());
            (format!("u32@{i}={v:#x}"), b)
        }
        _ => {
            let i = rng.below(b.len());
            let n = 1 + rng.below(64);
            let junk: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
            let j = i.min(b.len());
            b.splice(j..j, junk);
            (format!("insert@{i}+{n}"), b)
        }
    }
}

fn all_cases() -> Vec<Case> {
    let mut cases = Vec::new();
    // The earlier complete result every features case starts from.
    let seed_dir = scratch("seed");
    std::fs::write(seed_dir.join("in.wav"), valid_wav(6000)).unwrap();
    let status = Command::new(bin())
        .current_dir(&seed_dir)
        .args(["features", "--wav", "in.wav", "--out", "old.npy"])
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success(), "the seed run of features failed");
    let old = (
        std::fs::read(seed_dir.join("old.npy")).unwrap(),
        std::fs::read(seed_dir.join("old.json")).unwrap(),
    );
    let good = valid_wav(8000);
    let f = |name: &str, wav: &[u8]| features_case(name, Some(wav), "out.npy", &[], &old);

    // Crafted WAV files.
    cases.push(f("valid", &good));
    cases.push(f("empty", b""));
    cases.push(f("text", b"not a wav file at all"));
    let mut huge = riff(&[
        chunk(b"fmt ", fmt_body(1, 1, 16_000, 16)),
        chunk(b"data", pcm16(400, 1, 16_000)),
    ]);
    huge[40..44].copy_from_slice(&0xffff_fff0u32.to_le_bytes());
    cases.push(f("data-claims-4GiB", &huge));
    huge[40..44].copy_from_slice(&0x8000_0000u32.to_le_bytes());
    cases.push(f("data-claims-2GiB", &huge));
    for rate in [0u32, 1, 100, 3999, 1_000_000, u32::MAX] {
        let w = riff(&[
            chunk(b"fmt ", fmt_body(1, 1, rate, 16)),
            chunk(b"data", pcm16(8000, 1, 16_000)),
        ]);
        cases.push(f(&format!("rate-{rate}"), &w));
    }
    for (ch, bits, fmtc) in [
        (0u16, 16u16, 1u16),
        (65535, 16, 1),
        (1, 0, 1),
        (1, 7, 1),
        (1, 64, 1),
        (1, 33, 1),
        (1, 64, 3),
        (1, 16, 3),
        (1, 16, 2),
    ] {
        let w = riff(&[
            chunk(b"fmt ", fmt_body(fmtc, ch, 16_000, bits)),
            chunk(b"data", pcm16(4000, 1, 16_000)),
        ]);
        cases.push(f(&format!("fmt-{fmtc}-ch{ch}-bits{bits}"), &w));
    }
    // An ffmpeg-style LIST/INFO chunk of 17 bytes: odd, so a pad byte follows it.
    let odd = chunk(b"LIST", b"INFOISFT\x05\0\0\0Lavf\0".to_vec());
    assert_eq!(odd.body.len() % 2, 1);
    cases.push(f(
        "odd-LIST-padded",
        &riff(&[
            chunk(b"fmt ", fmt_body(1, 1, 16_000, 16)),
            odd,
            chunk(b"data", pcm16(8000, 1, 16_000)),
        ]),
    ));
    let mut odd2 = chunk(b"junk", vec![1, 2, 3]);
    odd2.pad = false;
    cases.push(f(
        "odd-chunk-unpadded",
        &riff(&[
            chunk(b"fmt ", fmt_body(1, 1, 16_000, 16)),
            odd2,
            chunk(b"data", pcm16(8000, 1, 16_000)),
        ]),
    ));
    let mut big = chunk(b"junk", vec![0; 16]);
    big.declared = Some(u32::MAX);
    cases.push(f(
        "chunk-claims-4GiB",
        &riff(&[
            chunk(b"fmt ", fmt_body(1, 1, 16_000, 16)),
            big,
            chunk(b"data", pcm16(8000, 1, 16_000)),
        ]),
    ));
    let mut fmtbig = chunk(b"fmt ", fmt_body(1, 1, 16_000, 16));
    fmtbig.declared = Some(u32::MAX);
    cases.push(f(
        "fmt-claims-4GiB",
        &riff(&[fmtbig, chunk(b"data", pcm16(8000, 1, 16_000))]),
    ));
    cases.push(f(
        "fact-8-bytes",
        &riff(&[
            chunk(b"fmt ", fmt_body(1, 1, 16_000, 16)),
            chunk(b"fact", vec![0; 8]),
            chunk(b"data", pcm16(8000, 1, 16_000)),
        ]),
    ));
    let mut odd_data = pcm16(8000, 1, 16_000);
    odd_data.push(0); // an odd data length: one stray byte, then the pad
    cases.push(f(
        "odd-data-then-LIST",
        &riff(&[
            chunk(b"fmt ", fmt_body(1, 1, 16_000, 16)),
            chunk(b"data", odd_data),
            chunk(b"LIST", b"INFO".to_vec()),
        ]),
    ));
    cases.push(f(
        "fmt-after-data",
        &riff(&[
            chunk(b"data", pcm16(8000, 1, 16_000)),
            chunk(b"fmt ", fmt_body(1, 1, 16_000, 16)),
        ]),
    ));
    cases.push(f(
        "no-fmt",
        &riff(&[chunk(b"data", pcm16(8000, 1, 16_000))]),
    ));
    cases.push(f(
        "no-data",
        &riff(&[chunk(b"fmt ", fmt_body(1, 1, 16_000, 16))]),
    ));
    cases.push(f(
        "zero-data",
        &riff(&[
            chunk(b"fmt ", fmt_body(1, 1, 16_000, 16)),
            chunk(b"data", vec![]),
        ]),
    ));
    cases.push(f("too-short", &valid_wav(100)));
    let mut wrong_riff = good.clone();
    wrong_riff[4..8].copy_from_slice(&7u32.to_le_bytes());
    cases.push(f("riff-size-wrong", &wrong_riff));
    cases.push(f(
        "two-fmt",
        &riff(&[
            chunk(b"fmt ", fmt_body(1, 1, 16_000, 16)),
            chunk(b"fmt ", fmt_body(1, 2, 8_000, 8)),
            chunk(b"data", pcm16(8000, 1, 16_000)),
        ]),
    ));
    cases.push(f(
        "nan-float",
        &float_wav(
            &(0..8000)
                .map(|i| {
                    if i == 4321 {
                        f32::NAN
                    } else {
                        0.01 * (i as f32 * 0.1).sin()
                    }
                })
                .collect::<Vec<_>>(),
        ),
    ));
    cases.push(f(
        "inf-float",
        &float_wav(
            &(0..8000)
                .map(|i| if i == 7 { f32::INFINITY } else { 0.1 })
                .collect::<Vec<_>>(),
        ),
    ));
    cases.push(f("huge-float", &float_wav(&vec![3.0e38; 8000])));
    let mut ext = fmt_body(0xfffe, 1, 16_000, 16);
    ext.extend_from_slice(&22u16.to_le_bytes());
    ext.extend_from_slice(&16u16.to_le_bytes());
    ext.extend_from_slice(&4u32.to_le_bytes());
    ext.extend_from_slice(&[
        1, 0, 0, 0, 0, 0, 0x10, 0, 0x80, 0, 0, 0xaa, 0, 0x38, 0x9b, 0x71,
    ]);
    cases.push(f(
        "extensible",
        &riff(&[chunk(b"fmt ", ext), chunk(b"data", pcm16(8000, 1, 16_000))]),
    ));
    let stereo = riff(&[
        chunk(b"fmt ", fmt_body(1, 2, 16_000, 16)),
        chunk(b"data", pcm16(8000, 2, 16_000)),
    ]);
    for cut in [0, 4, 11, 12, 20, 35, 36, 43, 44, 45, 1000] {
        cases.push(f(&format!("cut-{cut}"), &good[..cut.min(good.len())]));
    }
    // Flags and output paths.
    cases.push(features_case(
        "channel-5",
        Some(&stereo),
        "out.npy",
        &["--channel", "5"],
        &old,
    ));
    cases.push(features_case(
        "channel-huge",
        Some(&stereo),
        "out.npy",
        &["--channel", "18446744073709551615"],
        &old,
    ));
    for floor in ["NaN", "-1", "inf", "1e308"] {
        cases.push(features_case(
            &format!("mcep-floor-{floor}"),
            Some(&good),
            "out.npy",
            &["--mcep-floor", floor],
            &old,
        ));
    }
    cases.push(features_case(
        "out-is-json",
        Some(&good),
        "out.json",
        &[],
        &old,
    ));
    cases.push(features_case(
        "out-is-the-wav",
        Some(&good),
        "in.wav",
        &[],
        &old,
    ));
    cases.push(features_case(
        "out-in-missing-dir",
        Some(&good),
        "nope/out.npy",
        &[],
        &old,
    ));
    cases.push(features_case("missing-wav", None, "out.npy", &[], &old));

    // Mutated WAVs: the header region mostly, the data sometimes.
    let small = valid_wav(6000);
    let mut rng = Rng(0x5eed_0001);
    for k in 0..90 {
        let (what, m) = mutate(&mut rng, &small, if k % 3 == 0 { small.len() } else { 64 });
        cases.push(f(&format!("mut{k}-{what}"), &m));
    }

    // cca: crafted .npy files and flags.
    let (n, c) = (400, 3);
    let a = motion_npy(n, c, 0.0);
    let b = motion_npy(n, c, 0.7);
    let sa = sidecar(n, c, 100.0);
    let cc = |name: &str, a: &[u8], b: &[u8], extra: &[&str]| cca_case(name, a, b, None, extra);
    cases.push(cc("valid", &a, &b, &[]));
    cases.push(cca_case("valid-sidecars", &a, &b, Some((&sa, &sa)), &[]));
    let shape_case =
        |shape: &str| npy_bytes("<f8", false, shape, &f64_bytes(&motion(n, c, 0.7)), 1);
    for shape in [
        "(100000000000, 100000)",
        "(4611686018427387904, 4)",
        "(400, 0)",
        "(0, 3)",
        "(400,)",
        "(400, 3, 1)",
        "()",
        "(-1, 3)",
        "(400, 3.0)",
        "((((((((((((((((((((((((400))))))))))))))))))))))))",
    ] {
        cases.push(cc(&format!("shape-{shape}"), &a, &shape_case(shape), &[]));
    }
    for descr in ["<f4", "|u1", "<c16", ">f8", "<i8", "O"] {
        let bytes = npy_bytes(
            descr,
            false,
            &format!("({n}, {c})"),
            &f64_bytes(&motion(n, c, 0.7)),
            1,
        );
        cases.push(cc(&format!("descr-{descr}"), &a, &bytes, &[]));
    }
    let fortran = npy_bytes(
        "<f8",
        true,
        &format!("({n}, {c})"),
        &f64_bytes(&motion(n, c, 0.7)),
        1,
    );
    cases.push(cc("fortran", &a, &fortran, &[]));
    let v2 = npy_bytes(
        "<f8",
        false,
        &format!("({n}, {c})"),
        &f64_bytes(&motion(n, c, 0.7)),
        2,
    );
    cases.push(cc("version-2", &a, &v2, &[]));
    let mut hlen = v2.clone();
    hlen[8..12].copy_from_slice(&0xffff_fff0u32.to_le_bytes());
    cases.push(cc("header-len-4GiB", &a, &hlen, &[]));
    let mut nested = b"\x93NUMPY\x01\x00".to_vec();
    let deep = format!("{}{}\n", "(".repeat(30_000), ")".repeat(30_000));
    nested.extend_from_slice(&(deep.len() as u16).to_le_bytes());
    nested.extend_from_slice(deep.as_bytes());
    cases.push(cc("header-nested-30000", &a, &nested, &[]));
    cases.push(cc("truncated-data", &a, &b[..b.len() - 9], &[]));
    let mut extra_bytes = b.clone();
    extra_bytes.extend_from_slice(&[0; 16]);
    cases.push(cc("extra-data", &a, &extra_bytes, &[]));
    let mut nan = motion(n, c, 0.7);
    nan[3 * 57 + 1] = f64::NAN;
    let nan_npy = npy_bytes("<f8", false, &format!("({n}, {c})"), &f64_bytes(&nan), 1);
    cases.push(cc("nan-column", &a, &nan_npy, &[]));
    cases.push(cca_case(
        "nan-column-sidecar",
        &a,
        &nan_npy,
        Some((&sa, &sa)),
        &[],
    ));
    let mut constant = motion(n, c, 0.7);
    for t in 0..n {
        constant[t * c + 2] = 1.5;
    }
    let const_npy = npy_bytes(
        "<f8",
        false,
        &format!("({n}, {c})"),
        &f64_bytes(&constant),
        1,
    );
    cases.push(cc("constant-column", &const_npy, &b, &[]));
    cases.push(cca_case(
        "constant-column-sidecar",
        &const_npy,
        &b,
        Some((&sa, &sa)),
        &[],
    ));
    cases.push(cc("length-mismatch", &a, &motion_npy(300, c, 0.1), &[]));
    for (flag, v) in [
        ("--bins", "1000000000"),
        ("--bins", "0"),
        ("--rate", "0"),
        ("--rate", "1e9"),
        ("--rate", "NaN"),
        ("--rate", "-1"),
        ("--rate", "inf"),
        ("--rate", "1e-300"),
        ("--window", "2"),
        ("--window", "1000000000000"),
        ("--hop", "0"),
        ("--hop", "1000000000000"),
        ("--fd-window", "1000000"),
        ("--fd-window", "400"),
        ("--fd-window", "0"),
        ("--columns", "0"),
        ("--columns", "1000000000"),
    ] {
        cases.push(cc(&format!("{flag}-{v}"), &a, &b, &[flag, v]));
    }
    let s50 = sidecar(n, c, 50.0);
    cases.push(cca_case(
        "sidecar-rate-50-flag-100",
        &a,
        &b,
        Some((&s50, &s50)),
        &["--rate", "100"],
    ));
    cases.push(cca_case(
        "sidecar-rates-differ",
        &a,
        &b,
        Some((&sa, &s50)),
        &[],
    ));
    cases.push(cca_case(
        "sidecar-broken",
        &a,
        &b,
        Some((b"{not json", &sa)),
        &[],
    ));
    cases.push(cca_case(
        "sidecar-wrong-frames",
        &a,
        &b,
        Some((&sidecar(n + 1, c, 100.0), &sa)),
        &[],
    ));
    cases.push(cca_case(
        "out-is-sidecar-of-a",
        &a,
        &b,
        Some((&sa, &sa)),
        &["--out", "a.json"],
    ));
    cases.push(cca_case("out-is-a", &a, &b, None, &["--out", "a.npy"]));
    let mut rng = Rng(0x5eed_0002);
    let small_a = motion_npy(120, 3, 0.0);
    for k in 0..80 {
        let (what, m) = mutate(
            &mut rng,
            &small_a,
            if k % 3 == 0 { small_a.len() } else { 128 },
        );
        cases.push(cc(
            &format!("mut{k}-{what}"),
            &small_a,
            &m,
            &["--window", "50", "--fd-window", "10"],
        ));
    }
    cases
}

/// Every case that crashed, lost data or gave an unclear message before this census existed
/// (`HMS_XTASK_BIN` pointing at a build of f5ae030), as a fast regression test.
const REGRESSIONS: &[&str] = &[
    "features/data-claims-4GiB",
    "features/data-claims-2GiB",
    "features/rate-1",
    "features/odd-LIST-padded",
    "features/mcep-floor-NaN",
    "features/mcep-floor--1",
    "features/out-is-json",
    "features/out-is-the-wav",
    "cca/shape-(100000000000, 100000)",
    "cca/header-len-4GiB",
    "cca/header-nested-30000",
    "cca/descr->f8",
    "cca/nan-column",
    "cca/nan-column-sidecar",
    "cca/constant-column",
    "cca/constant-column-sidecar",
    "cca/--bins-1000000000",
    "cca/--rate--1",
    "cca/--rate-1e9",
    "cca/--fd-window-1000000",
    "cca/--fd-window-400",
    "cca/--fd-window-0",
    "cca/sidecar-rate-50-flag-100",
    "cca/sidecar-rates-differ",
    "cca/sidecar-broken",
    "cca/out-is-sidecar-of-a",
    "cca/out-is-a",
];

#[test]
fn crash_regressions() {
    let cases = all_cases();
    let mut tally = Tally::default();
    let mut log = Vec::new();
    for case in &cases {
        if REGRESSIONS.contains(&case.name.as_str()) {
            judge(case, &mut tally, &mut log);
        }
    }
    for case in &cases {
        let _ = std::fs::remove_dir_all(&case.dir);
    }
    assert_eq!(
        tally.cases,
        REGRESSIONS.len(),
        "a regression case was renamed"
    );
    assert_eq!(
        (tally.crashes, tally.unclear, tally.partial),
        (0, 0, 0),
        "{}",
        log.join("\n")
    );
}

#[test]
#[ignore = "runs ~280 processes; see the module docs"]
fn census() {
    let cases = all_cases();
    let mut tally = Tally::default();
    let mut log = Vec::new();
    for case in &cases {
        judge(case, &mut tally, &mut log);
        let _ = std::fs::remove_dir_all(&case.dir);
    }
    println!("binary: {}", bin().display());
    for l in &log {
        println!("  {l}");
    }
    println!(
        "cases {} | succeeded {} | clean errors {} | crashes {} | unclear messages {} | lost or partial files {}",
        tally.cases, tally.ok, tally.clean_errors, tally.crashes, tally.unclear, tally.partial
    );
    if std::env::var_os("HMS_XTASK_BIN").is_none() {
        assert_eq!(
            (tally.crashes, tally.unclear, tally.partial),
            (0, 0, 0),
            "see the log above"
        );
    }
}
