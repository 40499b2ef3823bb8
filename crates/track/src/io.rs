//! `.npy` storage of tracks with a JSON sidecar, and atomic file writes.
//!
//! A track `feat.npy` (float64, C order, frames x columns) is accompanied by `feat.json`
//! holding [`TrackMeta`]: column names, frame rate, start time, frame count and any extra
//! fields the writer adds (parameters, provenance). numpy reads the matrix directly.

use crate::error::{Result, TrackError};
use crate::track::Track;
use ndarray::Array2;
use ndarray_npy::{ReadNpyExt, WriteNpyExt};
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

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
///
/// # Errors
/// Any I/O error, or one returned by `fill`.
pub fn write_atomic<F>(path: &Path, fill: F) -> Result<()>
where
    F: FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
{
    let io_err = |source| TrackError::Io {
        path: path.to_path_buf(),
        source,
    };
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let file_name = path
        .file_name()
        .ok_or_else(|| io_err(std::io::Error::other("path has no file name")))?;
    // Unique per process and call, so that two writers of the same path (threads of one
    // process, e.g. two recordings sharing a cache entry) never share a temporary file.
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{}",
        file_name.to_string_lossy(),
        std::process::id(),
        COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ));
    let result = (|| {
        let file = File::create(&tmp)?;
        let mut w = BufWriter::new(file);
        fill(&mut w)?;
        w.flush()?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_err(e));
    }
    Ok(())
}

/// Writes a bare float64 matrix as `.npy`, atomically.
///
/// # Errors
/// I/O errors.
pub fn write_matrix_npy(path: &Path, x: &Array2<f64>) -> Result<()> {
    write_atomic(path, |w| {
        // Standard layout is what numpy expects for C order.
        let x = x.as_standard_layout();
        x.write_npy(w).map_err(std::io::Error::other)
    })
}

/// Reads a float64 2-D `.npy` matrix.
///
/// # Errors
/// A missing file, a file that is not `.npy`, or one of another type or rank.
pub fn read_matrix_npy(path: &Path) -> Result<Array2<f64>> {
    let f = File::open(path).map_err(|source| TrackError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    Array2::<f64>::read_npy(BufReader::new(f)).map_err(|e| TrackError::Npy {
        path: path.to_path_buf(),
        detail: format!("{e} (expected a 2-D float64 array)"),
    })
}

impl Track {
    /// Writes the track to `path` (`.npy`) and its sidecar (`.json`), both atomically.
    /// `extra` fields are stored in the sidecar next to the standard ones.
    ///
    /// # Errors
    /// I/O errors.
    pub fn write_npy(
        &self,
        path: &Path,
        extra: serde_json::Map<String, serde_json::Value>,
    ) -> Result<()> {
        let meta = TrackMeta {
            columns: self.names().to_vec(),
            rate: self.rate(),
            start: self.start(),
            frames: self.n_frames(),
            extra,
        };
        let side = sidecar_path(path);
        let json = serde_json::to_vec_pretty(&meta).map_err(|e| TrackError::Sidecar {
            path: side.clone(),
            detail: e.to_string(),
        })?;
        write_matrix_npy(path, self.data())?;
        write_atomic(&side, |w| w.write_all(&json))
    }

    /// Reads a track written by [`Track::write_npy`]; returns it with its sidecar.
    ///
    /// # Errors
    /// A missing or malformed matrix or sidecar, or a sidecar that does not fit the matrix.
    pub fn read_npy(path: &Path) -> Result<(Track, TrackMeta)> {
        let data = read_matrix_npy(path)?;
        let side = sidecar_path(path);
        let text = std::fs::read(&side).map_err(|source| TrackError::Io {
            path: side.clone(),
            source,
        })?;
        let meta: TrackMeta = serde_json::from_slice(&text).map_err(|e| TrackError::Sidecar {
            path: side.clone(),
            detail: e.to_string(),
        })?;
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
        let track = Track::with_start(data, meta.rate, meta.start, meta.columns.clone())?;
        Ok((track, meta))
    }
}
