//! The simulated corpus, manifest validation, aligned loading and the feature cache.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stderr)]

use hms_blas as _;
use hms_corpus::{load_corpus, CorpusError, LoadConfig, Manifest, Source, Split};
use hms_sim::{simulate, SimConfig};
use hms_track::Track;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hms-corpus-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const SMALL: SimConfig = SimConfig {
    seed: 7,
    speakers: 2,
    recordings: 3,
    minutes: 0.5,
};

/// One small corpus shared by the tests (generation is deterministic).
fn corpus() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = tmp("shared");
        simulate(&d, &SMALL).unwrap();
        d
    })
}

#[test]
fn simulated_corpus_reads_back_and_is_deterministic() {
    let dir = corpus();
    let m = Manifest::load(&dir.join("manifest.toml")).unwrap();
    assert_eq!(m.recordings.len(), 6);
    assert_eq!(m.speakers(), ["spk1", "spk2"]);
    let splits: Vec<Split> = m
        .recordings
        .iter()
        .filter(|r| r.speaker == "spk1")
        .map(|r| r.split)
        .collect();
    assert_eq!(splits, [Split::Train, Split::Valid, Split::Test]);
    // Audio: 3 channels at 44.1 kHz; EMA: 12 columns at 100 Hz.
    let a = hms_speech::read_wav(&m.recordings[0].audio, 0).unwrap();
    assert_eq!((a.rate, a.channels), (44_100, 3));
    assert_eq!(a.samples.len(), 30 * 44_100);
    let (ema, _) = Track::read_npy(m.recordings[0].ema.as_ref().unwrap()).unwrap();
    assert_eq!((ema.n_frames(), ema.n_dims()), (3000, 12));
    // Same seed, same bytes; another seed, other bytes.
    let again = tmp("again");
    simulate(&again, &SMALL).unwrap();
    for f in [
        "audio/spk1_rec1.wav",
        "mocap/spk2_rec3.c3d",
        "ema/spk1_rec2.npy",
        "truth/spk2_rec1_head.npy",
        "manifest.toml",
    ] {
        assert_eq!(
            std::fs::read(dir.join(f)).unwrap(),
            std::fs::read(again.join(f)).unwrap(),
            "{f}"
        );
    }
    let other = tmp("other");
    simulate(&other, &SimConfig { seed: 8, ..SMALL }).unwrap();
    assert_ne!(
        std::fs::read(dir.join("mocap/spk1_rec1.c3d")).unwrap(),
        std::fs::read(other.join("mocap/spk1_rec1.c3d")).unwrap()
    );
    std::fs::remove_dir_all(&again).unwrap();
    std::fs::remove_dir_all(&other).unwrap();
}

#[test]
fn head_track_from_markers_matches_ground_truth() {
    let dir = corpus();
    let m = Manifest::load(&dir.join("manifest.toml")).unwrap();
    let corpus = load_corpus(&m, &LoadConfig::default()).unwrap();
    for rec in &corpus {
        let (truth, _) = Track::read_npy(&dir.join(format!("truth/{}_head.npy", rec.id))).unwrap();
        let off = ((rec.head.start() - truth.start()) * 100.0).round() as usize;
        let mut sq = 0.0;
        let mut worst = 0.0_f64;
        let mut n = 0;
        for t in 0..rec.head.n_frames() {
            for k in 0..3 {
                let e = rec.head.data()[[t, k]] - truth.data()[[t + off, k]];
                sq += e * e;
                worst = worst.max(e.abs());
                n += 1;
            }
        }
        let rms = (sq / n as f64).sqrt();
        eprintln!(
            "{}: head angles vs truth: rms {rms:.3} deg, max {worst:.3} deg",
            rec.id
        );
        // 0.05 mm marker noise on a ~170 mm marker base is about 0.02 deg per frame. The
        // rest is the gap filling: marker pairs lost for up to 0.2 s are SLERP-filled, and
        // the calibrated talkers turn fast enough for the chord to miss by up to ~2 deg.
        assert!(
            rms < 0.3 && worst < 3.0,
            "{}: rms {rms}, max {worst}",
            rec.id
        );
        // The loader's noise-free and speech-determined tracks are the truth files on the
        // head track's frames.
        let loaded = rec.head_truth.as_ref().expect("head_truth in the manifest");
        assert_eq!(loaded.start(), rec.head.start());
        assert_eq!(loaded.n_frames(), rec.head.n_frames());
        for t in [0, rec.head.n_frames() / 2, rec.head.n_frames() - 1] {
            for k in 0..3 {
                assert_eq!(loaded.data()[[t, k]], truth.data()[[t + off, k]]);
            }
        }
        let (speech, _) =
            Track::read_npy(&dir.join(format!("truth/{}_head_speech.npy", rec.id))).unwrap();
        let loaded = rec
            .head_speech
            .as_ref()
            .expect("head_speech in the manifest");
        assert_eq!(loaded.n_frames(), rec.head.n_frames());
        let last = rec.head.n_frames() - 1;
        assert_eq!(loaded.data()[[last, 0]], speech.data()[[last + off, 0]]);
        assert_eq!(rec.speech.n_dims(), 28, "acoustic columns");
        let ema = rec.ema.as_ref().expect("EMA loaded");
        assert_eq!((ema.n_dims(), ema.n_frames()), (12, rec.head.n_frames()));
        // What reading it did travels with it: the simulated EMA is gap-free at 100 Hz.
        let rep = rec.ema_report.as_ref().expect("EMA report");
        assert_eq!((rep.channels.len(), rep.filled_samples()), (12, 0));
        assert_eq!(rep.source_rate, 100.0);
        assert_eq!(rec.speech.n_frames(), rec.head.n_frames());
    }
}

#[test]
fn cache_hits_misses_and_rebuilds() {
    let dir = corpus();
    let m = Manifest::load(&dir.join("manifest.toml")).unwrap();
    let cache = tmp("cache");
    let cfg = LoadConfig {
        cache_dir: Some(cache.clone()),
        ..LoadConfig::default()
    };
    let first = load_corpus(&m, &cfg).unwrap();
    assert!(first
        .iter()
        .all(|r| r.speech_source == Source::Computed && r.head_source == Source::Computed));
    let second = load_corpus(&m, &cfg).unwrap();
    assert!(second
        .iter()
        .all(|r| r.speech_source == Source::Cached && r.head_source == Source::Cached));
    // Computed and cached tracks are the same values in the same (row-major) layout, so
    // that a fresh run and a run from the cache compute the same bits downstream.
    for (a, b) in first.iter().zip(&second) {
        assert_eq!(a.speech, b.speech);
        assert_eq!(a.head, b.head);
        for (x, y) in [(&a.speech, &b.speech), (&a.head, &b.head)] {
            assert!(
                x.data().is_standard_layout(),
                "{}: {:?}",
                a.id,
                x.data().strides()
            );
            assert_eq!(x.data().strides(), y.data().strides(), "{}", a.id);
        }
    }
    // A changed setting misses the speech entries only.
    let mut other = cfg.clone();
    other.frontend.smooth_window = 4;
    let third = load_corpus(&m, &other).unwrap();
    assert!(third
        .iter()
        .all(|r| r.speech_source == Source::Computed && r.head_source == Source::Cached));
    // A corrupt entry is rebuilt, not trusted.
    let victim = std::fs::read_dir(&cache)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            p.extension().is_some_and(|e| e == "npy")
                && p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with("head-"))
        })
        .unwrap();
    let bytes = std::fs::read(&victim).unwrap();
    std::fs::write(&victim, &bytes[..bytes.len() / 3]).unwrap();
    let fourth = load_corpus(&m, &cfg).unwrap();
    let rebuilt = fourth
        .iter()
        .filter(|r| r.speech_source == Source::Rebuilt || r.head_source == Source::Rebuilt)
        .count();
    assert_eq!(rebuilt, 1);
    // A changed input file misses.
    let copy = tmp("changed");
    for d in ["audio", "mocap", "ema"] {
        std::fs::create_dir_all(copy.join(d)).unwrap();
    }
    let r0 = &m.recordings[0];
    let mut wav = std::fs::read(&r0.audio).unwrap();
    let last = wav.len() - 2;
    wav[last] ^= 0x10;
    std::fs::write(copy.join("audio/x.wav"), &wav).unwrap();
    std::fs::copy(&r0.mocap, copy.join("mocap/x.c3d")).unwrap();
    // The test recording has its own files: two recordings reading the same data is an error.
    let r1 = &m.recordings[1];
    std::fs::copy(&r1.audio, copy.join("audio/y.wav")).unwrap();
    std::fs::copy(&r1.mocap, copy.join("mocap/y.c3d")).unwrap();
    std::fs::write(
        copy.join("manifest.toml"),
        "name = \"c\"\n[[recording]]\nid = \"x\"\nspeaker = \"s\"\nsplit = \"train\"\naudio = \"audio/x.wav\"\nmocap = \"mocap/x.c3d\"\nmarkers = [\"LFHD\", \"RFHD\", \"LBHD\", \"RBHD\"]\nfront = [\"LFHD\", \"RFHD\"]\nback = [\"LBHD\", \"RBHD\"]\noffset = 0.05\n\n[[recording]]\nid = \"y\"\nspeaker = \"s\"\nsplit = \"test\"\naudio = \"audio/y.wav\"\nmocap = \"mocap/y.c3d\"\nmarkers = [\"LFHD\", \"RFHD\", \"LBHD\", \"RBHD\"]\nfront = [\"LFHD\", \"RFHD\"]\nback = [\"LBHD\", \"RBHD\"]\n",
    )
    .unwrap();
    let mc = Manifest::load(&copy.join("manifest.toml")).unwrap();
    let loaded = load_corpus(&mc, &cfg).unwrap();
    assert_eq!(
        loaded[0].speech_source,
        Source::Computed,
        "changed audio misses"
    );
    assert_eq!(loaded[0].head_source, Source::Cached, "same mocap hits");
    // The 50 ms offset: the head track starts 5 frames into the audio, so 5 speech frames
    // are trimmed at the start; the ends are cut to the common length.
    assert_eq!(loaded[0].trimmed_speech.0, 5);
    assert_eq!(loaded[0].trimmed_head.0, 0);
    assert_eq!(loaded[1].trimmed_speech.0, 0);
    assert!((loaded[0].head.start() - 0.05).abs() < 1e-9);
    std::fs::remove_dir_all(&copy).unwrap();
    std::fs::remove_dir_all(&cache).unwrap();
}

#[test]
fn manifest_problems_are_all_reported_with_lines() {
    let dir = corpus();
    let bad = tmp("badmanifest");
    let a = dir.join("audio/spk1_rec1.wav");
    let c = dir.join("mocap/spk1_rec1.c3d");
    let text = format!(
        "name = \"bad\"\n\
         [[recording]]\nid = \"a\"\nspeaker = \"s1\"\nsplit = \"train\"\naudio = \"{a}\"\nchannel = 5\nmocap = \"{c}\"\nmarkers = [\"LFHD\", \"RFHD\", \"NOSE\"]\nfront = [\"LFHD\"]\nback = [\"RFHD\"]\n\n\
         [[recording]]\nid = \"a\"\nspeaker = \"s1\"\nsplit = \"dev\"\naudio = \"missing.wav\"\nmocap = \"missing.c3d\"\nmarkers = [\"LFHD\", \"RFHD\", \"LBHD\"]\nfront = [\"LFHD\"]\nback = [\"LBHD\"]\noffset = 0.013\n",
        a = a.display(),
        c = c.display()
    );
    std::fs::write(bad.join("m.toml"), text).unwrap();
    let e = Manifest::load(&bad.join("m.toml")).unwrap_err();
    let CorpusError::Invalid { problems, .. } = &e else {
        panic!("{e}")
    };
    let msg = e.to_string();
    eprintln!("{msg}");
    for needle in [
        "channel 5",
        "NOSE",
        "duplicate id",
        "\"dev\"",
        "missing.wav",
        "missing.c3d",
        "0.013",
        "no test recording",
    ] {
        assert!(msg.contains(needle), "missing {needle:?} in:\n{msg}");
    }
    assert!(problems.iter().any(|p| p.line == 2 || p.line == 3));
    assert!(problems.iter().any(|p| p.line >= 13));
    std::fs::write(bad.join("syntax.toml"), "name = \n").unwrap();
    assert!(matches!(
        Manifest::load(&bad.join("syntax.toml")),
        Err(CorpusError::Parse { .. })
    ));
    std::fs::remove_dir_all(&bad).unwrap();
}

/// The simulated corpus's manifest with absolute paths, rewritten by `edit`, loaded from a
/// folder of its own.
fn edited_manifest(name: &str, edit: impl Fn(String) -> String) -> hms_corpus::Result<Manifest> {
    let dir = corpus();
    let text = std::fs::read_to_string(dir.join("manifest.toml")).unwrap();
    let mut abs = text.clone();
    for sub in ["audio/", "mocap/", "ema/", "truth/"] {
        abs = abs.replace(&format!("\"{sub}"), &format!("\"{}/{sub}", dir.display()));
    }
    let out = tmp(name);
    std::fs::write(out.join("m.toml"), edit(abs)).unwrap();
    Manifest::load(&out.join("m.toml"))
}

#[test]
fn noise_free_and_speech_tracks_are_checked_by_name() {
    let dir = corpus();
    // A missing file: the field's file and line.
    let e = edited_manifest("truth-missing", |t| {
        t.replacen("truth/spk1_rec1_head.npy", "truth/nowhere.npy", 1)
    })
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("noise-free head file") && e.contains("nowhere.npy"),
        "{e}"
    );
    // Not a string.
    let e = edited_manifest("speech-type", |t| {
        let at = t.find("head_speech = ").unwrap();
        let end = at + t[at..].find('\n').unwrap();
        format!("{}head_speech = 3{}", &t[..at], &t[end..])
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("\"head_speech\" must be a string"), "{e}");
    // Two columns, or too short to cover the head track: the key, the file and the value.
    let bad = tmp("speech-tracks");
    let two = Track::new(ndarray::Array2::zeros((3000, 2)), 100.0, vec!["a", "b"]).unwrap();
    two.write_npy(&bad.join("two.npy"), serde_json::Map::new())
        .unwrap();
    let short = Track::new(
        ndarray::Array2::zeros((50, 3)),
        100.0,
        vec!["pitch", "yaw", "roll"],
    )
    .unwrap();
    short
        .write_npy(&bad.join("short.npy"), serde_json::Map::new())
        .unwrap();
    for (file, needle) in [("two.npy", "2 columns"), ("short.npy", "do not cover")] {
        let m = edited_manifest(&format!("speech-{file}"), |t| {
            t.replacen(
                &format!("{}/truth/spk1_rec1_head_speech.npy", dir.display()),
                &bad.join(file).display().to_string(),
                1,
            )
        })
        .unwrap();
        let r = m.recordings.iter().find(|r| r.id == "spk1_rec1").unwrap();
        let e = hms_corpus::load_recording(r, &LoadConfig::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("spk1_rec1")
                && e.contains("head_speech")
                && e.contains(file)
                && e.contains(needle),
            "{e}"
        );
    }
}
