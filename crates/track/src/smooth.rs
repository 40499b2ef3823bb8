//! Moving-average smoothing with edge replication, including openSMILE's cContourSmoother.

use crate::delta::MAX_HALF_WINDOW;
use crate::error::{Result, TrackError};
use crate::track::Track;
use ndarray::{Array2, ArrayView2};

/// Mean over `x[clamp(t - before)] ..= x[clamp(t + after)]` down every column.
///
/// `before = 5, after = 4` is `scipy.ndimage.uniform_filter1d(size=10, mode='nearest')`.
///
/// # Errors
/// An input with no frames, or `before` or `after` above [`MAX_HALF_WINDOW`].
pub fn moving_average(x: ArrayView2<'_, f64>, before: usize, after: usize) -> Result<Array2<f64>> {
    let (t_len, dims) = x.dim();
    if t_len == 0 {
        return Err(TrackError::Empty {
            what: "input to moving_average".into(),
        });
    }
    if before > MAX_HALF_WINDOW || after > MAX_HALF_WINDOW {
        return Err(TrackError::Window {
            detail: format!(
                "moving average over {before} frames before and {after} after; at most \
                 {MAX_HALF_WINDOW} on each side"
            ),
        });
    }
    let last = t_len as i64 - 1;
    let n = (before + after + 1) as f64;
    let mut y = Array2::<f64>::zeros((t_len, dims));
    for t in 0..t_len as i64 {
        let mut row = y.row_mut(t as usize);
        for j in -(before as i64)..=(after as i64) {
            let src = (t + j).clamp(0, last) as usize;
            row += &x.row(src);
        }
        row /= n;
    }
    Ok(y)
}

/// openSMILE `cContourSmoother` with `smaWin = win`: a centred mean over `t - win/2 ..= t + win/2`
/// (integer division), edges replicated. An even `win` therefore averages `win + 1` frames:
/// openSMILE's `smaWin = 10` is an 11-frame mean, as PIPELINE.md states.
///
/// # Errors
/// `win == 0`, `win / 2 >` [`MAX_HALF_WINDOW`], or an input with no frames.
pub fn contour_smoother(x: ArrayView2<'_, f64>, win: usize) -> Result<Array2<f64>> {
    if win == 0 {
        return Err(TrackError::Window {
            detail: "contour smoother window must be >= 1, got 0".into(),
        });
    }
    let h = win / 2;
    moving_average(x, h, h)
}

impl Track {
    /// [`contour_smoother`] on every column; names and grid are kept.
    ///
    /// # Errors
    /// As [`contour_smoother`].
    pub fn smooth_contour(&self, win: usize) -> Result<Track> {
        self.with_data(contour_smoother(self.view(), win)?)
    }
}
