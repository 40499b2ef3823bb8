//! The machine's sgemm ceiling, measured in the running process, so that benchmarks and
//! training reports give shares of what *this* machine can do (no constant from another one).
//!
//! [`measure`] times float32 GEMMs (`C = A B`, row-major, through the same BLAS the networks
//! use) on the paper's shapes in three ways:
//! - **single**: BLAS on one thread, called from one thread: the per-core rate;
//! - **concurrent**: BLAS on one thread, every rayon thread running its own GEMM at once (what
//!   hms-nets' column split achieves at best; shared caches and clocks included);
//! - **blas_threaded**: one GEMM at a time on BLAS's own thread pool (`threads` threads).
//!
//! The **ceiling** ([`Ceiling::peak`]) is the best single-thread rate times the number of
//! threads: what perfect use of every core would give. Shares of it are what the benchmarks
//! report.
//!
//! Beside it, [`fma_rate`] times the FMA units alone (a register-only loop, one thread and
//! every thread at once): whether the cores give the ceiling's `threads x` one core's
//! arithmetic at all when all of them are busy. [`step_rate`] times the BLSTM's one-row time
//! steps, which are bound by streaming their weights rather than by arithmetic.
//! [`own_gemm_rate`] times a plain blocked GEMM of our own against the linked BLAS, one
//! thread each: whether writing one would raise the ceiling (the networks never use it).
//!
//! The library never chooses BLAS's thread count on its own: the caller passes
//! [`BlasThreads`] (e.g. `hms_blas::num_threads` / `hms_blas::set_num_threads`) and [`measure`]
//! restores the count it found. Run it while no other thread calls BLAS.

use crate::error::{NetError, Result};
use ndarray::linalg::general_mat_mul;
use ndarray::Array2;
use serde::Serialize;
use std::time::Instant;

/// A GEMM shape `m x k @ k x n`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct GemmShape {
    /// What the product is in the networks.
    pub name: &'static str,
    /// Rows of `A` and `C`.
    pub m: usize,
    /// Columns of `A`, rows of `B`.
    pub k: usize,
    /// Columns of `B` and `C`.
    pub n: usize,
}

impl GemmShape {
    /// FLOPs of one product (2 per multiply-add).
    pub fn flops(&self) -> f64 {
        2.0 * (self.m * self.k * self.n) as f64
    }
}

/// The paper-size products of the four networks: a DNN's first and hidden layers and their
/// weight gradient (256-frame minibatches), the DNN-BN second net's first layer, and the
/// BLSTM's input projection over one 300-frame window (both directions) and over 16 windows.
pub const PAPER_SHAPES: [GemmShape; 6] = [
    GemmShape {
        name: "dnn_l1_fwd",
        m: 256,
        k: 572,
        n: 768,
    },
    GemmShape {
        name: "dnn_hid_fwd",
        m: 256,
        k: 768,
        n: 768,
    },
    GemmShape {
        name: "dnn_dW_hid",
        m: 768,
        k: 256,
        n: 768,
    },
    GemmShape {
        name: "dnnbn_l1_fwd",
        m: 256,
        k: 708,
        n: 768,
    },
    GemmShape {
        name: "lstm_in_window",
        m: 300,
        k: 768,
        n: 2048,
    },
    GemmShape {
        name: "lstm_in_batched",
        m: 4800,
        k: 768,
        n: 1024,
    },
];

/// How [`measure`] reads and sets BLAS's thread count (the program's BLAS crate provides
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
    /// The shapes (default [`PAPER_SHAPES`]).
    pub shapes: Vec<GemmShape>,
    /// Seconds per timed batch of calls (default 0.1).
    pub min_seconds: f64,
    /// Timed batches per shape and mode; the median is kept (default 5).
    pub reps: usize,
    /// Threads for the concurrent and BLAS-threaded modes (default: rayon's thread count).
    pub threads: Option<usize>,
}

impl Default for CeilingOptions {
    fn default() -> Self {
        Self {
            shapes: PAPER_SHAPES.to_vec(),
            min_seconds: 0.1,
            reps: 5,
            threads: None,
        }
    }
}

impl CeilingOptions {
    /// A quick measurement (about 1 s on 2 cores): 2 shapes, 3 batches of 50 ms.
    pub fn quick() -> Self {
        Self {
            shapes: vec![PAPER_SHAPES[1], PAPER_SHAPES[2]],
            min_seconds: 0.05,
            reps: 3,
            threads: None,
        }
    }
}

/// The median rates of one shape, GFLOP/s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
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
struct RestoreBlasThreads(BlasThreads, usize);

impl RestoreBlasThreads {
    /// Remembers `blas`'s current count.
    fn new(blas: BlasThreads) -> Self {
        Self(blas, (blas.get)())
    }
}

impl Drop for RestoreBlasThreads {
    fn drop(&mut self) {
        (self.0.set)(self.1);
    }
}

/// Deterministic operands in [-1, 1).
fn operand(rows: usize, cols: usize, salt: usize) -> Array2<f32> {
    Array2::from_shape_fn((rows, cols), |(i, j)| {
        ((i * 31 + j * 17 + salt * 7) % 101) as f32 / 50.5 - 1.0
    })
}

/// Calls per timed batch so one batch lasts about `min_seconds` (after one warm-up call).
fn calibrate(mut call: impl FnMut(), min_seconds: f64) -> usize {
    call();
    let mut n = 1usize;
    loop {
        let t0 = Instant::now();
        for _ in 0..n {
            call();
        }
        let dt = t0.elapsed().as_secs_f64();
        if dt >= min_seconds / 4.0 || n >= 1 << 20 {
            return ((n as f64 * min_seconds / dt.max(1e-9)).ceil() as usize).max(1);
        }
        n *= 2;
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// The threads a measurement uses (`opts.threads`, else rayon's count), once its timing
/// options are checked.
fn timed_threads(opts: &CeilingOptions) -> Result<usize> {
    if !(opts.min_seconds.is_finite() && opts.min_seconds > 0.0) {
        return Err(NetError::Training {
            name: "ceiling min_seconds",
            value: opts.min_seconds.to_string(),
            why: "must be finite and > 0",
        });
    }
    Ok(opts
        .threads
        .unwrap_or_else(rayon::current_num_threads)
        .max(1))
}

/// A pool of `threads` threads for the measurements that run on every thread at once.
fn thread_pool(threads: usize) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| NetError::Config(format!("cannot start {threads} threads: {e}")))
}

/// Median GFLOP/s of `reps` batches of `calls` products of `shape` on the calling thread.
fn time_one(shape: GemmShape, calls: Option<usize>, opts: &CeilingOptions, salt: usize) -> f64 {
    let a = operand(shape.m, shape.k, salt);
    let b = operand(shape.k, shape.n, salt + 1);
    let mut c = Array2::<f32>::zeros((shape.m, shape.n));
    let mut call = || general_mat_mul(1.0, &a, &b, 0.0, &mut c);
    let calls = calls.unwrap_or_else(|| calibrate(&mut call, opts.min_seconds));
    let rates = (0..opts.reps.max(1))
        .map(|_| {
            let t0 = Instant::now();
            for _ in 0..calls {
                call();
            }
            shape.flops() * calls as f64 / t0.elapsed().as_secs_f64() / 1e9
        })
        .collect();
    median(rates)
}

/// `threads` single-threaded GEMMs at once on a pool of `threads` threads: the median over
/// `reps` batches of the total rate (every thread starts each batch together).
fn time_concurrent(shape: GemmShape, threads: usize, opts: &CeilingOptions) -> Result<f64> {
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
    Ok(median(rates))
}

/// Measures the ceiling on `opts.shapes` (see the module docs). BLAS's thread count is set
/// through `blas` for each mode and restored afterwards. Takes about `3 x shapes x reps x
/// min_seconds` plus calibration (about 12 s with the defaults, 1 s with
/// [`CeilingOptions::quick`]).
///
/// # Errors
/// No shapes, a zero shape, or a thread pool that cannot start.
pub fn measure(opts: &CeilingOptions, blas: BlasThreads) -> Result<Ceiling> {
    if opts.shapes.is_empty() || opts.shapes.iter().any(|s| s.m * s.k * s.n == 0) {
        return Err(NetError::Config(
            "ceiling: no shapes, or a shape with a zero dimension".into(),
        ));
    }
    let threads = timed_threads(opts)?;
    let _restore = RestoreBlasThreads::new(blas);
    let t0 = Instant::now();
    let mut out = Vec::with_capacity(opts.shapes.len());
    (blas.set)(1);
    for &shape in &opts.shapes {
        let single = time_one(shape, None, opts, 0);
        let concurrent = time_concurrent(shape, threads, opts)?;
        out.push(ShapeRate {
            shape,
            single,
            concurrent,
            blas_threaded: f64::NAN,
        });
    }
    (blas.set)(threads);
    for r in &mut out {
        r.blas_threaded = time_one(r.shape, None, opts, 0);
    }
    Ok(Ceiling {
        threads,
        shapes: out,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// The rate of the matrix products of one training step of a net, run alone as its
/// training runs them, on a batch of shape `seq` (`SeqShape::frames(n)` for a frame-wise
/// minibatch of `n` frames, `t x b` windows for a BLSTM net): for each dense layer the
/// forward product from the bias rows (`beta = 1`), the weight gradient cut by output rows
/// as the update cuts it, and the input gradient (not for the first layer), each cut over
/// rayon's threads by hms-nets' own rule; for each BLSTM layer the two directions' input
/// projections, input gradient and parameter-gradient products on the threads training
/// runs them on, but not the time loops (their one-row products are what [`step_rate`]
/// times). Call it with BLAS single-threaded and [`crate::set_single_threaded_blas`] on, as
/// training runs. Nothing element-wise runs but the BLSTM layers' bias sums (inside their
/// weight-gradient pass): no activation, derivative, gate or update.
///
/// The result, the FLOPs of those products ([`crate::NetConfig::train_flops_per_frame`]
/// less [`crate::NetConfig::step_flops_per_frame`], times the rows) over the median time of
/// `opts.reps` timed batches of steps (calibrated to `opts.min_seconds`), in GFLOP/s,
/// bounds what the rest of the training step can reach through this BLAS: as a share of
/// [`Ceiling::peak`], it is the share the step would have if the time loops and everything
/// element-wise cost nothing.
///
/// # Errors
/// A batch of no rows, or a BLSTM net with one frame per sequence (`seq.t` of 1 is a
/// frame-wise batch).
pub fn train_gemm_rate(
    config: &crate::NetConfig,
    seq: crate::SeqShape,
    opts: &CeilingOptions,
) -> Result<f64> {
    use crate::dense::{product_init_in_parts, product_with_epilogue};
    use crate::lstm::BlstmScratch;
    use crate::sink::{weight_and_bias_grads, WeightSink};
    use crate::{Blstm, LayerSpec};
    let rows = seq.rows();
    if rows == 0 {
        return Err(NetError::Training {
            name: "batch",
            value: format!("{} x {}", seq.t, seq.b),
            why: "must have >= 1 row",
        });
    }
    let recurrent = config
        .layers()
        .iter()
        .any(|l| matches!(l, LayerSpec::Blstm { .. }));
    if recurrent && seq.t < 2 {
        return Err(NetError::Training {
            name: "batch",
            value: format!("{} x {}", seq.t, seq.b),
            why: "a BLSTM net needs sequences of >= 2 frames",
        });
    }
    // Per layer: its input, the layer's parameters and their gradient, its output, the
    // gradient of its output (dense: of the pre-activation) and its input gradient.
    // One per layer, a handful in all: the variants' sizes do not matter.
    #[allow(clippy::large_enum_variant)]
    enum Params {
        Dense {
            w: Array2<f32>,
            b: ndarray::Array1<f32>,
            dz: Array2<f32>,
            dw: Array2<f32>,
        },
        Blstm {
            net: Blstm<f32>,
            grad: Blstm<f32>,
            sc: BlstmScratch<f32>,
        },
    }
    struct L {
        x: Array2<f32>,
        y: Array2<f32>,
        dx: Array2<f32>,
        p: Params,
    }
    let mut inp = config.input();
    let mut layers = Vec::with_capacity(config.layers().len());
    for (i, l) in config.layers().iter().enumerate() {
        let (out, p) = match l {
            LayerSpec::Dense { units, .. } => (
                *units,
                Params::Dense {
                    w: operand(*units, inp, 4 * i + 1),
                    b: ndarray::Array1::zeros(*units),
                    dz: operand(rows, *units, 4 * i + 2),
                    dw: Array2::zeros((*units, inp)),
                },
            ),
            LayerSpec::Blstm { cells } => (
                2 * cells,
                Params::Blstm {
                    net: Blstm::zeros(inp, *cells),
                    grad: Blstm::zeros(inp, *cells),
                    sc: BlstmScratch::default(),
                },
            ),
        };
        layers.push(L {
            x: operand(rows, inp, 4 * i),
            y: operand(rows, out, 4 * i + 3),
            dx: Array2::zeros((rows, inp)),
            p,
        });
        inp = out;
    }
    let noop = |_: std::ops::Range<usize>,
                _: std::ops::Range<usize>,
                _: ndarray::ArrayViewMut2<'_, f32>| {};
    let mut step = || {
        for l in layers.iter_mut() {
            match &mut l.p {
                Params::Dense { w, b, .. } => {
                    let parts = crate::par::parts_for(rows * w.ncols() * w.nrows());
                    product_init_in_parts(
                        parts,
                        Some(b.view()),
                        &[(l.x.view(), w.t())],
                        l.y.view_mut(),
                        &noop,
                    );
                }
                Params::Blstm { net, sc, .. } => net.project_alone(l.x.view(), seq, sc),
            }
        }
        for (i, l) in layers.iter_mut().enumerate().rev() {
            match &mut l.p {
                Params::Dense { w, dz, dw, .. } => {
                    let work = rows * w.ncols() * w.nrows();
                    weight_and_bias_grads(
                        crate::par::parts_for(work),
                        dz.view(),
                        l.x.view(),
                        WeightSink::Grad(dw.view_mut()),
                        None,
                        None,
                    );
                    if i > 0 {
                        product_with_epilogue(&[(dz.view(), w.view())], l.dx.view_mut(), &noop);
                    }
                }
                Params::Blstm { net, grad, sc } => {
                    let dx = (i > 0).then(|| l.dx.view_mut());
                    net.grads_alone(l.x.view(), seq, l.y.view(), dx, sc, grad);
                }
            }
        }
    };
    // Run on one of rayon's threads, as a training step does.
    let flops = (config.train_flops_per_frame() - config.step_flops_per_frame(true)) * rows as f64;
    let rates = rayon::scope(|_| {
        let calls = calibrate(&mut step, opts.min_seconds);
        (0..opts.reps.max(1))
            .map(|_| {
                let t0 = Instant::now();
                for _ in 0..calls {
                    step();
                }
                flops * calls as f64 / t0.elapsed().as_secs_f64() / 1e9
            })
            .collect::<Vec<f64>>()
    });
    Ok(median(rates))
}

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
    /// The forward step with every product sweeping the panels first to last (what the
    /// time loops did before they alternated), timed in the same rounds.
    pub forward_one_way_seconds: f64,
    /// The backward step, every product sweeping first to last.
    pub backward_one_way_seconds: f64,
    /// The median over the rounds of the one-way forward and backward step's seconds over
    /// the alternating ones of the same round (above 1: alternating is faster).
    pub one_way_over_alternating: f64,
    /// Median seconds of one forward step of *one* direction split over every thread: each
    /// thread holds a contiguous share of the direction's gate columns (1 / threads of its
    /// weights; as many bytes as the four gates of its share of the cells would be), and
    /// after its product publishes its share of the next step's input, waits for the others
    /// (a spinning barrier) and reads the whole input back. The alternative to a direction
    /// per thread, with the two directions then run one after the other.
    pub forward_split_seconds: f64,
    /// The same for the backward step (`1 x 4H @ 4H x H` split by output columns; each
    /// thread publishes its cells' four gate gradients).
    pub backward_split_seconds: f64,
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
    /// backward step per thread in `forward_seconds + backward_seconds`. A BLSTM layer has
    /// two directions, so on more than two threads this is more than one layer's time
    /// loops can use.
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

    /// The same step with each direction split over every thread and the two directions
    /// one after the other: `2 (forward_split_seconds + backward_split_seconds)`.
    pub fn layer_step_split_seconds(&self) -> f64 {
        2.0 * (self.forward_split_seconds + self.backward_split_seconds)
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

/// A barrier that spins instead of sleeping: a split time step waits for the other threads
/// every few microseconds, far less than a sleeping barrier takes to wake a thread. Only for
/// as many threads as there are cores (a thread that spins holds its core).
struct SpinBarrier {
    threads: usize,
    arrived: Padded,
    generation: Padded,
}

/// A counter on a cache line (pair) of its own, so that the arrivals do not disturb the
/// line the waiting threads spin on.
#[repr(align(128))]
struct Padded(std::sync::atomic::AtomicUsize);

impl SpinBarrier {
    fn new(threads: usize) -> Self {
        use std::sync::atomic::AtomicUsize;
        Self {
            threads,
            arrived: Padded(AtomicUsize::new(0)),
            generation: Padded(AtomicUsize::new(0)),
        }
    }

    /// Returns once every thread has called it (the `n`-th time for the `n`-th call). A
    /// thread that has spun for long (more threads than cores, or a vCPU the host took
    /// away) yields its core between checks.
    fn wait(&self) {
        use std::sync::atomic::Ordering;
        let generation = self.generation.0.load(Ordering::Acquire);
        if self.arrived.0.fetch_add(1, Ordering::AcqRel) + 1 == self.threads {
            self.arrived.0.store(0, Ordering::Relaxed);
            self.generation.0.fetch_add(1, Ordering::Release);
        } else {
            let mut spins = 0u32;
            while self.generation.0.load(Ordering::Acquire) == generation {
                if spins < 1 << 16 {
                    spins += 1;
                    std::hint::spin_loop();
                } else {
                    std::thread::yield_now();
                }
            }
        }
    }
}

/// The `i`-th of `parts` contiguous shares of `0..n`, as a range.
fn share_of(i: usize, n: usize, parts: usize) -> std::ops::Range<usize> {
    i * n / parts..(i + 1) * n / parts
}

/// Times the per-time-step products of a BLSTM layer of `cells` cells per direction at one
/// sequence per step (one window per update, one recording at inference): the packed kernel
/// of the time loops (`Packed`), `1 x H @ H x 4H` (forward) and `1 x 4H @ 4H x H`
/// (backward, the hidden-state gradient), each of `threads` threads running its own at once
/// with its own weights, as the two directions run. Nothing else runs: no gate
/// nonlinearity, no cell update. Beside them, a plain read of the same number of values
/// on every thread at once, the streaming rate those weights can come at, and the other way
/// to use the threads: one direction at a time, split over all of them with a barrier per
/// step ([`StepRate::forward_split_seconds`]).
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
    use crate::{Float, Sweep};
    use ndarray::s;
    use std::sync::Barrier;
    if cells == 0 {
        return Err(NetError::Training {
            name: "step_rate cells",
            value: "0".into(),
            why: "must be >= 1",
        });
    }
    let threads = timed_threads(opts)?;
    let pool = thread_pool(threads)?;
    let (h, g) = (cells, 4 * cells);
    // The operands of one thread: a row and packed weights of each direction of the pass.
    // Weights, input row and output row of the forward (`f`) and backward (`b`) step.
    struct Operands {
        wf: crate::Packed<f32>,
        wb: crate::Packed<f32>,
        xf: Vec<f32>,
        xb: Vec<f32>,
        yf: Vec<f32>,
        yb: Vec<f32>,
    }
    let setup = |salt: usize| Operands {
        wf: crate::Packed::new(operand(h, g, 4 * salt).view()),
        wb: crate::Packed::new(operand(g, h, 4 * salt + 1).view()),
        xf: operand(1, h, 4 * salt + 2).into_raw_vec_and_offset().0,
        xb: operand(1, g, 4 * salt + 3).into_raw_vec_and_offset().0,
        yf: vec![0f32; g],
        yb: vec![0f32; h],
    };
    // One product of the forward (`fwd`) or backward shape as step `i` of a time loop runs
    // it: alternating sweeps, or (`one_way`) every product first to last.
    let product = |ops: &mut Operands, fwd: bool, one_way: bool, i: usize| {
        let sweep = if one_way {
            Sweep::FirstToLast
        } else {
            Sweep::alternate(i)
        };
        if fwd {
            f32::packed_gemm(1, &ops.xf, &ops.wf, true, &mut ops.yf, sweep)
        } else {
            f32::packed_gemm(1, &ops.xb, &ops.wb, false, &mut ops.yb, sweep)
        }
    };
    let calls = |fwd: bool| {
        let mut ops = setup(0);
        let mut i = 0;
        calibrate(
            || {
                product(&mut ops, fwd, false, i);
                i += 1;
            },
            opts.min_seconds,
        )
    };
    let (calls_f, calls_b) = (calls(true), calls(false));
    let calls_r = {
        let w = operand(g, h, 0).into_raw_vec_and_offset().0;
        calibrate(
            || {
                std::hint::black_box(read_sum(std::hint::black_box(&w)));
            },
            opts.min_seconds,
        )
    };
    let barrier = Barrier::new(threads);
    let spin = SpinBarrier::new(threads);
    // Where the threads of a split direction publish the next step's input (its h forwards,
    // its gate gradients backwards), two buffers by step parity so that a thread that is a
    // step ahead never overwrites what another is still reading.
    use std::sync::atomic::{AtomicU32, Ordering::Relaxed};
    let board = |n: usize| -> [Vec<AtomicU32>; 2] {
        std::array::from_fn(|_| (0..n).map(|_| AtomicU32::new(0)).collect())
    };
    let (board_h, board_g) = (board(h), board(g));
    let reps = opts.reps.max(1);
    // Per round, the slowest thread's seconds: forward and backward alternating, forward and
    // backward one way, the plain read, forward and backward split. The slowest thread sets
    // the pace, as the slower direction sets a layer's.
    let mut rounds: [Vec<f64>; 7] = std::array::from_fn(|_| Vec::with_capacity(reps));
    for round in 0..reps {
        let per_thread: Vec<[f64; 7]> = pool.broadcast(|ctx| {
            let mut ops = setup(ctx.index() + 1);
            let mut out = [0.0; 7];
            // One direction split over the threads, timed after the per-thread steps in
            // even rounds and before them in odd ones.
            let (xf0, xb0) = (ops.xf.clone(), ops.xb.clone());
            let split = |out: &mut [f64; 7]| {
                let i = ctx.index();
                let (cols_f, cols_b) = (share_of(i, g, threads), share_of(i, h, threads));
                let wf = crate::Packed::new(operand(h, g, 4 * i + 1).slice(s![.., cols_f]));
                let wb = crate::Packed::new(operand(g, h, 4 * i + 2).slice(s![.., cols_b]));
                let (mut xf, mut xb) = (xf0.clone(), xb0.clone());
                let (mut yf, mut yb) = (vec![0f32; wf.n()], vec![0f32; wb.n()]);
                for (slot, fwd) in [(5, true), (6, false)] {
                    let (n, board, mine) = if fwd {
                        (calls_f, &board_h, share_of(i, h, threads))
                    } else {
                        (calls_b, &board_g, share_of(i, g, threads))
                    };
                    spin.wait();
                    let t0 = Instant::now();
                    for step in 0..n {
                        let (x, y) = if fwd {
                            f32::packed_gemm(1, &xf, &wf, true, &mut yf, Sweep::alternate(step));
                            (&mut xf, &yf)
                        } else {
                            f32::packed_gemm(1, &xb, &wb, false, &mut yb, Sweep::alternate(step));
                            (&mut xb, &yb)
                        };
                        // Publish this thread's share of the next input (bounded, as h and the
                        // gate gradients are), wait, read the whole of it.
                        let buf = &board[step % 2];
                        for (d, &v) in buf[mine.clone()].iter().zip(y.iter().cycle()) {
                            d.store(v.clamp(-1.0, 1.0).to_bits(), Relaxed);
                        }
                        spin.wait();
                        for (v, d) in x.iter_mut().zip(buf) {
                            *v = f32::from_bits(d.load(Relaxed));
                        }
                    }
                    out[slot] = t0.elapsed().as_secs_f64() / n as f64;
                }
                std::hint::black_box((&xf, &xb));
            };
            if round % 2 == 1 {
                split(&mut out);
            }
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
                product(&mut ops, fwd, one_way, 0);
                barrier.wait();
                let t0 = Instant::now();
                for i in 1..=n {
                    product(&mut ops, fwd, one_way, i);
                }
                out[slot] = t0.elapsed().as_secs_f64() / n as f64;
            }
            std::hint::black_box(&ops);
            let w = ops.wf.values();
            barrier.wait();
            let t0 = Instant::now();
            for _ in 0..calls_r {
                std::hint::black_box(read_sum(std::hint::black_box(w)));
            }
            out[4] = t0.elapsed().as_secs_f64() / calls_r as f64;
            if round % 2 == 0 {
                split(&mut out);
            }
            out
        });
        for (slot, r) in rounds.iter_mut().enumerate() {
            r.push(per_thread.iter().map(|t| t[slot]).fold(0.0, f64::max));
        }
    }
    // The two orders compared round by round, where they ran side by side.
    let one_way_ratio = (0..reps)
        .map(|r| (rounds[2][r] + rounds[3][r]) / (rounds[0][r] + rounds[1][r]))
        .collect();
    let [fwd, bwd, fwd_one, bwd_one, read, fwd_split, bwd_split] = rounds;
    Ok(StepRate {
        cells,
        threads,
        forward_seconds: median(fwd),
        backward_seconds: median(bwd),
        forward_one_way_seconds: median(fwd_one),
        backward_one_way_seconds: median(bwd_one),
        one_way_over_alternating: median(one_way_ratio),
        forward_split_seconds: median(fwd_split),
        backward_split_seconds: median(bwd_split),
        read_seconds: median(read),
    })
}

/// The measured rate of the cores' FMA units alone (see [`fma_rate`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FmaRate {
    /// Threads that ran the loop at once.
    pub threads: usize,
    /// The loop this CPU ran: `avx512` (12 registers of 16 lanes), `avx2` (12 of 8, with
    /// FMA) or `portable` (96 lanes of `f32::mul_add`, which is a library call without FMA).
    pub kernel: &'static str,
    /// Its independent multiply-add lanes.
    pub lanes: usize,
    /// One thread alone, GFLOP/s (median of the timed batches).
    pub single: f64,
    /// Every thread at once, total over the threads, GFLOP/s: each batch's rate is set by
    /// its slowest thread (median of the timed batches).
    pub at_once: f64,
}

impl FmaRate {
    /// [`FmaRate::at_once`] over [`FmaRate::single`]: how many single threads' worth of
    /// arithmetic the cores gave together (the thread count if nothing is shared).
    pub fn scaling(&self) -> f64 {
        if self.single > 0.0 {
            self.at_once / self.single
        } else {
            0.0
        }
    }
}

/// Registers of independent multiply-add chains in the FMA loop: more chains than the FMA
/// latency (4-5 cycles) times two FMA units needs, and fewer than the 16 AVX2 registers hold.
const FMA_REGS: usize = 12;
/// Lanes of the portable loop (where neither AVX2 + FMA nor AVX-512 is found), as many as
/// the AVX2 loop's 12 registers of 8.
const FMA_LANES: usize = 8 * FMA_REGS;
/// Lanes of the AVX-512 loop: 12 registers of 16.
const FMA_LANES_512: usize = 16 * FMA_REGS;
/// Iterations of the FMA loop per timed call (about 0.2 ms at 90 GFLOP/s with AVX2).
const FMA_ITERS: usize = 100_000;
/// The chains' multiplier and addend: every lane decays towards `c / (1 - b)` (about 0.1)
/// and stays finite and normal on the way, so the loop never meets a denormal or an
/// infinity whatever the number of iterations.
const FMA_B: f32 = 0.999_999;
const FMA_C: f32 = 1e-7;

/// The first value of lane `i` of `lanes`.
fn fma_start(seed: f32, i: usize, lanes: usize) -> f32 {
    seed + i as f32 / lanes as f32
}

/// `iters` rounds of `a = a * b + c` (one fused multiply-add) on each of `N` independent
/// lanes; returns their sum in lane order so the work cannot be dropped. Portable: the
/// compiler may keep some lanes on the stack.
#[inline(always)]
fn chains<const N: usize>(iters: usize, seed: f32) -> f32 {
    let mut acc = [0f32; N];
    for (i, a) in acc.iter_mut().enumerate() {
        *a = fma_start(seed, i, N);
    }
    for _ in 0..iters {
        for a in acc.iter_mut() {
            *a = a.mul_add(FMA_B, FMA_C);
        }
    }
    acc.iter().fold(0.0, |s, &a| s + a)
}

/// The FMA loop written with AVX2 intrinsics, so that every chain stays in its own register
/// (the portable loop compiled for AVX2 keeps some of its 12 registers' worth on the stack).
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod fma_x86 {
    use super::{fma_start, FMA_B, FMA_C, FMA_REGS};
    use std::arch::x86_64::*;

    /// [`super::chains`] on `FMA_REGS` AVX2 registers of 8 lanes.
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn avx2(iters: usize, seed: f32) -> f32 {
        let lanes = 8 * FMA_REGS;
        let (b, c) = (_mm256_set1_ps(FMA_B), _mm256_set1_ps(FMA_C));
        let mut acc = [_mm256_setzero_ps(); FMA_REGS];
        for (j, a) in acc.iter_mut().enumerate() {
            let mut v = [0f32; 8];
            for (l, x) in v.iter_mut().enumerate() {
                *x = fma_start(seed, 8 * j + l, lanes);
            }
            // `v` holds 8 f32, the 32 bytes an unaligned 256-bit load reads.
            *a = _mm256_loadu_ps(v.as_ptr());
        }
        for _ in 0..iters {
            for a in acc.iter_mut() {
                *a = _mm256_fmadd_ps(*a, b, c);
            }
        }
        let mut sum = 0f32;
        for a in acc {
            let mut v = [0f32; 8];
            // `v` has room for the 8 f32 an unaligned 256-bit store writes.
            _mm256_storeu_ps(v.as_mut_ptr(), a);
            sum = v.iter().fold(sum, |s, &x| s + x);
        }
        sum
    }
}

/// The portable loop on 12 AVX-512 registers of 16 lanes (of the 32 registers, so nothing
/// goes to the stack), compiled for AVX-512 CPUs and chosen at run time.
#[multiversion::multiversion(targets("x86_64+avx512f+avx512vl+avx512bw+avx512dq+avx2+fma"))]
fn chains_avx512(iters: usize, seed: f32) -> f32 {
    chains::<FMA_LANES_512>(iters, seed)
}

/// The FMA loops, one per kind of CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FmaLoop {
    Avx512,
    Avx2,
    Portable,
}

impl FmaLoop {
    /// The loop this CPU runs.
    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Self::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Self::Avx2;
            }
        }
        Self::Portable
    }

    /// Its name in [`FmaRate::kernel`].
    fn name(self) -> &'static str {
        match self {
            Self::Avx512 => "avx512",
            Self::Avx2 => "avx2",
            Self::Portable => "portable",
        }
    }

    /// Its independent multiply-add lanes.
    fn lanes(self) -> usize {
        match self {
            Self::Avx512 => FMA_LANES_512,
            Self::Avx2 | Self::Portable => FMA_LANES,
        }
    }

    /// `iters` rounds over its lanes; their sum in lane order. Call it only with the loop
    /// [`FmaLoop::detect`] returned on this CPU.
    #[allow(unsafe_code)]
    fn run(self, iters: usize, seed: f32) -> f32 {
        match self {
            Self::Avx512 => chains_avx512(iters, seed),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `detect` returns Avx2 only where AVX2 and FMA were found on this CPU.
            Self::Avx2 => unsafe { fma_x86::avx2(iters, seed) },
            _ => chains::<FMA_LANES>(iters, seed),
        }
    }
}

/// Times the FMA units alone: a loop of independent fused multiply-adds held in registers
/// (12 of them, `2 x 96` FLOPs per round with AVX2, `2 x 192` with AVX-512; no load or store
/// in the loop), on one thread and then on every one of `threads` threads at once.
///
/// This is the arithmetic peak the cores give right now, with nothing of a GEMM around it
/// (no packing, no cache, no memory). Its [`FmaRate::scaling`] says whether the cores give
/// `threads` times one core's arithmetic when all of them run: on a VM whose virtual cores
/// share a physical core, or whose clock drops when all are busy, they do not, and no GEMM
/// can then reach the ceiling of [`measure`] (the best single-thread GEMM rate times the
/// threads). On a CPU with neither AVX2 + FMA nor AVX-512 the loop is the portable one
/// ([`FmaRate::kernel`]), and its rate is that of `f32::mul_add` there.
///
/// # Errors
/// A `min_seconds` that is not finite and positive, or a thread pool that cannot start.
pub fn fma_rate(opts: &CeilingOptions) -> Result<FmaRate> {
    use std::sync::Barrier;
    let threads = timed_threads(opts)?;
    let pool = thread_pool(threads)?;
    let fma = FmaLoop::detect();
    let flops = 2.0 * (fma.lanes() * FMA_ITERS) as f64;
    let call = |seed: f32| std::hint::black_box(fma.run(std::hint::black_box(FMA_ITERS), seed));
    let calls = calibrate(
        || {
            call(1.0);
        },
        opts.min_seconds,
    );
    let single = median(
        (0..opts.reps.max(1))
            .map(|_| {
                let t0 = Instant::now();
                for _ in 0..calls {
                    call(1.0);
                }
                flops * calls as f64 / t0.elapsed().as_secs_f64() / 1e9
            })
            .collect(),
    );
    let barrier = Barrier::new(threads);
    let at_once = median(
        (0..opts.reps.max(1))
            .map(|_| {
                let per_thread: Vec<f64> = pool.broadcast(|ctx| {
                    let seed = 1.0 + ctx.index() as f32;
                    call(seed);
                    barrier.wait();
                    let t0 = Instant::now();
                    for _ in 0..calls {
                        call(seed);
                    }
                    t0.elapsed().as_secs_f64()
                });
                let slowest = per_thread.iter().copied().fold(0.0, f64::max);
                threads as f64 * flops * calls as f64 / slowest / 1e9
            })
            .collect(),
    );
    Ok(FmaRate {
        threads,
        kernel: fma.name(),
        lanes: fma.lanes(),
        single,
        at_once,
    })
}

/// Rows of `C` per tile of the blocked GEMM of [`own_gemm_rate`].
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
const OWN_MR: usize = 6;
/// Columns of `C` per tile (two AVX2 registers): with [`OWN_MR`], 12 accumulators.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
const OWN_NR: usize = 16;
/// Depth of one packed slice of `A` and `B` (a `B` tile panel of 16 KiB stays in L1).
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
const OWN_KC: usize = 256;
/// Rows of `A` per packed block (72 KiB with [`OWN_KC`], in L2).
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
const OWN_MC: usize = 72;

/// One shape of [`own_gemm_rate`]: the linked BLAS and the blocked GEMM of this module, each
/// on one thread, in the same rounds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct OwnGemmShape {
    /// The shape.
    pub shape: GemmShape,
    /// BLAS single-threaded, GFLOP/s (median of the rounds).
    pub blas: f64,
    /// The blocked GEMM, GFLOP/s (median of the rounds).
    pub own: f64,
    /// The median over the rounds of each round's own / BLAS ratio.
    pub own_over_blas: f64,
}

/// What [`own_gemm_rate`] measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OwnGemm {
    /// Rows x columns of its register tile, and the depth and rows of its packed blocks.
    pub blocking: [usize; 4],
    /// Per shape.
    pub shapes: Vec<OwnGemmShape>,
}

/// `C = A B` (row-major `m x k` and `k x n`, `C` overwritten) by the usual blocking of
/// BLIS-style GEMMs: slices of [`OWN_KC`] depth, `B`'s slice packed in panels of
/// [`OWN_NR`] columns, blocks of [`OWN_MC`] rows of `A` packed in panels of [`OWN_MR`] rows,
/// and a 6 x 16 register tile per pair of panels ([`gemm_x86::Avx2Fma::tile`]). Tiles at the edges are
/// computed whole on zero-padded panels and only their valid part is added to `C`.
#[cfg(target_arch = "x86_64")]
fn own_sgemm(
    cpu: gemm_x86::Avx2Fma,
    (m, k, n): (usize, usize, usize),
    a: &[f32],
    b: &[f32],
    c: &mut [f32],
    (pa, pb): (&mut Vec<f32>, &mut Vec<f32>),
) {
    let mut tile = [0f32; OWN_MR * OWN_NR];
    c[..m * n].fill(0.0);
    for pc in (0..k).step_by(OWN_KC) {
        let kc = OWN_KC.min(k - pc);
        // B[pc..pc + kc, ..] in panels of 16 columns, each kc rows of 16 values.
        pb.clear();
        for jr in (0..n).step_by(OWN_NR) {
            let nr = OWN_NR.min(n - jr);
            for p in pc..pc + kc {
                pb.extend_from_slice(&b[p * n + jr..p * n + jr + nr]);
                pb.extend(std::iter::repeat(0.0).take(OWN_NR - nr));
            }
        }
        for ic in (0..m).step_by(OWN_MC) {
            let mc = OWN_MC.min(m - ic);
            // A[ic..ic + mc, pc..pc + kc] in panels of 6 rows, each kc columns of 6 values.
            pa.clear();
            for ir in (0..mc).step_by(OWN_MR) {
                let mr = OWN_MR.min(mc - ir);
                for p in pc..pc + kc {
                    pa.extend((0..OWN_MR).map(|i| {
                        if i < mr {
                            a[(ic + ir + i) * k + p]
                        } else {
                            0.0
                        }
                    }));
                }
            }
            for jr in (0..n).step_by(OWN_NR) {
                let nr = OWN_NR.min(n - jr);
                let bp = &pb[(jr / OWN_NR) * OWN_NR * kc..][..OWN_NR * kc];
                for ir in (0..mc).step_by(OWN_MR) {
                    let mr = OWN_MR.min(mc - ir);
                    let ap = &pa[(ir / OWN_MR) * OWN_MR * kc..][..OWN_MR * kc];
                    cpu.tile(kc, ap, bp, &mut tile);
                    for (i, t) in tile.chunks_exact(OWN_NR).take(mr).enumerate() {
                        let row = (ic + ir + i) * n + jr;
                        for (x, &y) in c[row..row + nr].iter_mut().zip(t) {
                            *x += y;
                        }
                    }
                }
            }
        }
    }
}

/// The register tile of [`own_sgemm`] in AVX2 intrinsics (12 accumulators, two loads of `B`
/// and six broadcasts of `A` per depth step).
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod gemm_x86 {
    use super::{OWN_MR, OWN_NR};
    use std::arch::x86_64::*;

    /// Proof that this CPU has AVX2 and FMA: only [`Avx2Fma::detect`] makes one, so the
    /// tile checks the CPU once per GEMM rather than once per tile.
    #[derive(Debug, Clone, Copy)]
    pub(super) struct Avx2Fma(());

    impl Avx2Fma {
        /// `Some` where the CPU has AVX2 and FMA.
        pub(super) fn detect() -> Option<Self> {
            (is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"))
                .then_some(Self(()))
        }

        /// `out = A_panel B_panel` for one panel of 6 rows of `A` (`a`: `kc` steps of 6
        /// values) and one of 16 columns of `B` (`b`: `kc` steps of 16 values).
        ///
        /// # Panics
        /// If `a` or `b` is shorter than `kc` steps.
        pub(super) fn tile(
            self,
            kc: usize,
            a: &[f32],
            b: &[f32],
            out: &mut [f32; OWN_MR * OWN_NR],
        ) {
            assert!(a.len() >= kc * OWN_MR && b.len() >= kc * OWN_NR);
            // SAFETY: `self` exists only where the CPU has AVX2 and FMA (`detect`), and `a`
            // and `b` hold the `kc` steps the kernel reads (checked above).
            unsafe { tile_avx2(kc, a.as_ptr(), b.as_ptr(), out) }
        }
    }

    /// # Safety
    /// The CPU must have AVX2 and FMA; `a` must point to `6 kc` and `b` to `16 kc` readable
    /// values.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn tile_avx2(kc: usize, a: *const f32, b: *const f32, out: &mut [f32; OWN_MR * OWN_NR]) {
        let mut acc = [_mm256_setzero_ps(); 2 * OWN_MR];
        for p in 0..kc {
            // SAFETY (both loads and every broadcast): step `p < kc` of the panels, inside
            // the `6 kc` and `16 kc` values the caller guarantees.
            let b0 = _mm256_loadu_ps(b.add(p * OWN_NR));
            let b1 = _mm256_loadu_ps(b.add(p * OWN_NR + 8));
            for i in 0..OWN_MR {
                let ai = _mm256_set1_ps(*a.add(p * OWN_MR + i));
                acc[2 * i] = _mm256_fmadd_ps(ai, b0, acc[2 * i]);
                acc[2 * i + 1] = _mm256_fmadd_ps(ai, b1, acc[2 * i + 1]);
            }
        }
        for (chunk, v) in out.chunks_exact_mut(8).zip(acc) {
            // SAFETY: each chunk has the 8 f32 an unaligned 256-bit store writes.
            _mm256_storeu_ps(chunk.as_mut_ptr(), v);
        }
    }
}

/// Whether a GEMM of our own could beat the linked BLAS on this machine: times, on one
/// thread, the BLAS's single-threaded sgemm and a plain blocked GEMM of this module (the
/// BLIS-style loops and packing, a 6 x 16 AVX2 register tile, no assembly, no prefetching;
/// see `own_sgemm`) on `opts.shapes`, the two taking turns in every round.
///
/// The networks never use this GEMM: it exists to answer, with a number measured here,
/// whether writing one would raise the ceiling of [`measure`] (the linked BLAS's best
/// single-thread rate times the threads). `Ok(None)` on a CPU without AVX2 and FMA.
///
/// BLAS's thread count is set to 1 through `blas` while it runs and restored afterwards.
///
/// # Errors
/// No shapes, a zero shape, a `min_seconds` that is not finite and positive, or operands
/// that are not contiguous (which `operand` never builds).
pub fn own_gemm_rate(opts: &CeilingOptions, blas: BlasThreads) -> Result<Option<OwnGemm>> {
    if opts.shapes.is_empty() || opts.shapes.iter().any(|s| s.m * s.k * s.n == 0) {
        return Err(NetError::Config(
            "own GEMM: no shapes, or a shape with a zero dimension".into(),
        ));
    }
    timed_threads(opts)?;
    #[cfg(target_arch = "x86_64")]
    {
        let Some(cpu) = gemm_x86::Avx2Fma::detect() else {
            return Ok(None);
        };
        // BLAS on one thread while this runs; its count is restored however this ends.
        let _restore = RestoreBlasThreads::new(blas);
        (blas.set)(1);
        let mut shapes = Vec::with_capacity(opts.shapes.len());
        for &shape in &opts.shapes {
            let a = operand(shape.m, shape.k, 0);
            let b = operand(shape.k, shape.n, 1);
            let mut c = Array2::<f32>::zeros((shape.m, shape.n));
            let mut c_own = vec![0f32; shape.m * shape.n];
            let (mut pa, mut pb) = (Vec::new(), Vec::new());
            // `operand` builds standard-layout arrays, so both slices exist.
            let (Some(sa), Some(sb)) = (a.as_slice(), b.as_slice()) else {
                return Err(NetError::Config("own GEMM: operands not contiguous".into()));
            };
            let dims = (shape.m, shape.k, shape.n);
            let mut blas_call = || general_mat_mul(1.0, &a, &b, 0.0, &mut c);
            let mut own_call = || own_sgemm(cpu, dims, sa, sb, &mut c_own, (&mut pa, &mut pb));
            let blas_calls = calibrate(&mut blas_call, opts.min_seconds);
            let own_calls = calibrate(&mut own_call, opts.min_seconds);
            let time = |f: &mut dyn FnMut(), calls: usize| {
                let t0 = Instant::now();
                for _ in 0..calls {
                    f();
                }
                shape.flops() * calls as f64 / t0.elapsed().as_secs_f64() / 1e9
            };
            let (mut r_blas, mut r_own, mut ratio) = (Vec::new(), Vec::new(), Vec::new());
            for round in 0..opts.reps.max(1) {
                // The two take turns going first.
                let (x, y) = if round % 2 == 0 {
                    let x = time(&mut blas_call, blas_calls);
                    (x, time(&mut own_call, own_calls))
                } else {
                    let y = time(&mut own_call, own_calls);
                    (time(&mut blas_call, blas_calls), y)
                };
                r_blas.push(x);
                r_own.push(y);
                ratio.push(y / x);
            }
            shapes.push(OwnGemmShape {
                shape,
                blas: median(r_blas),
                own: median(r_own),
                own_over_blas: median(ratio),
            });
        }
        Ok(Some(OwnGemm {
            blocking: [OWN_MR, OWN_NR, OWN_KC, OWN_MC],
            shapes,
        }))
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = blas;
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The blocked GEMM that [`own_gemm_rate`] times computes the product it counts: within
    /// float32 rounding of a float64 product, on shapes with partial tiles, partial blocks
    /// and several depth slices.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_own_gemm_computes_the_product() {
        let Some(cpu) = gemm_x86::Avx2Fma::detect() else {
            return;
        };
        for (m, k, n) in [
            (1, 1, 1),
            (6, 256, 16),
            (13, 300, 37),
            (151, 513, 33),
            (5, 7, 70),
        ] {
            let a = operand(m, k, 3);
            let b = operand(k, n, 4);
            let mut c = vec![f32::NAN; m * n];
            let (mut pa, mut pb) = (Vec::new(), Vec::new());
            own_sgemm(
                cpu,
                (m, k, n),
                a.as_slice().unwrap(),
                b.as_slice().unwrap(),
                &mut c,
                (&mut pa, &mut pb),
            );
            for i in 0..m {
                for j in 0..n {
                    let (mut want, mut mag) = (0f64, 0f64);
                    for p in 0..k {
                        let x = f64::from(a[[i, p]]) * f64::from(b[[p, j]]);
                        want += x;
                        mag += x.abs();
                    }
                    let got = f64::from(c[i * n + j]);
                    let tol = 2.0 * k as f64 * f64::from(f32::EPSILON) * mag + 1e-30;
                    assert!(
                        (got - want).abs() <= tol,
                        "{m}x{k}x{n} [{i},{j}]: {got} vs {want}"
                    );
                }
            }
        }
    }

    /// The timed loop does the arithmetic it counts: its result is, to the bit, that of
    /// the same fused multiply-adds written out one lane at a time, over the lanes it says
    /// it ran; the portable loop gives the same on its lanes.
    #[test]
    fn the_fma_loop_computes_every_lane_it_counts() {
        let reference = |iters: usize, seed: f32, lanes: usize| {
            let mut want = 0f32;
            for i in 0..lanes {
                let mut a = fma_start(seed, i, lanes);
                for _ in 0..iters {
                    a = a.mul_add(FMA_B, FMA_C);
                }
                want += a;
            }
            want
        };
        let fma = FmaLoop::detect();
        let lanes = fma.lanes();
        for (iters, seed) in [(0usize, 1.0f32), (1, 2.0), (1000, -3.5)] {
            let got = fma.run(iters, seed);
            assert_eq!(
                got.to_bits(),
                reference(iters, seed, lanes).to_bits(),
                "{iters} {seed}"
            );
            let portable = chains::<FMA_LANES>(iters, seed);
            assert_eq!(
                portable.to_bits(),
                reference(iters, seed, FMA_LANES).to_bits(),
                "{iters} {seed}"
            );
        }
    }
}
