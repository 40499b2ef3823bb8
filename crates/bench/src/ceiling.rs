//! The machine's sgemm ceiling, measured in the running process.
//!
//! [`measure`] times float32 GEMMs (`C = A B`, row-major, through the same BLAS the networks
//! use) on the shapes of a configuration's networks in three ways:
//! - **single**: BLAS on one thread, called from one thread: the per-core rate;
//! - **concurrent**: BLAS on one thread, every rayon thread running its own GEMM at once (what
//!   hms-nets' column split achieves at best; shared caches and clocks included);
//! - **blas_threaded**: one GEMM at a time on BLAS's own thread pool (`threads` threads).
//!
//! The **ceiling** ([`Ceiling::peak`]) is the best single-thread rate times the number of
//! threads: what perfect use of every core would give. Shares of it are what the benchmarks
//! report.

use crate::error::{BenchError, Result};
use crate::timing::{batch_rates, calibrate, check_seconds, median, thread_pool};
use hms_system::shapes::{gemm_shapes, speech_columns, system_nets, GemmShape};
use hms_system::SystemConfig;
use ndarray::linalg::general_mat_mul;
use ndarray::Array2;
use serde::Serialize;
use std::time::Instant;

/// How a measurement reads and sets BLAS's thread count (the program's BLAS crate provides
/// both, e.g. `hms_blas::num_threads` and `hms_blas::set_num_threads`).
#[derive(Debug, Clone, Copy)]
pub struct BlasThreads {
    /// BLAS's current thread count per call.
    pub get: fn() -> usize,
    /// Sets BLAS's thread count per call.
    pub set: fn(usize),
}

/// What [`measure`] times.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CeilingOptions {
    /// The shapes.
    pub shapes: Vec<GemmShape>,
    /// Seconds per timed batch of calls (0.1 by default).
    pub min_seconds: f64,
    /// Timed batches per shape and mode; the median is kept (5 by default).
    pub reps: usize,
    /// Threads for the concurrent and BLAS-threaded modes (default: rayon's thread count).
    pub threads: Option<usize>,
}

/// The smallest side of a shape [`CeilingOptions::for_config`] keeps: the ceiling is the
/// best rate, which the thin products (a 16-unit bottleneck, 9 outputs) never give.
const MIN_SIDE: usize = 256;

impl CeilingOptions {
    /// The full measurement on the large products of one training update of every network
    /// `config` defines ([`hms_system::shapes::gemm_shapes`], each side at least 256): 9
    /// shapes for the paper's systems, about 15 s on 2 cores.
    ///
    /// # Errors
    /// A configuration whose networks cannot be built.
    pub fn for_config(config: &SystemConfig) -> Result<Self> {
        let nets = system_nets(config, speech_columns(config))?;
        let shapes = gemm_shapes(&nets)
            .into_iter()
            .filter(|s| s.m.min(s.k).min(s.n) >= MIN_SIDE)
            .collect();
        Ok(Self {
            shapes,
            min_seconds: 0.1,
            reps: 5,
            threads: None,
        })
    }

    /// A quick measurement (about 1 s on 2 cores): the first two products of `config`'s
    /// hidden layers (a forward product and its weight gradient, `hidden x hidden` weights),
    /// 3 batches of 50 ms each.
    ///
    /// # Errors
    /// A configuration whose networks cannot be built, or one without two such products.
    pub fn quick_for(config: &SystemConfig) -> Result<Self> {
        let h = config.hidden;
        let shapes: Vec<GemmShape> = Self::for_config(config)?
            .shapes
            .into_iter()
            .filter(|s| s.n == h && (s.k == h || s.m == h))
            .take(2)
            .collect();
        if shapes.len() < 2 {
            return Err(BenchError::Option {
                name: "hidden",
                value: h.to_string(),
                why: "gives no two hidden-layer products of at least 256 on each side",
            });
        }
        Ok(Self {
            shapes,
            min_seconds: 0.05,
            reps: 3,
            threads: None,
        })
    }
}

/// The median rates of one shape, GFLOP/s.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ShapeRate {
    /// The shape.
    pub shape: GemmShape,
    /// One thread, BLAS single-threaded.
    pub single: f64,
    /// Every thread running its own single-threaded GEMM at once (total over the threads).
    pub concurrent: f64,
    /// One GEMM at a time on BLAS's own `threads` threads.
    pub blas_threaded: f64,
}

/// The measured ceiling of this machine (float32 GEMM through the linked BLAS).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Ceiling {
    /// Threads (cores) the ceiling counts.
    pub threads: usize,
    /// Per shape.
    pub shapes: Vec<ShapeRate>,
    /// Seconds the measurement took.
    pub seconds: f64,
}

impl Ceiling {
    /// The best single-thread rate over the shapes, GFLOP/s.
    pub fn single_thread(&self) -> f64 {
        self.best(|s| s.single)
    }

    /// The ceiling: [`Ceiling::single_thread`] times [`Ceiling::threads`], GFLOP/s.
    pub fn peak(&self) -> f64 {
        self.single_thread() * self.threads as f64
    }

    /// The best rate of single-threaded GEMMs running on every thread at once, GFLOP/s.
    pub fn concurrent(&self) -> f64 {
        self.best(|s| s.concurrent)
    }

    /// The best rate of BLAS's own multi-threaded GEMM, GFLOP/s.
    pub fn blas_threaded(&self) -> f64 {
        self.best(|s| s.blas_threaded)
    }

    /// `gflops` as a fraction of [`Ceiling::peak`].
    pub fn share(&self, gflops: f64) -> f64 {
        gflops / self.peak()
    }

    fn best(&self, f: impl Fn(&ShapeRate) -> f64) -> f64 {
        self.shapes.iter().map(f).fold(0.0, f64::max)
    }
}

/// Sets BLAS's thread count back to what it was when made, once dropped (also on an early
/// return or a panic).
pub(crate) struct RestoreBlasThreads(BlasThreads, usize);

impl RestoreBlasThreads {
    /// Remembers `blas`'s current count.
    pub(crate) fn new(blas: BlasThreads) -> Self {
        Self(blas, (blas.get)())
    }
}

impl Drop for RestoreBlasThreads {
    fn drop(&mut self) {
        (self.0.set)(self.1);
    }
}

/// Deterministic operands in [-1, 1).
pub(crate) fn operand(rows: usize, cols: usize, salt: usize) -> Array2<f32> {
    Array2::from_shape_fn((rows, cols), |(i, j)| {
        ((i * 31 + j * 17 + salt * 7) % 101) as f32 / 50.5 - 1.0
    })
}

/// The threads a measurement uses (`threads`, else rayon's count), once `min_seconds` is
/// checked.
pub(crate) fn timed_threads(min_seconds: f64, threads: Option<usize>) -> Result<usize> {
    check_seconds(min_seconds)?;
    Ok(threads.unwrap_or_else(rayon::current_num_threads).max(1))
}

/// Median GFLOP/s of `opts.reps` calibrated batches of products of `shape` on the calling
/// thread.
fn time_one(shape: &GemmShape, opts: &CeilingOptions) -> f64 {
    let a = operand(shape.m, shape.k, 0);
    let b = operand(shape.k, shape.n, 1);
    let mut c = Array2::<f32>::zeros((shape.m, shape.n));
    let mut call = || general_mat_mul(1.0, &a, &b, 0.0, &mut c);
    let calls = calibrate(&mut call, opts.min_seconds);
    median(&batch_rates(call, calls, opts.reps, shape.flops()))
}

/// `threads` single-threaded GEMMs at once on a pool of `threads` threads: the median over
/// `reps` batches of the total rate (every thread starts each batch together).
fn time_concurrent(shape: &GemmShape, threads: usize, opts: &CeilingOptions) -> Result<f64> {
    use std::sync::Barrier;
    let pool = thread_pool(threads)?;
    // Calibrate on one thread; every thread then makes the same number of calls.
    let calls = {
        let a = operand(shape.m, shape.k, 0);
        let b = operand(shape.k, shape.n, 1);
        let mut c = Array2::<f32>::zeros((shape.m, shape.n));
        calibrate(
            || general_mat_mul(1.0, &a, &b, 0.0, &mut c),
            opts.min_seconds,
        )
    };
    let barrier = Barrier::new(threads);
    let mut rates = Vec::with_capacity(opts.reps.max(1));
    for _ in 0..opts.reps.max(1) {
        let t0 = Instant::now();
        pool.broadcast(|ctx| {
            let a = operand(shape.m, shape.k, 2 * ctx.index());
            let b = operand(shape.k, shape.n, 2 * ctx.index() + 1);
            let mut c = Array2::<f32>::zeros((shape.m, shape.n));
            general_mat_mul(1.0, &a, &b, 0.0, &mut c);
            barrier.wait();
            for _ in 0..calls {
                general_mat_mul(1.0, &a, &b, 0.0, &mut c);
            }
        });
        // The operands' set-up is a small part of a batch (one product's worth of writes).
        let dt = t0.elapsed().as_secs_f64();
        rates.push(threads as f64 * shape.flops() * calls as f64 / dt / 1e9);
    }
    Ok(median(&rates))
}

/// Measures the ceiling on `opts.shapes` (see the module docs). BLAS's thread count is set
/// through `blas` for each mode and restored afterwards. Takes about `3 x shapes x reps x
/// min_seconds` plus calibration.
///
/// # Errors
/// No shapes, a zero shape, a `min_seconds` that is not finite and positive, or a thread
/// pool that cannot start.
pub fn measure(opts: &CeilingOptions, blas: BlasThreads) -> Result<Ceiling> {
    if let Some(s) = opts.shapes.iter().find(|s| s.m * s.k * s.n == 0) {
        return Err(BenchError::Option {
            name: "shapes",
            value: format!("{} {}x{} @ {}x{}", s.name, s.m, s.k, s.k, s.n),
            why: "a shape with a zero dimension",
        });
    }
    if opts.shapes.is_empty() {
        return Err(BenchError::Option {
            name: "shapes",
            value: "[]".into(),
            why: "needs at least one shape",
        });
    }
    let threads = timed_threads(opts.min_seconds, opts.threads)?;
    let _restore = RestoreBlasThreads::new(blas);
    let t0 = Instant::now();
    let mut out = Vec::with_capacity(opts.shapes.len());
    (blas.set)(1);
    for shape in &opts.shapes {
        let single = time_one(shape, opts);
        let concurrent = time_concurrent(shape, threads, opts)?;
        out.push(ShapeRate {
            shape: shape.clone(),
            single,
            concurrent,
            blas_threaded: f64::NAN,
        });
    }
    (blas.set)(threads);
    for r in &mut out {
        r.blas_threaded = time_one(&r.shape, opts);
    }
    Ok(Ceiling {
        threads,
        shapes: out,
        seconds: t0.elapsed().as_secs_f64(),
    })
}
