//! Scratch probe (not committed): can the BLSTM learn a long memory?
#![allow(clippy::unwrap_used)]
use hms_blas as _;
use hms_nets::{
    input_reach, layer_stats, train, Activation, LayerSpec, NetConfig, Network, Optimizer,
    Schedule, Sequence, TrainConfig,
};
use ndarray::Array2;
use rand::{rngs::StdRng, Rng, SeedableRng};

fn avg_task(seed: u64, n: usize, half: usize) -> (Array2<f32>, Array2<f32>) {
    let mut rng = StdRng::seed_from_u64(seed);
    let x = Array2::from_shape_fn((n, 1), |_| rng.gen_range(-1.0f32..1.0));
    let y = Array2::from_shape_fn((n, 1), |(t, _)| {
        let a = t.saturating_sub(half);
        let b = (t + half).min(n - 1);
        let s: f32 = (a..=b).map(|i| x[[i, 0]]).sum();
        s / (b - a + 1) as f32 * ((2 * half + 1) as f32).sqrt()
    });
    (x, y)
}

#[test]
#[ignore]
fn probe() {
    let half: usize = std::env::var("HALF")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(40);
    let lr: f64 = std::env::var("LR")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3e-4);
    let fb: f32 = std::env::var("FB")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1.0);
    let epochs: usize = std::env::var("EP")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(40);
    let data: Vec<_> = (0..8).map(|s| avg_task(s, 3000, half)).collect();
    let (vx, vy) = avg_task(99, 3000, half);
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
    let c = NetConfig::new(
        1,
        vec![
            LayerSpec::Blstm { cells: 32 },
            LayerSpec::Dense {
                units: 1,
                act: Activation::Linear,
            },
        ],
    )
    .unwrap();
    let mut net = Network::<f32>::new(&c, 1).unwrap();
    net.set_forget_bias(fb);
    let before = layer_stats(&net, vx.view()).unwrap();
    let cfg = TrainConfig {
        schedule: Schedule {
            lr,
            max_epochs: epochs,
            ..Schedule::default()
        },
        optimizer: Optimizer::adam(),
        clip_norm: Some(5.0),
        window: 300,
        batch_windows: 1,
        patience: None,
        seed: 3,
        ..TrainConfig::default()
    };
    let r = train(&mut net, &tr, &va, &cfg, |e| {
        eprintln!(
            "ep {} train {:.4} valid {:.4}",
            e.epoch, e.train_loss, e.valid_loss
        )
    })
    .unwrap();
    let after = layer_stats(&net, vx.view()).unwrap();
    let r0 = input_reach(
        &Network::<f32>::new(&c, 1).unwrap(),
        vx.view(),
        (16, 150),
        1e-2,
        5,
    )
    .unwrap();
    let r1 = input_reach(&net, vx.view(), (16, 150), 1e-2, 5).unwrap();
    eprintln!(
        "reach untrained half {} most {}; trained half {} most {}",
        r0.half, r0.most, r1.half, r1.most
    );
    eprintln!("half {half} lr {lr} fb {fb}: best valid {:.4} (var of target ~ {:.3}); gates before {:?} after {:?}", r.best_valid_loss,
        vy.iter().map(|v| (v*v) as f64).sum::<f64>()/3000.0, before[0].forget_gate, after[0].forget_gate);
}
