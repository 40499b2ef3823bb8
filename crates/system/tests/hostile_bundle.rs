//! Hostile system bundles: mutated manifests (truncations, bit flips, fields replaced by
//! extreme values) and mutated model files (re-hashed in the manifest, so the model readers
//! themselves are exercised) never panic, load or fail with a message naming the file, and
//! stay in bounded memory.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)]

use hms_blas as _;
use hms_sim::SimConfig;
use hms_system::experiment::{run_experiment, ExperimentInput, NoHooks};
use hms_system::{EmaInput, System, SystemBundle, SystemConfig};
use rand::{rngs::StdRng, Rng, SeedableRng};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// Single allocations above 256 MiB are refused (the test binary then aborts).
#[global_allocator]
static ALLOC: hms_testkit::CappedAllocator = hms_testkit::CappedAllocator::new(256 << 20);

mod common;

fn tmp(name: &str) -> PathBuf {
    common::tmp("hms-hostile-bundle", name)
}

/// A small trained dnn-blstm-bn bundle with an inversion model, saved under `dir/good`.
fn good_bundle(dir: &Path) -> PathBuf {
    let (m, corpus) = common::simulated(
        &dir.join("corpus"),
        &SimConfig {
            seed: 5,
            speakers: 1,
            recordings: 3,
            minutes: 0.1,
        },
    );
    let mut cfg = SystemConfig::quick();
    cfg.hidden = 12;
    cfg.cells = 4;
    cfg.train.schedule.max_epochs = 1;
    cfg.ema = EmaInput::Inversion;
    cfg.inversion = hms_articulatory::InversionConfig::tiny();
    let exp = run_experiment(
        &ExperimentInput {
            corpus: &corpus,
            corpus_name: &m.name,
            manifest_sha256: None,
            systems: &[System::DnnBlstmBn],
            config: &cfg,
            comparisons: false,
            diagnose: false,
            jobs_at_once: 1,
        },
        &mut NoHooks,
    )
    .unwrap();
    let p = dir.join("good");
    exp.bundles[0].save(&p).unwrap();
    p
}

fn copy_dir(from: &Path, to: &Path) {
    let _ = std::fs::remove_dir_all(to);
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, to.join(p.file_name().unwrap())).unwrap();
    }
}

/// Loads `dir`; returns whether it loaded, checking that a failure names a file of it and
/// that no call panics or uses more than 64 MiB at its peak.
fn probe(dir: &Path, label: &str, tally: &mut (usize, usize, Vec<String>)) {
    let (outcome, peak) =
        hms_testkit::peak_during(|| std::panic::catch_unwind(|| SystemBundle::load(dir)));
    tally.0 += 1;
    match outcome {
        Err(_) => tally.2.push(format!("{label}: panic")),
        Ok(Ok(_)) => tally.1 += 1,
        Ok(Err(e)) => {
            let msg = e.to_string();
            if !msg.contains(&dir.display().to_string()) {
                tally
                    .2
                    .push(format!("{label}: message names no file: {msg}"));
            }
        }
    }
    if peak > 64 << 20 {
        tally.2.push(format!("{label}: {peak} bytes at peak"));
    }
}

#[test]
fn mutated_bundles_fail_cleanly_in_bounded_memory() {
    let dir = tmp("mut");
    let good = good_bundle(&dir);
    let manifest = std::fs::read(good.join("manifest.json")).unwrap();
    let text = String::from_utf8(manifest.clone()).unwrap();
    let mut rng = StdRng::seed_from_u64(2016);
    let mut tally = (0, 0, Vec::new());
    let case = dir.join("case");
    // Manifest truncations and bit flips.
    for k in 0..60 {
        copy_dir(&good, &case);
        let mut m = manifest.clone();
        if k % 2 == 0 {
            m.truncate(rng.gen_range(0..manifest.len()));
        } else {
            for _ in 0..rng.gen_range(1..4) {
                let i = rng.gen_range(0..m.len());
                m[i] ^= 1 << rng.gen_range(0..8);
            }
        }
        std::fs::write(case.join("manifest.json"), &m).unwrap();
        probe(&case, &format!("manifest mutation {k}"), &mut tally);
    }
    // Every number of the manifest replaced by extreme values, one at a time.
    let numbers: Vec<(usize, usize)> = {
        let b = text.as_bytes();
        let mut v = Vec::new();
        let mut i = 0;
        while i < b.len() {
            if b[i].is_ascii_digit() && i > 0 && (b[i - 1] == b' ' || b[i - 1] == b'[') {
                let j = (i..b.len())
                    .find(|&j| {
                        !(b[j].is_ascii_digit() || b[j] == b'.' || b[j] == b'e' || b[j] == b'-')
                    })
                    .unwrap_or(b.len());
                v.push((i, j));
                i = j;
            } else {
                i += 1;
            }
        }
        v
    };
    for (n, &(a, b)) in numbers
        .iter()
        .enumerate()
        .step_by(numbers.len().div_ceil(80).max(1))
    {
        for v in [
            "0",
            "-1",
            "1e308",
            "18446744073709551615",
            "4294967297",
            "0.5",
        ] {
            copy_dir(&good, &case);
            let m = format!("{}{v}{}", &text[..a], &text[b..]);
            std::fs::write(case.join("manifest.json"), m).unwrap();
            probe(&case, &format!("number {n} = {v}"), &mut tally);
        }
    }
    // Model files truncated or flipped, re-hashed in the manifest so the readers see them.
    for k in 0..60 {
        copy_dir(&good, &case);
        let files: Vec<PathBuf> = std::fs::read_dir(&case)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e != "json"))
            .collect();
        let f = &files[k % files.len()];
        let mut bytes = std::fs::read(f).unwrap();
        let old_len = bytes.len();
        let old_sha: String = Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        if k % 3 == 0 {
            bytes.truncate(rng.gen_range(0..bytes.len()));
        } else {
            for _ in 0..rng.gen_range(1..8) {
                let i = rng.gen_range(0..bytes.len());
                bytes[i] = if k % 3 == 1 {
                    bytes[i] ^ (1 << rng.gen_range(0..8))
                } else {
                    0xFF
                };
            }
        }
        std::fs::write(f, &bytes).unwrap();
        let new_sha: String = Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        let m = text.replace(&old_sha, &new_sha).replace(
            &format!("\"bytes\": {old_len},"),
            &format!("\"bytes\": {},", bytes.len()),
        );
        std::fs::write(case.join("manifest.json"), m).unwrap();
        probe(
            &case,
            &format!("model file {} mutation {k}", f.display()),
            &mut tally,
        );
    }
    eprintln!(
        "bundles: {} cases, {} loaded, {} problems; largest allocation {} bytes",
        tally.0,
        tally.1,
        tally.2.len(),
        hms_testkit::largest()
    );
    assert!(tally.2.is_empty(), "{:#?}", tally.2);
    assert_eq!(hms_testkit::refused(), 0);
    // The unmutated bundle still loads.
    assert!(SystemBundle::load(&good).is_ok());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Writes `v` as the manifest of a copy of `good` at `case`.
fn with_manifest(good: &Path, case: &Path, v: &serde_json::Value) {
    copy_dir(good, case);
    std::fs::write(
        case.join("manifest.json"),
        serde_json::to_vec_pretty(v).unwrap(),
    )
    .unwrap();
}

fn load_err(case: &Path) -> String {
    SystemBundle::load(case).unwrap_err().to_string()
}

#[test]
fn the_probes_bundles_are_refused_before_they_allocate_or_block() {
    let dir = tmp("probe");
    let good = good_bundle(&dir);
    let case = dir.join("case");
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(good.join("manifest.json")).unwrap()).unwrap();
    // fft_len 2^30 aborted on a 4 GiB allocation while the manifest was read; this binary's
    // allocator refuses anything above 256 MiB, so reaching it would abort the test.
    for (field, value) in [
        ("/config/frontend/mcep/fft_len", 1u64 << 30),
        ("/config/inversion/frontend/mcep/fft_len", 1u64 << 30),
        ("/config/frontend/mcep/order", 1u64 << 20),
        ("/config/hidden", 1u64 << 40),
        ("/config/cells", 1u64 << 40),
        ("/config/context", 1u64 << 40),
    ] {
        let mut m = v.clone();
        *m.pointer_mut(field).unwrap() = value.into();
        with_manifest(&good, &case, &m);
        let e = load_err(&case);
        let dotted = field.trim_start_matches('/').replace('/', ".");
        assert!(
            e.contains("manifest.json") && e.contains(&dotted) && e.contains("at most"),
            "{field}: {e}"
        );
    }
    // Speaker ids name files: a hostile one is refused.
    let mut m = v.clone();
    let speakers = m["speakers"].as_object_mut().unwrap();
    let (id, entry) = speakers
        .iter()
        .next()
        .map(|(k, e)| (k.clone(), e.clone()))
        .unwrap();
    speakers.remove(&id);
    speakers.insert("../../x".into(), entry);
    with_manifest(&good, &case, &m);
    assert!(load_err(&case).contains("speaker id \"../../x\" contains '/'"));
    // A model file longer than its declared size is refused without being read whole.
    copy_dir(&good, &case);
    let model = case.join(v["speakers"][&id]["model"]["file"].as_str().unwrap());
    let mut bytes = std::fs::read(&model).unwrap();
    bytes.extend_from_slice(&[0; 100]);
    std::fs::write(&model, &bytes).unwrap();
    let e = load_err(&case);
    assert!(
        e.contains("more than the") && e.contains("the manifest says"),
        "{e}"
    );
    #[cfg(unix)]
    {
        // A model file that is a symlink to /dev/zero read gigabytes; a FIFO as the
        // manifest or as a model file hung forever.
        copy_dir(&good, &case);
        std::fs::remove_file(&model).unwrap();
        std::os::unix::fs::symlink("/dev/zero", &model).unwrap();
        let e = load_err(&case);
        assert!(e.contains("not a regular file (a character device)"), "{e}");
        std::fs::remove_file(&model).unwrap();
        let made = std::process::Command::new("mkfifo").arg(&model).status();
        if made.is_ok_and(|s| s.success()) {
            let e = load_err(&case);
            assert!(e.contains("not a regular file (a FIFO or pipe)"), "{e}");
            copy_dir(&good, &case);
            let manifest = case.join("manifest.json");
            std::fs::remove_file(&manifest).unwrap();
            std::process::Command::new("mkfifo")
                .arg(&manifest)
                .status()
                .unwrap();
            let e = load_err(&case);
            assert!(e.contains("not a regular file (a FIFO or pipe)"), "{e}");
        }
    }
    assert_eq!(hms_testkit::refused(), 0);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The files of a bundle folder, as a program without a file system holds them.
fn files_of(dir: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(&p).unwrap())
        })
        .collect()
}

#[test]
fn bundles_in_memory_load_as_folders_do_and_refuse_the_same_damage() {
    let dir = tmp("mem");
    let good = good_bundle(&dir);
    let files = files_of(&good);
    let label = Path::new("dropped.zip");
    let mem = SystemBundle::from_files(label, &files, None).unwrap();
    let disk = SystemBundle::load_default(&good).unwrap();
    let speaker = disk.default_speaker().unwrap().to_string();
    let samples: Vec<f64> = (0..32_000)
        .map(|k| (k as f64 * 0.031).sin() * (k as f64 * 0.0007).cos() * 0.3)
        .collect();
    let a = mem.synthesise(&samples, 16_000, &speaker).unwrap();
    let b = disk.synthesise(&samples, 16_000, &speaker).unwrap();
    assert_eq!(a.data(), b.data());
    let one = SystemBundle::from_files(label, &files, Some(&speaker)).unwrap();
    assert_eq!(one.speakers(), [speaker.as_str()]);
    let e = SystemBundle::from_files(label, &files, Some("nobody")).unwrap_err();
    assert!(e.to_string().contains("nobody"), "{e}");
    // A missing model file, and one with a byte changed, are named.
    let model = files
        .keys()
        .find(|k| k.starts_with("speaker-"))
        .unwrap()
        .clone();
    let mut missing = files.clone();
    missing.remove(&model);
    let e = SystemBundle::from_files(label, &missing, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(&format!("dropped.zip/{model}")) && e.contains("no file named"),
        "{e}"
    );
    let mut flipped = files.clone();
    flipped.get_mut(&model).unwrap()[100] ^= 1;
    let e = SystemBundle::from_files(label, &flipped, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains(&model) && e.contains("SHA-256"), "{e}");
    let mut no_manifest = files;
    no_manifest.remove("manifest.json");
    let e = SystemBundle::from_files(label, &no_manifest, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("dropped.zip/manifest.json"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
