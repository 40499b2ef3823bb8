//! Training behaviour: a task only a BLSTM can solve, determinism, early stopping, schedule,
//! bad input, and model files (round trip, truncated, foreign, newer version).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;
use hms_nets::{
    evaluate, predict, train, Activation, LayerSpec, ModelFile, NetConfig, NetError, Network,
    Schedule, Sequence, TrainConfig,
};
use ndarray::Array2;
use rand::{rngs::StdRng, Rng, SeedableRng};

/// y[t] = x[t + 3]: the target is the input three frames in the future.
fn future_copy(seed: u64, n: usize) -> (Array2<f32>, Array2<f32>) {
    let mut rng = StdRng::seed_from_u64(seed);
    let x = Array2::from_shape_fn((n, 1), |_| rng.gen_range(-1.0f32..1.0));
    let y = Array2::from_shape_fn((n, 1), |(t, _)| x[[(t + 3).min(n - 1), 0]]);
    (x, y)
}

fn cfg(lr: f64, epochs: usize) -> TrainConfig {
    TrainConfig {
        schedule: Schedule {
            lr,
            max_epochs: epochs,
            ..Schedule::default()
        },
        batch_frames: 32,
        window: 50,
        batch_windows: 4,
        patience: None,
        seed: 3,
    }
}

#[test]
fn only_the_blstm_solves_the_future_copy_task() {
    let data: Vec<_> = (0..16).map(|s| future_copy(s, 400)).collect();
    let (vx, vy) = future_copy(99, 400);
    let tr: Vec<Sequence<'_, f32>> = data
        .iter()
        .map(|(x, y)| Sequence {
            x: x.view(),
            y: y.view(),
        })
        .collect();
    let va = [Sequence {
        x: vx.view(),
        y: vy.view(),
    }];
    let dnn_cfg = NetConfig {
        input: 1,
        layers: vec![
            LayerSpec::Dense {
                units: 16,
                act: Activation::Tanh,
            },
            LayerSpec::Dense {
                units: 1,
                act: Activation::Linear,
            },
        ],
    };
    let blstm_cfg = NetConfig {
        input: 1,
        layers: vec![
            LayerSpec::Blstm { cells: 12 },
            LayerSpec::Dense {
                units: 1,
                act: Activation::Linear,
            },
        ],
    };
    let mut dnn = Network::<f32>::new(&dnn_cfg, 1).unwrap();
    let mut blstm = Network::<f32>::new(&blstm_cfg, 1).unwrap();
    let rd = train(&mut dnn, &tr, &va, &cfg(0.05, 25), |_| {}).unwrap();
    let rb = train(&mut blstm, &tr, &va, &cfg(0.3, 25), |_| {}).unwrap();
    // Uniform(-1, 1) input: a frame-wise net can only predict the mean, MSE ~ 1/3.
    assert!(rd.best_valid_loss > 0.25, "dnn {}", rd.best_valid_loss);
    assert!(
        rb.best_valid_loss < 0.1,
        "blstm {} (dnn {})",
        rb.best_valid_loss,
        rd.best_valid_loss
    );
    // The kept parameters are those of the best epoch.
    assert!((evaluate(&blstm, &va).unwrap() - rb.best_valid_loss).abs() < 1e-6);
    let y = predict(&blstm, vx.view()).unwrap();
    assert_eq!(y.dim(), (400, 1));
}

#[test]
fn same_seed_same_weights_and_callback_reports() {
    let (x, y) = future_copy(5, 300);
    let d = [Sequence {
        x: x.view(),
        y: y.view(),
    }];
    let c = NetConfig {
        input: 1,
        layers: vec![
            LayerSpec::Blstm { cells: 4 },
            LayerSpec::Dense {
                units: 1,
                act: Activation::Linear,
            },
        ],
    };
    let run = || {
        let mut n = Network::<f32>::new(&c, 42).unwrap();
        let mut seen = Vec::new();
        train(&mut n, &d, &d, &cfg(0.01, 3), |r| {
            seen.push((r.epoch, r.lr, r.momentum))
        })
        .unwrap();
        (n, seen)
    };
    let (a, sa) = run();
    let (b, _) = run();
    assert_eq!(a, b);
    assert_eq!(sa, vec![(1, 0.01, 0.3), (2, 0.01, 0.3), (3, 0.01, 0.3)]);
    assert_ne!(
        Network::<f32>::new(&c, 42).unwrap(),
        Network::<f32>::new(&c, 43).unwrap()
    );
}

#[test]
fn paper_schedule_and_early_stopping() {
    let s = Schedule::default();
    assert_eq!(s.at(1), (0.002, 0.3));
    assert_eq!(s.at(10), (0.002, 0.3));
    assert_eq!(s.at(11), (0.001, 0.9));
    assert_eq!(s.max_epochs, 25);
    // Validation on unrelated data stops training early.
    let (x, y) = future_copy(1, 200);
    let (vx, _) = future_copy(2, 200);
    let vy = Array2::<f32>::from_elem((200, 1), 5.0);
    let c = NetConfig {
        input: 1,
        layers: vec![LayerSpec::Dense {
            units: 1,
            act: Activation::Linear,
        }],
    };
    let mut n = Network::<f32>::new(&c, 1).unwrap();
    let mut tc = cfg(0.01, 25);
    tc.patience = Some(2);
    let r = train(
        &mut n,
        &[Sequence {
            x: x.view(),
            y: y.view(),
        }],
        &[Sequence {
            x: vx.view(),
            y: vy.view(),
        }],
        &tc,
        |_| {},
    )
    .unwrap();
    assert!(r.epochs.len() < 25);
    assert_eq!(r.epochs.len(), r.best_epoch + 2);
}

#[test]
fn bad_training_input() {
    let c = NetConfig {
        input: 2,
        layers: vec![LayerSpec::Dense {
            units: 1,
            act: Activation::Linear,
        }],
    };
    let mut n = Network::<f32>::new(&c, 1).unwrap();
    let x = Array2::<f32>::zeros((10, 3));
    let y = Array2::<f32>::zeros((10, 1));
    assert!(matches!(
        train(
            &mut n,
            &[Sequence {
                x: x.view(),
                y: y.view()
            }],
            &[],
            &cfg(0.01, 1),
            |_| {}
        ),
        Err(NetError::Shape(_))
    ));
    let mut x = Array2::<f32>::zeros((10, 2));
    x[[4, 1]] = f32::NAN;
    let e = train(
        &mut n,
        &[Sequence {
            x: x.view(),
            y: y.view(),
        }],
        &[],
        &cfg(0.01, 1),
        |_| {},
    )
    .unwrap_err();
    assert!(e.to_string().contains("row 4"), "{e}");
    assert!(NetConfig {
        input: 0,
        layers: vec![]
    }
    .check()
    .is_err());
    assert!(NetConfig {
        input: 2,
        layers: vec![LayerSpec::Blstm { cells: 2 }]
    }
    .check()
    .is_err());
    let mut tc = cfg(0.01, 1);
    tc.batch_frames = 0;
    assert!(train(&mut n, &[], &[], &tc, |_| {}).is_err());
}

#[test]
fn model_files_round_trip_and_reject_bad_files() {
    let c = NetConfig::dnn_blstm(5, 3, 4);
    let net = Network::<f32>::new(&c, 8).unwrap();
    let dir = std::env::temp_dir().join(format!("hms-nets-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("m.hmsnet");
    let mut m = ModelFile::new(&net, None, None);
    m.meta.insert("system".into(), "dnn-blstm".into());
    m.save(&p).unwrap();
    let back = ModelFile::load(&p).unwrap();
    assert_eq!(back, m);
    assert_eq!(back.network().unwrap(), net);
    let bytes = std::fs::read(&p).unwrap();
    let q = dir.join("bad.hmsnet");
    std::fs::write(&q, &bytes[..bytes.len() / 2]).unwrap();
    let e = ModelFile::load(&q).unwrap_err().to_string();
    assert!(e.contains("bad.hmsnet") && e.contains("truncated"), "{e}");
    std::fs::write(&q, b"RIFF....WAVEfmt ").unwrap();
    assert!(ModelFile::load(&q)
        .unwrap_err()
        .to_string()
        .contains("not an hmsynth model"));
    let mut newer = bytes.clone();
    newer[8..12].copy_from_slice(&2u32.to_le_bytes());
    std::fs::write(&q, &newer).unwrap();
    assert!(ModelFile::load(&q)
        .unwrap_err()
        .to_string()
        .contains("newer hmsynth"));
    std::fs::write(&q, &bytes[..5]).unwrap();
    assert!(ModelFile::load(&q)
        .unwrap_err()
        .to_string()
        .contains("truncated"));
    // A stored tensor of the wrong size is caught.
    let mut wrong = m.clone();
    wrong.tensors[0].pop();
    assert!(wrong.network().is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}
