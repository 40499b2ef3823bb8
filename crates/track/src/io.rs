//! `.npy` storage of tracks with a JSON sidecar, and atomic file writes.
//!
//! A track `feat.npy` (float64, C order, frames x columns) is accompanied by `feat.json`
//! holding [`TrackMeta`]: column names, frame rate, start time, frame count, the SHA-256 of
//! the matrix file and any extra fields the writer adds (parameters, provenance). numpy reads
//! the matrix directly. The pair is written as one unit ([`OutputSet`]: matrix first, sidecar
//! last), and [`Track::read_npy`] refuses a sidecar whose hash does not match its matrix, so an
//! interrupted rewrite is never read as a mix of two results.

use crate::commit::OutputSet;
use crate::error::{Result, TrackError};
use crate::npy;
use crate::track::Track;
use ndarray::Array2;
use ndarray_npy::WriteNpyExt;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};

/// Largest sidecar read, in bytes (a sidecar of 100,000 column names is about 3 MB).
pub const MAX_SIDECAR_LEN: u64 = 64 << 20;

/// The sidecar of a track stored as `.npy`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackMeta {
    /// Column names, one per column of the matrix.
    pub columns: Vec<String>,
    /// Frames per second.
    pub rate: f64,
    /// Time of frame 0 in seconds.
    #[serde(default)]
    pub start: f64,
    /// Number of frames, checked against the matrix on reading.
    pub frames: usize,
    /// SHA-256 (lower-case hex) of the whole `.npy` file this sidecar describes, checked on
    /// reading; absent in sidecars written before it was introduced (then only the shape is
    /// checked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub npy_sha256: Option<String>,
    /// Anything else the writer recorded (parameters, tool versions, provenance).
    #[serde(default, skip_serializing_if = "serde_json::Map::is_empty")]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// The sidecar path of a `.npy` path: the same name with extension `.json`.
pub fn sidecar_path(npy: &Path) -> PathBuf {
    npy.with_extension("json")
}

/// Writes a file atomically: the content goes to a temporary file in the same folder, which is
/// flushed, synced and then renamed over `path`. A failure leaves any earlier file untouched.
/// For several files that belong together use [`OutputSet`].
///
/// # Errors
/// A missing folder, `path` being a folder, any I/O error, or one returned by `fill`.
pub fn write_atomic<F>(path: &Path, fill: F) -> Result<()>
where
    F: FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
{
    let mut set = OutputSet::new();
    set.stage(path, fill)?;
    set.commit()
}

/// Writes a bare float64 matrix as `.npy`, atomically.
///
/// # Errors
/// I/O errors.
pub fn write_matrix_npy(path: &Path, x: &Array2<f64>) -> Result<()> {
    write_atomic(path, |w| write_npy_to(w, x))
}

fn write_npy_to<W: Write>(w: W, x: &Array2<f64>) -> std::io::Result<()> {
    // Standard layout is what numpy expects for C order.
    let x = x.as_standard_layout();
    x.write_npy(w).map_err(std::io::Error::other)
}

/// Reads a float64 2-D `.npy` matrix (little- or big-endian, C or Fortran order; versions
/// 1.0 to 3.0). The header's shape is checked against the file's length before the data is
/// allocated, so memory use is bounded by the file's size.
///
/// # Errors
/// A missing file, a file that is not `.npy`, one of another type or rank, a header longer
/// than [`npy::MAX_HEADER_LEN`](crate::MAX_HEADER_LEN) bytes, or a data size that differs
/// from the header's shape (truncated or with extra bytes).
pub fn read_matrix_npy(path: &Path) -> Result<Array2<f64>> {
    Ok(npy::read(path, false)?.data)
}

/// A writer that hashes what passes through it.
struct Hashing<W> {
    inner: W,
    hasher: Sha256,
}

impl<W: Write> Write for Hashing<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// Refuses a matrix path whose sidecar would be the same file.
fn check_matrix_path(path: &Path) -> Result<()> {
    let side = sidecar_path(path);
    if side == path
        || path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"))
    {
        return Err(TrackError::Output {
            path: path.to_path_buf(),
            detail: format!(
                "a track's matrix cannot end in .json: its sidecar {} would overwrite it; \
                 use a .npy name",
                side.display()
            ),
        });
    }
    Ok(())
}

fn read_sidecar(side: &Path) -> Result<TrackMeta> {
    let io_err = |source| TrackError::Io {
        path: side.to_path_buf(),
        source,
    };
    let (file, meta) = crate::input::open_regular(side).map_err(io_err)?;
    let len = meta.len();
    if len > MAX_SIDECAR_LEN {
        return Err(TrackError::Sidecar {
            path: side.to_path_buf(),
            detail: format!("{len} bytes; a sidecar is at most {MAX_SIDECAR_LEN} bytes"),
        });
    }
    let mut text = Vec::with_capacity(len as usize);
    file.take(MAX_SIDECAR_LEN)
        .read_to_end(&mut text)
        .map_err(io_err)?;
    serde_json::from_slice(&text).map_err(|e| TrackError::Sidecar {
        path: side.to_path_buf(),
        detail: e.to_string(),
    })
}

impl Track {
    /// Writes the track to `path` (`.npy`) and its sidecar (`.json`) as one unit (see
    /// [`OutputSet`]). `extra` fields are stored in the sidecar next to the standard ones.
    ///
    /// # Errors
    /// A `path` whose sidecar would be itself (a name ending in `.json`), a missing folder,
    /// I/O errors. Earlier files at both paths are untouched on error.
    pub fn write_npy(
        &self,
        path: &Path,
        extra: serde_json::Map<String, serde_json::Value>,
    ) -> Result<()> {
        let mut set = OutputSet::new();
        self.stage_npy(&mut set, path, extra)?;
        set.commit()
    }

    /// Reserves `path` and its sidecar in `set` (see [`OutputSet::reserve`]), so a command can
    /// refuse a bad output path before doing its work.
    ///
    /// # Errors
    /// A `path` whose sidecar would be itself, and the errors of [`OutputSet::reserve`].
    pub fn reserve_npy(set: &mut OutputSet, path: &Path) -> Result<()> {
        check_matrix_path(path)?;
        set.reserve(path)?;
        set.reserve(&sidecar_path(path))
    }

    /// Stages the track's `.npy` and then its sidecar in `set`; nothing is in place before
    /// [`OutputSet::commit`]. Use it to write a track together with other outputs as one unit.
    ///
    /// # Errors
    /// As [`Track::write_npy`], and a path already staged in `set`.
    pub fn stage_npy(
        &self,
        set: &mut OutputSet,
        path: &Path,
        extra: serde_json::Map<String, serde_json::Value>,
    ) -> Result<()> {
        check_matrix_path(path)?;
        let side = sidecar_path(path);
        let mut digest = None;
        set.stage(path, |w| {
            let mut h = Hashing {
                inner: w,
                hasher: Sha256::new(),
            };
            write_npy_to(&mut h, self.data())?;
            digest = Some(npy::hex(&h.hasher.finalize()));
            Ok(())
        })?;
        let meta = TrackMeta {
            columns: self.names().to_vec(),
            rate: self.rate(),
            start: self.start(),
            frames: self.n_frames(),
            npy_sha256: digest,
            extra,
        };
        let json = serde_json::to_vec_pretty(&meta).map_err(|e| TrackError::Sidecar {
            path: side.clone(),
            detail: e.to_string(),
        })?;
        set.stage_bytes(&side, &json)
    }

    /// Reads a track written by [`Track::write_npy`]; returns it with its sidecar.
    ///
    /// # Errors
    /// A missing or malformed matrix or sidecar, a sidecar that does not fit the matrix (shape
    /// or SHA-256), or values that break a track's invariants (named with the file).
    pub fn read_npy(path: &Path) -> Result<(Track, TrackMeta)> {
        let m = npy::read(path, true)?;
        let sha256 = m.sha256.unwrap_or_default();
        let data = m.data;
        let side = sidecar_path(path);
        let meta = read_sidecar(&side)?;
        if let Some(want) = &meta.npy_sha256 {
            if !want.eq_ignore_ascii_case(&sha256) {
                return Err(TrackError::Sidecar {
                    path: side,
                    detail: format!(
                        "describes another version of {}: its npy_sha256 is {want}, the file's \
                         is {}; the two were not written together (an interrupted write?); \
                         rewrite them",
                        path.display(),
                        sha256
                    ),
                });
            }
        }
        if meta.frames != data.nrows() || meta.columns.len() != data.ncols() {
            return Err(TrackError::Sidecar {
                path: side,
                detail: format!(
                    "sidecar says {} frames x {} columns, the matrix is {} x {}",
                    meta.frames,
                    meta.columns.len(),
                    data.nrows(),
                    data.ncols()
                ),
            });
        }
        let track =
            Track::with_start(data, meta.rate, meta.start, meta.columns.clone()).map_err(|e| {
                TrackError::File {
                    path: path.to_path_buf(),
                    source: Box::new(e),
                }
            })?;
        Ok((track, meta))
    }
}
