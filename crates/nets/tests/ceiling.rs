//! The ceiling measurement, the products-alone bound of a training step, the recurrent step
//! rate, the FMA units' rate and the GEMM of our own: finite rates, their arithmetic, and
//! clear errors for what they cannot measure.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_nets::ceiling::{
    fma_rate, measure, own_gemm_rate, step_rate, train_gemm_rate, BlasThreads, CeilingOptions,
    GemmShape,
};
use hms_nets::{NetConfig, SeqShape};

/// BLAS's thread count through `hms_blas`.
fn blas() -> BlasThreads {
    BlasThreads {
        get: hms_blas::num_threads,
        set: |n| {
            hms_blas::set_num_threads(n);
        },
    }
}

fn tiny() -> CeilingOptions {
    CeilingOptions {
        shapes: vec![GemmShape {
            name: "small",
            m: 64,
            k: 96,
            n: 128,
        }],
        min_seconds: 0.005,
        reps: 1,
        threads: None,
    }
}

#[test]
fn the_ceiling_is_the_best_single_thread_rate_times_the_threads() {
    let blas = blas();
    let before = hms_blas::num_threads();
    let c = measure(&tiny(), blas).unwrap();
    assert_eq!(
        hms_blas::num_threads(),
        before,
        "the BLAS thread count is restored"
    );
    assert_eq!(c.shapes.len(), 1);
    let r = c.shapes[0];
    for v in [r.single, r.concurrent, r.blas_threaded] {
        assert!(v.is_finite() && v > 0.0, "{r:?}");
    }
    assert_eq!(c.peak(), r.single * c.threads as f64);
    assert!((c.share(c.peak()) - 1.0).abs() < 1e-12);
    // What it cannot measure is named.
    let mut bad = tiny();
    bad.shapes[0].k = 0;
    assert!(measure(&bad, blas)
        .unwrap_err()
        .to_string()
        .contains("zero"));
    let mut bad = tiny();
    bad.min_seconds = f64::NAN;
    assert!(measure(&bad, blas)
        .unwrap_err()
        .to_string()
        .contains("min_seconds"));
}

#[test]
fn the_products_of_a_training_step_are_timed_without_the_time_loops() {
    let dnn = NetConfig::dnn(40, &[64, 64], 9).unwrap();
    let g = train_gemm_rate(&dnn, SeqShape::frames(128), &tiny()).unwrap();
    assert!(g.is_finite() && g > 0.0, "{g}");
    let e = train_gemm_rate(&dnn, SeqShape::frames(0), &tiny())
        .unwrap_err()
        .to_string();
    assert!(e.contains("batch"), "{e}");
    // A BLSTM net: one window, and several, of 20 frames.
    let blstm = NetConfig::dnn_blstm(4, &[8], 4, 2).unwrap();
    assert!(blstm.step_flops_per_frame(true) > 0.0);
    for b in [1, 3] {
        let g = train_gemm_rate(&blstm, SeqShape { t: 20, b }, &tiny()).unwrap();
        assert!(g.is_finite() && g > 0.0, "{b} windows: {g}");
    }
    // Frames one by one are no sequences.
    let e = train_gemm_rate(&blstm, SeqShape::frames(16), &tiny())
        .unwrap_err()
        .to_string();
    assert!(e.contains("BLSTM") && e.contains("1 x 16"), "{e}");
}

#[test]
fn the_recurrent_step_rate_counts_one_forward_and_one_backward_step_per_thread() {
    // Two rounds: the split steps go last in one and first in the other.
    let two = CeilingOptions { reps: 2, ..tiny() };
    let r = step_rate(32, &two).unwrap();
    assert_eq!((r.cells, r.threads), (32, rayon::current_num_threads()));
    for v in [
        r.forward_seconds,
        r.backward_seconds,
        r.forward_one_way_seconds,
        r.backward_one_way_seconds,
        r.forward_split_seconds,
        r.backward_split_seconds,
        r.read_seconds,
    ] {
        assert!(v.is_finite() && v > 0.0, "{r:?}");
    }
    // 2 x 32 x 128 FLOPs per step; one step of each kind per thread in their summed time.
    assert_eq!(r.flops_per_step(), 8192.0);
    let t = r.forward_seconds + r.backward_seconds;
    let want = 2.0 * 8192.0 * r.threads as f64 / t / 1e9;
    assert!((r.gflops() - want).abs() <= 1e-12 * want, "{r:?}");
    // 32 x 128 weights of 4 bytes, read twice per (forward, backward) pair.
    let bytes = 2.0 * 4.0 * 32.0 * 128.0 / t / 1e9;
    assert!((r.weight_gbytes_per_second() - bytes).abs() <= 1e-12 * bytes);
    let read = 4.0 * 32.0 * 128.0 / r.read_seconds / 1e9;
    assert!((r.read_gbytes_per_second() - read).abs() <= 1e-12 * read);
    // The per-round ratio of the two orders (one way over alternating) is a rate ratio.
    let q = r.one_way_over_alternating;
    assert!(q.is_finite() && q > 0.0, "{r:?}");
    // A layer's step: both directions at once, or one after the other, each split.
    assert_eq!(r.layer_step_seconds(), t);
    let split = 2.0 * (r.forward_split_seconds + r.backward_split_seconds);
    assert_eq!(r.layer_step_split_seconds(), split);
    // One thread alone runs the split steps too (its barrier returns at once).
    let one = CeilingOptions {
        threads: Some(1),
        ..tiny()
    };
    let r1 = step_rate(32, &one).unwrap();
    assert_eq!(r1.threads, 1);
    assert!(r1.forward_split_seconds > 0.0 && r1.backward_split_seconds > 0.0);
    let e = step_rate(0, &tiny()).unwrap_err().to_string();
    assert!(e.contains("cells"), "{e}");
    let mut bad = tiny();
    bad.min_seconds = 0.0;
    let e = step_rate(32, &bad).unwrap_err().to_string();
    assert!(e.contains("min_seconds"), "{e}");
}

#[test]
fn the_fma_rate_is_measured_alone_and_on_every_thread_at_once() {
    let r = fma_rate(&tiny()).unwrap();
    assert_eq!(r.threads, rayon::current_num_threads());
    let lanes = match r.kernel {
        "avx512" => 192,
        "avx2" | "portable" => 96,
        other => panic!("unknown FMA loop {other}"),
    };
    assert_eq!(r.lanes, lanes);
    for v in [r.single, r.at_once] {
        assert!(v.is_finite() && v > 0.0, "{r:?}");
    }
    assert!((r.scaling() - r.at_once / r.single).abs() <= 1e-12 * r.scaling());
    let one = fma_rate(&CeilingOptions {
        threads: Some(1),
        ..tiny()
    })
    .unwrap();
    assert_eq!(one.threads, 1);
    let mut bad = tiny();
    bad.min_seconds = -1.0;
    let e = fma_rate(&bad).unwrap_err().to_string();
    assert!(e.contains("min_seconds"), "{e}");
}

#[test]
fn the_own_gemm_is_timed_beside_blas_and_restores_its_threads() {
    let blas = blas();
    let before = hms_blas::num_threads();
    let got = own_gemm_rate(&tiny(), blas).unwrap();
    assert_eq!(
        hms_blas::num_threads(),
        before,
        "the BLAS thread count is restored"
    );
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        let own = got.expect("measured on an AVX2 + FMA CPU");
        assert_eq!(own.blocking, [6, 16, 256, 72]);
        assert_eq!(own.shapes.len(), 1);
        let r = own.shapes[0];
        for v in [r.blas, r.own, r.own_over_blas] {
            assert!(v.is_finite() && v > 0.0, "{r:?}");
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    assert!(got.is_none());
    let mut bad = tiny();
    bad.shapes[0].n = 0;
    assert!(own_gemm_rate(&bad, blas)
        .unwrap_err()
        .to_string()
        .contains("zero"));
    let mut bad = tiny();
    bad.min_seconds = f64::NAN;
    assert!(own_gemm_rate(&bad, blas)
        .unwrap_err()
        .to_string()
        .contains("min_seconds"));
    assert_eq!(hms_blas::num_threads(), before);
}
