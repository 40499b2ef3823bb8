//! The rate of the BLSTM's one-row time steps on the packed step kernel.

use crate::ceiling::{operand, timed_threads, CeilingOptions};
use crate::error::{BenchError, Result};
use crate::timing::{calibrate, median, thread_pool};
use hms_nets::{Float, Packed, Sweep};
use serde::Serialize;
use std::time::Instant;

/// The measured rate of the BLSTM's one-row time steps (see [`step_rate`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepRate {
    /// Cells per direction `H`.
    pub cells: usize,
    /// Threads that ran their own steps at once (the directions of a BLSTM layer).
    pub threads: usize,
    /// Median seconds of one forward step product, `1 x H @ H x 4H`, on each thread, the
    /// panels swept as the time loops sweep them (alternating from step to step).
    pub forward_seconds: f64,
    /// Median seconds of one backward step product, `1 x 4H @ 4H x H`, on each thread,
    /// swept as the time loops sweep them.
    pub backward_seconds: f64,
    /// The forward step with every product sweeping the panels first to last, timed in the
    /// same rounds.
    pub forward_one_way_seconds: f64,
    /// The backward step, every product sweeping first to last.
    pub backward_one_way_seconds: f64,
    /// The median over the rounds of the one-way forward and backward step's seconds over
    /// the alternating ones of the same round (above 1: alternating is faster).
    pub one_way_over_alternating: f64,
    /// Median seconds of one plain read of the same `4H x H` values (their sum) on each
    /// thread at once: what streaming the weights costs with no arithmetic to speak of.
    pub read_seconds: f64,
}

impl StepRate {
    /// FLOPs of one step product (either direction of the pass): `2 x H x 4H`.
    pub fn flops_per_step(&self) -> f64 {
        8.0 * (self.cells * self.cells) as f64
    }

    /// The rate of the step products over every thread, GFLOP/s: one forward and one
    /// backward step per thread in `forward_seconds + backward_seconds`.
    pub fn gflops(&self) -> f64 {
        let t = self.layer_step_seconds();
        if t > 0.0 {
            2.0 * self.flops_per_step() * self.threads as f64 / t / 1e9
        } else {
            0.0
        }
    }

    /// The recurrent weights each thread reads per second, GB/s (`4H x H` values of 4 bytes
    /// per step).
    pub fn weight_gbytes_per_second(&self) -> f64 {
        let t = self.layer_step_seconds();
        if t > 0.0 {
            2.0 * 16.0 * (self.cells * self.cells) as f64 / t / 1e9
        } else {
            0.0
        }
    }

    /// One step of a BLSTM layer, forward and backward product, with a direction per thread
    /// (the two directions at once): `forward_seconds + backward_seconds`.
    pub fn layer_step_seconds(&self) -> f64 {
        self.forward_seconds + self.backward_seconds
    }

    /// The plain read's rate per thread, GB/s ([`StepRate::read_seconds`]).
    pub fn read_gbytes_per_second(&self) -> f64 {
        if self.read_seconds > 0.0 {
            16.0 * (self.cells * self.cells) as f64 / self.read_seconds / 1e9
        } else {
            0.0
        }
    }
}

/// The sum of `x` in 32 independent lanes (a plain streaming read), compiled for AVX-512
/// and AVX2 CPUs too.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+avx512bw+avx512dq+avx2+fma",
    "x86_64+avx2+fma"
))]
fn read_sum(x: &[f32]) -> f32 {
    let mut acc = [0f32; 32];
    let mut chunks = x.chunks_exact(32);
    for c in &mut chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a += v;
        }
    }
    acc.iter().sum::<f32>() + chunks.remainder().iter().sum::<f32>()
}

/// A row and packed weights of each direction of the pass, for one thread: weights, input
/// row and output row of the forward (`f`) and backward (`b`) step.
struct Operands {
    wf: Packed<f32>,
    wb: Packed<f32>,
    xf: Vec<f32>,
    xb: Vec<f32>,
    yf: Vec<f32>,
    yb: Vec<f32>,
}

impl Operands {
    fn new(h: usize, salt: usize) -> Self {
        let g = 4 * h;
        Self {
            wf: Packed::new(operand(h, g, 4 * salt).view()),
            wb: Packed::new(operand(g, h, 4 * salt + 1).view()),
            xf: operand(1, h, 4 * salt + 2).into_raw_vec_and_offset().0,
            xb: operand(1, g, 4 * salt + 3).into_raw_vec_and_offset().0,
            yf: vec![0f32; g],
            yb: vec![0f32; h],
        }
    }

    /// One product of the forward (`fwd`) or backward shape as step `i` of a time loop runs
    /// it: alternating sweeps, or (`one_way`) every product first to last.
    fn product(&mut self, fwd: bool, one_way: bool, i: usize) {
        let sweep = if one_way {
            Sweep::FirstToLast
        } else {
            Sweep::alternate(i)
        };
        if fwd {
            f32::packed_gemm(1, &self.xf, &self.wf, true, &mut self.yf, sweep)
        } else {
            f32::packed_gemm(1, &self.xb, &self.wb, false, &mut self.yb, sweep)
        }
    }
}

/// Times the per-time-step products of a BLSTM layer of `cells` cells per direction at one
/// sequence per step (one window per update, one recording at inference): the packed kernel
/// of the time loops ([`Packed`]), `1 x H @ H x 4H` (forward) and `1 x 4H @ 4H x H`
/// (backward, the hidden-state gradient), each of `opts.threads` threads running its own at
/// once with its own weights, as the two directions run. Nothing else runs: no gate
/// nonlinearity, no cell update. Beside them, a plain read of the same number of values
/// on every thread at once, the streaming rate those weights can come at, and the same
/// products with the panels swept one way at every step.
///
/// One such step streams the `4H x H` recurrent weights (1 MiB at 256 cells in f32) and
/// does little arithmetic with each value, so its rate is set by the cache the weights come
/// from, not by the FMA units: this is the rate that bounds the latency-bound part of a
/// one-window BLSTM update, which the sgemm ceiling does not.
///
/// # Errors
/// `cells` of 0, a `min_seconds` that is not finite and positive, or a thread pool that
/// cannot start.
pub fn step_rate(cells: usize, opts: &CeilingOptions) -> Result<StepRate> {
    use std::sync::Barrier;
    if cells == 0 {
        return Err(BenchError::Option {
            name: "cells",
            value: "0".into(),
            why: "must be >= 1",
        });
    }
    let threads = timed_threads(opts.min_seconds, opts.threads)?;
    let pool = thread_pool(threads)?;
    let h = cells;
    let calls = |fwd: bool| {
        let mut ops = Operands::new(h, 0);
        let mut i = 0;
        calibrate(
            || {
                ops.product(fwd, false, i);
                i += 1;
            },
            opts.min_seconds,
        )
    };
    let (calls_f, calls_b) = (calls(true), calls(false));
    let calls_r = {
        let w = operand(4 * h, h, 0).into_raw_vec_and_offset().0;
        calibrate(
            || {
                std::hint::black_box(read_sum(std::hint::black_box(&w)));
            },
            opts.min_seconds,
        )
    };
    let barrier = Barrier::new(threads);
    let reps = opts.reps.max(1);
    // Per round, the slowest thread's seconds: forward and backward alternating, forward and
    // backward one way, the plain read. The slowest thread sets the pace, as the slower
    // direction sets a layer's.
    let mut rounds: [Vec<f64>; 5] = std::array::from_fn(|_| Vec::with_capacity(reps));
    for round in 0..reps {
        let per_thread: Vec<[f64; 5]> = pool.broadcast(|ctx| {
            let mut ops = Operands::new(h, ctx.index() + 1);
            let mut out = [0.0; 5];
            // The two orders take turns going first from round to round, so that nothing
            // that drifts within a round (clock, host) falls on one of them only.
            let mut slots = [
                (0, true, false),
                (1, false, false),
                (2, true, true),
                (3, false, true),
            ];
            if round % 2 == 1 {
                slots.rotate_left(2);
            }
            for (slot, fwd, one_way) in slots {
                let n = if fwd { calls_f } else { calls_b };
                // The warm-up is step 0; the timed steps continue from 1, as a loop would.
                ops.product(fwd, one_way, 0);
                barrier.wait();
                let t0 = Instant::now();
                for i in 1..=n {
                    ops.product(fwd, one_way, i);
                }
                out[slot] = t0.elapsed().as_secs_f64() / n as f64;
            }
            std::hint::black_box(&ops.yf);
            std::hint::black_box(&ops.yb);
            let w = ops.wf.values();
            barrier.wait();
            let t0 = Instant::now();
            for _ in 0..calls_r {
                std::hint::black_box(read_sum(std::hint::black_box(w)));
            }
            out[4] = t0.elapsed().as_secs_f64() / calls_r as f64;
            out
        });
        for (slot, r) in rounds.iter_mut().enumerate() {
            r.push(per_thread.iter().map(|t| t[slot]).fold(0.0, f64::max));
        }
    }
    // The two orders compared round by round, where they ran side by side.
    let one_way_ratio: Vec<f64> = (0..reps)
        .map(|r| (rounds[2][r] + rounds[3][r]) / (rounds[0][r] + rounds[1][r]))
        .collect();
    let [fwd, bwd, fwd_one, bwd_one, read] = rounds;
    Ok(StepRate {
        cells,
        threads,
        forward_seconds: median(&fwd),
        backward_seconds: median(&bwd),
        forward_one_way_seconds: median(&fwd_one),
        backward_one_way_seconds: median(&bwd_one),
        one_way_over_alternating: median(&one_way_ratio),
        read_seconds: median(&read),
    })
}

/// The training rate, GFLOP/s, of a net whose one-row BLSTM steps are `step_share` (clamped
/// to 0..=1) of its FLOPs, with those at `step_gflops` and the rest at `peak_gflops`: every
/// FLOP at the better of the two measured rates it can have, so a limit, not a prediction.
pub fn step_limit_gflops(step_share: f64, peak_gflops: f64, step_gflops: f64) -> f64 {
    let share = step_share.clamp(0.0, 1.0);
    1.0 / ((1.0 - share) / peak_gflops + share / step_gflops)
}

#[cfg(test)]
mod tests {
    use super::step_limit_gflops;

    #[test]
    fn the_step_limit_mixes_the_two_rates_by_time() {
        assert!((step_limit_gflops(0.0, 100.0, 10.0) - 100.0).abs() < 1e-9);
        // Half the FLOPs at 100 and half at 10 GFLOP/s: 0.005 + 0.05 ns per FLOP.
        assert!((step_limit_gflops(0.5, 100.0, 10.0) - 1.0 / 0.055).abs() < 1e-9);
        assert_eq!(step_limit_gflops(2.0, 100.0, 10.0), 10.0);
    }
}
