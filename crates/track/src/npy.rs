//! A bounded reader of 2-D float64 `.npy` files: the header is parsed and its shape checked
//! against the file's real length before anything is allocated, so a header that claims
//! 10^11 x 10^5 values is an error, not a 80 TB allocation.
//!
//! Format (numpy `NEP 1`, versions 1.0 / 2.0 / 3.0): the magic `\x93NUMPY`, two version bytes,
//! a little-endian header length (u16 in 1.0, u32 in 2.0 / 3.0), an ASCII (3.0: UTF-8) Python
//! dict literal `{'descr': '<f8', 'fortran_order': False, 'shape': (rows, cols), }` ending in a
//! newline, then the data. Like numpy's own `max_header_size`, headers longer than
//! [`MAX_HEADER_LEN`] bytes are refused (numpy writes about 120 bytes for a 2-D array).

use crate::error::{Result, TrackError};
use ndarray::{Array2, ShapeBuilder};
use sha2::{Digest, Sha256};
use std::fs::File;
use std::io::Read;
use std::path::Path;

/// Longest header accepted, in bytes (numpy's default `max_header_size`).
pub const MAX_HEADER_LEN: usize = 10_000;

/// Nesting depth of brackets accepted in a header literal (a plain header needs 2).
const MAX_DEPTH: usize = 8;

/// Bytes read at a time while decoding.
const CHUNK: usize = 1 << 16;

/// A parsed `.npy` header.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Header {
    descr: String,
    fortran: bool,
    shape: Vec<u64>,
    /// Bytes before the data: magic, version, length field and header text.
    data_offset: u64,
}

/// A float64 matrix read from `.npy`, with the SHA-256 of the whole file if asked for.
pub(crate) struct NpyMatrix {
    pub(crate) data: Array2<f64>,
    pub(crate) sha256: Option<String>,
}

/// Lower-case hex of a digest.
pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn npy_err(path: &Path, detail: impl Into<String>) -> TrackError {
    TrackError::Npy {
        path: path.to_path_buf(),
        detail: detail.into(),
    }
}

/// Reads a 2-D float64 `.npy` (little- or big-endian, C or Fortran order), and hashes it
/// when `hash` is set.
pub(crate) fn read(path: &Path, hash: bool) -> Result<NpyMatrix> {
    let io_err = |source| TrackError::Io {
        path: path.to_path_buf(),
        source,
    };
    if path.is_dir() {
        return Err(npy_err(path, "is a folder, not a .npy file"));
    }
    // Opened once, without blocking; a FIFO or device is refused.
    let (mut file, meta) = crate::input::open_regular(path).map_err(io_err)?;
    let file_len = meta.len();
    let mut hasher = hash.then(Sha256::new);
    let header = read_header(&mut file, file_len, path, hasher.as_mut())?;
    if header.shape.len() != 2 {
        return Err(npy_err(
            path,
            format!(
                "a {}-D array of shape {:?}; expected a 2-D float64 array (frames x columns)",
                header.shape.len(),
                header.shape
            ),
        ));
    }
    let big_endian = match header.descr.as_str() {
        "<f8" => false,
        ">f8" => true,
        "=f8" => cfg!(target_endian = "big"),
        other => {
            return Err(npy_err(
                path,
                format!("element type {other:?}; expected float64 ('<f8')"),
            ))
        }
    };
    let (rows, cols) = (header.shape[0], header.shape[1]);
    let available = file_len - header.data_offset;
    let needed = rows
        .checked_mul(cols)
        .and_then(|n| n.checked_mul(8))
        .ok_or_else(|| {
            npy_err(
                path,
                format!("shape ({rows}, {cols}) is too large for any file (its size overflows)"),
            )
        })?;
    if needed != available {
        let what = if needed > available {
            "truncated"
        } else {
            "extra bytes after the data"
        };
        return Err(npy_err(
            path,
            format!(
                "{what}: the header declares {rows} x {cols} float64 ({needed} bytes of data), \
                 the file holds {available} bytes after its {}-byte header",
                header.data_offset
            ),
        ));
    }
    let (rows_us, cols_us) = match (usize::try_from(rows), usize::try_from(cols)) {
        (Ok(r), Ok(c)) => (r, c),
        _ => {
            return Err(npy_err(
                path,
                "shape does not fit this machine's address space",
            ))
        }
    };
    // `needed == available <= file length`, so this allocation is bounded by the file.
    let n = rows_us * cols_us;
    let mut values: Vec<f64> = Vec::with_capacity(n);
    let mut buf = vec![0u8; CHUNK.min(n * 8).max(8)];
    let mut left = n * 8;
    while left > 0 {
        let k = left.min(buf.len());
        file.read_exact(&mut buf[..k]).map_err(|e| {
            npy_err(
                path,
                format!("the file shrank while it was read ({e}); was it being rewritten?"),
            )
        })?;
        if let Some(h) = hasher.as_mut() {
            h.update(&buf[..k]);
        }
        values.extend(buf[..k].chunks_exact(8).map(|b| {
            let b: [u8; 8] = [b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]];
            if big_endian {
                f64::from_be_bytes(b)
            } else {
                f64::from_le_bytes(b)
            }
        }));
        left -= k;
    }
    let shape = (rows_us, cols_us);
    let data = if header.fortran {
        Array2::from_shape_vec(shape.f(), values)
    } else {
        Array2::from_shape_vec(shape, values)
    }
    .map_err(|e| npy_err(path, format!("shape ({rows}, {cols}): {e}")))?;
    Ok(NpyMatrix {
        data,
        sha256: hasher.map(|h| hex(&h.finalize())),
    })
}

fn read_header(
    file: &mut File,
    file_len: u64,
    path: &Path,
    hasher: Option<&mut Sha256>,
) -> Result<Header> {
    let short = |what: &str| {
        npy_err(
            path,
            format!("not a .npy file: {file_len} bytes, too short for {what}"),
        )
    };
    let mut pre = [0u8; 12];
    if file_len < 10 {
        return Err(short("the preamble"));
    }
    file.read_exact(&mut pre[..8])
        .map_err(|e| npy_err(path, e.to_string()))?;
    if &pre[..6] != b"\x93NUMPY" {
        return Err(npy_err(
            path,
            "not a .npy file (no \\x93NUMPY magic at the start)",
        ));
    }
    let (major, minor) = (pre[6], pre[7]);
    let (len_bytes, utf8) = match (major, minor) {
        (1, 0) => (2, false),
        (2, 0) => (4, false),
        (3, 0) => (4, true),
        _ => {
            return Err(npy_err(
                path,
                format!("unsupported .npy version {major}.{minor} (1.0, 2.0 and 3.0 are read)"),
            ))
        }
    };
    if file_len < 8 + len_bytes as u64 {
        return Err(short("the header length"));
    }
    file.read_exact(&mut pre[8..8 + len_bytes])
        .map_err(|e| npy_err(path, e.to_string()))?;
    let header_len = if len_bytes == 2 {
        u16::from_le_bytes([pre[8], pre[9]]) as u64
    } else {
        u32::from_le_bytes([pre[8], pre[9], pre[10], pre[11]]) as u64
    };
    if header_len > MAX_HEADER_LEN as u64 {
        return Err(npy_err(
            path,
            format!(
                "header length {header_len} bytes exceeds the {MAX_HEADER_LEN}-byte limit \
                 (numpy's max_header_size); the file is damaged or not a plain array"
            ),
        ));
    }
    let data_offset = 8 + len_bytes as u64 + header_len;
    if data_offset > file_len {
        return Err(npy_err(
            path,
            format!(
                "truncated: the header declares {header_len} bytes, the file has only {} after \
                 the preamble",
                file_len - 8 - len_bytes as u64
            ),
        ));
    }
    let mut text = vec![0u8; header_len as usize];
    file.read_exact(&mut text)
        .map_err(|e| npy_err(path, e.to_string()))?;
    if let Some(h) = hasher {
        h.update(&pre[..8 + len_bytes]);
        h.update(&text);
    }
    let Some((&b'\n', body)) = text.split_last() else {
        return Err(npy_err(path, "header does not end in a newline"));
    };
    if !utf8 && !body.is_ascii() {
        return Err(npy_err(path, "header is not ASCII"));
    }
    let body = std::str::from_utf8(body).map_err(|_| npy_err(path, "header is not UTF-8"))?;
    let (descr, fortran, shape) =
        parse_dict(body).map_err(|e| npy_err(path, format!("header {}: {e}", clip(body))))?;
    Ok(Header {
        descr,
        fortran,
        shape,
        data_offset,
    })
}

/// The first 80 characters of a header, for messages.
fn clip(s: &str) -> String {
    let t = s.trim_end();
    if t.chars().count() <= 80 {
        format!("{t:?}")
    } else {
        let head: String = t.chars().take(80).collect();
        format!("{head:?}...")
    }
}

/// A Python literal as far as `.npy` headers use them.
#[derive(Debug, Clone, PartialEq)]
enum Lit {
    Str(String),
    Bool(bool),
    Int(Option<u64>),
    NegInt,
    None,
    Seq(Vec<Lit>),
    Dict(Vec<(Lit, Lit)>),
}

struct Parser<'a> {
    s: &'a [u8],
    i: usize,
}

impl Parser<'_> {
    fn ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_ascii_whitespace() {
            self.i += 1;
        }
    }

    fn peek(&mut self) -> Option<u8> {
        self.ws();
        self.s.get(self.i).copied()
    }

    fn expect(&mut self, c: u8) -> std::result::Result<(), String> {
        if self.peek() == Some(c) {
            self.i += 1;
            Ok(())
        } else {
            Err(format!("expected '{}' at byte {}", c as char, self.i))
        }
    }

    fn value(&mut self, depth: usize) -> std::result::Result<Lit, String> {
        if depth > MAX_DEPTH {
            return Err(format!("nested deeper than {MAX_DEPTH} levels"));
        }
        match self.peek() {
            Some(q @ (b'\'' | b'"')) => {
                self.i += 1;
                let start = self.i;
                while self.i < self.s.len() && self.s[self.i] != q {
                    if self.s[self.i] == b'\\' {
                        return Err("escapes in strings are not supported".into());
                    }
                    self.i += 1;
                }
                if self.i >= self.s.len() {
                    return Err("unterminated string".into());
                }
                let text = String::from_utf8_lossy(&self.s[start..self.i]).into_owned();
                self.i += 1;
                Ok(Lit::Str(text))
            }
            Some(open @ (b'(' | b'[')) => {
                let close = if open == b'(' { b')' } else { b']' };
                self.i += 1;
                let mut items = Vec::new();
                loop {
                    if self.peek() == Some(close) {
                        self.i += 1;
                        break;
                    }
                    items.push(self.value(depth + 1)?);
                    match self.peek() {
                        Some(b',') => self.i += 1,
                        Some(c) if c == close => {}
                        _ => return Err(format!("expected ',' or '{}'", close as char)),
                    }
                }
                Ok(Lit::Seq(items))
            }
            Some(b'{') => {
                self.i += 1;
                let mut items = Vec::new();
                loop {
                    if self.peek() == Some(b'}') {
                        self.i += 1;
                        break;
                    }
                    let k = self.value(depth + 1)?;
                    self.expect(b':')?;
                    let v = self.value(depth + 1)?;
                    items.push((k, v));
                    match self.peek() {
                        Some(b',') => self.i += 1,
                        Some(b'}') => {}
                        _ => return Err("expected ',' or '}'".into()),
                    }
                }
                Ok(Lit::Dict(items))
            }
            Some(c) if c.is_ascii_digit() || c == b'-' || c == b'+' => {
                let neg = c == b'-';
                if c == b'-' || c == b'+' {
                    self.i += 1;
                }
                let start = self.i;
                // The value, or `None` once it exceeds 2^64 - 1.
                let mut value: Option<u64> = Some(0);
                let mut nonzero = false;
                while self.i < self.s.len() && self.s[self.i].is_ascii_digit() {
                    let digit = u64::from(self.s[self.i] - b'0');
                    nonzero |= digit != 0;
                    value = value
                        .and_then(|v| v.checked_mul(10))
                        .and_then(|v| v.checked_add(digit));
                    self.i += 1;
                }
                if start == self.i {
                    return Err(format!("a number expected at byte {start}"));
                }
                // Python 2 era files write long integers as `3L`.
                if self.s.get(self.i) == Some(&b'L') {
                    self.i += 1;
                }
                if matches!(self.s.get(self.i), Some(b'.' | b'e' | b'E' | b'j')) {
                    return Err(format!("a non-integer number at byte {start}"));
                }
                if neg && nonzero {
                    return Ok(Lit::NegInt);
                }
                Ok(Lit::Int(value))
            }
            Some(_) => {
                let rest = &self.s[self.i..];
                for (word, lit) in [
                    (&b"True"[..], Lit::Bool(true)),
                    (b"False", Lit::Bool(false)),
                    (b"None", Lit::None),
                ] {
                    if rest.starts_with(word) {
                        self.i += word.len();
                        return Ok(lit);
                    }
                }
                Err(format!("unexpected character at byte {}", self.i))
            }
            None => Err("unexpected end".into()),
        }
    }
}

/// Parses the header dict into (descr, fortran_order, shape).
fn parse_dict(text: &str) -> std::result::Result<(String, bool, Vec<u64>), String> {
    let mut p = Parser {
        s: text.as_bytes(),
        i: 0,
    };
    let v = p.value(0)?;
    if p.peek().is_some() {
        return Err(format!("trailing text at byte {}", p.i));
    }
    let Lit::Dict(items) = v else {
        return Err("is not a dict".into());
    };
    let get = |key: &str| {
        items
            .iter()
            .find(|(k, _)| *k == Lit::Str(key.to_string()))
            .map(|(_, v)| v)
    };
    if items.len() != 3 {
        return Err(format!(
            "has {} keys; expected exactly 'descr', 'fortran_order' and 'shape'",
            items.len()
        ));
    }
    let descr = match get("descr") {
        Some(Lit::Str(s)) => s.clone(),
        Some(_) => return Err("'descr' is not a plain type (a structured array?)".into()),
        None => return Err("has no 'descr'".into()),
    };
    let fortran = match get("fortran_order") {
        Some(Lit::Bool(b)) => *b,
        Some(_) => return Err("'fortran_order' is not True or False".into()),
        None => return Err("has no 'fortran_order'".into()),
    };
    let shape = match get("shape") {
        Some(Lit::Seq(dims)) => dims
            .iter()
            .map(|d| match d {
                Lit::Int(Some(n)) => Ok(*n),
                Lit::Int(None) => Err("a 'shape' entry exceeds 2^64".to_string()),
                Lit::NegInt => Err("a 'shape' entry is negative".to_string()),
                _ => Err("a 'shape' entry is not an integer".to_string()),
            })
            .collect::<std::result::Result<Vec<u64>, String>>()?,
        Some(_) => return Err("'shape' is not a tuple".into()),
        None => return Err("has no 'shape'".into()),
    };
    Ok((descr, fortran, shape))
}

#[cfg(test)]
mod tests {
    use super::parse_dict;

    #[test]
    fn numpy_headers_parse() {
        assert_eq!(
            parse_dict("{'descr': '<f8', 'fortran_order': False, 'shape': (3, 4), }"),
            Ok(("<f8".into(), false, vec![3, 4]))
        );
        assert_eq!(
            parse_dict("{\"shape\":(7L,),\"fortran_order\":True,\"descr\":\">f8\"}"),
            Ok((">f8".into(), true, vec![7]))
        );
        assert_eq!(
            parse_dict("{'descr': '<f8', 'fortran_order': False, 'shape': (), }"),
            Ok(("<f8".into(), false, vec![]))
        );
    }

    #[test]
    fn hostile_headers_are_errors() {
        for h in [
            "",
            "{",
            "{'descr': '<f8', 'fortran_order': False, 'shape': (-1, 3), }",
            "{'descr': '<f8', 'fortran_order': False, 'shape': (3.0, 3), }",
            "{'descr': '<f8', 'fortran_order': False, 'shape': (99999999999999999999, 3), }",
            "{'descr': [('a', '<f8')], 'fortran_order': False, 'shape': (3,), }",
            "{'descr': '<f8', 'fortran_order': 0, 'shape': (3,), }",
            "{'descr': '<f8', 'shape': (3,), }",
            "{'descr': '<f8', 'fortran_order': False, 'shape': (3,), 'x': 1}",
            "[1, 2]",
            "{'descr': '<f8', 'fortran_order': False, 'shape': ((((((((((3)))))))))), }",
        ] {
            assert!(parse_dict(h).is_err(), "{h}");
        }
        let deep = format!("{}{}", "(".repeat(100_000), ")".repeat(100_000));
        assert!(parse_dict(&deep).is_err());
    }
}
