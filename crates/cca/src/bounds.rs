//! The limits of the motion metrics' parameters, which configurations check even in a build
//! without LAPACK (where the metrics themselves are left out).

/// Frame rates the motion metrics accept, in frames per second (motion capture runs at
/// 30 to 1,000 Hz; the paper's tracks at 100 Hz).
pub const RATE_RANGE: std::ops::RangeInclusive<f64> = 1.0..=10_000.0;

/// Most histogram bins `hellinger_histograms` accepts.
pub const MAX_BINS: usize = 100_000;

/// Largest `window * columns` `frechet_distance` accepts: the Gaussians then have at most
/// 1,024 dimensions (an 8 MiB covariance), and the windows take at most 8 KiB per frame.
pub const MAX_FRECHET_DIMS: usize = 1024;
