//! The marker-set type every reader returns: frames x markers x 3 positions in millimetres,
//! NaN where a marker is missing.

use crate::error::{MocapError, Result};
use ndarray::{Array3, Axis};
use std::path::Path;

/// Capture rates (frames per second) the readers accept: a file claiming a rate outside is
/// rejected, naming the file and the field. Head motion is not resolved below 10 Hz, and no
/// optical or inertial system records above 10 kHz.
pub const CAPTURE_RATE_HZ: (f64, f64) = (10.0, 10_000.0);

/// The largest motion-capture file the readers read, in bytes (2 GiB: hours of a full-body
/// C3D). Files are opened with [`hms_track::read_bounded`]: a FIFO or device is refused.
pub const MAX_MOCAP_LEN: u64 = 2 << 30;

/// Output rates (frames per second) head tracks and BVH files can be resampled to.
pub const OUTPUT_RATE_HZ: (f64, f64) = (10.0, 1_000.0);

/// Whether `rate` lies in `range` (inclusive; NaN and infinities do not).
pub fn rate_in(rate: f64, range: (f64, f64)) -> bool {
    rate.is_finite() && rate >= range.0 && rate <= range.1
}

/// The error for a file whose `field` states a capture rate outside [`CAPTURE_RATE_HZ`].
pub(crate) fn check_capture_rate(path: &Path, field: &str, rate: f64) -> Result<()> {
    if rate_in(rate, CAPTURE_RATE_HZ) {
        return Ok(());
    }
    Err(MocapError::Format {
        path: path.to_path_buf(),
        detail: format!(
            "{field} is {rate} Hz; capture rates must lie in {}..{} Hz",
            CAPTURE_RATE_HZ.0, CAPTURE_RATE_HZ.1
        ),
    })
}

/// Marker trajectories in lab coordinates.
///
/// `positions[[t, m, k]]` is coordinate `k` (x, y, z) of marker `m` in frame `t`, in
/// millimetres (readers convert from the file's units). A missing (occluded, invalid) marker
/// has NaN in all three coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerSet {
    /// frames x markers x 3, millimetres, NaN = missing.
    pub positions: Array3<f64>,
    /// Frames per second.
    pub rate: f64,
    /// One label per marker, trimmed (e.g. `Derrick:LFHD`).
    pub labels: Vec<String>,
    /// The units the file stated (`mm`, `m`, ...), for information; positions are in mm.
    pub source_units: String,
    /// What the reader found odd but could read (fields that disagree, and which one it
    /// trusted); empty for a clean file. Commands show them and record them in sidecars.
    pub warnings: Vec<String>,
}

impl MarkerSet {
    /// Builds a marker set, checking shape, rate and labels; non-finite coordinates make the
    /// whole marker missing in that frame.
    ///
    /// # Errors
    /// A rate outside [`CAPTURE_RATE_HZ`], a label count that differs from the marker count,
    /// or a shape that is not frames x markers x 3.
    pub fn new(
        mut positions: Array3<f64>,
        rate: f64,
        labels: Vec<String>,
        source_units: &str,
    ) -> Result<Self> {
        if !rate_in(rate, CAPTURE_RATE_HZ) {
            return Err(MocapError::Parameter {
                name: "rate",
                value: rate.to_string(),
                why: "the capture rate must lie in 10..10000 Hz",
            });
        }
        let (_, m, k) = positions.dim();
        if k != 3 || labels.len() != m {
            return Err(MocapError::Parameter {
                name: "positions",
                value: format!("{:?} with {} labels", positions.dim(), labels.len()),
                why: "must be frames x markers x 3 with one label per marker",
            });
        }
        for mut frame in positions.axis_iter_mut(Axis(0)) {
            for mut p in frame.axis_iter_mut(Axis(0)) {
                if p.iter().any(|v| !v.is_finite()) {
                    p.fill(f64::NAN);
                }
            }
        }
        Ok(Self {
            positions,
            rate,
            labels,
            source_units: source_units.to_string(),
            warnings: Vec::new(),
        })
    }

    /// Number of frames.
    pub fn n_frames(&self) -> usize {
        self.positions.dim().0
    }

    /// Number of markers.
    pub fn n_markers(&self) -> usize {
        self.positions.dim().1
    }

    /// Whether marker `m` is present in frame `t`.
    pub fn is_valid(&self, t: usize, m: usize) -> bool {
        !self.positions[[t, m, 0]].is_nan()
    }

    /// Index of the marker `name`: an exact label match, else a unique case-insensitive one,
    /// else a match of the part after the last `:` (Motive and Vicon prefix labels with the
    /// subject), exact and then case-insensitive.
    ///
    /// # Errors
    /// No match (the error lists every label) or several matches.
    pub fn index_of(&self, name: &str) -> Result<usize> {
        if let Some(i) = self.labels.iter().position(|l| l == name) {
            return Ok(i);
        }
        let ci: Vec<usize> = (0..self.labels.len())
            .filter(|&i| self.labels[i].eq_ignore_ascii_case(name))
            .collect();
        if ci.len() == 1 {
            return Ok(ci[0]);
        }
        let short = |l: &String| l.rsplit(':').next().unwrap_or(l).trim().to_string();
        for eq in [
            &(|a: &str, b: &str| a == b) as &dyn Fn(&str, &str) -> bool,
            &|a: &str, b: &str| a.eq_ignore_ascii_case(b),
        ] {
            let hits: Vec<usize> = (0..self.labels.len())
                .filter(|&i| eq(&short(&self.labels[i]), name))
                .collect();
            match hits.len() {
                0 => continue,
                1 => return Ok(hits[0]),
                _ => {
                    return Err(MocapError::AmbiguousMarker {
                        name: name.to_string(),
                        matches: hits
                            .iter()
                            .map(|&i| self.labels[i].clone())
                            .collect::<Vec<_>>()
                            .join(", "),
                    })
                }
            }
        }
        Err(MocapError::UnknownMarker {
            name: name.to_string(),
            available: self.labels.join(", "),
        })
    }

    /// A marker set with only the named markers, in that order.
    ///
    /// # Errors
    /// An unknown or ambiguous name.
    pub fn select(&self, names: &[&str]) -> Result<MarkerSet> {
        let idx = names
            .iter()
            .map(|n| self.index_of(n))
            .collect::<Result<Vec<_>>>()?;
        Ok(MarkerSet {
            positions: self.positions.select(Axis(1), &idx),
            rate: self.rate,
            labels: idx.iter().map(|&i| self.labels[i].clone()).collect(),
            source_units: self.source_units.clone(),
            warnings: self.warnings.clone(),
        })
    }
}

/// Millimetres per unit for the unit names the formats use (`mm`, `cm`, `dm`, `m`, and the
/// spelled-out forms of Motive), case-insensitive.
pub fn mm_per_unit(units: &str) -> Option<f64> {
    match units.trim().to_ascii_lowercase().as_str() {
        "mm" | "millimeters" | "millimetres" | "" => Some(1.0),
        "cm" | "centimeters" | "centimetres" => Some(10.0),
        "dm" => Some(100.0),
        "m" | "meters" | "metres" => Some(1000.0),
        _ => None,
    }
}
