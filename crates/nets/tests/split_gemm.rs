//! With single-threaded BLAS (`hms_blas::set_num_threads(1)` and
//! `hms_nets::set_single_threaded_blas(true)`), hms-nets splits the large GEMMs over rayon's
//! threads and runs the two BLSTM directions at once through BLAS: losses and every gradient
//! must equal the default mode's to rounding. One test in its own binary, because the mode is
//! process-wide.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_nets::{Activation, LayerSpec, Loss, NetConfig, Network, SeqShape};
use ndarray::Array2;
use rand::{rngs::StdRng, Rng, SeedableRng};

#[test]
fn split_gemms_and_parallel_directions_give_the_same_gradients() {
    // Big enough that every dense and LSTM GEMM is split (>= 2^20 multiply-adds) and the
    // batch takes the BLAS step path (b >= BLAS_STEP_MIN_BATCH).
    let cfg = NetConfig::new(
        300,
        vec![
            LayerSpec::Dense {
                units: 256,
                act: Activation::Tanh,
            },
            LayerSpec::Blstm { cells: 64 },
            LayerSpec::Dense {
                units: 9,
                act: Activation::Linear,
            },
        ],
    )
    .unwrap();
    let seq = SeqShape {
        t: 40,
        b: hms_nets::BLAS_STEP_MIN_BATCH * 2,
    };
    let net = Network::<f64>::new(&cfg, 3).unwrap();
    let mut rng = StdRng::seed_from_u64(3);
    let x = Array2::from_shape_fn((seq.rows(), cfg.input()), |_| rng.gen_range(-1.0..1.0));
    let y = Array2::from_shape_fn((seq.rows(), 9), |_| rng.gen_range(-1.0..1.0));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let run = || {
        pool.install(|| {
            let (loss, grads, dx) = net
                .loss_and_grads(x.view(), y.view(), seq, Loss::FrameSum, true)
                .unwrap();
            let out = net.forward(x.view(), seq).unwrap();
            (loss, grads, dx.unwrap(), out)
        })
    };
    let (l0, g0, dx0, o0) = run();
    let before = hms_blas::num_threads();
    hms_blas::set_num_threads(1);
    hms_nets::set_single_threaded_blas(true);
    let (l1, g1, dx1, o1) = run();
    hms_nets::set_single_threaded_blas(false);
    hms_blas::set_num_threads(before);
    let close = |a: &[f64], b: &[f64], what: &str| {
        let scale = a.iter().fold(1e-12f64, |m, v| m.max(v.abs()));
        for (i, (p, q)) in a.iter().zip(b).enumerate() {
            assert!((p - q).abs() <= 1e-12 * scale, "{what}[{i}]: {p} vs {q}");
        }
    };
    close(&[l0], &[l1], "loss");
    for (k, (a, b)) in g0.tensors().iter().zip(g1.tensors()).enumerate() {
        close(a, b, &format!("gradient tensor {k}"));
    }
    close(
        dx0.as_slice().unwrap(),
        dx1.as_slice().unwrap(),
        "input gradient",
    );
    close(
        o0.as_slice().unwrap(),
        o1.as_slice().unwrap(),
        "forward output",
    );
}
