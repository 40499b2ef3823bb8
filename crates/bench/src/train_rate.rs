//! The rate of the matrix products of one training step alone.

use crate::ceiling::CeilingOptions;
use crate::error::Result;
use crate::timing::{batch_rates, calibrate, check_seconds, median};
use hms_nets::{NetConfig, SeqShape, StepProducts};

/// The rate of the matrix products of one training step of a net, run alone as its training
/// runs them ([`StepProducts`]), on a batch of shape `seq` (`SeqShape::frames(n)` for a
/// frame-wise minibatch of `n` frames, `t x b` windows for a BLSTM net), on one of rayon's
/// threads: the FLOPs of those products over the median time of `opts.reps` timed batches
/// of steps (calibrated to `opts.min_seconds`), GFLOP/s. Call it with BLAS single-threaded
/// and [`hms_nets::set_single_threaded_blas`] on, as training runs.
///
/// The result bounds what the rest of the training step can reach through this BLAS: as a
/// share of [`crate::Ceiling::peak`], it is the share the step would have if the time loops
/// and everything element-wise cost nothing.
///
/// # Errors
/// A batch of no rows, a BLSTM net with one frame per sequence, or a `min_seconds` that is
/// not finite and positive.
pub fn train_gemm_rate(config: &NetConfig, seq: SeqShape, opts: &CeilingOptions) -> Result<f64> {
    check_seconds(opts.min_seconds)?;
    let mut products = StepProducts::new(config, seq)?;
    let flops = products.flops();
    // Run on one of rayon's threads, as a training step does.
    let rates = rayon::scope(|_| {
        let calls = calibrate(|| products.run(), opts.min_seconds);
        batch_rates(|| products.run(), calls, opts.reps, flops)
    });
    Ok(median(&rates))
}
