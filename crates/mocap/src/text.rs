//! Text marker formats: OptiTrack Motive CSV export (format 1.23) and TRC (OpenSim / Motion
//! Analysis). Both mark a missing marker with an empty field (TRC writers also use NaN).
//! A UTF-8 byte-order mark (Excel and some Windows exports write one) is skipped; rates are
//! checked against [`crate::CAPTURE_RATE_HZ`] with the line and field named.

use crate::error::{MocapError, Result};
use crate::markers::{check_capture_rate, mm_per_unit, MarkerSet, MAX_MOCAP_LEN};
use ndarray::Array3;
use std::path::Path;

fn read_text(path: &Path) -> Result<String> {
    let bytes = hms_track::read_bounded(path, MAX_MOCAP_LEN).map_err(|source| MocapError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut text = String::from_utf8(bytes).map_err(|e| MocapError::Format {
        path: path.to_path_buf(),
        detail: format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
    })?;
    if text.starts_with('\u{feff}') {
        text.drain(..'\u{feff}'.len_utf8());
    }
    Ok(text)
}

fn err(path: &Path, detail: String) -> MocapError {
    MocapError::Format {
        path: path.to_path_buf(),
        detail,
    }
}

/// Splits one CSV line, honouring double quotes.
fn split_csv(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '"' if quoted && chars.peek() == Some(&'"') => {
                cur.push('"');
                chars.next();
            }
            '"' => quoted = !quoted,
            ',' if !quoted => out.push(std::mem::take(&mut cur)),
            _ => cur.push(c),
        }
    }
    out.push(cur);
    out.into_iter().map(|f| f.trim().to_string()).collect()
}

fn parse_cell(s: &str) -> std::result::Result<f64, ()> {
    let s = s.trim();
    if s.is_empty() || s.eq_ignore_ascii_case("nan") {
        return Ok(f64::NAN);
    }
    s.parse::<f64>().map_err(|_| ())
}

/// Reads the marker positions of an OptiTrack Motive CSV export (format version 1.23).
///
/// Marker columns are those whose type is `Marker`, `Rigid Body Marker` or `Bone Marker` with
/// `Position` X, Y, Z; rigid-body rotations and quality columns are skipped. The rate is the
/// `Export Frame Rate` and the units the `Length Units` of the first line.
///
/// # Errors
/// A missing file, a first line without the format version, rate or units, a header block
/// that is too short, a non-numeric cell (named by line and column).
pub fn read_motive_csv(path: &Path) -> Result<MarkerSet> {
    let text = read_text(path)?;
    let lines: Vec<&str> = text.lines().collect();
    let first = lines
        .first()
        .ok_or_else(|| err(path, "empty file".into()))?;
    let kv = split_csv(first);
    let get = |key: &str| -> Option<String> {
        kv.iter()
            .position(|k| k.eq_ignore_ascii_case(key))
            .and_then(|i| kv.get(i + 1).cloned())
    };
    if get("Format Version").is_none() {
        return Err(err(
            path,
            "line 1: no 'Format Version' (not a Motive CSV export)".into(),
        ));
    }
    let (field, rate_text) = match get("Export Frame Rate") {
        Some(r) => ("Export Frame Rate", r),
        None => (
            "Capture Frame Rate",
            get("Capture Frame Rate")
                .ok_or_else(|| err(path, "line 1: no 'Export Frame Rate'".into()))?,
        ),
    };
    let rate: f64 = rate_text.parse().map_err(|_| {
        err(
            path,
            format!("line 1: {field} {rate_text:?} is not a number"),
        )
    })?;
    check_capture_rate(path, &format!("line 1: {field}"), rate)?;
    let units = get("Length Units").unwrap_or_else(|| "Millimeters".into());
    let to_mm = mm_per_unit(&units).ok_or_else(|| {
        err(
            path,
            format!("line 1: Length Units {units:?} not understood"),
        )
    })?;
    // Find the header rows by their labels in column 1 / column 0.
    let find = |pred: &dyn Fn(&[String]) -> bool| -> Option<usize> {
        lines.iter().position(|l| pred(&split_csv(l)))
    };
    let type_row = find(&|f| f.get(1).map(|s| s == "Type").unwrap_or(false))
        .ok_or_else(|| err(path, "no ',Type,' header row".into()))?;
    let name_row = find(&|f| f.get(1).map(|s| s == "Name").unwrap_or(false))
        .ok_or_else(|| err(path, "no ',Name,' header row".into()))?;
    let axis_row = find(&|f| f.first().map(|s| s == "Frame").unwrap_or(false))
        .ok_or_else(|| err(path, "no 'Frame,Time' header row".into()))?;
    if axis_row == 0 || axis_row < name_row {
        return Err(err(path, "header rows are out of order".into()));
    }
    let types = split_csv(lines[type_row]);
    let names = split_csv(lines[name_row]);
    let kinds = split_csv(lines[axis_row - 1]);
    let axes = split_csv(lines[axis_row]);
    let mut labels: Vec<String> = Vec::new();
    let mut cols: Vec<[usize; 3]> = Vec::new();
    let mut c = 2;
    while c + 2 < axes.len() {
        let ty = types.get(c).map(String::as_str).unwrap_or("");
        let is_marker = matches!(ty, "Marker" | "Rigid Body Marker" | "Bone Marker");
        let is_pos = kinds.get(c).map(|k| k == "Position").unwrap_or(false);
        if is_marker && is_pos && axes[c] == "X" && axes[c + 1] == "Y" && axes[c + 2] == "Z" {
            labels.push(
                names
                    .get(c)
                    .cloned()
                    .unwrap_or_else(|| format!("Marker{}", labels.len() + 1)),
            );
            cols.push([c, c + 1, c + 2]);
            c += 3;
        } else {
            c += 1;
        }
    }
    if labels.is_empty() {
        return Err(err(
            path,
            "no marker position columns (Type 'Marker', 'Position' X/Y/Z)".into(),
        ));
    }
    let data: Vec<(usize, Vec<String>)> = lines
        .iter()
        .enumerate()
        .skip(axis_row + 1)
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| (i, split_csv(l)))
        .collect();
    let mut pos = Array3::<f64>::from_elem((data.len(), labels.len(), 3), f64::NAN);
    for (t, (line_no, fields)) in data.iter().enumerate() {
        for (m, cc) in cols.iter().enumerate() {
            for k in 0..3 {
                let cell = fields.get(cc[k]).map(String::as_str).unwrap_or("");
                let v = parse_cell(cell).map_err(|_| {
                    err(
                        path,
                        format!(
                            "line {}, column {}: {cell:?} is not a number",
                            line_no + 1,
                            cc[k] + 1
                        ),
                    )
                })?;
                pos[[t, m, k]] = v * to_mm;
            }
        }
    }
    MarkerSet::new(pos, rate, labels, &units)
}

/// Reads a TRC file (tab-separated; `PathFileType 4`).
///
/// # Errors
/// A missing file, a header that does not follow the TRC layout (line 3 must hold 8 values),
/// unknown units, a `NumFrames` that is not a whole number or exceeds the rows present
/// (truncated; rows beyond it are ignored with a warning in [`MarkerSet::warnings`], as
/// BVH's `Frames:`), a last row cut short without a line end, a non-numeric cell (named by
/// line and column).
pub fn read_trc(path: &Path) -> Result<MarkerSet> {
    let text = read_text(path)?;
    let lines: Vec<&str> = text.lines().collect();
    if lines.len() < 5 || !lines[0].starts_with("PathFileType") {
        return Err(err(
            path,
            "not a TRC file: line 1 must start with 'PathFileType'".into(),
        ));
    }
    let h = read_trc_header(&lines, path)?;
    let (data, warnings) = trc_rows(&text, &lines, h.n_markers, h.n_frames, path)?;
    let pos = trc_positions(&data, h.n_markers, h.to_mm, path)?;
    let mut set = MarkerSet::new(pos, h.rate, h.labels, &h.units)?;
    set.warnings = warnings;
    Ok(set)
}

/// The TRC header values (lines 2 to 4) the reader uses.
struct TrcHeader {
    rate: f64,
    units: String,
    to_mm: f64,
    n_markers: usize,
    labels: Vec<String>,
    n_frames: u64,
}

/// Reads the header keys and values (lines 2 and 3) and the marker names (line 4).
fn read_trc_header(lines: &[&str], path: &Path) -> Result<TrcHeader> {
    let keys: Vec<&str> = lines[1].split('\t').map(str::trim).collect();
    let vals: Vec<&str> = lines[2].split('\t').map(str::trim).collect();
    if vals.len() < 8 || keys.len() < 8 {
        return Err(err(
            path,
            format!("line 3: expected 8 header values, found {}", vals.len()),
        ));
    }
    let val = |key: &str| {
        keys.iter()
            .position(|k| k.eq_ignore_ascii_case(key))
            .and_then(|i| vals.get(i).copied())
    };
    let rate_text = val("DataRate").unwrap_or("");
    let rate: f64 = rate_text.parse().map_err(|_| {
        err(
            path,
            format!("line 3: DataRate {rate_text:?} is not a number"),
        )
    })?;
    check_capture_rate(path, "line 3: DataRate", rate)?;
    let units = val("Units").unwrap_or("mm").to_string();
    let to_mm = mm_per_unit(&units)
        .ok_or_else(|| err(path, format!("line 3: Units {units:?} not understood")))?;
    let n_text = val("NumMarkers").unwrap_or("");
    let n_markers: usize = n_text.parse().map_err(|_| {
        err(
            path,
            format!("line 3: NumMarkers {n_text:?} is not a whole number"),
        )
    })?;
    let head: Vec<&str> = lines[3].split('\t').collect();
    let labels: Vec<String> = head
        .iter()
        .skip(2)
        .map(|s| s.trim())
        .filter(|s| !s.is_empty())
        .map(String::from)
        .collect();
    if labels.len() != n_markers {
        return Err(err(
            path,
            format!(
                "line 4 names {} markers, NumMarkers says {n_markers}",
                labels.len()
            ),
        ));
    }
    let nf_text = val("NumFrames").unwrap_or("");
    let n_frames: u64 = nf_text.parse().map_err(|_| {
        err(
            path,
            format!("line 3: NumFrames {nf_text:?} is not a whole number"),
        )
    })?;
    Ok(TrcHeader {
        rate,
        units,
        to_mm,
        n_markers,
        labels,
        n_frames,
    })
}

/// A data row: its 0-based line index and its tab-separated fields.
type TrcRow<'a> = (usize, Vec<&'a str>);

/// The data rows (from line 6), cut to `NumFrames` with a warning for the rest; a truncated
/// file is an error.
fn trc_rows<'a>(
    text: &str,
    lines: &[&'a str],
    n_markers: usize,
    n_frames: u64,
    path: &Path,
) -> Result<(Vec<TrcRow<'a>>, Vec<String>)> {
    let mut data: Vec<TrcRow<'a>> = lines
        .iter()
        .enumerate()
        .skip(5)
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| (i, l.split('\t').collect()))
        .collect();
    // A last row cut short with no line end is a truncated file, not a frame whose markers
    // are missing.
    let width = 2 + 3 * n_markers;
    if let Some((line_no, fields)) = data.last() {
        if fields.len() < width && !text.ends_with('\n') {
            return Err(err(
                path,
                format!(
                    "line {}: the last row has {} of its {width} fields and no line end: the file is truncated",
                    line_no + 1,
                    fields.len()
                ),
            ));
        }
    }
    // NumFrames is treated as BVH's `Frames:`: fewer rows is a truncated file, rows beyond
    // it are ignored with a warning.
    let rows = data.len() as u64;
    if rows < n_frames {
        let last = data.last().map_or(5, |(l, _)| l + 1);
        return Err(err(
            path,
            format!(
                "line {last}: truncated: NumFrames is {n_frames} (line 3) but {rows} rows follow"
            ),
        ));
    }
    let mut warnings = Vec::new();
    if rows > n_frames {
        warnings.push(format!(
            "{} row(s) after the {n_frames} frames that NumFrames declares were ignored",
            rows - n_frames
        ));
        data.truncate(n_frames as usize);
    }
    Ok((data, warnings))
}

/// The marker positions of the rows in millimetres (empty or NaN cells are missing).
fn trc_positions(
    data: &[TrcRow<'_>],
    n_markers: usize,
    to_mm: f64,
    path: &Path,
) -> Result<Array3<f64>> {
    let mut pos = Array3::<f64>::from_elem((data.len(), n_markers, 3), f64::NAN);
    for (t, (line_no, fields)) in data.iter().enumerate() {
        for m in 0..n_markers {
            for k in 0..3 {
                let col = 2 + 3 * m + k;
                let cell = fields.get(col).copied().unwrap_or("");
                let v = parse_cell(cell).map_err(|_| {
                    err(
                        path,
                        format!(
                            "line {}, column {}: {cell:?} is not a number",
                            line_no + 1,
                            col + 1
                        ),
                    )
                })?;
                pos[[t, m, k]] = v * to_mm;
            }
        }
    }
    Ok(pos)
}
