//! hmsynth's benchmarks and machine probes, kept out of the library crates: only
//! `cargo xtask bench` (and `experiment --measure`) and the criterion benches use them.
//!
//! - [`ceiling`]: the machine's float32 sgemm ceiling, measured in the running process on the
//!   GEMM shapes of a [`hms_system::SystemConfig`]'s networks
//!   ([`hms_system::shapes::gemm_shapes`]), so that benchmarks and training reports give
//!   shares of what *this* machine can do (no constant from another one).
//! - [`train_gemm_rate`]: the rate of the matrix products of one training step alone
//!   ([`hms_nets::StepProducts`]), a bound on what the rest of the step can reach.
//! - [`step_rate`]: the rate of the BLSTM's one-row time steps on the packed step kernel,
//!   which are bound by streaming their weights rather than by arithmetic.
//! - [`timing`]: medians, calibrated batches of calls and the load other processes put on
//!   the machine while something ran.
//!
//! Nothing here chooses a BLAS backend or its thread count on its own: the caller passes
//! [`BlasThreads`] (e.g. `hms_blas::num_threads` / `hms_blas::set_num_threads`) and every
//! measurement restores the count it found. Run them while no other thread calls BLAS.
//!
//! # Example
//! ```
//! # use hms_blas as _;
//! use hms_bench::{measure, BlasThreads, CeilingOptions};
//! use hms_system::shapes::GemmShape;
//!
//! let blas = BlasThreads { get: hms_blas::num_threads, set: |n| { hms_blas::set_num_threads(n); } };
//! let opts = CeilingOptions {
//!     shapes: vec![GemmShape { name: "small".into(), m: 32, k: 48, n: 64 }],
//!     min_seconds: 0.002,
//!     reps: 1,
//!     threads: None,
//! };
//! let c = measure(&opts, blas)?;
//! assert!(c.peak() > 0.0);
//! # Ok::<(), hms_bench::BenchError>(())
//! ```

pub mod ceiling;
mod error;
mod step;
pub mod timing;
mod train_rate;

pub use ceiling::{measure, BlasThreads, Ceiling, CeilingOptions, ShapeRate};
pub use error::{BenchError, Result};
pub use step::{step_limit_gflops, step_rate, StepRate};
pub use train_rate::train_gemm_rate;
