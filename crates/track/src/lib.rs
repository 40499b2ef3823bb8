//! Time-series core of hmsynth: [`Track`]s of frames x features on a uniform time grid.
//!
//! Both the speech front-end (`hms-speech`) and the mocap pipeline (`hms-mocap`) produce
//! tracks; everything downstream (stacking, networks, CCA) consumes them. This crate holds what
//! they share:
//!
//! - [`Track`]: a validated frames x columns `f64` matrix with a frame rate, a start time and
//!   unique column names; column selection, frame slicing, concatenation on one grid, and
//!   [`align`] to cut several tracks to their common time span.
//! - [`delta`] features with SPTK `delta` semantics (`y[t] = sum_j c_j x[clamp(t+j)]`):
//!   [`DeltaWindow::sptk_d`] (`0.5 (x[t+1] - x[t-1])`), [`DeltaWindow::acceleration`]
//!   (`[1, -2, 1]`) and HTK regression windows.
//! - [`contour_smoother`] (openSMILE `cContourSmoother`, `smaWin = 10` is an 11-frame mean)
//!   and general [`moving_average`] with edge replication.
//! - [`Normaliser`]: z-scores fitted on training tracks; apply, invert, serde.
//! - `.npy` storage with a JSON sidecar ([`TrackMeta`]): a reader whose memory use is bounded
//!   by the file's size ([`read_matrix_npy`]), pairs checked by a SHA-256 in the sidecar,
//!   [`write_atomic`] for one file and [`OutputSet`] for all outputs of a command as one unit.
//! - Safe inputs: [`read_bounded`] and [`open_regular`] open a file once, without blocking,
//!   refuse anything but a regular file and cap what is read; [`check_id`] and [`id_path`] are
//!   the rule for ids that become file names.
//!
//! Rows are frames and columns are features, everywhere.
//!
//! # References
//! - SPTK 3.9 `delta` (`bin/delta/delta.c`): regression windows, edge clamping.
//! - openSMILE 3.0.1 `cContourSmoother` (`src/lldcore/contourSmoother.cpp`).
//! - Haag & Shimodaira (2016), section 3.1: features smoothed, then first deltas appended.
//!
//! # Example
//! ```
//! use hms_track::{DeltaWindow, Normaliser, Track};
//! use ndarray::array;
//!
//! let x = Track::new(array![[0.0, 1.0], [1.0, 1.0], [2.0, 1.0]], 100.0, vec!["ramp", "flat"])?;
//! let d = x.delta(&DeltaWindow::sptk_d(), "d_")?;
//! assert_eq!(d.names(), ["d_ramp", "d_flat"]);
//! assert_eq!(d.data()[[1, 0]], 1.0); // the slope of the ramp
//!
//! let norm = Normaliser::fit(&[&x])?;
//! let back = norm.invert(&norm.apply(&x)?)?;
//! assert!((back.data() - x.data()).iter().all(|e| e.abs() < 1e-12));
//! # Ok::<(), hms_track::TrackError>(())
//! ```

mod commit;
mod delta;
mod error;
mod est;
mod ids;
mod input;
mod io;
mod norm;
mod npy;
mod smooth;
mod track;

pub use commit::{check_writable, temporaries_of, OutputSet};
pub use delta::{delta, DeltaWindow, MAX_HALF_WINDOW};
pub use error::{Result, TrackError};
pub use est::{
    is_est, parse_est, read_est, write_est, ByteOrder, EstError, EstFormat, EstResult, EstTrack,
};
pub use ids::{check_id, id_path, show_id, MAX_ID_LEN};
pub use input::{open_regular, read_bounded, read_bounded_string, MAX_READ_LEN};
pub use io::{
    read_matrix_npy, sidecar_path, write_atomic, write_matrix_npy, TrackMeta, MAX_SIDECAR_LEN,
};
pub use norm::{Normaliser, MIN_STD};
pub use npy::MAX_HEADER_LEN;
pub use smooth::{contour_smoother, moving_average};
pub use track::{align, Aligned, Track};
