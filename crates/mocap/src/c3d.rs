//! C3D reader (header, parameter section, 3-D point data; Intel, DEC and MIPS processor
//! types; int16 and float32 storage) and a minimal writer for tests and simulated corpora.
//!
//! Rules follow the C3D manual (c3d.org): block 1 is the header, whose first two bytes are
//! the parameter block number and 0x50; byte 4 of the parameter section is the processor type
//! (84 Intel, 85 DEC, 86 MIPS); `POINT:SCALE < 0` means float storage; a point is invalid when
//! its fourth word is negative or a coordinate is not finite. Frame counts come from
//! `POINT:FRAMES`, not the header.

use crate::error::{MocapError, Result};
use crate::markers::{mm_per_unit, MarkerSet};
use ndarray::Array3;
use std::collections::HashMap;
use std::path::Path;

const BLOCK: usize = 512;

/// The processor type of a C3D file: it fixes byte order and float format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Processor {
    /// 84: little-endian integers, IEEE floats.
    Intel,
    /// 85: little-endian integers, DEC (VAX F) floats.
    Dec,
    /// 86: big-endian integers and IEEE floats (SGI/MIPS).
    Mips,
}

impl Processor {
    fn from_byte(b: u8) -> Option<Self> {
        match b {
            84 => Some(Self::Intel),
            85 => Some(Self::Dec),
            86 => Some(Self::Mips),
            _ => None,
        }
    }

    fn byte(self) -> u8 {
        match self {
            Self::Intel => 84,
            Self::Dec => 85,
            Self::Mips => 86,
        }
    }

    fn i16(self, b: &[u8]) -> i16 {
        match self {
            Self::Mips => i16::from_be_bytes([b[0], b[1]]),
            _ => i16::from_le_bytes([b[0], b[1]]),
        }
    }

    fn u16(self, b: &[u8]) -> u16 {
        self.i16(b) as u16
    }

    fn f32(self, b: &[u8]) -> f32 {
        match self {
            Self::Intel => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            Self::Mips => f32::from_be_bytes([b[0], b[1], b[2], b[3]]),
            Self::Dec => {
                // Swap the 16-bit halves; the exponent bias differs by 2 (a factor of 4).
                let v = f32::from_le_bytes([b[2], b[3], b[0], b[1]]);
                v / 4.0
            }
        }
    }

    fn put_i16(self, v: i16, out: &mut Vec<u8>) {
        match self {
            Self::Mips => out.extend_from_slice(&v.to_be_bytes()),
            _ => out.extend_from_slice(&v.to_le_bytes()),
        }
    }

    fn put_f32(self, v: f32, out: &mut Vec<u8>) {
        match self {
            Self::Intel => out.extend_from_slice(&v.to_le_bytes()),
            Self::Mips => out.extend_from_slice(&v.to_be_bytes()),
            Self::Dec => {
                let b = (v * 4.0).to_le_bytes();
                out.extend_from_slice(&[b[2], b[3], b[0], b[1]]);
            }
        }
    }
}

/// One parameter's value.
#[derive(Debug, Clone, PartialEq)]
enum Value {
    Chars { dims: Vec<usize>, data: Vec<u8> },
    Ints(Vec<i64>),
    Floats(Vec<f64>),
}

struct Params {
    map: HashMap<(String, String), Value>,
}

impl Params {
    fn get(&self, group: &str, name: &str) -> Option<&Value> {
        self.map.get(&(group.to_string(), name.to_string()))
    }

    fn number(&self, group: &str, name: &str) -> Option<f64> {
        match self.get(group, name)? {
            Value::Ints(v) => v.first().map(|&x| x as f64),
            Value::Floats(v) => v.first().copied(),
            Value::Chars { .. } => None,
        }
    }

    /// An int16 parameter read as unsigned (counts and block numbers).
    fn unsigned(&self, group: &str, name: &str) -> Option<usize> {
        match self.get(group, name)? {
            Value::Ints(v) => v.first().map(|&x| (x as i16 as u16) as usize),
            Value::Floats(v) => v.first().map(|&x| x as usize),
            Value::Chars { .. } => None,
        }
    }

    fn strings(&self, group: &str, name: &str) -> Vec<String> {
        match self.get(group, name) {
            Some(Value::Chars { dims, data }) => {
                let len = dims.first().copied().unwrap_or(data.len()).max(1);
                data.chunks(len)
                    .map(|c| {
                        String::from_utf8_lossy(c)
                            .trim()
                            .trim_matches('\0')
                            .trim()
                            .to_string()
                    })
                    .collect()
            }
            _ => Vec::new(),
        }
    }
}

fn fmt_err(path: &Path, detail: String) -> MocapError {
    MocapError::Format {
        path: path.to_path_buf(),
        detail,
    }
}

/// Reads the 3-D points of a C3D file.
///
/// # Errors
/// A missing or truncated file, a wrong magic byte, an unknown processor type, missing
/// POINT parameters, header/parameter disagreement, unknown units.
pub fn read_c3d(path: &Path) -> Result<MarkerSet> {
    let bytes = std::fs::read(path).map_err(|source| MocapError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_c3d(&bytes, path)
}

/// Parses C3D bytes; `path` is used in error messages only.
///
/// # Errors
/// As [`read_c3d`].
pub fn parse_c3d(bytes: &[u8], path: &Path) -> Result<MarkerSet> {
    if bytes.len() < BLOCK {
        return Err(fmt_err(
            path,
            format!(
                "truncated C3D: {} bytes, the header alone is 512",
                bytes.len()
            ),
        ));
    }
    if bytes[1] != 0x50 {
        return Err(fmt_err(
            path,
            format!(
                "not a C3D file: header byte 2 is 0x{:02X}, expected 0x50",
                bytes[1]
            ),
        ));
    }
    let pblock = bytes[0] as usize;
    if pblock < 2 {
        return Err(fmt_err(
            path,
            format!("header names parameter block {pblock}, must be >= 2"),
        ));
    }
    let pstart = (pblock - 1) * BLOCK;
    if bytes.len() < pstart + 4 {
        return Err(fmt_err(
            path,
            format!(
                "truncated C3D: parameter section at byte {pstart} is past the end ({} bytes)",
                bytes.len()
            ),
        ));
    }
    let proc_byte = bytes[pstart + 3];
    let proc = Processor::from_byte(proc_byte).ok_or_else(|| {
        fmt_err(
            path,
            format!("unknown processor type {proc_byte} (expected 84 Intel, 85 DEC or 86 MIPS)"),
        )
    })?;
    let n_pblocks = bytes[pstart + 2] as usize;
    let pend = (pstart + n_pblocks.max(1) * BLOCK).min(bytes.len());
    let params = parse_params(&bytes[pstart..pend], proc, path)?;

    let header_points = proc.u16(&bytes[2..4]) as usize;
    let header_analog = proc.u16(&bytes[4..6]) as usize;
    let header_first = proc.u16(&bytes[6..8]) as usize;
    let header_last = proc.u16(&bytes[8..10]) as usize;
    let header_start = proc.u16(&bytes[16..18]) as usize;

    let need = |name: &str| fmt_err(path, format!("missing parameter POINT:{name}"));
    let used = params
        .unsigned("POINT", "USED")
        .ok_or_else(|| need("USED"))?;
    let scale = params
        .number("POINT", "SCALE")
        .ok_or_else(|| need("SCALE"))?;
    let rate = params.number("POINT", "RATE").ok_or_else(|| need("RATE"))?;
    let data_start = params
        .unsigned("POINT", "DATA_START")
        .unwrap_or(header_start);
    if used != header_points {
        return Err(fmt_err(
            path,
            format!("corrupt C3D: header says {header_points} points, POINT:USED says {used}"),
        ));
    }
    if data_start != header_start {
        return Err(fmt_err(path, format!("corrupt C3D: header says data block {header_start}, POINT:DATA_START says {data_start}")));
    }
    if data_start < 2 {
        return Err(fmt_err(
            path,
            format!("POINT:DATA_START {data_start} is invalid"),
        ));
    }
    let mut frames = params.unsigned("POINT", "FRAMES").unwrap_or(0);
    if frames == 65535 {
        if let Some(lf) = params.number("POINT", "LONG_FRAMES") {
            frames = lf as usize;
        } else {
            frames = header_last.saturating_sub(header_first) + 1;
        }
    }
    if params.get("POINT", "FRAMES").is_none() {
        frames = header_last.saturating_sub(header_first) + 1;
    }
    if !(rate.is_finite() && rate > 0.0) {
        return Err(fmt_err(path, format!("POINT:RATE is {rate}, must be > 0")));
    }
    if scale == 0.0 || !scale.is_finite() {
        return Err(fmt_err(path, format!("POINT:SCALE is {scale}")));
    }
    let float = scale < 0.0;
    let word = if float { 4 } else { 2 };
    // Analog samples stored after each frame's points.
    let analog_per_frame = match (
        params.unsigned("ANALOG", "USED"),
        params.number("ANALOG", "RATE"),
    ) {
        (Some(ch), Some(ar)) if ch > 0 && ar > 0.0 => ch * (ar / rate).round() as usize,
        _ => header_analog,
    };
    let units_raw = params
        .strings("POINT", "UNITS")
        .into_iter()
        .next()
        .unwrap_or_default();
    let to_mm = mm_per_unit(&units_raw).ok_or_else(|| {
        fmt_err(
            path,
            format!("POINT:UNITS {units_raw:?} is not one of mm, cm, dm, m"),
        )
    })?;
    let mut labels = params.strings("POINT", "LABELS");
    for extra in ["LABELS2", "LABELS3", "LABELS4"] {
        labels.extend(params.strings("POINT", extra));
    }
    labels.truncate(used);
    while labels.len() < used {
        labels.push(format!("Point{}", labels.len() + 1));
    }
    // Make labels unique so that every marker can be named.
    let mut seen: HashMap<String, usize> = HashMap::new();
    for l in labels.iter_mut() {
        let n = seen.entry(l.clone()).or_insert(0);
        *n += 1;
        if *n > 1 {
            l.push_str(&format!("#{n}"));
        }
    }

    let stride = (4 * used + analog_per_frame) * word;
    let start = (data_start - 1) * BLOCK;
    let needed = start + frames * stride;
    if bytes.len() < needed {
        return Err(fmt_err(
            path,
            format!(
                "truncated C3D: {frames} frames of {used} points need {needed} bytes, the file has {}",
                bytes.len()
            ),
        ));
    }
    let mut pos = Array3::<f64>::from_elem((frames, used, 3), f64::NAN);
    let unit = scale.abs();
    for t in 0..frames {
        let base = start + t * stride;
        for m in 0..used {
            let p = base + m * 4 * word;
            let (xyz, w4) = if float {
                let v: Vec<f64> = (0..4)
                    .map(|k| proc.f32(&bytes[p + 4 * k..p + 4 * k + 4]) as f64)
                    .collect();
                ([v[0], v[1], v[2]], v[3])
            } else {
                let v: Vec<f64> = (0..4)
                    .map(|k| proc.i16(&bytes[p + 2 * k..p + 2 * k + 2]) as f64)
                    .collect();
                ([v[0] * scale, v[1] * scale, v[2] * scale], v[3])
            };
            let _ = unit;
            if w4 < 0.0 || xyz.iter().any(|c| !c.is_finite()) {
                continue;
            }
            for k in 0..3 {
                pos[[t, m, k]] = xyz[k] * to_mm;
            }
        }
    }
    MarkerSet::new(pos, rate, labels, &units_raw)
}

fn parse_params(sec: &[u8], proc: Processor, path: &Path) -> Result<Params> {
    let mut groups: HashMap<i8, String> = HashMap::new();
    let mut raw: Vec<(i8, String, Value)> = Vec::new();
    let mut pos = 4usize;
    let trunc = |at: usize| {
        fmt_err(
            path,
            format!("truncated C3D parameter section at byte {at}"),
        )
    };
    loop {
        if pos + 2 > sec.len() {
            break;
        }
        let len = (sec[pos] as i8).unsigned_abs() as usize;
        let id = sec[pos + 1] as i8;
        if len == 0 || id == 0 {
            break;
        }
        let name_end = pos + 2 + len;
        if name_end + 2 > sec.len() {
            return Err(trunc(pos));
        }
        let name = String::from_utf8_lossy(&sec[pos + 2..name_end])
            .trim()
            .to_ascii_uppercase();
        let off_pos = name_end;
        let offset = proc.i16(&sec[off_pos..off_pos + 2]);
        let body = off_pos + 2;
        if id < 0 {
            groups.insert(-id, name);
        } else {
            if body + 2 > sec.len() {
                return Err(trunc(body));
            }
            let ty = sec[body] as i8;
            let nd = sec[body + 1] as usize;
            if body + 2 + nd > sec.len() {
                return Err(trunc(body));
            }
            let dims: Vec<usize> = sec[body + 2..body + 2 + nd]
                .iter()
                .map(|&d| d as usize)
                .collect();
            let count: usize = dims
                .iter()
                .product::<usize>()
                .max(if nd == 0 { 1 } else { 0 });
            let size = (ty as i32).unsigned_abs() as usize;
            let d0 = body + 2 + nd;
            let d1 = d0 + count * size;
            if d1 > sec.len() {
                return Err(fmt_err(
                    path,
                    format!("parameter {name}: data runs past the parameter section (byte {d1})"),
                ));
            }
            let data = &sec[d0..d1];
            let value = match ty {
                -1 => Value::Chars {
                    dims,
                    data: data.to_vec(),
                },
                1 => Value::Ints(data.iter().map(|&b| b as i8 as i64).collect()),
                2 => Value::Ints(data.chunks(2).map(|c| proc.i16(c) as i64).collect()),
                4 => Value::Floats(data.chunks(4).map(|c| proc.f32(c) as f64).collect()),
                other => {
                    return Err(fmt_err(
                        path,
                        format!("parameter {name}: unknown data type {other}"),
                    ))
                }
            };
            raw.push((id, name, value));
        }
        if offset == 0 {
            break;
        }
        let next = off_pos as i64 + offset as i64;
        if next <= pos as i64 {
            return Err(fmt_err(
                path,
                format!("parameter record at byte {pos} points backwards ({offset})"),
            ));
        }
        pos = next as usize;
    }
    let mut map = HashMap::new();
    for (id, name, value) in raw {
        if let Some(g) = groups.get(&id) {
            map.insert((g.clone(), name), value);
        }
    }
    Ok(Params { map })
}

/// Storage of the point data written by [`write_c3d`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Storage {
    /// int16 coordinates times `scale` (mm per count).
    Int16 {
        /// Millimetres per integer step (> 0).
        scale: f32,
    },
    /// float32 coordinates (`POINT:SCALE = -1`).
    Float,
}

fn put_param_header(out: &mut Vec<u8>, name: &str, id: i8) {
    out.push(name.len() as u8);
    out.push(id as u8);
    out.extend_from_slice(name.as_bytes());
}

/// Writes `markers` (millimetres, NaN = missing) as a C3D file in mm: header, a POINT group
/// with USED, SCALE, RATE, DATA_START, FRAMES, UNITS and LABELS, and the point data. Missing
/// points get a fourth word of -1 (invalid). The file is written atomically.
///
/// # Errors
/// More than 65,535 frames or 255 markers, labels longer than 255 bytes, or I/O errors.
pub fn write_c3d(
    path: &Path,
    markers: &MarkerSet,
    storage: Storage,
    proc: Processor,
) -> Result<()> {
    let bytes = encode_c3d(markers, storage, proc).map_err(|detail| fmt_err(path, detail))?;
    hms_track::write_atomic(path, |w| std::io::Write::write_all(w, &bytes))?;
    Ok(())
}

fn encode_c3d(
    ms: &MarkerSet,
    storage: Storage,
    proc: Processor,
) -> std::result::Result<Vec<u8>, String> {
    let (frames, used) = (ms.n_frames(), ms.n_markers());
    if frames > 65_535 || used > 255 || used == 0 {
        return Err(format!(
            "cannot write {frames} frames x {used} markers (max 65535 x 255, at least 1 marker)"
        ));
    }
    let label_len = ms.labels.iter().map(|l| l.len()).max().unwrap_or(1).max(1);
    if label_len > 255 {
        return Err("a label is longer than 255 bytes".into());
    }
    let scale: f32 = match storage {
        Storage::Int16 { scale } => scale,
        Storage::Float => -1.0,
    };
    // Parameter section: records for group POINT (id 1).
    let mut p: Vec<u8> = vec![1, 80, 0, proc.byte()];
    let mut records: Vec<Vec<u8>> = Vec::new();
    let mut group = Vec::new();
    put_param_header(&mut group, "POINT", -1);
    records.push(group);
    let int_param = |name: &str, v: i16| {
        let mut r = Vec::new();
        put_param_header(&mut r, name, 1);
        r.push(2); // type int16
        r.push(0); // scalar
        proc.put_i16(v, &mut r);
        r
    };
    let float_param = |name: &str, v: f32| {
        let mut r = Vec::new();
        put_param_header(&mut r, name, 1);
        r.push(4);
        r.push(0);
        proc.put_f32(v, &mut r);
        r
    };
    records.push(int_param("USED", used as i16));
    records.push(float_param("SCALE", scale));
    records.push(float_param("RATE", ms.rate as f32));
    records.push(int_param("FRAMES", frames as u16 as i16));
    // DATA_START is fixed below once the parameter size is known; reserve a record.
    let mut units = Vec::new();
    put_param_header(&mut units, "UNITS", 1);
    units.extend_from_slice(&[0xFF, 1, 2]);
    units.extend_from_slice(b"mm");
    records.push(units);
    let mut labels = Vec::new();
    put_param_header(&mut labels, "LABELS", 1);
    labels.extend_from_slice(&[0xFF, 2, label_len as u8, used as u8]);
    for l in &ms.labels {
        let mut b = l.as_bytes().to_vec();
        b.resize(label_len, b' ');
        labels.extend_from_slice(&b);
    }
    records.push(labels);
    records.push(int_param("DATA_START", 0));
    // Each record gains a 2-byte offset word and a 1-byte (empty) description.
    let body: usize = records.iter().map(|r| r.len() + 3).sum();
    let n_pblocks = (4 + body).div_ceil(BLOCK);
    let data_start = 2 + n_pblocks;
    if let Some(last) = records.last_mut() {
        *last = int_param("DATA_START", data_start as i16);
    }
    let n = records.len();
    for (i, r) in records.into_iter().enumerate() {
        let (name_len, rest) = (r[0] as usize, &r[2 + r[0] as usize..]);
        p.extend_from_slice(&r[..2 + name_len]);
        // Offset from the offset word to the next record; 0 ends the section.
        let next = if i + 1 == n {
            0
        } else {
            (2 + rest.len() + 1) as i16
        };
        proc.put_i16(next, &mut p);
        p.extend_from_slice(rest);
        p.push(0); // empty description
    }
    p[2] = n_pblocks as u8;
    p.resize(n_pblocks * BLOCK, 0);

    let mut h: Vec<u8> = vec![2, 0x50];
    proc.put_i16(used as i16, &mut h);
    proc.put_i16(0, &mut h); // analog
    proc.put_i16(1, &mut h); // first frame
    proc.put_i16(frames as u16 as i16, &mut h);
    proc.put_i16(0, &mut h); // max gap
    proc.put_f32(scale, &mut h);
    proc.put_i16(data_start as i16, &mut h);
    proc.put_i16(0, &mut h);
    proc.put_f32(ms.rate as f32, &mut h);
    h.resize(BLOCK, 0);

    let mut out = h;
    out.extend_from_slice(&p);
    for t in 0..frames {
        for m in 0..used {
            let valid = ms.is_valid(t, m);
            for k in 0..3 {
                let v = if valid { ms.positions[[t, m, k]] } else { 0.0 };
                match storage {
                    Storage::Float => proc.put_f32(v as f32, &mut out),
                    Storage::Int16 { scale } => {
                        let q = (v / scale as f64).round();
                        if !(-32768.0..=32767.0).contains(&q) {
                            return Err(format!(
                                "coordinate {v} mm does not fit int16 storage at scale {scale}"
                            ));
                        }
                        proc.put_i16(q as i16, &mut out);
                    }
                }
            }
            let w4 = if valid { 0.0 } else { -1.0 };
            match storage {
                Storage::Float => proc.put_f32(w4, &mut out),
                Storage::Int16 { .. } => proc.put_i16(w4 as i16, &mut out),
            }
        }
    }
    let len = out.len().div_ceil(BLOCK) * BLOCK;
    out.resize(len, 0);
    Ok(out)
}
