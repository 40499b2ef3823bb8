//! The causal systems on a tiny simulated corpus: they train and score beside the paper's,
//! read no audio past their look-ahead, hand each frame out as soon as that audio has arrived,
//! give the same bits whatever pieces the audio comes in, agree with the scored (matrix)
//! path to float32 rounding, allocate nothing per frame once running, and round-trip as
//! bundles that refuse damage.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;
use hms_corpus::{LoadedRecording, Manifest};
use hms_system::experiment::{run_experiment, Experiment, ExperimentInput, NoHooks};
use hms_system::{
    EmaInput, EntryKind, LiveFrame, Lookahead, SynthOptions, System, SystemBundle, SystemConfig,
};
use hms_testkit::peak_during;
use std::path::PathBuf;
use std::sync::OnceLock;

#[global_allocator]
static ALLOC: hms_testkit::CappedAllocator = hms_testkit::CappedAllocator::new(1 << 32);

mod common;

struct World {
    dir: PathBuf,
    #[allow(dead_code)]
    corpus: Vec<LoadedRecording>,
    exp: Experiment,
}

fn looks() -> [Lookahead; 2] {
    [
        Lookahead::from_ms(0).unwrap(),
        Lookahead::from_ms(100).unwrap(),
    ]
}

fn world() -> &'static World {
    static W: OnceLock<World> = OnceLock::new();
    W.get_or_init(|| {
        let dir = common::tmp("hms-system-causal", "world");
        let (m, corpus) = common::simulated(&dir.join("corpus"), &common::tiny());
        let mut cfg = SystemConfig::quick();
        cfg.hidden = 24;
        cfg.cells = 8;
        cfg.train.schedule.max_epochs = 3;
        cfg.ema = EmaInput::None;
        let mut systems: Vec<System> = looks().iter().flat_map(|&l| System::causal(l)).collect();
        systems.push(System::DnnBlstmBn);
        let exp = run_experiment(
            &ExperimentInput {
                corpus: &corpus,
                corpus_name: &m.name,
                manifest_sha256: None,
                systems: &systems,
                config: &cfg,
                comparisons: true,
                diagnose: false,
                jobs_at_once: 1,
            },
            &mut NoHooks,
        )
        .unwrap();
        World { dir, corpus, exp }
    })
}

fn bundle(s: System) -> &'static SystemBundle {
    world()
        .exp
        .bundles
        .iter()
        .find(|b| b.system() == s)
        .unwrap()
}

fn causal_bundles() -> Vec<&'static SystemBundle> {
    looks()
        .iter()
        .flat_map(|&l| System::causal(l))
        .map(bundle)
        .collect()
}

/// A recording's audio at 16 kHz (the simulated corpus is at 44.1 kHz; live use opens the
/// device at 16 kHz, where a frame is 160 samples).
fn speech(id: &str) -> (Vec<f64>, u32) {
    let (x, rate) = speech_as_recorded(id);
    (hms_speech::resample(&x, rate, 16_000).unwrap(), 16_000)
}

fn speech_as_recorded(id: &str) -> (Vec<f64>, u32) {
    let m = Manifest::load(&world().dir.join("corpus/manifest.toml")).unwrap();
    let r = m.recordings.iter().find(|r| r.id == id).unwrap();
    let a = hms_speech::read_wav(&r.audio, r.channel).unwrap();
    (a.samples, a.rate)
}

/// Live synthesis of `x` pushed in pieces of the sizes `sizes` (cycled), all frames.
fn live_in_pieces(b: &SystemBundle, x: &[f64], rate: u32, sizes: &[usize]) -> Vec<LiveFrame> {
    live_with(b, x, rate, sizes, &SynthOptions::default())
}

/// As [`live_in_pieces`] with options.
fn live_with(
    b: &SystemBundle,
    x: &[f64],
    rate: u32,
    sizes: &[usize],
    opts: &SynthOptions,
) -> Vec<LiveFrame> {
    let mut live = b.live(rate, "spk1", opts).unwrap();
    let mut out = Vec::new();
    let mut at = 0;
    for &n in sizes.iter().cycle() {
        if at >= x.len() {
            break;
        }
        let end = (at + n).min(x.len());
        live.push(&x[at..end], &mut out).unwrap();
        at = end;
    }
    live.finish(&mut out).unwrap();
    out
}

#[test]
fn causal_systems_train_and_score_with_restricted_comparisons() {
    let r = &world().exp.results;
    for l in looks() {
        for s in System::causal(l) {
            let e = r.systems.iter().find(|e| e.kind == EntryKind::System(s));
            let e = e.unwrap_or_else(|| panic!("{s} has no entry"));
            assert!(e.mean.local_cca_post.is_finite(), "{s}");
            assert!(r.controls.iter().any(|c| c.kind == EntryKind::Untrained(s)));
        }
        for reach in [0, 100] {
            assert!(
                r.baselines.iter().any(|b| b.kind
                    == EntryKind::Linear {
                        reach,
                        lookahead: Some(l)
                    }),
                "linear {reach} at {} ms",
                l.ms()
            );
        }
    }
    // The paper's symmetric maps are there too, and the results read back.
    assert!(r.baselines.iter().any(|b| b.kind
        == EntryKind::Linear {
            reach: 100,
            lookahead: None
        }));
    let json = serde_json::to_string(r).unwrap();
    let back: hms_system::Results = serde_json::from_str(&json).unwrap();
    assert_eq!(&back, r);
    // The LSTM system's network is a unidirectional LSTM, the offline one's a BLSTM.
    let lstm = bundle(System::CausalLstmBn(looks()[1]));
    let layers = lstm.speaker("spk1").unwrap().net.config().layers().to_vec();
    assert!(layers
        .iter()
        .any(|l| matches!(l, hms_nets::LayerSpec::Lstm { .. })));
    assert!(!layers
        .iter()
        .any(|l| matches!(l, hms_nets::LayerSpec::Blstm { .. })));
}

#[test]
fn no_frame_reads_audio_past_its_look_ahead() {
    let (x, rate) = speech("spk1_rec3");
    for b in causal_bundles() {
        let live = b.live(rate, "spk1", &SynthOptions::default()).unwrap();
        let ahead = live.lookahead_samples();
        let l = b.system().lookahead().unwrap().ms() as usize;
        // The look-ahead is within the system's (the front-end's 72.5 ms is 1160 samples).
        assert!(ahead <= (l * 16).max(1160) + 1, "{}: {ahead}", b.system());
        let base = live_in_pieces(b, &x, rate, &[1600]);
        // Change the audio from sample `cut` on: every frame whose look-ahead ends before it
        // keeps its bits; the first frame reading past it changes.
        let cut = 160 * 400 + 37;
        let mut y = x.clone();
        for v in &mut y[cut..] {
            *v = -*v * 0.5 + 0.01;
        }
        let other = live_in_pieces(b, &y, rate, &[1600]);
        assert_eq!(base.len(), other.len());
        let mut first_changed = None;
        for (a, o) in base.iter().zip(&other) {
            if a.angles != o.angles {
                first_changed = Some(a.frame);
                break;
            }
        }
        let first_changed = first_changed.expect("changing the audio changes the motion");
        // Frame t reads samples up to 160 t + ahead - 1 (its centre is sample 160 t).
        assert!(
            160 * first_changed + ahead > cut,
            "{}: frame {first_changed} changed though its look-ahead ends at sample {}",
            b.system(),
            160 * first_changed + ahead
        );
    }
}

#[test]
fn frames_come_out_as_soon_as_their_audio_has_arrived() {
    let (x, rate) = speech("spk1_rec3");
    for b in causal_bundles() {
        let mut live = b.live(rate, "spk1", &SynthOptions::default()).unwrap();
        let ahead = live.lookahead_samples();
        let mut out = Vec::new();
        let mut pushed = 0usize;
        // Pushed in 10 ms blocks: after each, every frame t with 160 t + ahead <= pushed is
        // out, but for the start-up: the first frames read the first speech frame (the edge
        // replication), final once 1160 samples (72.5 ms) are in.
        while pushed + 160 <= x.len() {
            live.push(&x[pushed..pushed + 160], &mut out).unwrap();
            pushed += 160;
            let due = if pushed < 1160 {
                0
            } else {
                (pushed + 160).saturating_sub(ahead) / 160
            };
            assert!(
                out.len() >= due,
                "{}: {} frames out after {pushed} samples, {due} due",
                b.system(),
                out.len()
            );
        }
        live.finish(&mut out).unwrap();
        assert_eq!(out.len(), x.len().div_ceil(160));
        assert!(out.iter().enumerate().all(|(t, f)| f.frame == t));
    }
}

#[test]
fn pieces_of_any_size_give_the_same_bits_and_synthesis_is_live() {
    let (x, rate) = speech("spk2_rec3");
    for b in causal_bundles() {
        let whole = live_in_pieces(b, &x, rate, &[x.len()]);
        for sizes in [&[1usize, 159, 160, 4096][..], &[7, 1601, 33], &[160]] {
            let again = live_in_pieces(b, &x, rate, sizes);
            assert_eq!(whole, again, "{} in pieces {sizes:?}", b.system());
        }
        // The synthesiser of a causal bundle (what `synth` runs) is the live synthesiser.
        let t = b
            .synthesise_with(&x, rate, "spk1", &SynthOptions::default())
            .unwrap();
        assert_eq!(t.n_frames(), whole.len());
        for (r, f) in t.data().rows().into_iter().zip(&whole) {
            assert_eq!(r.to_vec(), f.angles.to_vec());
        }
    }
    // At the recording's 44.1 kHz too (through the streaming resampler), with the same
    // frame count as offline.
    let (x44, r44) = speech_as_recorded("spk2_rec3");
    let b = bundle(System::CausalDnnBn(looks()[1]));
    let a = live_in_pieces(b, &x44, r44, &[441]);
    let c = live_in_pieces(b, &x44, r44, &[4801, 3]);
    assert_eq!(a, c);
    let fe = hms_speech::Frontend::new(b.config().frontend).unwrap();
    assert_eq!(a.len(), fe.extract(&x44, r44).unwrap().n_frames());
}

#[test]
fn live_motion_equals_the_scored_path_to_float32_rounding() {
    let (x, rate) = speech("spk1_rec3");
    let mut worst = 0.0f64;
    for b in causal_bundles() {
        let fe = hms_speech::Frontend::new(b.config().frontend).unwrap();
        let speech = b.speech_features(&fe.extract(&x, rate).unwrap()).unwrap();
        let raw = b.predict_raw(&speech, "spk1").unwrap();
        let post = b
            .post_process(&raw, "spk1", &SynthOptions::default())
            .unwrap();
        let live = live_in_pieces(b, &x, rate, &[160]);
        assert_eq!(live.len(), post.nrows());
        let scale = post.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (f, r) in live.iter().zip(post.rows()) {
            for j in 0..3 {
                worst = worst.max((f.angles[j] - r[j]).abs() / scale.max(1.0));
            }
        }
    }
    // float32 networks summing in another order: measured 5.8e-7 of the largest angle.
    assert!(
        worst < 1e-5,
        "live and scored motion differ by {worst:e} (relative)"
    );
}

#[test]
fn live_synthesis_allocates_nothing_per_frame_once_running() {
    let (x, rate) = speech("spk1_rec3");
    for b in causal_bundles() {
        let mut live = b.live(rate, "spk1", &SynthOptions::default()).unwrap();
        let mut out: Vec<LiveFrame> = Vec::with_capacity(64);
        // Warm up for 2 s, then 6 s in 10 ms blocks.
        live.push(&x[..32_000], &mut out).unwrap();
        let ((), peak) = peak_during(|| {
            for k in 0..600 {
                out.clear();
                let a = 32_000 + k * 160;
                live.push(&x[a..a + 160], &mut out).unwrap();
            }
        });
        assert_eq!(
            peak,
            0,
            "{}: live frames allocated {peak} bytes",
            b.system()
        );
        assert!(!out.is_empty());
    }
    // At 44.1 kHz, through the resampler, in 10 ms blocks.
    let (x, rate) = speech_as_recorded("spk1_rec3");
    let b = bundle(System::CausalLstmBn(looks()[1]));
    let mut live = b.live(rate, "spk1", &SynthOptions::default()).unwrap();
    let mut out: Vec<LiveFrame> = Vec::with_capacity(64);
    live.push(&x[..88_200], &mut out).unwrap();
    let ((), peak) = peak_during(|| {
        for k in 0..600 {
            out.clear();
            let a = 88_200 + k * 441;
            live.push(&x[a..a + 441], &mut out).unwrap();
        }
    });
    assert_eq!(peak, 0, "at 44.1 kHz, live frames allocated {peak} bytes");
}

#[test]
fn alive_motion_runs_live_as_the_whole_recording_rule_does() {
    let (x, rate) = speech("spk1_rec3");
    let b = bundle(System::CausalLstmBn(looks()[1]));
    assert!(
        b.alive("spk1").is_some(),
        "causal bundles keep alive models"
    );
    let alive = |sizes: &[usize], k: f64, seed: u64| -> Vec<[f64; 3]> {
        let opts = SynthOptions {
            alive: k,
            alive_seed: seed,
            ..SynthOptions::default()
        };
        live_with(b, &x, rate, sizes, &opts)
            .iter()
            .map(|f| f.angles)
            .collect()
    };
    let det = alive(&[1600], 0.0, 0);
    let one = alive(&[1600], 1.0, 3);
    // K = 0 is the deterministic output, bit for bit.
    let plain: Vec<[f64; 3]> = live_in_pieces(b, &x, rate, &[1600])
        .iter()
        .map(|f| f.angles)
        .collect();
    assert_eq!(det, plain);
    assert_eq!(one.len(), det.len());
    assert_ne!(one, det);
    // The same bits whatever the pieces; another seed, another motion.
    assert_eq!(alive(&[160, 1, 4001], 1.0, 3), one);
    assert_ne!(alive(&[1600], 1.0, 4), one);
    // Frame by frame it is `AliveModel::apply_live` on the deterministic output with the
    // recording's own voicing and energy (the streaming front-end's are the offline ones).
    let acoustic = hms_speech::Frontend::new(b.config().frontend)
        .unwrap()
        .extract(&x, rate)
        .unwrap();
    let feats = b.speech_features(&acoustic).unwrap();
    let (v, e) = hms_system::alive::voice_columns(feats.names()).unwrap();
    let n = det.len();
    assert_eq!(feats.n_frames(), n);
    let col = |c: usize| -> Vec<f64> { feats.data().column(c).to_vec() };
    let mut y = ndarray::Array2::from_shape_fn((n, 3), |(t, j)| det[t][j]);
    b.alive("spk1")
        .unwrap()
        .apply_live(&mut y, &col(v), &col(e), 1.0, 3)
        .unwrap();
    for (t, a) in one.iter().enumerate() {
        for j in 0..3 {
            assert_eq!(a[j].to_bits(), y[[t, j]].to_bits(), "frame {t} angle {j}");
        }
    }
    // The offline synthesiser of a causal bundle runs the live one: the same motion.
    let opts = SynthOptions {
        alive: 1.0,
        alive_seed: 3,
        ..SynthOptions::default()
    };
    let whole = b.synthesise_with(&x, rate, "spk1", &opts).unwrap();
    assert_eq!(whole.n_frames(), n);
    assert!((0..n).all(|t| (0..3).all(|j| whole.data()[[t, j]] == one[t][j])));
}

#[test]
fn a_non_causal_bundle_is_refused_live_and_causal_bundles_round_trip() {
    let e = bundle(System::DnnBlstmBn)
        .live(16_000, "spk1", &SynthOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("dnn-blstm-bn") && e.contains("not causal"),
        "{e}"
    );
    let b = bundle(System::CausalLstmBn(looks()[0]));
    let d = common::tmp("hms-system-causal", "bundle");
    b.save(&d).unwrap();
    let back = SystemBundle::load(&d).unwrap();
    assert_eq!(&back, b);
    let (x, rate) = speech("spk1_rec3");
    assert_eq!(
        live_in_pieces(&back, &x, rate, &[160]),
        live_in_pieces(b, &x, rate, &[160])
    );
    // A manifest that lost the causal statistics, or a paper system given them, is refused.
    let m = std::fs::read_to_string(d.join("manifest.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&m).unwrap();
    let mut lost = v.clone();
    lost["speakers"]["spk1"]
        .as_object_mut()
        .unwrap()
        .remove("causal_rescaler");
    std::fs::write(d.join("manifest.json"), lost.to_string()).unwrap();
    let e = SystemBundle::load(&d).unwrap_err().to_string();
    assert!(e.contains("causal_rescaler") && e.contains("spk1"), "{e}");
    let mut bad = v.clone();
    bad["speakers"]["spk1"]["causal_rescaler"]["std"] = serde_json::json!([1.0, 0.0, 1.0]);
    std::fs::write(d.join("manifest.json"), bad.to_string()).unwrap();
    assert!(SystemBundle::load(&d).is_err());
    // Bad options are refused by name, and alive motion without an alive model names the
    // speaker.
    for bad in [-1.0, f64::NAN, f64::INFINITY] {
        let opts = SynthOptions {
            alive: bad,
            ..SynthOptions::default()
        };
        let e = b.live(16_000, "spk1", &opts).unwrap_err().to_string();
        assert!(e.contains("alive"), "{bad}: {e}");
    }
    let bare = common::tmp("hms-system-causal", "bare");
    b.save(&bare).unwrap();
    common::drop_alive(&bare);
    let bare = SystemBundle::load(&bare).unwrap();
    let opts = SynthOptions {
        alive: 1.0,
        ..SynthOptions::default()
    };
    let e = bare.live(16_000, "spk1", &opts).unwrap_err().to_string();
    assert!(e.contains("alive") && e.contains("spk1"), "{e}");
    assert!(b.live(100, "spk1", &SynthOptions::default()).is_err());
    assert!(b.live(16_000, "nobody", &SynthOptions::default()).is_err());
    let mut live = b.live(16_000, "spk1", &SynthOptions::default()).unwrap();
    let mut out = Vec::new();
    let e = live
        .push(&[0.0, f64::NAN], &mut out)
        .unwrap_err()
        .to_string();
    assert!(e.contains("NaN") || e.contains("finite"), "{e}");
}
