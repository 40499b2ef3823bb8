//! The traceless forward pass runs frame-wise layers in blocks of rows (to bound the memory of
//! a long recording): on a recording several blocks long it must equal the traced forward pass to rounding,
//! which runs every layer over all rows at once, for a feed-forward and a recurrent net (whose
//! directions also run in time blocks when hms-nets splits the GEMMs). One test in its own
//! binary, because that mode is process-wide.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;
use hms_nets::{NetConfig, Network, SeqShape};
use ndarray::Array2;
use rand::{rngs::StdRng, Rng, SeedableRng};

fn check(cfg: &NetConfig, rows: usize) {
    let net = Network::<f64>::new(cfg, 5).unwrap();
    let mut rng = StdRng::seed_from_u64(9);
    let x = Array2::from_shape_fn((rows, cfg.input()), |_| rng.gen_range(-1.0..1.0));
    let seq = SeqShape { t: rows, b: 1 };
    let blocks = net.forward(x.view(), seq).unwrap();
    let trace = net.forward_trace(x.view(), seq).unwrap();
    let whole = trace.outputs.last().unwrap();
    assert_eq!(blocks.dim(), whole.dim());
    let worst = blocks
        .iter()
        .zip(whole.iter())
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    // Rounding only (the traced pass orders its GEMMs differently); a misplaced block or a
    // stale row would be off by O(1).
    assert!(worst < 1e-12, "{worst}");
}

#[test]
fn a_long_recording_through_frame_wise_blocks_equals_the_whole_pass() {
    check(&NetConfig::dnn(7, &[9, 6], 3).unwrap(), 9000);
    check(&NetConfig::dnn_blstm(7, &[9, 6], 4, 3).unwrap(), 9000);
    // With hms-nets splitting the GEMMs itself (what `xtask` runs), the BLSTM directions of a
    // long sequence also run in time blocks of 1024 frames, the state carried across them.
    hms_nets::set_single_threaded_blas(true);
    check(&NetConfig::dnn_blstm(7, &[9, 6], 4, 3).unwrap(), 9000);
    check(&NetConfig::dnn_blstm(7, &[9], 5, 2).unwrap(), 2049);
    hms_nets::set_single_threaded_blas(false);
}
