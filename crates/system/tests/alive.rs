//! Alive motion end to end on the tiny simulated corpus: the experiment fits and scores it,
//! the bundle keeps it, synthesis with it is seeded, streams like the deterministic output,
//! leaves K = 0 untouched, and refuses bad multipliers and missing or damaged models.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;
use hms_corpus::Manifest;
use hms_system::experiment::{run_experiment, Experiment, ExperimentInput, NoHooks};
use hms_system::{EmaInput, SynthOptions, System, SystemBundle, SystemConfig};
use sha2::{Digest, Sha256};
use std::path::PathBuf;
use std::sync::OnceLock;

mod common;

fn tmp(name: &str) -> PathBuf {
    common::tmp("hms-system-alive", name)
}

struct World {
    dir: PathBuf,
    exp: Experiment,
}

fn world() -> &'static World {
    static W: OnceLock<World> = OnceLock::new();
    W.get_or_init(|| {
        let dir = tmp("world");
        let (m, corpus) = common::simulated(&dir.join("corpus"), &common::tiny());
        let mut cfg = SystemConfig::quick();
        cfg.hidden = 24;
        cfg.train.schedule.max_epochs = 3;
        cfg.ema = EmaInput::None;
        let exp = run_experiment(
            &ExperimentInput {
                corpus: &corpus,
                corpus_name: &m.name,
                manifest_sha256: None,
                systems: &[System::Dnn],
                config: &cfg,
                comparisons: true,
                diagnose: false,
                jobs_at_once: 1,
            },
            &mut NoHooks,
        )
        .unwrap();
        World { dir, exp }
    })
}

fn bundle() -> &'static SystemBundle {
    &world().exp.bundles[0]
}

fn speech() -> (Vec<f64>, u32) {
    let m = Manifest::load(&world().dir.join("corpus/manifest.toml")).unwrap();
    let r = m.recordings.iter().find(|r| r.id == "spk1_rec3").unwrap();
    let a = hms_speech::read_wav(&r.audio, r.channel).unwrap();
    (a.samples, a.rate)
}

fn synth(b: &SystemBundle, alive: f64, seed: u64, chunk_frames: usize) -> ndarray::Array2<f64> {
    let (x, rate) = speech();
    b.synthesise_with(
        &x,
        rate,
        "spk1",
        &SynthOptions {
            chunk_frames,
            alive,
            alive_seed: seed,
            ..SynthOptions::default()
        },
    )
    .unwrap()
    .into_data()
}

fn max_diff(a: &ndarray::Array2<f64>, b: &ndarray::Array2<f64>) -> f64 {
    (a - b).iter().fold(0.0f64, |e, v| e.max(v.abs()))
}

#[test]
fn the_experiment_fits_scores_and_keeps_alive_models() {
    let r = &world().exp.results;
    let e = &r.systems[0];
    for s in &e.speakers {
        let a = s.alive.as_ref().expect("alive scores of a system");
        assert_eq!(a.ar.len(), 5);
        assert_eq!(a.white.len(), 5);
        assert!(
            a.orders
                .iter()
                .all(|p| hms_system::alive::ORDERS.contains(p)),
            "{:?}",
            a.orders
        );
        // Every candidate window scored on the validation recordings, one of them chosen.
        let windows: Vec<usize> = a.windows.iter().map(|w| w.window).collect();
        assert_eq!(windows, hms_system::alive::WINDOWS);
        assert!(windows.contains(&a.window));
        // Five seeds, five different motions.
        assert_ne!(a.ar[0].local_cca_post, a.ar[1].local_cca_post);
        // The holds summarised, and the frozen time over many seeds.
        let h = a.holds.as_ref().expect("the holds' summary");
        assert!((0.0..=1.0).contains(&h.onset) && (0.0..=1.0).contains(&h.pause_share));
        assert_eq!(h.count == 0, h.onset == 0.0, "{h:?}");
        let f = a.frozen.as_ref().expect("frozen time over seeds");
        assert_eq!(f.pause.len() as u64, hms_system::format::FROZEN_SEEDS);
        assert_eq!(f.speech.len(), f.pause.len());
        assert!(f.pause.iter().all(|v| (0.0..=1.0).contains(v)));
        for t in &s.test {
            assert!(t.liveliness.is_some());
        }
    }
    // Controls and baselines are measured too; only systems are made alive.
    for c in r.controls.iter().chain(&r.baselines) {
        assert!(c.speakers.iter().all(|s| s.alive.is_none()));
        assert!(c.speakers[0].test[0].liveliness.is_some());
    }
    let o = r.original[0].liveliness.expect("the original's liveliness");
    // The original is scored against its own speed quantile: a tenth of its steps are
    // slower than the threshold, few of them in runs of 0.3 s.
    assert!(o.threshold > 0.0 && o.frozen_speech < 0.5, "{o:?}");
    let motion = &world().exp.motion;
    assert!(motion.iter().any(|m| m.entry == "dnn (alive)"));
    let b = bundle();
    assert!(b.alive("spk1").is_some() && b.alive("spk2").is_some());
    let p = tmp("round-trip").join("dnn");
    b.save(&p).unwrap();
    assert!(p.join("alive-spk1.json").is_file());
    assert_eq!(&SystemBundle::load(&p).unwrap(), b);
    assert_eq!(
        SystemBundle::load_speaker(&p, "spk2")
            .unwrap()
            .alive("spk2"),
        b.alive("spk2")
    );
}

#[test]
fn seeds_choose_the_motion_and_k_0_is_the_deterministic_output() {
    let b = bundle();
    let det = synth(b, 0.0, 0, 5_000);
    let det_seeded = synth(b, 0.0, 7, 5_000);
    assert!(det
        .iter()
        .zip(&det_seeded)
        .all(|(a, c)| a.to_bits() == c.to_bits()));
    // A bundle without alive models gives the same bits at K = 0.
    let p = tmp("no-alive").join("dnn");
    b.save(&p).unwrap();
    common::drop_alive(&p);
    let bare = SystemBundle::load(&p).unwrap();
    assert!(bare.alive("spk1").is_none());
    let det_bare = synth(&bare, 0.0, 0, 5_000);
    assert!(det
        .iter()
        .zip(&det_bare)
        .all(|(a, c)| a.to_bits() == c.to_bits()));
    let a0 = synth(b, 1.0, 0, 5_000);
    let a0_again = synth(b, 1.0, 0, 5_000);
    let a1 = synth(b, 1.0, 1, 5_000);
    assert!(a0
        .iter()
        .zip(&a0_again)
        .all(|(a, c)| a.to_bits() == c.to_bits()));
    assert!(
        max_diff(&a0, &a1) > 1e-3,
        "different seeds, different motion"
    );
    assert!(max_diff(&a0, &det) > 1e-3, "alive motion moves the head");
    // K = 1 swaps the deterministic high band for the sample x; K = 2 doubles the sample.
    let window = b.alive("spk1").unwrap().window();
    let low = &det - &hms_system::alive::high_band(det.view(), window).unwrap();
    let x = &a0 - &low;
    let a2 = synth(b, 2.0, 0, 5_000);
    assert!(max_diff(&a2, &(&low + &(&x * 2.0))) < 1e-9);
}

#[test]
fn alive_motion_streams_as_the_deterministic_output_does() {
    let b = bundle();
    let det_whole = synth(b, 0.0, 0, usize::MAX);
    let det_chunked = synth(b, 0.0, 0, 100);
    let whole = synth(b, 1.0, 3, usize::MAX);
    let chunked = synth(b, 1.0, 3, 100);
    // The deterministic part differs by float rounding at most, and the output, its low band
    // plus the sample, by the smoother's gain on that (its coefficients' absolute values
    // sum to 1.33 for a quadratic over 51 to 201 frames, scipy 1.17.1); the sample not at all.
    let det_err = max_diff(&det_whole, &det_chunked);
    let err = max_diff(&whole, &chunked);
    assert!(err <= 1.5 * det_err + 1e-9, "{err} vs {det_err}");
    let window = b.alive("spk1").unwrap().window();
    let low =
        |d: &ndarray::Array2<f64>| d - &hms_system::alive::high_band(d.view(), window).unwrap();
    let sample_whole = &whole - &low(&det_whole);
    let sample_chunked = &chunked - &low(&det_chunked);
    assert!(max_diff(&sample_whole, &sample_chunked) < 1e-9);
}

#[test]
fn bad_multipliers_and_missing_or_damaged_models_are_refused() {
    let b = bundle();
    let (x, rate) = speech();
    for k in [-1.0, f64::NAN, f64::INFINITY, 10.5, 1e300] {
        let e = b
            .synthesiser(
                rate,
                "spk1",
                SynthOptions {
                    alive: k,
                    ..SynthOptions::default()
                },
            )
            .unwrap_err()
            .to_string();
        assert!(e.contains("alive") && e.contains("10"), "{k}: {e}");
    }
    // Without a model: refused before any work, naming what is missing.
    let p = tmp("bare").join("dnn");
    b.save(&p).unwrap();
    common::drop_alive(&p);
    let bare = SystemBundle::load(&p).unwrap();
    let e = bare
        .synthesiser(
            rate,
            "spk1",
            SynthOptions {
                alive: 1.0,
                ..SynthOptions::default()
            },
        )
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("no alive motion model") && e.contains("spk1"),
        "{e}"
    );
    assert!(bare.synthesise(&x, rate, "spk1").is_ok());
    // A damaged model file whose checksum was updated to match: refused by its content.
    let q = tmp("damaged").join("dnn");
    b.save(&q).unwrap();
    let f = q.join("alive-spk1.json");
    let bad =
        br#"{"window":101,"angles":[{"coefficients":[0.5],"sigma_speech":1,"sigma_pause":1}],"holds":{"onset":0,"durations":[]}}"#;
    let old = std::fs::read(&f).unwrap();
    std::fs::write(&f, bad).unwrap();
    let m = q.join("manifest.json");
    let text = std::fs::read_to_string(&m).unwrap();
    let hex = |d: &[u8]| -> String { d.iter().map(|b| format!("{b:02x}")).collect() };
    let text = text
        .replace(&hex(&Sha256::digest(&old)), &hex(&Sha256::digest(bad)))
        .replace(
            &format!("\"bytes\": {}", old.len()),
            &format!("\"bytes\": {}", bad.len()),
        );
    std::fs::write(&m, text).unwrap();
    let e = SystemBundle::load(&q).unwrap_err().to_string();
    assert!(e.contains("alive-spk1.json") && e.contains("3"), "{e}");
    // Bytes changed behind the manifest's back: refused by the checksum.
    let r = tmp("replaced").join("dnn");
    b.save(&r).unwrap();
    std::fs::write(r.join("alive-spk2.json"), b"{}").unwrap();
    let e = SystemBundle::load(&r).unwrap_err().to_string();
    assert!(e.contains("alive-spk2.json"), "{e}");
}
