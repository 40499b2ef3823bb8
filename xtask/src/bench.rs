//! `cargo xtask bench nets`: one training epoch of 48,000 frames and inference for each
//! network of PIPELINE.md (float32), with frames/s, achieved GFLOP/s and the PyTorch anchors.

use anyhow::{bail, Result};
use hms_nets::{predict, train, LayerSpec, NetConfig, Network, Schedule, Sequence, TrainConfig};
use ndarray::Array2;
use std::time::Instant;

/// Flags of `bench`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// What to benchmark (`nets`).
    what: String,
    /// Epochs to time per network (the best is reported).
    #[arg(long, default_value_t = 2)]
    repeats: usize,
    /// Only these networks (dnn, bndnn, dnnbn2, blstm); all by default.
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
}

/// PyTorch 2.15 (MKL/oneDNN), 2 threads, training frames/s: best medians quoted in the issue
/// from shared/refs/perf/results.md (measured 2026-12-12 on this kind of machine).
const TORCH_TRAIN: [(&str, f64); 4] = [
    ("dnn", 15_800.0),
    ("bndnn", 18_200.0),
    ("dnnbn2", 12_700.0),
    ("blstm", 8_800.0),
];
/// The machine's 2-thread sgemm ceiling (results.md).
const SGEMM_CEILING: f64 = 205.0;

/// GEMM FLOPs per training frame: forward, weight gradients, input gradients (not for the
/// first layer), as results.md counts them.
fn train_flops(cfg: &NetConfig) -> f64 {
    let mut f = 0.0;
    let mut inp = cfg.input as f64;
    for (i, l) in cfg.layers.iter().enumerate() {
        let first = i == 0;
        match l {
            LayerSpec::Dense { units, .. } => {
                let o = *units as f64;
                f += 2.0 * inp * o * if first { 2.0 } else { 3.0 };
                inp = o;
            }
            LayerSpec::Blstm { cells } => {
                let h = *cells as f64;
                let per_dir =
                    2.0 * inp * 4.0 * h * if first { 2.0 } else { 3.0 } + 2.0 * h * 4.0 * h * 3.0;
                f += 2.0 * per_dir;
                inp = 2.0 * h;
            }
        }
    }
    f
}

fn infer_flops(cfg: &NetConfig) -> f64 {
    let mut f = 0.0;
    let mut inp = cfg.input as f64;
    for l in &cfg.layers {
        match l {
            LayerSpec::Dense { units, .. } => {
                f += 2.0 * inp * *units as f64;
                inp = *units as f64;
            }
            LayerSpec::Blstm { cells } => {
                let h = *cells as f64;
                f += 2.0 * (2.0 * inp * 4.0 * h + 2.0 * h * 4.0 * h);
                inp = 2.0 * h;
            }
        }
    }
    f
}

pub(crate) fn run(args: &Args) -> Result<()> {
    if args.what != "nets" {
        bail!("unknown benchmark {:?}; available: nets", args.what);
    }
    let nets = [
        ("dnn", NetConfig::dnn(572, 9)),
        ("bndnn", NetConfig::bottleneck(572, 9, 16)),
        ("dnnbn2", NetConfig::dnn(708, 9)),
        ("blstm", NetConfig::dnn_blstm(52, 9, 256)),
    ];
    println!(
        "hmsynth nets benchmark: float32, 48,000 training frames per epoch (2 x 24,000), backend {}, \
         OPENBLAS_NUM_THREADS={}, rayon threads {}",
        hms_blas::backend_name(),
        std::env::var("OPENBLAS_NUM_THREADS").unwrap_or_else(|_| "unset".into()),
        rayon::current_num_threads()
    );
    println!("| network | params | train frames/s | vs PyTorch | train GFLOP/s | % of {SGEMM_CEILING} | inference frames/s |");
    println!("|---|---|---|---|---|---|---|");
    for (name, cfg) in nets {
        if !args.only.is_empty() && !args.only.iter().any(|o| o == name) {
            continue;
        }
        let n = 24_000;
        let make = |seed: usize, cols: usize| {
            Array2::<f32>::from_shape_fn((n, cols), |(t, j)| {
                (((t * 7 + j * 13 + seed * 31) % 97) as f32 / 97.0 - 0.5) * 2.0
            })
        };
        let (x1, x2) = (make(1, cfg.input), make(2, cfg.input));
        let (y1, y2) = (make(3, 9), make(4, 9));
        let data = [
            Sequence {
                x: x1.view(),
                y: y1.view(),
            },
            Sequence {
                x: x2.view(),
                y: y2.view(),
            },
        ];
        let mut net = Network::<f32>::new(&cfg, 1)?;
        let tc = TrainConfig {
            schedule: Schedule {
                max_epochs: 1,
                ..Schedule::default()
            },
            patience: None,
            ..TrainConfig::default()
        };
        let mut best = f64::INFINITY;
        for _ in 0..args.repeats.max(1) {
            let mut secs = 0.0;
            train(&mut net, &data, &[], &tc, |r| secs = r.seconds)?;
            best = best.min(secs);
        }
        let fps = 48_000.0 / best;
        let gflops = train_flops(&cfg) * fps / 1e9;
        let torch = TORCH_TRAIN
            .iter()
            .find(|(k, _)| *k == name)
            .map(|(_, v)| *v)
            .unwrap_or(f64::NAN);
        let t0 = Instant::now();
        let _ = predict(&net, x1.view())?;
        let ifps = n as f64 / t0.elapsed().as_secs_f64();
        let _ = infer_flops(&cfg);
        println!(
            "| {name} | {} | {fps:.0} | {:.2}x | {gflops:.1} | {:.0}% | {ifps:.0} |",
            net.n_params(),
            fps / torch,
            100.0 * gflops / SGEMM_CEILING
        );
    }
    Ok(())
}
