//! The error type of `hms-cca`.

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, CcaError>;

/// What can go wrong in CCA and the motion metrics.
#[derive(Debug, thiserror::Error)]
pub enum CcaError {
    /// The two inputs do not have the same number of frames.
    #[error("{a_name} has {a} frames but {b_name} has {b}")]
    LengthMismatch {
        /// Name of the first input.
        a_name: &'static str,
        /// Its frames.
        a: usize,
        /// Name of the second input.
        b_name: &'static str,
        /// Its frames.
        b: usize,
    },
    /// Too few frames for the computation.
    #[error("{what} needs at least {needed} frames, got {got}")]
    TooShort {
        /// What was being computed.
        what: &'static str,
        /// Frames needed.
        needed: usize,
        /// Frames given.
        got: usize,
    },
    /// An input has no columns.
    #[error("{which} has no columns")]
    NoColumns {
        /// Which input.
        which: &'static str,
    },
    /// A value is NaN or infinite.
    #[error("{which}: non-finite value {value} at frame {frame}, column {column}")]
    NonFinite {
        /// Which input.
        which: &'static str,
        /// Frame index.
        frame: usize,
        /// Column index.
        column: usize,
        /// The value.
        value: f64,
    },
    /// A column is constant or a linear combination of the columns before it.
    #[error(
        "{which}: column {column} is constant or linearly dependent on earlier columns \
         (|R[{column},{column}]| = {r:.3e}, largest {r_max:.3e}); CCA is undefined, drop the column"
    )]
    RankDeficient {
        /// Which input.
        which: &'static str,
        /// The dependent column.
        column: usize,
        /// Its diagonal entry of R.
        r: f64,
        /// The largest diagonal entry of R.
        r_max: f64,
    },
    /// A column's own variation is below 1e-10 of the largest column's: the columns' scales
    /// differ too much for the rank decision (e.g. one column in 1e39).
    #[error(
        "{which}: column {column} is negligible next to the largest column (|R[{column},{column}]| \
         = {r:.3e}, largest {r_max:.3e}): the columns' scales differ by more than 10^10; rescale them"
    )]
    Scale {
        /// Which input.
        which: &'static str,
        /// The negligible column.
        column: usize,
        /// Its diagonal entry of R.
        r: f64,
        /// The largest column norm.
        r_max: f64,
    },
    /// Values so large that a column's sum of squares overflows.
    #[error(
        "{which}: column {column} holds values too large for CCA (its sum of squares overflows)"
    )]
    Overflow {
        /// Which input.
        which: &'static str,
        /// The column.
        column: usize,
    },
    /// The coefficients do not fit the data.
    #[error("coefficients expect {expected} columns in {which}, got {got}")]
    CoefficientShape {
        /// Which input.
        which: &'static str,
        /// Columns the coefficients expect.
        expected: usize,
        /// Columns given.
        got: usize,
    },
    /// A configuration value is out of range.
    #[error("invalid parameter {name} = {value}: {why}")]
    Parameter {
        /// Parameter name.
        name: &'static str,
        /// Its value, formatted.
        value: String,
        /// The allowed range.
        why: &'static str,
    },
    /// A [`crate::GlobalCca`] whose parts do not fit together (built by hand or loaded).
    #[error("inconsistent CCA coefficients: {detail}")]
    Inconsistent {
        /// The sizes that differ.
        detail: String,
    },
    /// A matrix that should be contiguous after `as_standard_layout` is not.
    #[error("internal error: a standard-layout matrix is not contiguous")]
    Layout,
    /// LAPACK failed.
    #[cfg(feature = "linalg")]
    #[error("linear algebra failed: {0}")]
    Linalg(#[from] ndarray_linalg::error::LinalgError),
}
