//! Context stacking and windowing: the glue between feature tracks and the networks.
//!
//! - [`stack_context`]: frame `t` of the output holds frames `t-before ..= t+after` of the
//!   input side by side, offset-major (all columns at offset `-before`, then the next offset),
//!   with edge replication. Columns are named `{name}@{offset}` (`mcep3@-2`, `mcep3@0`,
//!   `mcep3@+2`). The paper's `dnn` input is 11 x 52 = 572 columns (`before = after = 5`), the
//!   bottleneck stream 41 x 16 = 656 (`before = after = 20`).
//! - Streams on one grid are joined with [`hms_track::Track::concat`] (52 + 656 = 708 for the
//!   `*-bn` systems), or stacked beside the columns they join in one allocation
//!   ([`stack_context_beside`]); [`stack_context_beside_strided`] spaces the taps a step of
//!   frames apart (a wider reach for as many columns).
//! - [`windows`]: cuts a sequence of `T` frames into windows of `w` frames for BLSTM training,
//!   with an explicit rule for the remainder ([`Remainder`]).
//!
//! # References
//! - Haag & Shimodaira (2016), section 3.3: 11-frame input context, bottleneck features stacked
//!   over 41 frames, BLSTM trained on windows of 300 frames.
//!
//! # Example
//! ```
//! use hms_stack::{stack_context, windows, Remainder};
//! use hms_track::Track;
//! use ndarray::array;
//!
//! let x = Track::new(array![[1.0], [2.0], [3.0]], 100.0, vec!["e"])?;
//! let s = stack_context(&x, 1, 1)?;
//! assert_eq!(s.names(), ["e@-1", "e@0", "e@+1"]);
//! assert_eq!(s.data().row(0).to_vec(), vec![1.0, 1.0, 2.0]); // edge replicated
//!
//! let w = windows(700, 300, Remainder::ShiftBack)?;
//! assert_eq!(w, vec![0..300, 300..600, 400..700]);
//! # Ok::<(), hms_stack::StackError>(())
//! ```

use hms_track::{Track, TrackError};
use ndarray::{Array2, ArrayView2};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::ops::Range;

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, StackError>;

/// What can go wrong in stacking and windowing.
#[derive(Debug, thiserror::Error)]
pub enum StackError {
    /// The input has no frames or no columns.
    #[error("cannot stack an empty input ({frames} frames x {columns} columns)")]
    Empty {
        /// Frames.
        frames: usize,
        /// Columns.
        columns: usize,
    },
    /// A window length of zero, or a sequence of zero frames.
    #[error("invalid windowing: {detail}")]
    Window {
        /// What is wrong.
        detail: String,
    },
    /// Building the output track failed.
    #[error(transparent)]
    Track(#[from] TrackError),
}

/// Most context frames on either side [`stack_matrix`] accepts (10 s at 100 Hz; the paper
/// uses 5 and 20).
pub const MAX_CONTEXT: usize = 1000;

/// Stacks `x` (frames x dims) over `t-before ..= t+after` with edge replication; the output is
/// frames x `dims * (before + after + 1)`, offset-major.
///
/// # Errors
/// An input with no frames or columns, `before` or `after` above [`MAX_CONTEXT`], or an
/// output too large to allocate (reported, not aborted on).
pub fn stack_matrix(x: ArrayView2<'_, f64>, before: usize, after: usize) -> Result<Array2<f64>> {
    stack_rows(None, x, before, after, 1, 0..x.nrows())
}

/// Rows `rows` of [`stack_matrix`] of `x`, for any copyable element type (the networks stack
/// their float32 inputs block by block with it, never holding the whole stacked matrix): row
/// `k` of the result is output row `rows.start + k`, its edge replication at `x`'s ends. A
/// view of `x` that is not contiguous in row-major order is copied whole on every call: pass
/// a standard-layout array when calling block by block.
///
/// # Errors
/// As [`stack_matrix`], and an empty or out-of-range `rows`.
pub fn stack_block<T: Copy>(
    x: ArrayView2<'_, T>,
    before: usize,
    after: usize,
    rows: Range<usize>,
) -> Result<Array2<T>> {
    stack_rows(None, x, before, after, 1, rows)
}

/// Rows `rows` of `[prefix | x stacked over t-before ..= t+after]` (the matrix form of
/// [`stack_context_beside`]), for any copyable element type: the networks' inputs are built
/// block by block with it.
///
/// # Errors
/// As [`stack_block`], and a `prefix` with another number of rows than `x`.
pub fn stack_beside_block<T: Copy>(
    prefix: ArrayView2<'_, T>,
    x: ArrayView2<'_, T>,
    before: usize,
    after: usize,
    rows: Range<usize>,
) -> Result<Array2<T>> {
    stack_beside_block_strided(prefix, x, before, after, 1, rows)
}

/// [`stack_beside_block`] with taps every `step` frames: `x` is stacked at the offsets
/// `-before * step, ..., -step, 0, step, ..., after * step` (`before + after + 1` taps reaching
/// `before * step` frames back), the matrix form of [`stack_context_beside_strided`].
///
/// # Errors
/// As [`stack_beside_block`], and a `step` of 0 or a reach above [`MAX_CONTEXT`].
pub fn stack_beside_block_strided<T: Copy>(
    prefix: ArrayView2<'_, T>,
    x: ArrayView2<'_, T>,
    before: usize,
    after: usize,
    step: usize,
    rows: Range<usize>,
) -> Result<Array2<T>> {
    if prefix.nrows() != x.nrows() {
        return Err(StackError::Window {
            detail: format!(
                "the columns to keep have {} frames, those to stack {}",
                prefix.nrows(),
                x.nrows()
            ),
        });
    }
    stack_rows(Some(prefix), x, before, after, step, rows)
}

/// Rows `rows` of `[prefix | x stacked over t-before*step ..= t+after*step every step frames]`
/// in one allocation (the prefix, if any, has as many rows as `x`; `rows` lies within them).
fn stack_rows<T: Copy>(
    prefix: Option<ArrayView2<'_, T>>,
    x: ArrayView2<'_, T>,
    before: usize,
    after: usize,
    step: usize,
    rows: Range<usize>,
) -> Result<Array2<T>> {
    let (t_len, dims) = x.dim();
    if t_len == 0 || dims == 0 {
        return Err(StackError::Empty {
            frames: t_len,
            columns: dims,
        });
    }
    if step == 0 {
        return Err(StackError::Window {
            detail: "a step of 0 frames between context taps; it must be >= 1".into(),
        });
    }
    let reach = |taps: usize| taps.checked_mul(step).filter(|&r| r <= MAX_CONTEXT);
    let (Some(reach_before), Some(_)) = (reach(before), reach(after)) else {
        return Err(StackError::Window {
            detail: format!(
                "context of {before} taps before and {after} after, every {step} frames; at most {MAX_CONTEXT} frames on each side"
            ),
        });
    };
    if rows.is_empty() || rows.end > t_len {
        return Err(StackError::Window {
            detail: format!("rows {}..{} of a {t_len}-frame input", rows.start, rows.end),
        });
    }
    let p = prefix.map_or(0, |v| v.ncols());
    let n_off = before + after + 1;
    let last = t_len as i64 - 1;
    let n_rows = rows.len();
    let too_large = || StackError::Window {
        detail: format!(
            "stacking {n_rows} frames x {dims} columns over {n_off} offsets (beside {p} columns) \
             needs more memory than can be allocated"
        ),
    };
    let width = dims
        .checked_mul(n_off)
        .and_then(|w| w.checked_add(p))
        .ok_or_else(too_large)?;
    let len = n_rows
        .checked_mul(width)
        .filter(|n| {
            n.checked_mul(size_of::<T>())
                .is_some_and(|b| b <= isize::MAX as usize)
        })
        .ok_or_else(too_large)?;
    // Rows copied as slices of contiguous buffers (a per-row ndarray slice-and-assign cost a
    // sixth of `synth`'s time), written once into a reserved buffer.
    let xs = contiguous(x);
    let pre = prefix.map(contiguous);
    let mut buf: Vec<T> = Vec::new();
    buf.try_reserve_exact(len).map_err(|_| too_large())?;
    for t in rows {
        if let Some(pre) = &pre {
            buf.extend_from_slice(&pre[t * p..(t + 1) * p]);
        }
        for k in 0..n_off {
            let src = (t as i64 + (k * step) as i64 - reach_before as i64).clamp(0, last) as usize;
            buf.extend_from_slice(&xs[src * dims..(src + 1) * dims]);
        }
    }
    let out = Array2::from_shape_vec((n_rows, width), buf).map_err(|_| too_large())?;
    Ok(out)
}

/// The values of `v` in row-major order, borrowed when they already are.
fn contiguous<'a, T: Copy>(v: ArrayView2<'a, T>) -> Cow<'a, [T]> {
    match v.to_slice() {
        Some(s) => Cow::Borrowed(s),
        None => Cow::Owned(v.iter().copied().collect()),
    }
}

/// The column names of `track` stacked over taps `-before..=after` every `step` frames,
/// offset-major.
fn stacked_names(track: &Track, before: usize, after: usize, step: usize) -> Vec<String> {
    let mut names = Vec::with_capacity(track.n_dims() * (before + after + 1));
    for k in -(before as i64)..=(after as i64) {
        let off = k * step as i64;
        names.extend(track.names().iter().map(|n| context_name(n, off)));
    }
    names
}

/// The name of column `name` at context `offset`: `name@-2`, `name@0`, `name@+2`.
pub fn context_name(name: &str, offset: i64) -> String {
    if offset > 0 {
        format!("{name}@+{offset}")
    } else {
        format!("{name}@{offset}")
    }
}

/// [`stack_matrix`] on a track, with the columns named by [`context_name`].
///
/// # Errors
/// An empty track.
pub fn stack_context(track: &Track, before: usize, after: usize) -> Result<Track> {
    let data = stack_matrix(track.view(), before, after)?;
    let names = stacked_names(track, before, after, 1);
    Ok(Track::with_start(data, track.rate(), track.start(), names)?)
}

/// `[prefix | stack_context(track)]` in one allocation: `prefix`'s columns, then `track`
/// stacked over `t-before ..= t+after` (the inputs of the bottleneck systems, which put the
/// speech features beside the stacked bottleneck features). Equal to [`Track::concat`] of
/// `prefix` and [`stack_context`] of `track`, without holding both.
///
/// # Errors
/// An empty track, a context above [`MAX_CONTEXT`], tracks on different time grids, or an
/// output too large to allocate.
pub fn stack_context_beside(
    prefix: &Track,
    track: &Track,
    before: usize,
    after: usize,
) -> Result<Track> {
    stack_context_beside_strided(prefix, track, before, after, 1)
}

/// [`stack_context_beside`] with taps every `step` frames: `track` is stacked at the offsets
/// `-before * step ..= after * step` in steps of `step` (`before + after + 1` taps; columns
/// named `{name}@{offset}` in frames, `z3@-10`, `z3@-5`, `z3@0`, ...). A wider reach for
/// the same number of columns: `step = 1` is [`stack_context_beside`].
///
/// # Errors
/// As [`stack_context_beside`], and a `step` of 0 or a reach above [`MAX_CONTEXT`] frames.
pub fn stack_context_beside_strided(
    prefix: &Track,
    track: &Track,
    before: usize,
    after: usize,
    step: usize,
) -> Result<Track> {
    if !prefix.same_grid(track) {
        return Err(StackError::Track(TrackError::GridMismatch {
            detail: format!(
                "the prefix has {} frames at {} Hz from {} s, the stacked track {} frames at {} Hz from {} s",
                prefix.n_frames(),
                prefix.rate(),
                prefix.start(),
                track.n_frames(),
                track.rate(),
                track.start()
            ),
        }));
    }
    let out = stack_rows(
        Some(prefix.view()),
        track.view(),
        before,
        after,
        step,
        0..track.n_frames(),
    )?;
    let mut names = prefix.names().to_vec();
    names.extend(stacked_names(track, before, after, step));
    Ok(Track::with_start(out, track.rate(), track.start(), names)?)
}

/// What [`windows`] does with the frames left over after the last full window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Remainder {
    /// Leave them out (every window is full; up to `w - 1` frames are unused).
    Drop,
    /// Add one more full window ending at the last frame, overlapping the one before it, so
    /// every frame is used and every window is full. A sequence shorter than `w` gives one
    /// window of the whole sequence. The default for training.
    ShiftBack,
    /// Add a shorter final window with the leftover frames.
    Short,
}

/// Cuts `n_frames` into consecutive windows of `w` frames, with the remainder treated as
/// `rule` says.
///
/// # Errors
/// `w == 0` or `n_frames == 0`.
pub fn windows(n_frames: usize, w: usize, rule: Remainder) -> Result<Vec<Range<usize>>> {
    if w == 0 || n_frames == 0 {
        return Err(StackError::Window {
            detail: format!("window length {w} over {n_frames} frames; both must be >= 1"),
        });
    }
    let full = n_frames / w;
    let mut out: Vec<Range<usize>> = (0..full).map(|k| k * w..(k + 1) * w).collect();
    let rest = n_frames % w;
    if rest > 0 {
        match rule {
            Remainder::Drop => {}
            Remainder::ShiftBack => out.push(n_frames.saturating_sub(w)..n_frames),
            Remainder::Short => out.push(full * w..n_frames),
        }
    }
    if out.is_empty() {
        return Err(StackError::Window {
            detail: format!(
                "{n_frames} frames hold no complete window of {w} and the rule is Drop"
            ),
        });
    }
    Ok(out)
}
