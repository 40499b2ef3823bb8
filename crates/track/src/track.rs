//! The [`Track`] type: a frames x features matrix on a uniform time grid, with column names.

use crate::error::{Result, TrackError};
use ndarray::{s, Array2, ArrayView2, Axis};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::ops::Range;

/// Relative tolerance for two frame rates to count as equal.
const RATE_RTOL: f64 = 1e-9;
/// Start offsets must lie this close (in frames) to a whole number of frames to be aligned.
const GRID_TOL_FRAMES: f64 = 1e-6;

/// A multichannel time series: rows are frames, columns are features.
///
/// Frame `t` sits at time `start + t / rate` seconds. Invariants (checked by every
/// constructor, and when deserialised): the rate is finite and positive, the start time is
/// finite, there is one non-empty, unique name per column, and every value is finite.
///
/// The matrix is always held in standard (row-major, frame after frame) layout: every
/// constructor copies a matrix in any other layout. Arithmetic on a matrix (BLAS products,
/// sums along an axis) rounds according to its layout, so without this a track computed in
/// memory (`ndarray::concatenate` along the columns builds a column-major matrix) and the
/// same track read back from a file would give results a few ulps apart.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "TrackRepr")]
pub struct Track {
    data: Array2<f64>,
    rate: f64,
    start: f64,
    names: Vec<String>,
}

/// The serialised form of a [`Track`], checked by [`Track::with_start`] on the way in.
#[derive(Deserialize)]
struct TrackRepr {
    data: Array2<f64>,
    rate: f64,
    start: f64,
    names: Vec<String>,
}

impl TryFrom<TrackRepr> for Track {
    type Error = TrackError;

    fn try_from(r: TrackRepr) -> Result<Self> {
        Track::with_start(r.data, r.rate, r.start, r.names)
    }
}

impl Track {
    /// Builds a track starting at time 0.
    ///
    /// `data` is frames x columns; `names` has one entry per column.
    ///
    /// # Errors
    /// A bad rate, a name count that differs from the column count, an empty or repeated
    /// name, or a non-finite value.
    pub fn new<S: Into<String>>(data: Array2<f64>, rate: f64, names: Vec<S>) -> Result<Self> {
        Self::with_start(data, rate, 0.0, names)
    }

    /// Builds a track whose first frame is at `start` seconds.
    ///
    /// # Errors
    /// As [`Track::new`], and a non-finite start time.
    pub fn with_start<S: Into<String>>(
        data: Array2<f64>,
        rate: f64,
        start: f64,
        names: Vec<S>,
    ) -> Result<Self> {
        if !(rate.is_finite() && rate > 0.0) {
            return Err(TrackError::BadRate { rate });
        }
        if !start.is_finite() {
            return Err(TrackError::BadStart { start });
        }
        let names: Vec<String> = names.into_iter().map(Into::into).collect();
        validate_names(&names, data.ncols())?;
        check_finite(data.view(), &names)?;
        Ok(Self {
            data: standard(data),
            rate,
            start,
            names,
        })
    }

    /// Builds a track with generated names `{prefix}0`, `{prefix}1`, ...
    ///
    /// # Errors
    /// As [`Track::new`].
    pub fn with_prefix(data: Array2<f64>, rate: f64, prefix: &str) -> Result<Self> {
        let names = (0..data.ncols()).map(|i| format!("{prefix}{i}")).collect();
        Self::with_start(data, rate, 0.0, names)
    }

    /// The frames x columns matrix.
    pub fn data(&self) -> &Array2<f64> {
        &self.data
    }

    /// A view of the frames x columns matrix.
    pub fn view(&self) -> ArrayView2<'_, f64> {
        self.data.view()
    }

    /// Gives up the matrix.
    pub fn into_data(self) -> Array2<f64> {
        self.data
    }

    /// Frames per second.
    pub fn rate(&self) -> f64 {
        self.rate
    }

    /// Time of frame 0 in seconds.
    pub fn start(&self) -> f64 {
        self.start
    }

    /// Time just after the last frame (`start + frames / rate`) in seconds.
    pub fn end(&self) -> f64 {
        self.start + self.n_frames() as f64 / self.rate
    }

    /// Time of frame `t` in seconds.
    pub fn time_of(&self, t: usize) -> f64 {
        self.start + t as f64 / self.rate
    }

    /// Column names, one per column.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Number of frames (rows).
    pub fn n_frames(&self) -> usize {
        self.data.nrows()
    }

    /// Number of columns (features).
    pub fn n_dims(&self) -> usize {
        self.data.ncols()
    }

    /// Index of the column called `name`.
    ///
    /// # Errors
    /// [`TrackError::UnknownColumn`], listing the names that exist.
    pub fn column_index(&self, name: &str) -> Result<usize> {
        self.names
            .iter()
            .position(|n| n == name)
            .ok_or_else(|| TrackError::UnknownColumn {
                name: name.to_string(),
                available: name_list(&self.names),
            })
    }

    /// A new track with the named columns, in the order given.
    ///
    /// # Errors
    /// An unknown or repeated name, or an empty selection.
    pub fn select(&self, names: &[&str]) -> Result<Track> {
        let idx = names
            .iter()
            .map(|n| self.column_index(n))
            .collect::<Result<Vec<_>>>()?;
        self.select_indices(&idx)
    }

    /// A new track with the columns at `indices`, in that order.
    ///
    /// # Errors
    /// An index out of range, a repeated index, or an empty selection.
    pub fn select_indices(&self, indices: &[usize]) -> Result<Track> {
        if indices.is_empty() {
            return Err(TrackError::Empty {
                what: "column selection".into(),
            });
        }
        if let Some(&index) = indices.iter().find(|&&i| i >= self.n_dims()) {
            return Err(TrackError::ColumnIndex {
                index,
                columns: self.n_dims(),
            });
        }
        let data = standard(self.data.select(Axis(1), indices));
        let names: Vec<String> = indices.iter().map(|&i| self.names[i].clone()).collect();
        validate_names(&names, data.ncols())?;
        Ok(Track {
            data,
            rate: self.rate,
            start: self.start,
            names,
        })
    }

    /// The frames in `range`, with the start time moved accordingly.
    ///
    /// # Errors
    /// An empty range or one that runs past the end.
    pub fn slice_frames(&self, range: Range<usize>) -> Result<Track> {
        if range.start >= range.end || range.end > self.n_frames() {
            return Err(TrackError::FrameRange {
                start: range.start,
                end: range.end,
                frames: self.n_frames(),
            });
        }
        Ok(Track {
            data: standard(self.data.slice(s![range.clone(), ..]).to_owned()),
            rate: self.rate,
            start: self.time_of(range.start),
            names: self.names.clone(),
        })
    }

    /// The same track with every column name given `prefix` (e.g. `d_`).
    pub fn prefixed(mut self, prefix: &str) -> Track {
        for n in &mut self.names {
            n.insert_str(0, prefix);
        }
        self
    }

    /// Replaces the data with a matrix of the same shape (for element-wise transforms).
    ///
    /// # Errors
    /// A shape mismatch or non-finite values.
    pub fn with_data(&self, data: Array2<f64>) -> Result<Track> {
        if data.dim() != self.data.dim() {
            return Err(TrackError::GridMismatch {
                detail: format!(
                    "new data is {:?}, the track is {:?} (frames, columns)",
                    data.dim(),
                    self.data.dim()
                ),
            });
        }
        check_finite(data.view(), &self.names)?;
        Ok(Track {
            data: standard(data),
            rate: self.rate,
            start: self.start,
            names: self.names.clone(),
        })
    }

    /// Same rate, same start and the same number of frames.
    pub fn same_grid(&self, other: &Track) -> bool {
        rates_equal(self.rate, other.rate)
            && (self.start - other.start).abs() * self.rate < GRID_TOL_FRAMES
            && self.n_frames() == other.n_frames()
    }

    /// Joins tracks on the same grid side by side (columns of the first, then the second...).
    ///
    /// # Errors
    /// No tracks, tracks on different grids, or names that repeat across tracks.
    pub fn concat(tracks: &[&Track]) -> Result<Track> {
        let first = tracks.first().ok_or_else(|| TrackError::Empty {
            what: "list of tracks to concatenate".into(),
        })?;
        for (i, t) in tracks.iter().enumerate().skip(1) {
            if !first.same_grid(t) {
                return Err(TrackError::GridMismatch {
                    detail: format!(
                        "track 0 has {} frames at {} Hz from {} s, track {i} has {} frames at {} Hz from {} s",
                        first.n_frames(),
                        first.rate,
                        first.start,
                        t.n_frames(),
                        t.rate,
                        t.start
                    ),
                });
            }
        }
        // Built row by row rather than with `ndarray::concatenate`, whose result is
        // column-major when it joins columns (see the layout invariant on [`Track`]).
        let cols: usize = tracks.iter().map(|t| t.n_dims()).sum();
        let mut data = Array2::<f64>::zeros((first.n_frames(), cols));
        let mut at = 0;
        for t in tracks {
            data.slice_mut(s![.., at..at + t.n_dims()]).assign(&t.data);
            at += t.n_dims();
        }
        let names: Vec<String> = tracks.iter().flat_map(|t| t.names.clone()).collect();
        validate_names(&names, data.ncols())?;
        Ok(Track {
            data,
            rate: first.rate,
            start: first.start,
            names,
        })
    }
}

/// `data` in standard (row-major) layout: itself if it is, else a copy.
fn standard(data: Array2<f64>) -> Array2<f64> {
    if data.is_standard_layout() {
        data
    } else {
        data.as_standard_layout().into_owned()
    }
}

/// The result of [`align`]: the tracks cut to their common time span.
#[derive(Debug, Clone)]
pub struct Aligned {
    /// The trimmed tracks, in input order, all on one grid.
    pub tracks: Vec<Track>,
    /// Per input track: frames cut at the start and at the end.
    pub trimmed: Vec<(usize, usize)>,
}

/// Cuts tracks of one frame rate to the time span they all cover.
///
/// Start times must differ by whole frames (to within 1e-6 frames); tracks on a shifted grid
/// must be resampled first. The result starts at the latest start and ends at the earliest end.
///
/// # Errors
/// No tracks, different rates, off-grid offsets, or no overlap.
pub fn align(tracks: &[&Track]) -> Result<Aligned> {
    let first = tracks.first().ok_or_else(|| TrackError::Empty {
        what: "list of tracks to align".into(),
    })?;
    let rate = first.rate;
    for (i, t) in tracks.iter().enumerate() {
        if !rates_equal(t.rate, rate) {
            return Err(TrackError::GridMismatch {
                detail: format!("track 0 is at {rate} Hz, track {i} at {} Hz", t.rate),
            });
        }
        let shift = (t.start - first.start) * rate;
        if (shift - shift.round()).abs() > GRID_TOL_FRAMES {
            return Err(TrackError::GridMismatch {
                detail: format!(
                    "track {i} starts {shift} frames after track 0, not a whole number of frames; resample it first"
                ),
            });
        }
    }
    // Work in whole frames relative to track 0.
    let offsets: Vec<i64> = tracks
        .iter()
        .map(|t| ((t.start - first.start) * rate).round() as i64)
        .collect();
    let lo = offsets.iter().copied().max().unwrap_or(0);
    let hi = tracks
        .iter()
        .zip(&offsets)
        .map(|(t, &o)| o + t.n_frames() as i64)
        .min()
        .unwrap_or(0);
    if hi <= lo {
        let spans: Vec<String> = tracks
            .iter()
            .enumerate()
            .map(|(i, t)| format!("track {i}: {:.4}..{:.4} s", t.start, t.end()))
            .collect();
        return Err(TrackError::NoOverlap {
            detail: spans.join("; "),
        });
    }
    let mut out = Vec::with_capacity(tracks.len());
    let mut trimmed = Vec::with_capacity(tracks.len());
    for (t, &o) in tracks.iter().zip(&offsets) {
        let a = (lo - o) as usize;
        let b = (hi - o) as usize;
        trimmed.push((a, t.n_frames() - b));
        let mut cut = t.slice_frames(a..b)?;
        // One exact start for all, so later `same_grid` checks never see rounding noise.
        cut.start = first.start + lo as f64 / rate;
        out.push(cut);
    }
    Ok(Aligned {
        tracks: out,
        trimmed,
    })
}

/// Names shown in a message before the list is cut short.
const SHOWN_NAMES: usize = 6;

/// At most a few names, then how many there are in all: `a, b, c, ... (52 columns)`.
pub(crate) fn name_list(names: &[String]) -> String {
    if names.len() <= SHOWN_NAMES {
        return names.join(", ");
    }
    format!(
        "{}, ... ({} columns)",
        names[..SHOWN_NAMES - 1].join(", "),
        names.len()
    )
}

/// How two column lists differ, in a line: the counts, and the first column that differs.
pub(crate) fn names_differ(a: &[String], b: &[String]) -> String {
    let first = a.iter().zip(b).position(|(x, y)| x != y);
    let at = match first {
        Some(i) => format!(
            "; they first differ at column {i}: {:?} vs {:?}",
            a[i], b[i]
        ),
        None if a.len() > b.len() => format!("; the extra columns start with {:?}", a[b.len()]),
        None if b.len() > a.len() => format!("; the missing columns start with {:?}", b[a.len()]),
        None => String::new(),
    };
    format!("{} columns vs {}{at}", a.len(), b.len())
}

fn rates_equal(a: f64, b: f64) -> bool {
    (a - b).abs() <= RATE_RTOL * a.abs().max(b.abs())
}

pub(crate) fn validate_names(names: &[String], columns: usize) -> Result<()> {
    if names.len() != columns {
        return Err(TrackError::NameCount {
            names: names.len(),
            columns,
        });
    }
    let mut seen: HashMap<&str, usize> = HashMap::with_capacity(names.len());
    for (i, n) in names.iter().enumerate() {
        if n.is_empty() {
            return Err(TrackError::EmptyName { index: i });
        }
        if let Some(&first) = seen.get(n.as_str()) {
            return Err(TrackError::DuplicateName {
                name: n.clone(),
                first,
                second: i,
            });
        }
        seen.insert(n, i);
    }
    Ok(())
}

pub(crate) fn check_finite(data: ArrayView2<'_, f64>, names: &[String]) -> Result<()> {
    // A branch-free scan first (it vectorises: stacked inputs of an hour of speech are
    // hundreds of millions of values), the indexed walk only to name a bad value.
    let finite = |s: &[f64]| {
        s.chunks(256)
            .all(|c| c.iter().fold(true, |ok, v| ok & v.is_finite()))
    };
    let all_finite = match data.as_slice_memory_order() {
        Some(s) => finite(s),
        None => data.rows().into_iter().all(|r| match r.as_slice() {
            Some(s) => finite(s),
            None => r.iter().all(|v| v.is_finite()),
        }),
    };
    if all_finite {
        return Ok(());
    }
    for ((frame, col), &value) in data.indexed_iter() {
        if !value.is_finite() {
            return Err(TrackError::NonFinite {
                column: names.get(col).cloned().unwrap_or_else(|| col.to_string()),
                frame,
                value,
            });
        }
    }
    Ok(())
}
