//! Criterion benchmarks: one training epoch of 48,000 frames (2 recordings x 24,000) for each
//! network of the paper's systems (`SystemConfig::paper`, its layouts listed by
//! `hms_system::shapes::system_nets`) in float32, and inference over 24,000 frames; the
//! LSTM's per-step recurrent products at the paper's cell count. `cargo xtask bench nets`
//! prints the same as a table with GFLOP/s, shares of the ceiling measured in the same
//! process and PyTorch's figures measured side by side.
#![allow(clippy::unwrap_used, missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use hms_blas as _;
use hms_nets::{predict, train, Network, Schedule, Sequence, TrainConfig};
use hms_system::shapes::{speech_columns, system_nets};
use hms_system::SystemConfig;
use ndarray::Array2;

fn data(n: usize, cols: usize, seed: usize) -> Array2<f32> {
    Array2::from_shape_fn((n, cols), |(t, j)| {
        (((t * 7 + j * 13 + seed * 31) % 97) as f32 / 97.0 - 0.5) * 2.0
    })
}

fn bench(c: &mut Criterion) {
    let paper = SystemConfig::paper();
    let nets = system_nets(&paper, speech_columns(&paper)).unwrap();
    let mut g = c.benchmark_group("nets");
    g.sample_size(10);
    for net in nets {
        let (name, cfg, recipe) = (net.name, net.net, net.train);
        let input = cfg.input();
        let outputs = cfg.output();
        let n = 24_000;
        let (x1, x2, y1, y2) = (
            data(n, input, 1),
            data(n, input, 2),
            data(n, outputs, 3),
            data(n, outputs, 4),
        );
        let seqs = [
            Sequence {
                x: x1.view(),
                y: y1.view(),
            },
            Sequence {
                x: x2.view(),
                y: y2.view(),
            },
        ];
        // The network's own recipe (the update size included), one epoch, no early stop.
        let tc = TrainConfig {
            schedule: Schedule {
                max_epochs: 1,
                ..recipe.schedule
            },
            patience: None,
            ..recipe
        };
        let mut net = Network::<f32>::new(&cfg, 1).unwrap();
        g.throughput(Throughput::Elements(48_000));
        g.bench_function(format!("train_epoch_{name}"), |b| {
            b.iter(|| train(&mut net, &seqs, &[], &tc, |_| {}).unwrap().best_epoch)
        });
        g.throughput(Throughput::Elements(n as u64));
        g.bench_function(format!("inference_{name}"), |b| {
            b.iter(|| predict(&net, x1.view()).unwrap().nrows())
        });
    }
    g.finish();
}

/// The LSTM's per-step recurrent products (one sequence, the paper's cells) through the
/// packed single-threaded step kernel, against BLAS (ndarray `dot`, every BLAS thread).
fn step_kernel(c: &mut Criterion) {
    use hms_nets::{Float, Packed, Sweep};
    let h = SystemConfig::paper().cells;
    let (m, k, n) = (1, h, 4 * h);
    let a = data(m, k, 5);
    let b = data(k, n, 6);
    let mut out = Array2::<f32>::zeros((m, n));
    let mut g = c.benchmark_group("lstm_step");
    g.throughput(Throughput::Elements((2 * m * k * n) as u64));
    let pb = Packed::new(b.view());
    // The time loops alternate the order of the panels from step to step (`Sweep`).
    let mut step = 0usize;
    g.bench_function(format!("kernel_1x{k}_{k}x{n}"), |bch| {
        bch.iter(|| {
            step += 1;
            f32::packed_gemm(
                m,
                a.as_slice().unwrap(),
                &pb,
                false,
                out.as_slice_mut().unwrap(),
                Sweep::alternate(step),
            )
        })
    });
    g.bench_function(format!("blas_1x{k}_{k}x{n}"), |bch| bch.iter(|| a.dot(&b)));
    let bt = data(n, k, 7);
    let pbt = Packed::new(bt.view());
    g.bench_function(format!("kernel_1x{n}_{n}x{k}"), |bch| {
        let a2 = data(m, n, 8);
        let mut o2 = Array2::<f32>::zeros((m, k));
        bch.iter(|| {
            step += 1;
            f32::packed_gemm(
                m,
                a2.as_slice().unwrap(),
                &pbt,
                false,
                o2.as_slice_mut().unwrap(),
                Sweep::alternate(step),
            )
        })
    });
    g.finish();
}

criterion_group!(benches, bench, step_kernel);
criterion_main!(benches);
