//! The main job under CI: `xtask experiment all --quick` runs the four systems end to end on
//! the simulated corpus, writes results, bundles and motion, learns (every system clearly
//! beats its untrained control), and stays within the committed CCA baseline, checked by
//! calling `hms_system::check_baseline` on its `results.json`. Then `xtask synth` turns speech
//! into head motion with the bundles it wrote, an interrupted run resumes to the same result,
//! and bad input fails clearly without touching earlier outputs.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_system::{check_baseline, Baseline, Results, System};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::{Mutex, OnceLock};

/// The tests here run one at a time: two experiments at once would oversubscribe a 2-core
/// machine and race to generate the shared simulated corpus.
static SERIAL: Mutex<()> = Mutex::new(());

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn xtask(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap()
}

fn ok(o: &Output, what: &str) -> String {
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{what} failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    stdout
}

fn base() -> &'static Path {
    static B: OnceLock<PathBuf> = OnceLock::new();
    B.get_or_init(|| {
        let b = std::env::temp_dir().join(format!("hms-experiment-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&b);
        std::fs::create_dir_all(&b).unwrap();
        b
    })
}

fn read_results(dir: &Path) -> Results {
    Results::from_json(&std::fs::read(dir.join("results.json")).unwrap()).unwrap()
}

/// The quick run of the four systems, made once.
fn quick_all() -> &'static Results {
    static R: OnceLock<Results> = OnceLock::new();
    R.get_or_init(|| {
        let out = base().join("all");
        let baseline = root().join("fixtures/experiment/cca_baseline.json");
        let o = xtask(&[
            "experiment",
            "all",
            "--quick",
            "--baseline",
            baseline.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        ok(&o, "experiment all --quick");
        read_results(&out)
    })
}

#[test]
fn quick_run_learns_and_stays_within_the_cca_baseline() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let r = quick_all();
    // Without --measure the run probes nothing: no ceiling, no FLOP-bound limit.
    assert_eq!(r.timings.sgemm_gflops, None);
    assert_eq!(r.timings.flop_limit_seconds, None);
    let baseline: Baseline = serde_json::from_slice(
        &std::fs::read(root().join("fixtures/experiment/cca_baseline.json")).unwrap(),
    )
    .unwrap();
    let checks = check_baseline(r, &baseline).unwrap();
    assert_eq!(checks.len(), 16);
    assert_eq!(r.corpus.speakers.len(), 3);
    for s in System::ALL {
        let e = r.system(s).unwrap();
        let control = r
            .controls
            .iter()
            .find(|c| c.kind == hms_system::EntryKind::Untrained(s))
            .unwrap();
        // The quick mode learns: every net's best validation loss is clearly below its
        // starting loss, and every system clearly beats its untrained control.
        for sp in &e.speakers {
            let rep = &sp.net.as_ref().unwrap().report;
            assert!(
                rep.best_valid_loss < 0.97 * rep.initial_valid_loss,
                "{s} {}: {} vs {}",
                sp.speaker,
                rep.best_valid_loss,
                rep.initial_valid_loss
            );
        }
        assert!(
            e.mean.local_cca_post > control.mean.local_cca_post + 0.04,
            "{s}: {} vs control {}",
            e.mean.local_cca_post,
            control.mean.local_cca_post
        );
    }
    // The simulated corpus knows the speech-determined motion: its ceiling lies above every
    // system and baseline, and the report reads each score against it. Its noise-free motion
    // gives the motion metrics a second reference.
    let ceiling = r
        .ceiling
        .as_ref()
        .expect("the simulated corpus has head_speech");
    for e in r.systems.iter().chain(&r.baselines) {
        assert!(
            ceiling.mean.local_cca_post > e.mean.local_cca_post
                && ceiling.mean.global_cca_post > e.mean.global_cca_post,
            "{}: {:?} vs the ceiling's {:?}",
            e.name,
            e.mean,
            ceiling.mean
        );
        for t in e.speakers.iter().flat_map(|x| &x.test) {
            assert!(t.motion_noise_free.is_some(), "{} {}", e.name, t.recording);
        }
    }
    assert!(r
        .original
        .iter()
        .all(|o| o.noise_free.is_some() && o.captured_vs_noise_free.is_some()));
    let out = base().join("all");
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    for needle in [
        "| *ceiling (speech-determined motion)* |",
        "share of ceiling",
        "| original (noise-free) |",
        "| original (captured) |",
    ] {
        assert!(md.contains(needle), "results.md lacks {needle:?}");
    }
    for s in System::ALL {
        assert!(out
            .join("models")
            .join(s.name())
            .join("manifest.json")
            .exists());
        assert!(out
            .join("motion")
            .join(s.name())
            .join("spk1_rec4.npy")
            .exists());
        assert!(out
            .join("motion")
            .join(s.name())
            .join("spk1_rec4.bvh")
            .exists());
    }
}

#[test]
fn synth_turns_speech_into_head_motion_with_the_bundles() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    quick_all();
    let model = base().join("all/models/dnn-blstm-bn");
    let wav = root().join("fixtures/speech/arctic_a0007.wav");
    let dir = base().join("synth");
    std::fs::create_dir_all(&dir).unwrap();
    let synth = |out: &Path, extra: &[&str]| {
        let mut a = vec![
            "synth",
            "--model",
            model.to_str().unwrap(),
            "--wav",
            wav.to_str().unwrap(),
            "--speaker",
            "spk2",
            "--out",
            out.to_str().unwrap(),
        ];
        a.extend_from_slice(extra);
        xtask(&a)
    };
    // 4.0 s of 16 kHz speech: 400 frames of 10 ms.
    let csv = dir.join("m.csv");
    ok(&synth(&csv, &[]), "synth csv");
    let text = std::fs::read_to_string(&csv).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "time_s,pitch_deg,yaw_deg,roll_deg");
    assert_eq!(lines.len(), 401);
    assert!(lines[2].starts_with("0.010000,"));
    let npy = dir.join("m.npy");
    ok(
        &synth(&npy, &["--scale", "2", "--smooth", "0"]),
        "synth npy",
    );
    let (t, meta) = hms_track::Track::read_npy(&npy).unwrap();
    assert_eq!((t.n_frames(), t.n_dims(), t.rate()), (400, 3, 100.0));
    assert_eq!(meta.extra["system"], "dnn-blstm-bn");
    let bvh = dir.join("m.bvh");
    ok(&synth(&bvh, &["--rate", "25"]), "synth bvh");
    let b = hms_mocap::read_bvh(&bvh).unwrap();
    assert_eq!(b.motion.nrows(), 100);
    assert!((b.frame_time - 0.04).abs() < 1e-12);
    // Bad input: a clear error, non-zero exit, and the earlier output left intact.
    let before = std::fs::read(&csv).unwrap();
    let fail = |o: Output, needle: &str| {
        let e = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(!o.status.success() && e.contains(needle), "{needle}: {e}");
    };
    fail(
        xtask(&[
            "synth",
            "--model",
            model.to_str().unwrap(),
            "--wav",
            wav.to_str().unwrap(),
            "--speaker",
            "nobody",
            "--out",
            csv.to_str().unwrap(),
        ]),
        "spk1, spk2, spk3",
    );
    fail(synth(&dir.join("m.mp4"), &[]), "use .csv, .npy or .bvh");
    fail(
        synth(&csv, &["--blstm-halo-seconds=-1"]),
        "blstm_halo_seconds = -1: must be a finite number within 0..=3600 s",
    );
    fail(
        synth(&csv, &["--blstm-halo-seconds", "NaN"]),
        "'--blstm-halo-seconds <BLSTM_HALO_SECONDS>': blstm_halo_seconds = NaN",
    );
    fail(
        synth(&dir.join("no/such/folder/m.csv"), &[]),
        "does not exist",
    );
    assert_eq!(std::fs::read(&csv).unwrap(), before);
    let other = base().join("other-version");
    let _ = std::fs::remove_dir_all(&other);
    std::fs::create_dir_all(&other).unwrap();
    for e in std::fs::read_dir(&model).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, other.join(p.file_name().unwrap())).unwrap();
    }
    let m = other.join("manifest.json");
    let text = std::fs::read_to_string(&m)
        .unwrap()
        .replacen("\"version\": 1", "\"version\": 9", 1);
    std::fs::write(&m, text).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args([
            "synth",
            "--model",
            other.to_str().unwrap(),
            "--wav",
            wav.to_str().unwrap(),
        ])
        .args(["--speaker", "spk1", "--out", csv.to_str().unwrap()])
        .output()
        .unwrap();
    fail(o, "version 9");
    assert_eq!(std::fs::read(&csv).unwrap(), before);
}

/// Starts `args`, kills the run as soon as `stored` steps are in `steps` (the network after
/// them has just begun training), and waits for it to end.
fn kill_after_steps(args: &[&str], steps: &Path, stored: usize) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    loop {
        let n = std::fs::read_dir(steps)
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .filter(|e| e.file_name().to_string_lossy().ends_with(".step"))
                    .count()
            })
            .unwrap_or(0);
        if n >= stored || child.try_wait().unwrap().is_some() {
            break;
        }
        assert!(t0.elapsed().as_secs() < 600, "{stored} steps never stored");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let _ = child.kill();
    let _ = child.wait();
}

/// The trained model files of `system` in an output folder, by name (the manifest, which
/// records where and when it was written, left out).
fn model_files(out: &Path, system: &str) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(out.join("models").join(system))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().is_some_and(|n| n != "manifest.json"))
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    files.sort();
    files
}

/// Resume is exact wherever the run is cut: killed after the inversion model, after the
/// bottleneck net and after the first speaker net (each time while the next network
/// trains), the resumed run's scores and model files equal the uninterrupted `all` run's bit
/// for bit. The `all` run computed its speech features afresh on a fresh clone while the
/// resumed runs read them from the feature cache; on a fresh Zen 4 clone that once moved the
/// resumed run's local CCA after post-processing by 1.1e-6 (0.3448724394613045 against
/// 0.3448735200386322), because a computed track was column-major and a cached one
/// row-major (hms-track now keeps every track row-major).
#[test]
fn an_interrupted_run_resumes_to_the_same_result() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let all = quick_all();
    let a = all.system(System::DnnBn).unwrap();
    let expected_models = model_files(&base().join("all"), "dnn-bn");
    let same = |x: &hms_system::ScoreSummary, y: &hms_system::ScoreSummary| {
        assert_eq!(x, y, "scores differ from the uninterrupted run");
    };
    let dnn_bn_into = |out: &Path| -> Vec<String> {
        [
            "experiment",
            "dnn-bn",
            "--quick",
            "--no-comparisons",
            "--out",
        ]
        .iter()
        .map(|a| a.to_string())
        .chain([out.to_str().unwrap().to_string()])
        .collect()
    };
    for (stored, reused) in [(1, "inversion"), (2, "bottleneck"), (3, "dnn-bn/spk1")] {
        let out = base().join(format!("resume-{stored}"));
        let args = dnn_bn_into(&out);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        kill_after_steps(&args, &out.join("steps"), stored);
        // Rerun: the stored steps are reused, the result equals the uninterrupted run's.
        let o = xtask(&args);
        let stdout = ok(&o, "resumed experiment");
        let r = read_results(&out);
        assert!(
            r.environment
                .get("reused_steps")
                .is_some_and(|s| s.contains(reused)),
            "cut after {stored} steps: {:?}\n{stdout}",
            r.environment
        );
        same(&r.system(System::DnnBn).unwrap().mean, &a.mean);
        assert!(
            model_files(&out, "dnn-bn") == expected_models,
            "cut after {stored} steps: the model files differ from the uninterrupted run's"
        );
    }
    // A third run reuses every step.
    let out = base().join("resume-1");
    let args = dnn_bn_into(&out);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let o = xtask(&args);
    ok(&o, "third run");
    let r3 = read_results(&out);
    assert!(r3.environment["reused_steps"].contains("dnn-bn/spk3"));
    same(&r3.system(System::DnnBn).unwrap().mean, &a.mean);
    // A single-system run takes the nets an `all` run stored: `dnn` does not read the
    // bottleneck, so its nets do not depend on it.
    let single = base().join("single-dnn");
    let steps = base().join("all/steps");
    let o = xtask(&[
        "experiment",
        "dnn",
        "--quick",
        "--no-comparisons",
        "--steps",
        steps.to_str().unwrap(),
        "--out",
        single.to_str().unwrap(),
    ]);
    ok(&o, "dnn from the all run's steps");
    let rs = read_results(&single);
    assert!(
        rs.environment["reused_steps"].contains("dnn/spk3"),
        "{:?}",
        rs.environment
    );
    same(
        &rs.system(System::Dnn).unwrap().mean,
        &all.system(System::Dnn).unwrap().mean,
    );
}

#[test]
fn a_baseline_of_other_settings_fails_before_training_and_a_high_one_after() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let r = quick_all();
    let dir = base().join("guard");
    std::fs::create_dir_all(&dir).unwrap();
    let mut b: Baseline = serde_json::from_slice(
        &std::fs::read(root().join("fixtures/experiment/cca_baseline.json")).unwrap(),
    )
    .unwrap();
    b.config.set_seed(7);
    let p = dir.join("seed7.json");
    std::fs::write(&p, serde_json::to_vec(&b).unwrap()).unwrap();
    let t0 = std::time::Instant::now();
    let o = xtask(&[
        "experiment",
        "dnn",
        "--quick",
        "--baseline",
        p.to_str().unwrap(),
        "--out",
        dir.join("x").to_str().unwrap(),
    ]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("seed: baseline 7, this run 2016"),
        "{e}"
    );
    assert!(t0.elapsed().as_secs() < 30, "checked before training");
    assert!(!dir.join("x/results.json").exists());
    // Scores above this run's: the guard fails after writing the results.
    b.config = r.config.clone();
    for v in b.systems.values_mut() {
        v.local_cca_post = 0.99;
    }
    let p = dir.join("high.json");
    std::fs::write(&p, serde_json::to_vec(&b).unwrap()).unwrap();
    let o = xtask(&[
        "experiment",
        "dnn",
        "--quick",
        "--baseline",
        p.to_str().unwrap(),
        "--out",
        dir.join("y").to_str().unwrap(),
    ]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("CCA regression") && e.contains("high.json"),
        "{e}"
    );
    assert!(dir.join("y/results.json").exists());
}

#[test]
fn synth_killed_at_random_points_leaves_the_old_or_the_new_output() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    quick_all();
    let model = base().join("all/models/dnn-bn");
    let wav = root().join("fixtures/speech/arctic_a0007.wav");
    let dir = base().join("kill");
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("m.npy");
    let run = |scale: &str| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_xtask"));
        c.args([
            "synth",
            "--quiet",
            "--speaker",
            "spk1",
            "--scale",
            scale,
            "--model",
        ])
        .arg(&model)
        .arg("--wav")
        .arg(&wav)
        .arg("--out")
        .arg(&out);
        c
    };
    assert!(run("1").status().unwrap().success());
    let (old, _) = hms_track::Track::read_npy(&out).unwrap();
    let mut rng_state = 7u64;
    for k in 0..12 {
        let mut child = run("2")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        rng_state = rng_state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let ms = 5 + (rng_state >> 33) % 150;
        std::thread::sleep(std::time::Duration::from_millis(ms));
        let _ = child.kill();
        let _ = child.wait();
        // The pair is whole: the old result or the new one (twice the amplitude).
        let (t, _) = hms_track::Track::read_npy(&out)
            .unwrap_or_else(|e| panic!("kill {k} after {ms} ms: {e}"));
        let same = t.data() == old.data();
        let spread = |x: &ndarray::Array2<f64>| x.std_axis(ndarray::Axis(0), 0.0).sum();
        let doubled = (spread(t.data()) / spread(old.data()) - 2.0).abs() < 1e-6;
        assert!(same || doubled, "kill {k} after {ms} ms: a mixed result");
    }
    // A successful run leaves no temporaries behind.
    assert!(run("1").status().unwrap().success());
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        names.iter().all(|n| n == "m.npy" || n == "m.json"),
        "{names:?}"
    );
}
