//! hms-system end to end on a tiny simulated corpus: training the four systems, bundles that
//! round-trip and refuse damaged or foreign parts, synthesis streamed in chunks equal to the
//! whole-file run, and a CCA guard that rejects a run trained on targets shuffled in time.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;
use hms_corpus::{LoadedRecording, Manifest};
use hms_system::experiment::{run_experiment, Experiment, ExperimentInput, NoHooks};
use hms_system::{
    check_baseline, Baseline, EmaInput, Selection, SpeakerModel, SynthOptions, System,
    SystemBundle, SystemConfig, SystemError,
};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

mod common;

fn tmp(name: &str) -> PathBuf {
    common::tmp("hms-system", name)
}

fn tiny_config() -> SystemConfig {
    let mut c = SystemConfig::quick();
    c.hidden = 24;
    c.cells = 8;
    c.train.schedule.max_epochs = 3;
    c.ema = EmaInput::None;
    c
}

struct World {
    dir: PathBuf,
    corpus: Vec<LoadedRecording>,
    exp: Experiment,
}

fn world() -> &'static World {
    static W: OnceLock<World> = OnceLock::new();
    W.get_or_init(|| {
        let dir = tmp("world");
        let (m, corpus) = common::simulated(&dir.join("corpus"), &common::tiny());
        let cfg = tiny_config();
        let exp = run_experiment(
            &ExperimentInput {
                corpus: &corpus,
                corpus_name: &m.name,
                manifest_sha256: None,
                systems: &System::ALL,
                config: &cfg,
                comparisons: true,
                diagnose: true,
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

#[test]
fn four_systems_train_and_score_with_controls_and_baselines() {
    let r = &world().exp.results;
    assert_eq!(r.systems.len(), 4);
    assert_eq!(r.controls.len(), 4);
    assert_eq!(r.baselines.len(), 2);
    assert!(r.bottleneck.is_some(), "dnn-bn needs the bottleneck net");
    for e in r.entries() {
        for (name, v) in e.mean.named() {
            assert!(
                v.is_finite() && (-1.0..=1.0).contains(&v),
                "{} {name} {v}",
                e.name
            );
        }
        assert_eq!(e.speakers.len(), 2);
    }
    // One update per 300-frame window: 1 training recording of 12 s = 1200 frames = 4.
    assert_eq!(r.updates_per_epoch["dnn-blstm/spk1"], 4);
    // Frame nets: minibatches of 256 frames.
    assert_eq!(r.updates_per_epoch["dnn/spk1"], 1200usize.div_ceil(256));
    // The one-row time steps of the BLSTM nets' training (one window per update), and none
    // of the frame nets'; nets taken from the step store are not this run's work.
    let steps: f64 = [System::DnnBlstm, System::DnnBlstmBn]
        .iter()
        .flat_map(|&s| r.system(s).unwrap().speakers.iter())
        .map(|x| {
            let n = x.net.as_ref().unwrap();
            n.layout.step_flops_per_frame(true)
                * n.train_frames as f64
                * n.report.epochs.len() as f64
        })
        .sum();
    assert!(steps > 0.0 && steps < r.timings.training_flops);
    assert_eq!(r.step_flops(), steps);
    let mut stored = r.clone();
    for e in &mut stored.systems {
        for x in &mut e.speakers {
            if let Some(n) = x.net.as_mut() {
                n.reused = true;
            }
        }
    }
    assert_eq!(stored.step_flops(), 0.0);
    let mut batched = r.clone();
    let mut rt = *batched.config.train_for(true);
    rt.batch_windows = hms_nets::BLAS_STEP_MIN_BATCH;
    batched.config.recurrent_train = Some(rt);
    assert_eq!(batched.step_flops(), 0.0, "batched steps run through BLAS");
    // The systems see 28 acoustic columns; the inputs are what the paper describes.
    assert_eq!(r.corpus.speech_columns, 28);
    assert_eq!(bundle(System::Dnn).pipeline().width(28), 28 * 11);
    assert_eq!(bundle(System::DnnBn).pipeline().width(28), 28 + 16 * 41);
    // Diagnostics: gradient norms per layer and epoch, linear references, layer statistics.
    let d = r.system(System::DnnBlstm).unwrap().speakers[0].clone();
    let rep = &d.net.as_ref().unwrap().report;
    assert_eq!(rep.epochs[0].grad_norms.len(), 4);
    assert!(rep.epochs[0]
        .grad_norms
        .iter()
        .all(|g| g.is_finite() && *g > 0.0));
    let diag = d.diagnostics.unwrap();
    assert_eq!(diag.linear.len(), 2);
    assert!(diag
        .linear
        .iter()
        .all(|l| l.train_loss > 0.0 && l.valid_loss > 0.0));
    // With +-1 s of context the linear map fits its training data better.
    assert!(diag.linear[1].train_loss < diag.linear[0].train_loss);
    // The validation loss per target column (3 angles, 6 deltas) adds up to the whole, for
    // the network (the frame-summed loss) and the ridge maps alike.
    assert_eq!(tiny_config().train.loss, hms_nets::Loss::FrameSum);
    for (cols, whole) in std::iter::once((&diag.valid_column_loss, diag.valid_loss)).chain(
        diag.linear
            .iter()
            .map(|l| (&l.valid_column_loss, l.valid_loss)),
    ) {
        assert_eq!(cols.len(), 9);
        let sum: f64 = cols.iter().sum();
        assert!((sum - whole).abs() < 1e-4 * whole, "{cols:?} {whole}");
    }
    assert_eq!(diag.layers.len(), 4);
    let (f, b) = diag.layers[2].forget_gate.unwrap();
    assert!((0.0..1.0).contains(&f) && (0.0..1.0).contains(&b));
    assert!(diag.layers[0].saturated >= 0.0 && diag.layers[0].saturated <= 1.0);
    // The BLSTM's reach is measured; a frame-wise net's outputs see only their own row.
    let reach = diag.reach.unwrap();
    assert!(reach.half <= reach.most && reach.most <= reach.max_offset && reach.max_offset > 0);
    assert_eq!(reach.probes, 16);
    // A BLSTM carries a perturbation past its own frame, even after a short training.
    assert!(reach.most > 0, "{reach:?}");
    let dnn = r.system(System::Dnn).unwrap().speakers[0].clone();
    assert_eq!(dnn.diagnostics.unwrap().reach, None);
    // The ridge maps' reach: none frame-wise.
    let ridge = |k: usize| diag.linear[k].response_reach.clone().unwrap();
    assert_eq!((ridge(0).half, ridge(0).most), (0, 0));
    // With +-1 s the simulated head motion, which follows accents and phrases over
    // hundreds of milliseconds, is fitted with weight away from the current frame.
    let wide = ridge(1);
    assert!(wide.most >= 20 && wide.half > 0, "{wide:?}");
    let json = serde_json::to_vec(r).unwrap();
    assert_eq!(&hms_system::Results::from_json(&json).unwrap(), r);
}

/// The error of loading `b` saved to `q` and then damaged by `f`.
fn damaged_load(b: &SystemBundle, q: &Path, f: &dyn Fn(&Path)) -> String {
    b.save(q).unwrap();
    f(q);
    SystemBundle::load(q).unwrap_err().to_string()
}

/// Replaces the first `from` in bundle `q`'s manifest by `to` (which must be there).
fn edit_manifest(q: &Path, from: &str, to: &str) {
    let m = q.join("manifest.json");
    let t = std::fs::read_to_string(&m).unwrap();
    assert!(t.contains(from), "{from}");
    std::fs::write(&m, t.replacen(from, to, 1)).unwrap();
}

#[test]
fn bundles_round_trip_and_refuse_damage() {
    let b = bundle(System::DnnBlstmBn);
    let dir = tmp("bundle");
    let p = dir.join("dnn-blstm-bn");
    b.save(&p).unwrap();
    let back = SystemBundle::load(&p).unwrap();
    assert_eq!(&back, b);
    // Saving again replaces the bundle atomically; nothing temporary is left beside it.
    b.save(&p).unwrap();
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, vec!["dnn-blstm-bn".to_string()]);
    let damaged = |name: &str, f: &dyn Fn(&Path)| damaged_load(b, &dir.join(name), f);
    let e = damaged("truncated", &|q| {
        let f = q.join("speaker-spk1.hmsnet");
        let bytes = std::fs::read(&f).unwrap();
        std::fs::write(&f, &bytes[..bytes.len() - 10]).unwrap();
    });
    assert!(
        e.contains("speaker-spk1.hmsnet") && e.contains("truncated"),
        "{e}"
    );
    let e = damaged("missing", &|q| {
        std::fs::remove_file(q.join("bottleneck.hmsnet")).unwrap()
    });
    assert!(
        e.contains("bottleneck.hmsnet") && e.contains("missing"),
        "{e}"
    );
    let e = damaged("flipped", &|q| {
        let f = q.join("speaker-spk2.hmsnet");
        let mut bytes = std::fs::read(&f).unwrap();
        let k = bytes.len() / 2;
        bytes[k] ^= 1;
        std::fs::write(&f, &bytes).unwrap();
    });
    assert!(e.contains("SHA-256"), "{e}");
    // One speaker's net alone: the damaged spk2 file is not read for spk1, but is for spk2.
    let q = dir.join("flipped");
    let one = SystemBundle::load_speaker(&q, "spk1").unwrap();
    assert_eq!(one.speakers(), ["spk1"]);
    assert_eq!(one.speaker("spk1").unwrap(), b.speaker("spk1").unwrap());
    let e = SystemBundle::load_speaker(&q, "spk2")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("speaker-spk2.hmsnet") && e.contains("SHA-256"),
        "{e}"
    );
    let e = SystemBundle::load_speaker(&q, "nobody")
        .unwrap_err()
        .to_string();
    assert!(e.contains("nobody") && e.contains("spk1, spk2"), "{e}");
    let e = damaged("version", &|q| {
        edit_manifest(q, "\"version\": 1", "\"version\": 2")
    });
    assert!(
        e.contains("version 2") && e.contains("manifest.json"),
        "{e}"
    );
    let e = damaged("layout", &|q| {
        edit_manifest(q, "\"cells\": 8", "\"cells\": 9")
    });
    assert!(e.contains("layout"), "{e}");
    let e = damaged("config", &|q| {
        edit_manifest(q, "\"hidden\": 24", "\"hidden\": 0")
    });
    assert!(e.contains("hidden"), "{e}");
    assert!(SystemBundle::load(&dir.join("nowhere")).is_err());
    // A folder that is not a bundle is never replaced.
    let other = dir.join("photos");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("cat.jpg"), b"meow").unwrap();
    let e = b.save(&other).unwrap_err().to_string();
    assert!(e.contains("not a system bundle"), "{e}");
    assert_eq!(std::fs::read(other.join("cat.jpg")).unwrap(), b"meow");
}

/// `systems` trained on the tiny world's corpus with `cfg`, without controls, baselines or
/// diagnostics.
fn train_on_world(cfg: &SystemConfig, systems: &[System]) -> Experiment {
    run_on_world(cfg, systems, false, &mut NoHooks)
}

/// `train_on_world` with the diagnostics switch and the hooks given.
fn run_on_world(
    cfg: &SystemConfig,
    systems: &[System],
    diagnose: bool,
    hooks: &mut dyn hms_system::experiment::Hooks,
) -> Experiment {
    run_experiment(
        &ExperimentInput {
            corpus: &world().corpus,
            corpus_name: "tiny",
            manifest_sha256: None,
            systems,
            config: cfg,
            comparisons: false,
            diagnose,
            jobs_at_once: 1,
        },
        hooks,
    )
    .unwrap()
}

/// The largest difference between `b`'s synthesis of `x` streamed in chunks of
/// `chunk_frames` and its whole-file synthesis, and the whole-file output's largest value.
fn streamed_error(b: &SystemBundle, x: &[f64], rate: u32, chunk_frames: usize) -> (f64, f64) {
    let whole = b
        .synthesise_with(x, rate, "spk1", &SynthOptions::whole())
        .unwrap();
    let chunked = b
        .synthesise_with(
            x,
            rate,
            "spk1",
            &SynthOptions {
                chunk_frames,
                ..SynthOptions::default()
            },
        )
        .unwrap();
    let err = (whole.data() - chunked.data())
        .iter()
        .fold(0.0f64, |e, v| e.max(v.abs()));
    let scale = whole.data().iter().fold(0.0f64, |e, v| e.max(v.abs()));
    (err, scale)
}

fn speech_of(w: &World, id: &str) -> (Vec<f64>, u32) {
    let m = Manifest::load(&w.dir.join("corpus/manifest.toml")).unwrap();
    let r = m.recordings.iter().find(|r| r.id == id).unwrap();
    let a = hms_speech::read_wav(&r.audio, r.channel).unwrap();
    (a.samples, a.rate)
}

#[test]
fn synthesis_from_audio_matches_the_scored_path_and_streams_without_seams() {
    let w = world();
    let (x, rate) = speech_of(w, "spk1_rec3");
    for s in System::ALL {
        let b = bundle(s);
        let whole = b
            .synthesise_with(&x, rate, "spk1", &SynthOptions::whole())
            .unwrap();
        // One frame per 10 ms of 16 kHz audio.
        let n16 = (x.len() as f64 * 16_000.0 / rate as f64).round() as usize;
        assert_eq!(whole.n_frames(), n16.div_ceil(160));
        assert_eq!(whole.names(), ["pitch", "yaw", "roll"]);
        // Chunks of 1 s, pushed in pieces of 0.3 s, the default halo.
        let opts = SynthOptions {
            chunk_frames: 100,
            ..SynthOptions::default()
        };
        let mut st = b.synthesiser(rate, "spk1", opts).unwrap();
        for piece in x.chunks((rate as f64 * 0.3) as usize) {
            st.push(piece).unwrap();
        }
        let chunked = st.finish().unwrap();
        let err = (whole.data() - chunked.data())
            .iter()
            .fold(0.0f64, |e, v| e.max(v.abs()));
        let scale = whole.data().iter().fold(0.0f64, |e, v| e.max(v.abs()));
        // Float32 rounding only, for every system: a chunk's matrix products have other
        // row counts than the whole file's, and some BLAS kernels (OpenBLAS's for AMD Zen)
        // then sum in another order (measured 1-3e-7 of the scale on a Zen 3, 0 for the
        // feed-forward systems on an AVX-512 Xeon). BLSTM systems: windows on the
        // recording's grid give the whole recording's frames, and a net run on whole
        // sequences forgets the context beyond the 2-s halo (its effect measured at <= 1e-5
        // degrees on the paper-size nets, docs/RESULTS.md). Seams would show at ~1e-2.
        assert!(err <= 2e-6 * scale.max(1.0), "{s}: {err} of {scale}");
    }
    // A BLSTM run in windows streams as exactly as f32 batches allow: its windows lie on the
    // recording's grid (7e-7 degrees measured; with windows placed from each chunk's start,
    // as before, 2.7e-2).
    let b = bundle(System::DnnBlstm);
    let speakers = b
        .speakers()
        .into_iter()
        .map(|id| {
            let mut m = b.speaker(id).unwrap().clone();
            m.inference = hms_nets::Inference::Windows {
                window: 60,
                overlap: 20,
            };
            (id.to_string(), m)
        })
        .collect();
    let windowed = SystemBundle::new(
        b.config().clone(),
        b.speech_columns().to_vec(),
        b.inversion().cloned(),
        b.pipeline().clone(),
        speakers,
        b.provenance().clone(),
    )
    .unwrap();
    let (err, _) = streamed_error(&windowed, &x, rate, 100);
    assert!(err <= 1e-5, "windowed dnn-blstm streamed: {err}");
    // The synthesis path is the scored path: features from the audio equal the corpus's,
    // so predictions agree with the scoring pipeline's.
    let r = w.corpus.iter().find(|r| r.id == "spk1_rec3").unwrap();
    let b = bundle(System::DnnBn);
    let raw = b.predict_raw(&r.speech, "spk1").unwrap();
    let fe = hms_speech::Frontend::new(b.config().frontend).unwrap();
    let feats = fe.extract(&x, rate).unwrap();
    let raw2 = b
        .predict_raw(&feats.slice_frames(0..raw.nrows()).unwrap(), "spk1")
        .unwrap();
    let err = (&raw - &raw2).iter().fold(0.0f64, |e, v| e.max(v.abs()));
    assert!(err < 1e-9, "{err}");
}

#[test]
fn float32_inputs_built_in_blocks_equal_the_normalised_inputs() {
    // Synthesis builds the speaker net's inputs block by block straight in f32; they must be
    // the scored path's inputs normalised, bit for bit, for every system (over 4096 rows, so
    // across blocks).
    let w = world();
    let r = w.corpus.iter().find(|r| r.id == "spk1_rec3").unwrap();
    // The recording repeated to more than two blocks.
    let reps = 9000 / r.speech.n_frames() + 1;
    let views: Vec<_> = (0..reps).map(|_| r.speech.view()).collect();
    let long = hms_track::Track::new(
        ndarray::concatenate(ndarray::Axis(0), &views).unwrap(),
        100.0,
        r.speech.names().to_vec(),
    )
    .unwrap();
    assert!(long.n_frames() > 2 * 4096);
    for s in System::ALL {
        let b = bundle(s);
        let m = b.speaker("spk1").unwrap();
        let speech = b.speech_features(&long).unwrap();
        let want = m
            .input_norm
            .apply_f32(&b.pipeline().inputs(&speech).unwrap())
            .unwrap();
        let got = b.pipeline().inputs_f32(&speech, &m.input_norm).unwrap();
        assert_eq!(got, want, "{s}");
        // A normaliser of another system's inputs is refused, naming the mismatch.
        let other = bundle(if s == System::Dnn {
            System::DnnBn
        } else {
            System::Dnn
        });
        let e = b
            .pipeline()
            .inputs_f32(&speech, &other.speaker("spk1").unwrap().input_norm)
            .unwrap_err()
            .to_string();
        assert!(e.contains("columns"), "{s}: {e}");
    }
}

#[test]
fn synthesis_refuses_bad_input_clearly() {
    let b = bundle(System::Dnn);
    let e = b
        .synthesise(&[0.0; 100], 16_000, "spk1")
        .unwrap_err()
        .to_string();
    assert!(e.contains("too short"), "{e}");
    let e = b
        .synthesise(&vec![0.0; 1600], 16_000, "spk1")
        .unwrap_err()
        .to_string();
    assert!(e.contains("smoothing window"), "{e}");
    let e = b.synthesise(&[0.0; 16_000], 16_000, "nobody").unwrap_err();
    assert!(matches!(e, SystemError::UnknownSpeaker { .. }), "{e}");
    assert!(e.to_string().contains("spk1, spk2"), "{e}");
    assert!(b.synthesise(&[0.0; 16_000], 1, "spk1").is_err());
    let mut x = vec![0.1; 16_000];
    x[77] = f64::NAN;
    assert!(b
        .synthesise(&x, 16_000, "spk1")
        .unwrap_err()
        .to_string()
        .contains("sample 77"));
    // Digital silence gives still motion, not an error.
    let still = b.synthesise(&[0.0; 32_000], 16_000, "spk1").unwrap();
    assert_eq!(still.n_frames(), 200);
    // Options out of range are named, whatever their size (no overflow on the way).
    for opts in [
        SynthOptions {
            blstm_halo: usize::MAX,
            ..SynthOptions::default()
        },
        SynthOptions {
            chunk_frames: 0,
            ..SynthOptions::default()
        },
    ] {
        let e = b.synthesiser(16_000, "spk1", opts).unwrap_err().to_string();
        assert!(
            e.contains("blstm_halo") || e.contains("chunk_frames"),
            "{e}"
        );
    }
    let huge = SynthOptions {
        chunk_frames: usize::MAX - 1,
        ..SynthOptions::default()
    };
    let y = b
        .synthesise_with(&[0.0; 32_000], 16_000, "spk1", &huge)
        .unwrap();
    assert_eq!(y.n_frames(), 200);
}

fn baseline_of(r: &hms_system::Results, tolerance: f64) -> Baseline {
    Baseline {
        what: "test".into(),
        source: "test".into(),
        renew: "test".into(),
        tolerance,
        tolerance_why: "test".into(),
        corpus: r.corpus.name.clone(),
        config: r.config.clone(),
        systems: r.systems.iter().map(|e| (e.name.clone(), e.mean)).collect(),
        controls: Default::default(),
    }
}

#[test]
fn the_guard_passes_the_run_itself_and_rejects_shuffled_targets() {
    let w = world();
    let r = &w.exp.results;
    let base = baseline_of(r, 0.01);
    assert_eq!(check_baseline(r, &base).unwrap().len(), 16);
    // Other settings are refused before any score is compared.
    let mut other = base.clone();
    other.config.cells = 9;
    let e = check_baseline(r, &other).unwrap_err().to_string();
    assert!(e.contains("cells: baseline 9, this run 8"), "{e}");
    // Targets shuffled in time (blocks of 1 s, so the motion keeps its own statistics but
    // loses its relation to speech): the guard must reject the run.
    let mut shuffled = w.corpus.clone();
    for (k, rec) in shuffled.iter_mut().enumerate() {
        let n = rec.head.n_frames();
        let mut blocks: Vec<usize> = (0..n.div_ceil(100)).collect();
        use rand::{seq::SliceRandom, SeedableRng};
        blocks.shuffle(&mut rand::rngs::StdRng::seed_from_u64(k as u64));
        let order: Vec<usize> = blocks
            .iter()
            .flat_map(|&b| b * 100..((b + 1) * 100).min(n))
            .collect();
        let data = rec.head.data().select(ndarray::Axis(0), &order);
        rec.head = rec.head.with_data(data).unwrap();
    }
    let cfg = r.config.clone();
    let bad = run_experiment(
        &ExperimentInput {
            corpus: &shuffled,
            corpus_name: &r.corpus.name,
            manifest_sha256: None,
            systems: &System::ALL,
            config: &cfg,
            comparisons: false,
            diagnose: false,
            jobs_at_once: 1,
        },
        &mut NoHooks,
    )
    .unwrap();
    let e = check_baseline(&bad.results, &base).unwrap_err().to_string();
    assert!(e.contains("CCA regression"), "{e}");
}

#[test]
fn configurations_are_validated_also_when_read() {
    let c = SystemConfig::paper();
    assert!(c.check().is_ok());
    let json = serde_json::to_string(&c).unwrap();
    let back: SystemConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(back, c);
    for (from, to) in [
        ("\"position\":2", "\"position\":4"),
        ("\"hidden\":768", "\"hidden\":0"),
        ("\"smooth_window\":11", "\"smooth_window\":10"),
        ("\"overlap\":150", "\"overlap\":300"),
    ] {
        assert!(json.contains(from), "{from}");
        let bad = json.replacen(from, to, 1);
        let e = serde_json::from_str::<SystemConfig>(&bad)
            .unwrap_err()
            .to_string();
        assert!(!e.is_empty());
    }
    // The paper's configuration names neither a stack step nor a recurrent recipe (files
    // written before they existed read as they were); `best` has both, and they round-trip.
    assert!(!json.contains("stack_step") && !json.contains("recurrent_train"));
    let best = SystemConfig::best();
    let bjson = serde_json::to_string(&best).unwrap();
    assert!(bjson.contains("\"stack_step\":5") && bjson.contains("recurrent_train"));
    assert_eq!(serde_json::from_str::<SystemConfig>(&bjson).unwrap(), best);
    assert!(best.train_for(true).optimizer != best.train_for(false).optimizer);
    // The BLSTM nets keep a Polyak average of their parameters; the frame-wise nets do not.
    assert_eq!(best.train_for(true).weight_average, Some(0.99));
    assert_eq!(best.train_for(false).weight_average, None);
    assert!(bjson.contains("\"weight_average\":0.99"));
    // Its speaker nets start from a net trained on all speakers.
    assert!(best.pooled_init && bjson.contains("\"pooled_init\":true"));
    // A recurrent recipe with another window, loss or seed than the frame-wise one, a step
    // of 0 and a reach beyond 1000 frames are refused, naming the field.
    let mut bad = best.clone();
    bad.recurrent_train.as_mut().unwrap().window = 200;
    assert!(bad
        .check()
        .unwrap_err()
        .to_string()
        .contains("recurrent_train"));
    let mut bad = best.clone();
    bad.recurrent_train.as_mut().unwrap().seed = 1;
    assert!(bad
        .check()
        .unwrap_err()
        .to_string()
        .contains("recurrent_train"));
    let mut seeded = best.clone();
    seeded.set_seed(7);
    assert!(seeded.check().is_ok());
    assert_eq!(seeded.train_for(true).seed, 7);
    for step in [0, 51] {
        let mut bad = best.clone();
        bad.bottleneck.stack_step = step;
        let e = bad.check().unwrap_err().to_string();
        assert!(e.contains("stack_step"), "{e}");
    }
    assert_eq!(
        "dnn-blstm-bn".parse::<System>().unwrap(),
        System::DnnBlstmBn
    );
    assert!("dnn-lstm".parse::<System>().is_err());
    assert_eq!(System::DnnBn.to_string(), "dnn-bn");
}

#[test]
fn a_corpus_that_cannot_run_the_experiment_is_named() {
    let w = world();
    let cfg = tiny_config();
    let run = |corpus: &[LoadedRecording], cfg: &SystemConfig| {
        run_experiment(
            &ExperimentInput {
                corpus,
                corpus_name: "x",
                manifest_sha256: None,
                systems: &[System::DnnBlstm],
                config: cfg,
                comparisons: false,
                diagnose: false,
                jobs_at_once: 1,
            },
            &mut NoHooks,
        )
        .unwrap_err()
        .to_string()
    };
    let no_valid: Vec<LoadedRecording> = w
        .corpus
        .iter()
        .filter(|r| !(r.speaker == "spk2" && r.split == hms_corpus::Split::Valid))
        .cloned()
        .collect();
    let e = run(&no_valid, &cfg);
    assert!(
        e.contains("speaker spk2 has no validation recording"),
        "{e}"
    );
    let mut short = w.corpus.clone();
    short[0].speech = short[0].speech.slice_frames(0..200).unwrap();
    short[0].head = short[0].head.slice_frames(0..200).unwrap();
    let e = run(&short, &cfg);
    assert!(
        e.contains(&short[0].id) && e.contains("300-frame BLSTM"),
        "{e}"
    );
    let mut truth = cfg.clone();
    truth.ema = EmaInput::Truth;
    let mut no_ema = w.corpus.clone();
    no_ema[1].ema = None;
    let e = run(&no_ema, &truth);
    assert!(e.contains(&no_ema[1].id) && e.contains("no EMA"), "{e}");
}

/// The largest difference between `b`'s whole-file synthesis of `x` repeated to 40 s (so
/// that chunks complete before the end even with an inversion net's 12-s reach) and its
/// synthesis streamed in 3-s chunks fed 1 s at a time, and the whole output's largest value.
fn streamed_long(b: &SystemBundle, speaker: &str, x: &[f64], rate: u32) -> (f64, f64) {
    let mut long = Vec::new();
    while long.len() < 40 * rate as usize {
        long.extend_from_slice(x);
    }
    let whole = b
        .synthesise_with(&long, rate, speaker, &SynthOptions::whole())
        .unwrap();
    let opts = SynthOptions {
        chunk_frames: 300,
        ..SynthOptions::default()
    };
    let mut st = b.synthesiser(rate, speaker, opts).unwrap();
    let mut computed_early = false;
    for piece in long.chunks(rate as usize) {
        st.push(piece).unwrap();
        computed_early |= st.frames_done() > 0;
    }
    assert!(computed_early, "no chunk was computed before the end");
    let chunked = st.finish().unwrap();
    assert_eq!(whole.n_frames(), chunked.n_frames());
    let err = (whole.data() - chunked.data())
        .iter()
        .fold(0.0f64, |e, v| e.max(v.abs()));
    let scale = whole.data().iter().fold(0.0f64, |e, v| e.max(v.abs()));
    (err, scale)
}

#[test]
fn inverted_ema_travels_with_the_bundle_to_new_speech() {
    let w = world();
    let mut cfg = tiny_config();
    cfg.ema = EmaInput::Inversion;
    cfg.inversion = hms_articulatory::InversionConfig {
        seed: 3,
        ..hms_articulatory::InversionConfig::tiny()
    };
    let exp = train_on_world(&cfg, &[System::DnnBn]);
    let inv = exp.results.inversion.as_ref().expect("inversion scored");
    assert!(inv.test.rmse.is_finite() && inv.test.rmse > 0.0);
    assert_eq!(inv.test.channels.len(), 12);
    assert_eq!(exp.results.corpus.speech_columns, 52);
    let b = &exp.bundles[0];
    assert!(b.inversion().is_some() && b.takes_audio());
    let dir = tmp("inversion-bundle");
    b.save(&dir.join("b")).unwrap();
    assert!(dir.join("b/inversion.hmsinv").exists());
    let back = SystemBundle::load(&dir.join("b")).unwrap();
    assert_eq!(&back, b);
    // New speech: the bundle estimates the EMA itself.
    let (x, rate) = speech_of(w, "spk2_rec3");
    let m = back.synthesise(&x, rate, "spk2").unwrap();
    let r = w.corpus.iter().find(|r| r.id == "spk2_rec3").unwrap();
    let raw = back
        .predict_raw(&back.speech_features(&r.speech).unwrap(), "spk2")
        .unwrap();
    assert!(m.n_frames() >= raw.nrows());
    // Streamed in chunks of 3 s, each stage (front-end, inversion, networks) with its own
    // halo and every frame's features computed once, the output is the whole file's: float32
    // rounding only (measured 1.7e-6 of 7.1 degrees on a Zen 3; with a twentieth of the
    // inversion net's halo, 1.7e-5).
    let (err, scale) = streamed_long(&back, "spk2", &x, rate);
    assert!(err <= 1e-6 * scale.max(1.0), "{err} of {scale}");
    // The same through a feed-forward inversion net, whose reach is its context: the EMA's
    // deltas read one frame further (without that frame in the halo, the frames at every
    // seam differ).
    let mut ff = cfg.clone();
    ff.inversion.choice = hms_articulatory::NetChoice::Dnn;
    let exp_ff = train_on_world(&ff, &[System::Dnn]);
    let b_ff = &exp_ff.bundles[0];
    assert_eq!(
        b_ff.inversion().unwrap().reach(),
        Some(ff.inversion.dnn.context)
    );
    let (err, scale) = streamed_long(b_ff, "spk2", &x, rate);
    assert!(
        err <= 1e-6 * scale.max(1.0),
        "feed-forward inversion: {err} of {scale}"
    );
    // A bundle whose inversion model is damaged is refused by name.
    let f = dir.join("b/inversion.hmsinv");
    let bytes = std::fs::read(&f).unwrap();
    std::fs::write(&f, &bytes[..bytes.len() / 2]).unwrap();
    let e = SystemBundle::load(&dir.join("b")).unwrap_err().to_string();
    assert!(e.contains("inversion.hmsinv"), "{e}");
    // A system trained on measured EMA cannot take new speech, and says why.
    let mut truth = tiny_config();
    truth.ema = EmaInput::Truth;
    let exp = train_on_world(&truth, &[System::Dnn]);
    let e = exp.bundles[0]
        .synthesise(&x, rate, "spk1")
        .unwrap_err()
        .to_string();
    assert!(e.contains("measured EMA"), "{e}");
}

#[test]
fn bottleneck_taps_spread_over_more_frames_train_save_and_stream() {
    // dnn-bn with its 41 bottleneck taps 3 frames apart: the same input width as contiguous
    // taps, a reach three times as far.
    let w = world();
    let mut cfg = tiny_config();
    cfg.bottleneck.stack_step = 3;
    let exp = train_on_world(&cfg, &[System::DnnBn]);
    let b = &exp.bundles[0];
    let contiguous = bundle(System::DnnBn);
    let stack = cfg.bottleneck.stack;
    assert_eq!(
        b.pipeline().width(b.speech_columns().len()),
        contiguous.pipeline().width(b.speech_columns().len())
    );
    assert_eq!(
        b.pipeline().reach(),
        cfg.context + 3 * stack,
        "the halo of streamed synthesis follows the reach"
    );
    // The speaker net's inputs name their taps in frames.
    let names = b.speaker("spk1").unwrap().input_norm.names().to_vec();
    assert!(names.contains(&format!("bn0@-{}", 3 * stack)), "{names:?}");
    assert!(!names.contains(&"bn0@-1".to_string()));
    // Saved and loaded as it was; a contiguous bundle's manifest does not name the step
    // (bundles written before it existed read unchanged), this one's does.
    let dir = tmp("strided");
    b.save(&dir.join("s3")).unwrap();
    contiguous.save(&dir.join("s1")).unwrap();
    assert_eq!(&SystemBundle::load(&dir.join("s3")).unwrap(), b);
    let manifest = |d: &str| std::fs::read_to_string(dir.join(d).join("manifest.json")).unwrap();
    assert!(manifest("s3").contains("\"stack_step\": 3"));
    assert!(!manifest("s1").contains("stack_step"));
    // A manifest whose bottleneck entry disagrees with the configuration is refused.
    let q = dir.join("s3");
    let t = manifest("s3");
    let edited = t.replacen("\"stack_step\": 3", "\"stack_step\": 2", 1);
    assert_ne!(t, edited);
    std::fs::write(q.join("manifest.json"), edited).unwrap();
    let e = SystemBundle::load(&q).unwrap_err().to_string();
    assert!(e.contains("stack step"), "{e}");
    // A speaker net of contiguous taps does not fit the strided pipeline, and says where.
    let e = SystemBundle::new(
        b.config().clone(),
        b.speech_columns().to_vec(),
        None,
        b.pipeline().clone(),
        [(
            "spk1".to_string(),
            contiguous.speaker("spk1").unwrap().clone(),
        )]
        .into(),
        b.provenance().clone(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("bn0@-") && e.contains("where the pipeline has"),
        "{e}"
    );
    // Streamed synthesis equals the whole-file run: the halo covers the wider reach.
    let (x, rate) = speech_of(w, "spk1_rec3");
    let (err, scale) = streamed_error(b, &x, rate, 40);
    assert!(err <= 2e-6 * scale.max(1.0), "{err} of {scale}");
    // The float32 inputs built in blocks are the scored inputs normalised.
    let r = w.corpus.iter().find(|r| r.id == "spk1_rec3").unwrap();
    let m1 = b.speaker("spk1").unwrap();
    assert_eq!(
        b.pipeline().inputs_f32(&r.speech, &m1.input_norm).unwrap(),
        m1.input_norm
            .apply_f32(&b.pipeline().inputs(&r.speech).unwrap())
            .unwrap()
    );
}

#[test]
fn blstm_nets_train_with_their_own_recipe_when_one_is_given() {
    let mut cfg = tiny_config();
    let mut r = cfg.train;
    r.optimizer = hms_nets::Optimizer::adam();
    r.schedule.lr = 0.00123;
    r.schedule.max_epochs = 2;
    r.patience = None;
    cfg.recurrent_train = Some(r);
    cfg.check().unwrap();
    let exp = train_on_world(&cfg, &[System::Dnn, System::DnnBlstm]);
    let nets: Vec<_> = exp
        .results
        .systems
        .iter()
        .flat_map(|e| &e.speakers)
        .filter_map(|s| s.net.as_ref())
        .collect();
    let blstm: Vec<_> = nets.iter().filter(|n| n.layout.is_recurrent()).collect();
    let frame: Vec<_> = nets.iter().filter(|n| !n.layout.is_recurrent()).collect();
    assert!(!blstm.is_empty() && !frame.is_empty());
    for n in blstm {
        assert_eq!(n.report.epochs.len(), 2, "{}", n.name);
        assert!(
            n.report.epochs.iter().all(|e| e.lr == 0.00123),
            "{}",
            n.name
        );
    }
    for n in frame {
        assert!(
            n.report
                .epochs
                .iter()
                .all(|e| e.lr == cfg.train.schedule.lr),
            "{}",
            n.name
        );
    }
}

#[test]
fn networks_over_a_linear_map_train_on_its_residual_save_it_and_stream() {
    let w = world();
    let mut cfg = tiny_config();
    cfg.linear_base = true;
    // The paper's configuration does not name the option (configurations and bundles
    // written before it existed read unchanged); this one does.
    assert!(!serde_json::to_string(&tiny_config())
        .unwrap()
        .contains("linear_base"));
    assert!(serde_json::to_string(&cfg)
        .unwrap()
        .contains("\"linear_base\":true"));
    let exp = run_experiment(
        &ExperimentInput {
            corpus: &w.corpus,
            corpus_name: "tiny",
            manifest_sha256: None,
            systems: &[System::Dnn, System::DnnBlstm],
            config: &cfg,
            comparisons: true,
            diagnose: true,
            jobs_at_once: 1,
        },
        &mut NoHooks,
    )
    .unwrap();
    // The diagnostics run with a map under the network (they take it as their +-1 s
    // reference rather than fitting it again).
    let d = exp.results.system(System::DnnBlstm).unwrap().speakers[0]
        .diagnostics
        .clone()
        .unwrap();
    assert_eq!(d.linear.len(), 2);
    assert_eq!(d.linear[1].reach, 100);
    let sum: f64 = d.linear[1].valid_column_loss.iter().sum();
    assert!((sum - d.linear[1].valid_loss).abs() < 1e-9 * sum);
    // The networks start with an output layer of zeros, so the untrained controls are the
    // map alone, and the map is a +-1 s ridge map with the conditioning penalty (fitted to
    // z-scored targets, which a ridge map with an unpenalised bias follows exactly): the
    // same raw motion as that map fitted to the angles in degrees.
    let map_of = |spk: &str| {
        let train: Vec<_> = w
            .corpus
            .iter()
            .filter(|r| r.speaker == spk && r.split == hms_corpus::Split::Train)
            .map(|r| (&r.speech, &r.head))
            .collect();
        hms_system::LinearMap::fit(&train, 100, 10).unwrap()
    };
    let controls: Vec<_> = exp
        .motion
        .iter()
        .filter(|m| m.entry.ends_with("(untrained)"))
        .collect();
    assert!(!controls.is_empty());
    for m in controls {
        let r = w.corpus.iter().find(|r| r.id == m.recording).unwrap();
        let want = map_of(&m.speaker).predict(&r.speech).unwrap();
        let err = (&m.raw - &want).iter().fold(0.0f64, |e, v| e.max(v.abs()));
        assert!(err < 1e-6, "{} {}: {err}", m.entry, m.recording);
    }
    // The +-1 s baseline chose its penalty from the grid on the validation recordings.
    let ridge = exp
        .results
        .baselines
        .iter()
        .find(|b| b.name == hms_system::experiment::linear_name(100))
        .unwrap();
    for s in &ridge.speakers {
        let p = s.ridge.expect("a chosen penalty");
        assert!([1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0].contains(&p), "{p}");
    }
    // The networks are trained on the map's residual: the same network (same seed, same
    // order of updates) has a lower training loss in its first epoch than on the targets
    // themselves, as the map explains part of them. (Not the validation loss: on this tiny
    // corpus the map's 1,000-odd coefficients per column over-fit 2,400 training frames and
    // the residual is larger on the validation recording than the targets.)
    for e in &exp.results.systems {
        let plain = w
            .exp
            .results
            .systems
            .iter()
            .find(|p| p.name == e.name)
            .unwrap();
        for (s, p) in e.speakers.iter().zip(&plain.speakers) {
            let (s, p) = (
                &s.net.as_ref().unwrap().report,
                &p.net.as_ref().unwrap().report,
            );
            let (a, b) = (s.epochs[0].train_loss, p.epochs[0].train_loss);
            assert!(a < 0.9 * b, "{}: {a} over the map, {b} alone", e.name);
        }
    }
    let r = w.corpus.iter().find(|r| r.id == "spk1_rec3").unwrap();
    for b in &exp.bundles {
        let m = b.speaker("spk1").unwrap();
        let l = m.linear.as_ref().unwrap();
        assert_eq!(l.reach_frames(), hms_system::format::LINEAR_BASE_REACH);
        assert_eq!(l.input_names(), b.speech_columns());
        // The prediction is the network's plus the map's, de-normalised: without the map,
        // the difference is the map's z-scored prediction times the targets' deviations.
        let with = b.predict_raw(&r.speech, "spk1").unwrap();
        let alone = SpeakerModel {
            linear: None,
            ..m.clone()
        }
        .predict(&b.pipeline().inputs(&r.speech).unwrap(), &r.speech)
        .unwrap();
        let lin = l.predict(&r.speech).unwrap();
        let std = m.output_norm.std();
        let mut err = 0.0f64;
        for t in 0..with.nrows() {
            for j in 0..3 {
                err = err.max((with[[t, j]] - alone[[t, j]] - lin[[t, j]] * std[j]).abs());
            }
        }
        assert!(err < 1e-9, "{}: {err}", b.system());
        // The network alone is a residual: far from the whole prediction (the map carries
        // most of it), not a copy of it.
        let gap = (&with - &alone).iter().fold(0.0f64, |e, v| e.max(v.abs()));
        assert!(gap > 1e-3, "{}: {gap}", b.system());
        // Saved beside the network and loaded as it was.
        let dir = tmp(&format!("linear-{}", b.system()));
        let q = dir.join("b");
        b.save(&q).unwrap();
        assert!(q.join("linear-spk1.hmslin").is_file());
        assert_eq!(&SystemBundle::load(&q).unwrap(), b);
        // Streamed synthesis equals the whole-file run: the halo covers the map's +-1 s.
        let (x, rate) = speech_of(w, "spk1_rec3");
        let (err, scale) = streamed_error(b, &x, rate, 40);
        assert!(
            err <= 2e-6 * scale.max(1.0),
            "{}: {err} of {scale}",
            b.system()
        );
    }
    // Damage is named: a truncated map file, a manifest whose configuration no longer asks
    // for the maps, and one that has lost a speaker's map.
    let b = &exp.bundles[1];
    let dir = tmp("linear-damage");
    let damaged = |name: &str, f: &dyn Fn(&Path)| damaged_load(b, &dir.join(name), f);
    // A map file replaced by other bytes, with the manifest's size and SHA-256 updated to
    // match (so that the map's own decoder has to refuse it).
    let replace = |q: &Path, bytes: &[u8]| {
        use sha2::Digest;
        std::fs::write(q.join("linear-spk2.hmslin"), bytes).unwrap();
        let m = q.join("manifest.json");
        let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&m).unwrap()).unwrap();
        let entry = &mut v["speakers"]["spk2"]["linear"];
        entry["bytes"] = bytes.len().into();
        entry["sha256"] = sha2::Sha256::digest(bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect::<String>()
            .into();
        std::fs::write(&m, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
    };
    let map = b.speaker("spk2").unwrap().linear.as_ref().unwrap();
    let bytes = map.to_bytes().unwrap();
    let e = damaged("truncated", &|q| replace(q, &bytes[..bytes.len() - 8]));
    assert!(
        e.contains("linear-spk2.hmslin") && e.contains("truncated or corrupt"),
        "{e}"
    );
    // A valid map of 2 columns where the network has 9.
    let r = w.corpus.iter().find(|r| r.id == "spk2_rec1").unwrap();
    let y = ndarray::Array2::<f64>::from_shape_fn((r.speech.n_frames(), 2), |(t, j)| {
        ((t * (j + 1)) as f64 * 0.01).sin()
    });
    let two = hms_system::LinearMap::fit_targets(&[(&r.speech, y.view())], 100, 10)
        .unwrap()
        .to_bytes()
        .unwrap();
    let e = damaged("two-columns", &|q| replace(q, &two));
    assert!(
        e.contains("linear-spk2.hmslin") && e.contains("predicts 2 columns, the network 9"),
        "{e}"
    );
    let e = damaged("flag", &|q| {
        edit_manifest(q, "\"linear_base\": true", "\"linear_base\": false")
    });
    assert!(e.contains("field `linear`") && e.contains("spk1"), "{e}");
    let e = damaged("lost", &|q| {
        let m = q.join("manifest.json");
        let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&m).unwrap()).unwrap();
        v["speakers"]["spk2"]
            .as_object_mut()
            .unwrap()
            .remove("linear");
        std::fs::write(&m, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
    });
    assert!(e.contains("spk2") && e.contains("no linear map"), "{e}");
    // A bundle built in code must agree with its configuration too.
    let e = SystemBundle::new(
        tiny_config(),
        b.speech_columns().to_vec(),
        None,
        b.pipeline().clone(),
        [("spk1".to_string(), b.speaker("spk1").unwrap().clone())].into(),
        b.provenance().clone(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("linear_base is false"), "{e}");
}

#[test]
fn networks_trained_on_the_angles_alone_have_three_outputs_and_synthesise() {
    let w = world();
    let mut cfg = tiny_config();
    cfg.angle_targets = true;
    assert!(serde_json::to_string(&cfg)
        .unwrap()
        .contains("\"angle_targets\":true"));
    let exp = train_on_world(&cfg, &[System::DnnBlstm]);
    let b = &exp.bundles[0];
    let m = b.speaker("spk1").unwrap();
    assert_eq!(m.net.config().output(), 3);
    assert_eq!(m.output_norm.names(), ["pitch", "yaw", "roll"]);
    // The loss is over the angles only: below the 9-column loss of the same net and seed
    // (the 6 delta columns add about 1 each at the start).
    let plain = w.exp.results.system(System::DnnBlstm).unwrap();
    let ours = exp.results.system(System::DnnBlstm).unwrap();
    for (a, p) in ours.speakers.iter().zip(&plain.speakers) {
        let (a, p) = (
            a.net.as_ref().unwrap().report.initial_valid_loss,
            p.net.as_ref().unwrap().report.initial_valid_loss,
        );
        assert!(a < p - 3.0, "{a} against {p}");
    }
    let dir = tmp("angles");
    b.save(&dir.join("b")).unwrap();
    assert_eq!(&SystemBundle::load(&dir.join("b")).unwrap(), b);
    let (x, rate) = speech_of(w, "spk1_rec3");
    let (err, scale) = streamed_error(b, &x, rate, 100);
    assert!(
        err <= 2e-6 * scale.max(1.0) && scale > 0.0,
        "{err} of {scale}"
    );
    // A bundle whose configuration no longer says so does not fit its networks.
    let q = dir.join("b");
    edit_manifest(&q, "\"angle_targets\": true", "\"angle_targets\": false");
    let e = SystemBundle::load(&q).unwrap_err().to_string();
    assert!(e.contains("layout"), "{e}");
}

#[test]
fn early_stopping_on_the_validation_local_cca_keeps_the_best_scoring_epoch() {
    // With `select_on_local_cca` the speaker nets' kept epoch is the one whose validation
    // recordings score best, and the score watched is the one the report gives: the kept
    // epoch's score equals the reported validation local CCA after post-processing.
    let mut cfg = tiny_config();
    cfg.selection = Selection::LocalCca;
    cfg.train.schedule.max_epochs = 4;
    cfg.train.patience = Some(2);
    cfg.blstm_inference = hms_system::BlstmInference::Whole;
    let exp = train_on_world(&cfg, &[System::Dnn, System::DnnBlstm]);
    for s in [System::Dnn, System::DnnBlstm] {
        for spk in &exp.results.system(s).unwrap().speakers {
            let net = spk.net.as_ref().unwrap();
            let scores = &net.valid_scores;
            assert_eq!(scores.len(), net.report.epochs.len() + 1, "{s}");
            let kept = scores[net.report.best_epoch];
            assert!(scores.iter().all(|&v| v <= kept), "{s}: {scores:?}");
            let reported = spk.valid_mean.as_ref().unwrap().local_cca_post;
            assert!((kept - reported).abs() < 1e-9, "{s}: {kept} vs {reported}");
        }
    }
    // With the inference chosen on validation too (whole recording or windows), it is chosen
    // by the same score: the reported score is the best candidate's, at least the kept
    // epoch's (scored with the first candidate).
    cfg.blstm_inference = hms_system::BlstmInference::Auto { overlap: 10 };
    let exp = train_on_world(&cfg, &[System::DnnBlstm]);
    for spk in &exp.results.system(System::DnnBlstm).unwrap().speakers {
        let net = spk.net.as_ref().unwrap();
        let kept = net.valid_scores[net.report.best_epoch];
        let reported = spk.valid_mean.as_ref().unwrap().local_cca_post;
        let choice = spk.inference.as_ref().unwrap();
        assert_eq!(choice.candidates.len(), 2);
        assert!(reported >= kept - 1e-9, "{kept} vs {reported}");
        if choice.chosen == choice.candidates[0].0 {
            assert!((kept - reported).abs() < 1e-9, "{kept} vs {reported}");
        }
    }
    // The loss-watching run records no scores; the setting survives a round trip and is left
    // out of the serialised form when off.
    let plain = world();
    let spk = &plain.exp.results.system(System::Dnn).unwrap().speakers[0];
    assert!(spk.net.as_ref().unwrap().valid_scores.is_empty());
    let back: SystemConfig = serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap();
    assert_eq!(back.selection, Selection::LocalCca);
    let json = serde_json::to_string(&tiny_config()).unwrap();
    assert!(!json.contains("selection"), "{json}");
}

/// A step store in memory that records which steps each run found stored.
#[derive(Default)]
struct MemoryStore {
    steps: std::collections::HashMap<hms_system::experiment::StepKey, Vec<u8>>,
    reused: Vec<(String, bool)>,
    retrained: Vec<String>,
}

impl hms_system::experiment::Hooks for MemoryStore {
    fn event(&mut self, event: hms_system::experiment::Event<'_>) {
        if let hms_system::experiment::Event::StepStarted {
            step,
            reused,
            trains,
            ..
        } = event
        {
            // A step trains a network exactly when its result is not reused, except the
            // closed-form linear maps.
            assert_eq!(trains, !reused && !step.starts_with("linear/"), "{step}");
            self.reused.push((step.to_string(), reused));
        }
        if let hms_system::experiment::Event::Retrains { step } = event {
            // Only a step announced as reused can turn out to train after all (with two
            // jobs at once, another job's step may have been announced since).
            let last = self
                .reused
                .iter_mut()
                .rev()
                .find(|(n, _)| n == step)
                .expect("announced first");
            assert!(last.1, "{step} was not announced as reused");
            last.1 = false;
            self.retrained.push(step.to_string());
        }
    }
    fn load_step(&mut self, key: &hms_system::experiment::StepKey) -> Option<Vec<u8>> {
        self.steps.get(key).cloned()
    }
    fn save_step(
        &mut self,
        key: &hms_system::experiment::StepKey,
        bytes: &[u8],
    ) -> hms_system::Result<()> {
        self.steps.insert(key.clone(), bytes.to_vec());
        Ok(())
    }
}

/// Runs `dnn` and `dnn-blstm` with `cfg` over `store` and returns, per step name prefix
/// (`dnn/`, `dnn-blstm/`), whether every one of its steps was reused, and the run.
fn run_stored(cfg: &SystemConfig, store: &mut MemoryStore) -> (bool, bool, Experiment) {
    store.reused.clear();
    let exp = run_on_world(cfg, &[System::Dnn, System::DnnBlstm], false, store);
    let all = |prefix: &str| {
        let of: Vec<bool> = store
            .reused
            .iter()
            .filter(|(n, _)| n.starts_with(prefix))
            .map(|&(_, r)| r)
            .collect();
        assert!(!of.is_empty(), "no {prefix} steps in {:?}", store.reused);
        assert!(
            of.iter().all(|&r| r == of[0]),
            "{prefix}: {:?}",
            store.reused
        );
        of[0]
    };
    (all("dnn/"), all("dnn-blstm/"), exp)
}

#[test]
fn a_damaged_stored_step_is_trained_again_and_said_so() {
    // Every stored step cut short: the next run announces each as reused, finds it
    // unreadable, says it trains it again, and gets the first run's results.
    let cfg = tiny_config();
    let mut store = MemoryStore::default();
    let first = run_on_world(&cfg, &[System::Dnn], false, &mut store);
    for bytes in store.steps.values_mut() {
        bytes.truncate(bytes.len() / 2);
    }
    store.reused.clear();
    let again = run_on_world(&cfg, &[System::Dnn], false, &mut store);
    assert!(!store.retrained.is_empty());
    assert!(
        store.reused.iter().all(|&(_, r)| !r),
        "nothing is reused: {:?}",
        store.reused
    );
    let (a, b) = (
        first.results.system(System::Dnn).unwrap(),
        again.results.system(System::Dnn).unwrap(),
    );
    for (x, y) in a.speakers.iter().zip(&b.speakers) {
        assert_eq!(x.mean, y.mean);
        assert!(!y.net.as_ref().unwrap().reused);
    }
}

#[test]
fn stored_speaker_steps_are_reused_across_settings_they_do_not_read() {
    let mut store = MemoryStore::default();
    let a = tiny_config();
    let (dnn, blstm, _) = run_stored(&a, &mut store);
    assert!(!dnn && !blstm);
    let dnn_scores = |e: &Experiment| {
        e.results.system(System::Dnn).unwrap().speakers[0]
            .mean
            .local_cca_post
    };
    // BLSTM-only settings, a bottleneck setting and the recipe's name: the dnn nets come
    // from the store (with the same scores), the BLSTM nets are trained afresh.
    let mut b = a.clone();
    let mut r = b.train;
    r.optimizer = hms_nets::Optimizer::adam();
    r.schedule.lr = 0.00123;
    b.recurrent_train = Some(r);
    b.forget_bias = Some(1.0);
    b.cells = 6;
    b.bottleneck.stack_step = 3;
    b.recipe = hms_system::Recipe::Best;
    b.check().unwrap();
    let (dnn, blstm, exp_b) = run_stored(&b, &mut store);
    assert!(dnn && !blstm, "dnn reused {dnn}, dnn-blstm reused {blstm}");
    let (_, _, exp_a) = run_stored(&a, &mut store);
    assert_eq!(dnn_scores(&exp_a), dnn_scores(&exp_b));
    // The frame-wise recipe is read by the dnn nets, and by the BLSTM nets only when they
    // have no recipe of their own.
    let mut c = a.clone();
    c.train.schedule.lr *= 2.0;
    let (dnn, blstm, _) = run_stored(&c, &mut store);
    assert!(!dnn && !blstm, "dnn reused {dnn}, dnn-blstm reused {blstm}");
    // (Another lr than `c`'s, whose dnn nets would be reused.)
    let mut d = b.clone();
    d.train.schedule.lr *= 3.0;
    let (dnn, blstm, _) = run_stored(&d, &mut store);
    assert!(!dnn && blstm, "dnn reused {dnn}, dnn-blstm reused {blstm}");
    // A BLSTM recipe equal to the frame-wise one trains as no BLSTM recipe does.
    let mut same = c.clone();
    same.recurrent_train = Some(same.train);
    let (dnn, blstm, _) = run_stored(&same, &mut store);
    assert!(dnn && blstm, "dnn reused {dnn}, dnn-blstm reused {blstm}");
    // The seed is read by both.
    let mut e = b.clone();
    e.set_seed(99);
    let (dnn, blstm, _) = run_stored(&e, &mut store);
    assert!(!dnn && !blstm, "dnn reused {dnn}, dnn-blstm reused {blstm}");
}

#[test]
fn early_stopping_on_the_angle_loss_keeps_the_epoch_with_the_best_angles() {
    // With `select_on_angle_loss` the kept epoch is the one whose validation loss over the
    // three angle columns is lowest, and that loss is the one the diagnostics measure per
    // column on the kept net.
    let mut cfg = tiny_config();
    cfg.selection = Selection::AngleLoss;
    cfg.train.schedule.max_epochs = 4;
    cfg.train.patience = Some(2);
    cfg.blstm_inference = hms_system::BlstmInference::Whole;
    cfg.check().unwrap();
    let exp = run_on_world(&cfg, &[System::Dnn, System::DnnBlstm], true, &mut NoHooks);
    for s in [System::Dnn, System::DnnBlstm] {
        for spk in &exp.results.system(s).unwrap().speakers {
            let net = spk.net.as_ref().unwrap();
            let scores = &net.valid_scores;
            assert_eq!(scores.len(), net.report.epochs.len() + 1, "{s}");
            let kept = scores[net.report.best_epoch];
            assert!(scores.iter().all(|&v| v <= kept), "{s}: {scores:?}");
            let columns = &spk.diagnostics.as_ref().unwrap().valid_column_loss;
            assert_eq!(columns.len(), 9, "{s}");
            let angles: f64 = columns[..3].iter().sum();
            assert!(
                (kept + angles).abs() < 1e-6 * angles,
                "{s}: kept score {kept}, angle loss {angles}"
            );
            // The loss over all columns is the larger figure (the deltas add to it).
            let total: f64 = columns.iter().sum();
            assert!(total > angles + 1e-3, "{s}: {total} vs {angles}");
        }
    }
    // The setting survives a round trip and is left out of the serialised form when off.
    let back: SystemConfig = serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap();
    assert_eq!(back.selection, Selection::AngleLoss);
    let json = serde_json::to_string(&tiny_config()).unwrap();
    assert!(!json.contains("selection"), "{json}");
}

#[test]
fn the_common_epoch_pools_the_speakers_validation_and_a_rerun_keeps_it() {
    // Hand-made curves: the epochs all speakers ran are 0..=2, their mean losses
    // 10, 9.25, 8.8, so epoch 2 (the longer curve's epoch 3 is not shared).
    let exp = &world().exp;
    let mut e = exp.results.system(System::Dnn).unwrap().clone();
    assert!(e.speakers.len() >= 2);
    let curve = |r: &mut hms_nets::TrainReport, losses: &[f64]| {
        let template = r.epochs[0].clone();
        r.initial_valid_loss = losses[0];
        r.epochs = losses[1..]
            .iter()
            .enumerate()
            .map(|(k, &v)| hms_nets::EpochReport {
                epoch: k + 1,
                valid_loss: v,
                ..template.clone()
            })
            .collect();
    };
    for (k, s) in e.speakers.iter_mut().enumerate() {
        let r = &mut s.net.as_mut().unwrap().report;
        match k {
            0 => curve(r, &[10.0, 9.0, 8.0, 7.0]),
            _ => curve(r, &[10.0, 9.5, 9.6]),
        }
    }
    let (epoch, mean) = e.common_epoch().unwrap();
    assert_eq!(epoch, 2);
    let expect = (8.0 + 9.6 * (e.speakers.len() - 1) as f64) / e.speakers.len() as f64;
    assert!((mean - expect).abs() < 1e-12, "{mean} vs {expect}");
    // A baseline has no networks.
    assert_eq!(exp.results.baselines[0].common_epoch(), None);

    // A run of the common epoch's length that keeps its last epoch retraces every speaker's
    // curve up to it: the same validation losses, epoch by epoch.
    let mut cfg = tiny_config();
    cfg.train.schedule.max_epochs = 4;
    cfg.train.patience = Some(1);
    let first = train_on_world(&cfg, &[System::DnnBlstm]);
    let entry = first.results.system(System::DnnBlstm).unwrap();
    let (epoch, _) = entry.common_epoch().unwrap();
    assert!(epoch >= 1, "the tiny nets learn: {epoch}");
    cfg.train.schedule.max_epochs = epoch;
    cfg.train.patience = None;
    cfg.train.keep_last = true;
    let again = train_on_world(&cfg, &[System::DnnBlstm]);
    for (a, b) in entry
        .speakers
        .iter()
        .zip(&again.results.system(System::DnnBlstm).unwrap().speakers)
    {
        let (ra, rb) = (
            &a.net.as_ref().unwrap().report,
            &b.net.as_ref().unwrap().report,
        );
        assert_eq!(rb.best_epoch, epoch);
        for k in 0..epoch {
            assert_eq!(
                ra.epochs[k].valid_loss,
                rb.epochs[k].valid_loss,
                "epoch {}",
                k + 1
            );
        }
        if ra.best_epoch == epoch {
            assert_eq!(a.mean, b.mean);
        }
    }
}

#[test]
fn keep_common_trains_every_speaker_for_the_pooled_epoch_of_a_plain_first_pass() {
    // A plain run, then a common-epoch run over the same store: its first pass is the plain
    // run's steps (all reused), its second trains every speaker for the epoch the plain
    // curves choose together, exactly as a run given that schedule by hand does (whose
    // steps it shares).
    let mut cfg = tiny_config();
    cfg.train.schedule.max_epochs = 4;
    cfg.train.patience = Some(1);
    let systems = [System::Dnn, System::DnnBlstm];
    let mut store = MemoryStore::default();
    let plain = run_on_world(&cfg, &systems, false, &mut store);
    let mut common_cfg = cfg.clone();
    common_cfg.selection = Selection::CommonEpoch;
    store.reused.clear();
    let common = run_on_world(&common_cfg, &systems, false, &mut store);
    let common_reused = store.reused.clone();
    for (k, &system) in systems.iter().enumerate() {
        let p = plain.results.system(system).unwrap();
        let c = common.results.system(system).unwrap();
        let (epoch, loss) = p.common_epoch().unwrap();
        assert!(epoch >= 1, "{system}: the tiny nets learn ({epoch})");
        assert_eq!(c.common_epoch_kept, Some((epoch, loss)), "{system}");
        // Passes in order: every speaker's first-pass step was stored, none of the second.
        let passes: Vec<bool> = common_reused
            .iter()
            .filter(|(n, _)| n.starts_with(&format!("{system}/")))
            .map(|&(_, r)| r)
            .collect();
        let n = p.speakers.len();
        assert_eq!(passes.len(), 2 * n, "{system}: {common_reused:?}");
        assert!(passes[..n].iter().all(|&r| r), "{system}: {passes:?}");
        assert!(passes[n..].iter().all(|&r| !r), "{system}: {passes:?}");
        for (a, b) in p.speakers.iter().zip(&c.speakers) {
            let (ra, rb) = (
                &a.net.as_ref().unwrap().report,
                &b.net.as_ref().unwrap().report,
            );
            assert_eq!((rb.best_epoch, rb.epochs.len()), (epoch, epoch), "{system}");
            for j in 0..epoch {
                assert_eq!(ra.epochs[j].valid_loss, rb.epochs[j].valid_loss, "{system}");
            }
        }
        let b = &common.bundles[k];
        assert!(b.provenance().best_epochs.values().all(|&e| e == epoch));
        assert!(b.provenance().notes["common_epoch"].contains(&format!("epoch {epoch}")));
        // By hand: the same nets, from the same stored steps.
        store.reused.clear();
        let manual = run_on_world(
            &cfg.at_common_epoch(system, epoch),
            &[system],
            false,
            &mut store,
        );
        assert!(store.reused.iter().all(|&(_, r)| r), "{:?}", store.reused);
        let m = manual.results.system(system).unwrap();
        for (a, b) in m.speakers.iter().zip(&c.speakers) {
            assert_eq!(a.mean, b.mean, "{system}");
        }
    }
    // The mode is recorded, refused with a second way of choosing the epoch, and left out
    // of the serialised form when off.
    let back: SystemConfig =
        serde_json::from_str(&serde_json::to_string(&common_cfg).unwrap()).unwrap();
    assert_eq!(back.selection, Selection::CommonEpoch);
    let mut fixed = common_cfg;
    fixed.train.keep_last = true;
    fixed.train.patience = None;
    let e = fixed.check().unwrap_err().to_string();
    assert!(e.contains("keep_last"), "{e}");
    assert!(!serde_json::to_string(&cfg).unwrap().contains("selection"));
}

/// `cfg` serialised with the flags `flags` set to true, as configurations were written before
/// [`Selection`] replaced them.
fn with_old_flags(cfg: &SystemConfig, flags: &[&str]) -> String {
    let mut v = serde_json::to_value(cfg).unwrap();
    for f in flags {
        v[*f] = serde_json::Value::Bool(true);
    }
    v.to_string()
}

#[test]
fn configurations_written_with_the_old_selection_flags_still_read() {
    let cfg = tiny_config();
    for (flag, want) in [
        ("select_on_angle_loss", Selection::AngleLoss),
        ("select_on_local_cca", Selection::LocalCca),
        ("common_epoch", Selection::CommonEpoch),
    ] {
        let back: SystemConfig = serde_json::from_str(&with_old_flags(&cfg, &[flag])).unwrap();
        assert_eq!(back.selection, want, "{flag}");
        // Written back in the new form only.
        let json = serde_json::to_string(&back).unwrap();
        assert!(!json.contains(flag), "{json}");
        assert!(
            json.contains(&format!("\"selection\":\"{want}\"")),
            "{json}"
        );
    }
    // Two ways of choosing the training length are refused, naming both.
    let e = serde_json::from_str::<SystemConfig>(&with_old_flags(
        &cfg,
        &["common_epoch", "select_on_angle_loss"],
    ))
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("common_epoch") && e.contains("select_on_angle_loss"),
        "{e}"
    );
    let mut local = cfg.clone();
    local.selection = Selection::LocalCca;
    let e = serde_json::from_str::<SystemConfig>(&with_old_flags(&local, &["common_epoch"]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("common_epoch") && e.contains("local-cca"), "{e}");
    // The flags at false (as a writer that spelled out its defaults would) change nothing.
    let mut v = serde_json::to_value(&cfg).unwrap();
    v["common_epoch"] = serde_json::Value::Bool(false);
    let back: SystemConfig = serde_json::from_value(v).unwrap();
    assert_eq!(back, cfg);
}

#[test]
fn the_recipe_is_the_preset_the_whole_configuration_equals() {
    use hms_system::Recipe;
    for r in Recipe::PRESETS {
        let mut c = r.config().unwrap();
        assert_eq!(c.matching_recipe(), r);
        // The seed and the articulatory input are the run's, not the recipe's.
        c.set_seed(7);
        c.ema = EmaInput::None;
        assert_eq!(c.matching_recipe(), r);
        // Whatever the field says: a change anywhere makes it custom, and undoing it makes it
        // the preset again.
        c.recipe = Recipe::Custom;
        assert_eq!(c.matching_recipe(), r);
        c.post.smooth_window = 7;
        assert_eq!(c.matching_recipe(), Recipe::Custom, "{r}");
        c.post.smooth_window = r.config().unwrap().post.smooth_window;
        c.cells += 1;
        assert_eq!(c.matching_recipe(), Recipe::Custom, "{r}");
    }
    assert!(Recipe::Custom.config().is_none());
    // A seed that differs between the recipes of one configuration is a change too.
    let mut c = SystemConfig::paper();
    c.inversion.seed = 1;
    assert_eq!(c.matching_recipe(), Recipe::Custom);
}

#[test]
fn pooled_init_starts_every_speaker_net_from_one_net_trained_on_all_speakers() {
    // The pooled net is trained on every speaker's training recordings and validated on all
    // their validation recordings; each speaker net starts from it, so its epoch-0 validation
    // loss is the pooled net's loss on that speaker's recordings, and those losses, weighted
    // by the speakers' validation frames, make up the pooled net's own kept validation loss.
    let mut cfg = tiny_config();
    cfg.train.schedule.max_epochs = 3;
    let systems = [System::Dnn, System::DnnBlstm];
    let mut store = MemoryStore::default();
    let plain = run_on_world(&cfg, &systems, false, &mut store);
    let mut pooled_cfg = cfg.clone();
    pooled_cfg.pooled_init = true;
    store.reused.clear();
    let pooled = run_on_world(&pooled_cfg, &systems, false, &mut store);
    // No step of the plain run serves the pooled one: its speaker nets start elsewhere.
    assert!(store.reused.iter().all(|&(_, r)| !r), "{:?}", store.reused);
    let corpus = &world().corpus;
    let frames = |spk: &str, split: hms_corpus::Split| -> usize {
        corpus
            .iter()
            .filter(|r| r.speaker == spk && r.split == split)
            .map(|r| r.head.n_frames())
            .sum()
    };
    for &system in &systems {
        let p = plain.results.system(system).unwrap();
        let e = pooled.results.system(system).unwrap();
        assert!(p.pooled.is_none(), "{system}");
        let net = e.pooled.as_ref().expect("the pooled net is reported");
        assert_eq!(net.name, format!("{system}/pooled"));
        let train: usize = e
            .speakers
            .iter()
            .map(|s| s.net.as_ref().unwrap().train_frames)
            .sum();
        assert_eq!(net.train_frames, train, "{system}: all speakers' frames");
        let (mut sum, mut n) = (0.0, 0usize);
        for (a, b) in p.speakers.iter().zip(&e.speakers) {
            let (ra, rb) = (
                &a.net.as_ref().unwrap().report,
                &b.net.as_ref().unwrap().report,
            );
            // Not the seeded initialisation the plain run starts from.
            assert_ne!(ra.initial_valid_loss, rb.initial_valid_loss, "{system}");
            let v = frames(&b.speaker, hms_corpus::Split::Valid);
            sum += rb.initial_valid_loss * v as f64;
            n += v;
        }
        let kept = net.report.best_valid_loss;
        let weighted = sum / n as f64;
        assert!(
            (weighted - kept).abs() <= 1e-9 * kept.abs(),
            "{system}: speaker nets start at {weighted}, the pooled net was kept at {kept}"
        );
    }
    // The bundle keeps the pooled net as a model of its own, used when no speaker is named;
    // a bundle without one needs a speaker, and says which.
    for (b, bp) in plain.bundles.iter().zip(&pooled.bundles) {
        assert!(b.pooled().is_none());
        let e = b.default_speaker().unwrap_err().to_string();
        assert!(e.contains("2 speakers") && e.contains("spk1, spk2"), "{e}");
        assert_eq!(bp.default_speaker().unwrap(), SystemBundle::POOLED);
        let m = bp.pooled().expect("a pooled model");
        assert_eq!(bp.speaker(SystemBundle::POOLED).unwrap(), m);
        // Its statistics are all the speakers' together: not any one speaker's.
        for spk in bp.speakers() {
            let s = bp.speaker(spk).unwrap();
            assert_ne!(m.rescaler.train_std(), s.rescaler.train_std(), "{spk}");
            assert_ne!(m.output_norm, s.output_norm, "{spk}");
        }
        let dir = tmp(&format!("pooled-{}", bp.system()));
        bp.save(&dir).unwrap();
        assert_eq!(&SystemBundle::load(&dir).unwrap(), bp);
        let only = SystemBundle::load_default(&dir).unwrap();
        assert!(only.speakers().is_empty());
        assert_eq!(only.pooled(), bp.pooled());
        assert!(dir.join("pooled.hmsnet").is_file());
        let x: Vec<f64> = (0..16_000)
            .map(|i| (i as f64 * 0.013).sin() * 0.3)
            .collect();
        let whole = bp.synthesise(&x, 16_000, SystemBundle::POOLED).unwrap();
        let alone = only
            .synthesise(&x, 16_000, only.default_speaker().unwrap())
            .unwrap();
        assert_eq!(whole.data(), alone.data());
        let spk1 = bp.synthesise(&x, 16_000, "spk1").unwrap();
        assert_ne!(whole.data(), spk1.data());
        // The pooled model has an alive model of its own (every speaker's recordings), kept
        // as pooled-alive.json and loaded with it: the same seed gives the same motion from
        // the full bundle and from the pooled model alone, and it moves the head in pauses.
        let alive = bp
            .alive(SystemBundle::POOLED)
            .expect("a pooled alive model");
        assert!(dir.join("pooled-alive.json").is_file());
        assert_eq!(only.alive(SystemBundle::POOLED), Some(alive));
        assert_ne!(bp.alive("spk1"), Some(alive));
        assert!(
            alive.angles().iter().all(|a| a.sigma_pause > 0.0),
            "{alive:?}"
        );
        // A second of tone, a second of silence, twice.
        let gapped: Vec<f64> = (0..64_000)
            .map(|i| {
                if (i / 16_000) % 2 == 0 {
                    (i as f64 * 0.013).sin() * 0.3
                } else {
                    0.0
                }
            })
            .collect();
        let lively = |b: &SystemBundle, k: f64, seed: u64| {
            b.synthesise_with(
                &gapped,
                16_000,
                SystemBundle::POOLED,
                &SynthOptions {
                    alive: k,
                    alive_seed: seed,
                    ..SynthOptions::default()
                },
            )
            .unwrap()
            .into_data()
        };
        let a = lively(bp, 1.0, 3);
        assert_eq!(a, lively(&only, 1.0, 3));
        assert_ne!(a, lively(bp, 1.0, 4));
        let still = lively(bp, 0.0, 3);
        let moved = (&a - &still).iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(moved > 1e-3, "alive motion moves the pooled head: {moved}");
        let e = SystemBundle::load_speaker(&dir, "nobody")
            .unwrap_err()
            .to_string();
        assert!(e.contains("spk1, spk2, (pooled)"), "{e}");
        let dir = tmp(&format!("plain-{}", b.system()));
        b.save(&dir).unwrap();
        assert!(!dir.join("pooled.hmsnet").exists());
        let e = SystemBundle::load_default(&dir).unwrap_err().to_string();
        assert!(
            e.contains("no pooled network") && e.contains("spk1, spk2"),
            "{e}"
        );
        let raw = std::fs::read_to_string(dir.join("manifest.json")).unwrap();
        assert!(!raw.contains("pooled"), "absent when there is none");
    }
    // A second run takes the pooled nets and the speaker nets from the store.
    store.reused.clear();
    let again = run_on_world(&pooled_cfg, &systems, false, &mut store);
    assert!(
        store.reused.iter().any(|(n, _)| n == "dnn-blstm/pooled")
            && store.reused.iter().all(|&(_, r)| r),
        "{:?}",
        store.reused
    );
    for &system in &systems {
        assert_eq!(
            again.results.system(system).unwrap().mean,
            pooled.results.system(system).unwrap().mean
        );
    }
    // With a common epoch both passes start from the stored pooled net, and every speaker
    // is kept at the epoch of the pooled-start curves.
    let mut common_cfg = pooled_cfg.clone();
    common_cfg.selection = Selection::CommonEpoch;
    store.reused.clear();
    let common = run_on_world(&common_cfg, &[System::DnnBlstm], false, &mut store);
    assert_eq!(
        store.reused.first(),
        Some(&("dnn-blstm/pooled".to_string(), true)),
        "{:?}",
        store.reused
    );
    let (epoch, _) = pooled
        .results
        .system(System::DnnBlstm)
        .unwrap()
        .common_epoch()
        .unwrap();
    let c = common.results.system(System::DnnBlstm).unwrap();
    assert_eq!(c.common_epoch_kept.map(|k| k.0), Some(epoch));
    assert!(c
        .speakers
        .iter()
        .all(|s| s.net.as_ref().unwrap().report.best_epoch == epoch));
    // Over linear maps the pooled net starts at the maps, as the speaker nets of a plain
    // run over the maps do: its untrained loss is theirs, weighted by validation frames.
    let mut lin_cfg = cfg.clone();
    lin_cfg.linear_base = true;
    let lin = run_on_world(&lin_cfg, &[System::DnnBlstm], false, &mut store);
    lin_cfg.pooled_init = true;
    let lin_pooled = run_on_world(&lin_cfg, &[System::DnnBlstm], false, &mut store);
    let (mut sum, mut n) = (0.0, 0usize);
    for s in &lin.results.system(System::DnnBlstm).unwrap().speakers {
        let v = frames(&s.speaker, hms_corpus::Split::Valid);
        sum += s.net.as_ref().unwrap().report.initial_valid_loss * v as f64;
        n += v;
    }
    let start = lin_pooled
        .results
        .system(System::DnnBlstm)
        .unwrap()
        .pooled
        .as_ref()
        .unwrap()
        .report
        .initial_valid_loss;
    assert!(
        (sum / n as f64 - start).abs() <= 1e-9 * start.abs(),
        "the maps {} against the pooled start {start}",
        sum / n as f64
    );
    // Recorded, and left out of the serialised form when off.
    let back: SystemConfig =
        serde_json::from_str(&serde_json::to_string(&pooled_cfg).unwrap()).unwrap();
    assert!(back.pooled_init);
    assert!(!serde_json::to_string(&cfg).unwrap().contains("pooled_init"));
}
