//! The simulator on its own: a seed gives the same bytes, every file the manifest names is
//! written (EMA with the 12 named columns, the generator's head angles), the output folder is
//! refused when it holds something, replaced with `force`, and sizes are bounded.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;
use hms_sim::{simulate, simulate_with, SimConfig, SimError, SimMocap, SimOptions, SimTalkers};
use hms_track::Track;
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hms-sim-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

const SMALL: SimConfig = SimConfig {
    seed: 11,
    speakers: 1,
    recordings: 3,
    minutes: 0.3,
};

/// Every file under `dir` (relative path, bytes), sorted.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn a_seed_gives_the_same_bytes_and_every_named_file() {
    let tiny = SimConfig {
        minutes: 0.1,
        ..SMALL
    };
    let (a, b, c) = (tmp("seed-a"), tmp("seed-b"), tmp("seed-c"));
    let rep = simulate(&a, &tiny).unwrap();
    simulate(&b, &tiny).unwrap();
    simulate(&c, &SimConfig { seed: 12, ..tiny }).unwrap();
    assert_eq!(rep.recordings, ["spk1_rec1", "spk1_rec2", "spk1_rec3"]);
    assert_eq!(rep.manifest, a.join("manifest.toml"));
    assert!(rep.bvh_manifest.is_none());
    let (fa, fb, fc) = (files(&a), files(&b), files(&c));
    assert_eq!(fa, fb);
    let names: Vec<&str> = fa.iter().map(|(n, _)| n.as_str()).collect();
    let names_c: Vec<&str> = fc.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, names_c);
    assert_ne!(fa, fc);
    // Everything the manifest names is written.
    let manifest = std::fs::read_to_string(&rep.manifest).unwrap();
    for id in &rep.recordings {
        for f in [
            format!("audio/{id}.wav"),
            format!("mocap/{id}.c3d"),
            format!("ema/{id}.npy"),
            format!("truth/{id}_head.npy"),
            format!("truth/{id}_head_speech.npy"),
        ] {
            assert!(
                manifest.contains(&format!("\"{f}\"")),
                "{f} not in the manifest"
            );
            assert!(names.contains(&f.as_str()), "{f} not written");
        }
        let (ema, _) = Track::read_npy(&a.join(format!("ema/{id}.npy"))).unwrap();
        assert_eq!(ema.names(), hms_speech::EMA_COLUMNS);
        assert_eq!(ema.n_frames(), 600);
        let (truth, _) = Track::read_npy(&a.join(format!("truth/{id}_head.npy"))).unwrap();
        assert_eq!(truth.names(), ["pitch", "yaw", "roll"]);
        assert_eq!(truth.n_frames(), 600);
    }
    assert!(manifest.contains("split = \"test\"") && manifest.contains("split = \"valid\""));
    for d in [a, b, c] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn existing_folders_are_refused_unless_forced_and_sizes_are_bounded() {
    let dir = tmp("exists");
    std::fs::create_dir_all(&dir).unwrap();
    // An empty folder is fine.
    simulate(&dir, &SMALL).unwrap();
    let before = std::fs::read(dir.join("manifest.toml")).unwrap();
    // A non-empty one is refused and left alone.
    let other = SimConfig { seed: 12, ..SMALL };
    let e = simulate(&dir, &other).unwrap_err().to_string();
    assert!(e.contains("not empty") && e.contains("--force"), "{e}");
    assert_eq!(std::fs::read(dir.join("manifest.toml")).unwrap(), before);
    // With force it is replaced, completely (no file of the old corpus stays).
    std::fs::write(dir.join("stray.txt"), "old").unwrap();
    simulate_with(
        &dir,
        &other,
        &SimOptions {
            mocap: SimMocap::C3d,
            force: true,
            ..Default::default()
        },
    )
    .unwrap();
    assert_ne!(std::fs::read(dir.join("manifest.toml")).unwrap(), before);
    assert!(!dir.join("stray.txt").exists());
    // Nothing temporary beside it.
    let parent = dir.parent().unwrap();
    let name = dir.file_name().unwrap().to_string_lossy().into_owned();
    let left: Vec<_> = std::fs::read_dir(parent)
        .unwrap()
        .flatten()
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .contains(&format!(".{name}.hms-"))
        })
        .collect();
    assert!(left.is_empty(), "{left:?}");
    std::fs::remove_dir_all(&dir).unwrap();
    // Sizes: minutes, speakers, recordings.
    for (minutes, speakers, recordings) in [
        (1e9, 1, 3),
        (f64::NAN, 1, 3),
        (31.0, 1, 3),
        (0.05, 1, 3),
        (1.0, 101, 3),
        (1.0, 1, 1000),
        (1.0, 0, 3),
    ] {
        let cfg = SimConfig {
            seed: 1,
            speakers,
            recordings,
            minutes,
        };
        let e = simulate(&tmp("bounds"), &cfg).unwrap_err();
        assert!(matches!(e, SimError::Parameter { .. }), "{e}");
    }
    assert!(!tmp("bounds").exists());
}

#[test]
fn errors_name_the_folder_and_the_value() {
    let e = simulate(Path::new("/"), &SMALL).unwrap_err();
    assert!(matches!(e, SimError::Io { .. }), "{e}");
    let e = simulate(
        &tmp("minutes"),
        &SimConfig {
            minutes: 45.0,
            ..SMALL
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("minutes") && e.contains("45"), "{e}");
}

/// Pearson correlation of two columns.
fn corr(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    sab / (saa * sbb).sqrt()
}

#[test]
fn the_speech_part_is_the_mean_of_the_motion_given_the_speech() {
    // Both talker versions: the speech-determined part explains a share of the angles, and
    // what it leaves (the talker's own motion, the zero-mean turns, the drawn shakes) is
    // uncorrelated with it, as the conditional mean's residual must be. 4 minutes of one
    // speaker: the correlation of independent streams stays within about 0.1 here.
    for talkers in [SimTalkers::V1, SimTalkers::V2] {
        let dir = tmp(&format!("speech-part-{talkers:?}"));
        let cfg = SimConfig {
            recordings: 3,
            minutes: 4.0,
            ..SMALL
        };
        let opts = SimOptions {
            talkers,
            ..SimOptions::default()
        };
        simulate_with(&dir, &cfg, &opts).unwrap();
        let mut explained = [0.0; 3];
        let mut leftover = [0.0_f64; 3];
        for r in 1..=3 {
            let (all, _) =
                Track::read_npy(&dir.join(format!("truth/spk1_rec{r}_head.npy"))).unwrap();
            let (speech, _) =
                Track::read_npy(&dir.join(format!("truth/spk1_rec{r}_head_speech.npy"))).unwrap();
            assert_eq!(speech.names(), ["pitch", "yaw", "roll"]);
            assert_eq!(speech.n_frames(), all.n_frames());
            for k in 0..3 {
                let s: Vec<f64> = speech.data().column(k).to_vec();
                let a: Vec<f64> = all.data().column(k).to_vec();
                let rest: Vec<f64> = a.iter().zip(&s).map(|(a, s)| a - s).collect();
                explained[k] += corr(&s, &a) / 3.0;
                leftover[k] = leftover[k].max(corr(&s, &rest).abs());
            }
        }
        // Nods in pitch and the tilt in roll carry most of what speech determines; yaw
        // only the expected shakes (a correlation near 0).
        assert!(
            explained[0] > 0.2 && explained[2] > 0.2,
            "{talkers:?}: correlation of the speech part with the angles {explained:?}"
        );
        assert!(
            leftover.iter().all(|&c| c < 0.12),
            "{talkers:?}: the residual correlates with the speech part: {leftover:?}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
