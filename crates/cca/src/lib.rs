//! Canonical correlation analysis for evaluating synthesised head motion, exactly as Haag &
//! Shimodaira (2016) define it, plus the motion metrics the field uses since.
//!
//! - [`global_cca`] (paper Eq. 1): all `d = min(p, q)` canonical correlations of the original
//!   X (n x p) and synthesised Y (n x q), and coefficients A, B with unit-variance canonical
//!   variates, by QR of the centred data and an SVD of `Qx^T Qy` (numerically stable; no
//!   covariance matrix is inverted). Constant or collinear columns are an error, never NaN.
//! - [`local_cca`] (paper Eq. 2): with the global coefficients, the Pearson correlation of each
//!   canonical pair inside windows of 300 frames (configurable hop), averaged over pairs, then
//!   windows. Running sums make hop 1 cost O(T d).
//! - GENEA-style metrics: [`motion_stats`] (mean velocity / acceleration / jerk magnitudes
//!   with an explicit frame rate), [`hellinger_histograms`] of velocity or acceleration
//!   magnitudes, and [`frechet_distance`] between Gaussian fits of windows in raw feature space.
//! - Liveliness: [`frozen_share`] (time the head holds still, inside and outside a mask such
//!   as speech vs pauses) and [`power_above`] (the share of the motion's power above a
//!   frequency).
//!
//! Rows are frames, columns are features (`[pitch, yaw, roll]` in the paper).
//!
//! The scores need LAPACK (the default `linalg` feature, through ndarray-linalg). Without it
//! (the wasm build of synthesis) only [`LocalCcaConfig`], [`CcaError`] and the limits
//! ([`RATE_RANGE`], [`MAX_BINS`], [`MAX_FRECHET_DIMS`]) remain, for configurations to check.
//!
//! # References
//! - K. Haag, H. Shimodaira. *Bidirectional LSTM Networks Employing Stacked Bottleneck Features
//!   for Expressive Speech-Driven Head Motion Synthesis.* IVA 2016, Eq. 1 (global CCA) and Eq. 2
//!   (local CCA).
//! - Å. Björck, G. H. Golub. *Numerical methods for computing angles between linear subspaces.*
//!   Math. Comp. 27 (1973): canonical correlations as singular values of `Qx^T Qy`.
//! - T. Kucherenko et al. *The GENEA Challenge 2020/2022*: numerical evaluations (average jerk
//!   and acceleration, Hellinger distance of speed histograms, Fréchet distances).
//! - D. C. Dowson, B. V. Landau (1982): the Fréchet distance between multivariate normals.
//!
//! Checked against numpy 2.4.6 / scipy 1.17.1 golden values (`fixtures/cca/`).
//!
//! # Example
//! ```
//! # use hms_blas as _;
//! use hms_cca::{global_cca, local_cca, LocalCcaConfig};
//! use ndarray::Array2;
//!
//! let x = Array2::from_shape_fn((400, 3), |(t, j)| ((t * (j + 2)) as f64 * 0.05).sin());
//! let y = x.mapv(|v| 2.0 * v + 1.0); // an affine copy
//! let g = global_cca(&x, &y)?;
//! assert!(g.correlations.iter().all(|&s| (s - 1.0).abs() < 1e-9));
//! let l = local_cca(&x, &y, &g, &LocalCcaConfig::new(300, 1)?)?;
//! assert_eq!(l.n_windows(), 101);
//! assert!((l.score - 1.0).abs() < 1e-9);
//! # Ok::<(), hms_cca::CcaError>(())
//! ```

mod bounds;
mod error;
#[cfg(feature = "linalg")]
mod global;
#[cfg(feature = "linalg")]
mod liveliness;
mod local;
#[cfg(feature = "linalg")]
mod metrics;

pub use bounds::{MAX_BINS, MAX_FRECHET_DIMS, RATE_RANGE};
pub use error::{CcaError, Result};
#[cfg(feature = "linalg")]
pub use global::{global_cca, GlobalCca};
#[cfg(feature = "linalg")]
pub use liveliness::{
    frozen_mask, frozen_share, power_above, speed_quantile, FrozenShare, WELCH_SEGMENT,
};
pub use local::LocalCcaConfig;
#[cfg(feature = "linalg")]
pub use local::{local_cca, LocalCca};
#[cfg(feature = "linalg")]
pub use metrics::{
    columnwise_correlation, derivative_magnitudes, frechet_distance, hellinger_histograms,
    motion_stats, HistogramComparison, MotionStats,
};

#[cfg(test)]
use hms_blas as _;
