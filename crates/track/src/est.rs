//! Edinburgh Speech Tools (EST) track files, ASCII and binary: read, validate, write.
//!
//! The format of `EST_Track` (speech_tools `speech_class/EST_TrackFile.cc`, `load_est_ts`,
//! `save_est_ts`, `save_est_binary_ts`; header parsing in `utils/EST_FileType.cc`,
//! `read_est_header`), the format of the MNGU0 articulatory corpus. A file is a header of
//! `key value` lines and then the frames:
//!
//! ```text
//! EST_File Track            <- magic, then the file type (only `Track` is a track)
//! DataType binary           <- `ascii` (the default) or `binary`
//! ByteOrder 01              <- binary only: `01` little-endian, `10` big-endian
//! NumFrames 2               <- required
//! NumChannels 3             <- required
//! EqualSpace 1              <- `1` / `true`: the times are equally spaced (informative)
//! BreaksPresent true        <- present (whatever its value): every frame has a break field
//! CommentChar ;
//! Channel_0 T1_py           <- channel names (default `track_N`, as ch_track 2.5 names them)
//! ...                       <- any other `key value` lines are kept as features
//! EST_Header_End
//! ```
//!
//! Each frame is its time in seconds, its break field if `BreaksPresent` (0 = a break: the
//! frame holds no value; anything else = a value), then one value per channel. ASCII frames
//! are whitespace-separated numbers (`nan` allowed); binary frames are 32-bit IEEE floats in
//! the stated byte order, starting right after the newline that ends `EST_Header_End`, and the
//! file ends exactly after the last frame. ASCII files may also carry `NumAuxChannels` string
//! channels after the numeric ones; they are skipped (their names stay in the features).
//!
//! Reading is strict where EST is strict (a non-numeric value, a missing field, too few or
//! too many frames are errors naming the file, the field or frame, and the value) and never
//! allocates more than the file's size warrants, whatever the header claims. Checked against
//! `ch_track` of speech_tools 2.5.0 (Debian `speech-tools` 1:2.5.0-13) on the files in
//! `fixtures/articulatory/`.

use crate::error::TrackError;
use crate::io::write_atomic;
use crate::track::Track;
use ndarray::Array2;
use std::path::{Path, PathBuf};

/// Result alias for EST I/O.
pub type EstResult<T> = Result<T, EstError>;

/// Why an EST track file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum EstError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The header is missing, wrong or inconsistent.
    #[error("{path}: EST header: {detail}")]
    Header {
        /// The file.
        path: PathBuf,
        /// What is wrong, with the field and its value.
        detail: String,
    },
    /// A frame holds something that is not a number, or the data are cut short or too long.
    #[error("{path}: EST data: {detail}")]
    Data {
        /// The file.
        path: PathBuf,
        /// What is wrong, with the frame, the field and the value.
        detail: String,
    },
    /// A track that cannot be written or converted as asked.
    #[error("EST track: {detail}")]
    Invalid {
        /// What is wrong.
        detail: String,
    },
    /// Building a [`Track`] from the file failed.
    #[error(transparent)]
    Track(#[from] TrackError),
}

/// How the frames of an EST file are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EstFormat {
    /// Whitespace-separated decimal numbers (`DataType ascii`).
    Ascii,
    /// 32-bit floats (`DataType binary`) in the given byte order.
    Binary(ByteOrder),
}

/// Byte order of a binary EST file (`ByteOrder 01` / `10`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ByteOrder {
    /// `01`: least significant byte first.
    Little,
    /// `10`: most significant byte first.
    Big,
}

/// Header keys that describe the layout; they are not features.
const LAYOUT_KEYS: [&str; 7] = [
    "DataType",
    "ByteOrder",
    "NumFrames",
    "NumChannels",
    "EqualSpace",
    "BreaksPresent",
    "NumAuxChannels",
];

/// The contents of an EST track file: per frame a time, a value-or-break flag and one value per
/// channel (NaN allowed), plus the channel names and the other header features.
#[derive(Debug, Clone, PartialEq)]
pub struct EstTrack {
    times: Vec<f64>,
    present: Vec<bool>,
    data: Array2<f64>,
    names: Vec<String>,
    equal_space: bool,
    features: Vec<(String, String)>,
}

impl EstTrack {
    /// A track of `data` (frames x channels) at the given frame times (seconds), every frame a
    /// value, named `names`.
    ///
    /// # Errors
    /// A time count or name count that does not fit `data`, an empty name or one with a line
    /// break or surrounding whitespace, or a non-finite time.
    pub fn new(times: Vec<f64>, data: Array2<f64>, names: Vec<String>) -> EstResult<Self> {
        if times.len() != data.nrows() {
            return Err(invalid(format!(
                "{} times for {} frames",
                times.len(),
                data.nrows()
            )));
        }
        if names.len() != data.ncols() {
            return Err(invalid(format!(
                "{} channel names for {} channels",
                names.len(),
                data.ncols()
            )));
        }
        if let Some((i, t)) = times.iter().enumerate().find(|(_, t)| !t.is_finite()) {
            return Err(invalid(format!("frame {i} has the time {t}")));
        }
        for (i, n) in names.iter().enumerate() {
            check_text(n, &format!("channel {i} name"))?;
        }
        let present = vec![true; times.len()];
        let equal_space = equally_spaced(&times);
        Ok(Self {
            times,
            present,
            data,
            names,
            equal_space,
            features: Vec::new(),
        })
    }

    /// The frames of `track` at their times (`start + t / rate`), every frame a value.
    ///
    /// # Errors
    /// Names that EST cannot hold (line breaks, surrounding whitespace).
    pub fn from_track(track: &Track) -> EstResult<Self> {
        let times = (0..track.n_frames()).map(|t| track.time_of(t)).collect();
        let mut est = Self::new(times, track.data().clone(), track.names().to_vec())?;
        est.equal_space = true;
        Ok(est)
    }

    /// Marks which frames hold values (`true`) and which are breaks (`false`).
    ///
    /// # Errors
    /// A flag count that differs from the frame count.
    pub fn with_breaks(mut self, present: Vec<bool>) -> EstResult<Self> {
        if present.len() != self.times.len() {
            return Err(invalid(format!(
                "{} break flags for {} frames",
                present.len(),
                self.times.len()
            )));
        }
        self.present = present;
        Ok(self)
    }

    /// Adds a header feature `key value` (written after the channel names).
    ///
    /// # Errors
    /// A key that is empty, holds whitespace or is one of the layout keys (`NumFrames`,
    /// `Channel_N`, ...), or a value with a line break.
    pub fn with_feature(mut self, key: &str, value: &str) -> EstResult<Self> {
        if key.is_empty()
            || key.chars().any(char::is_whitespace)
            || LAYOUT_KEYS.contains(&key)
            || key.starts_with("Channel_")
            || key == "EST_Header_End"
            || key == "EST_File"
        {
            return Err(invalid(format!(
                "{key:?} cannot be a feature key (empty, whitespace or a layout key)"
            )));
        }
        if value.contains(['\n', '\r']) || value.trim() != value || value.is_empty() {
            return Err(invalid(format!(
                "feature {key}: value {value:?} is empty, has surrounding whitespace or a line break"
            )));
        }
        self.features.push((key.to_string(), value.to_string()));
        Ok(self)
    }

    /// Frame times in seconds.
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// Per frame: `true` if it holds a value, `false` if it is a break.
    pub fn present(&self) -> &[bool] {
        &self.present
    }

    /// The values, frames x channels (break frames hold whatever the file stored there).
    pub fn data(&self) -> &Array2<f64> {
        &self.data
    }

    /// Channel names.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Number of frames.
    pub fn n_frames(&self) -> usize {
        self.times.len()
    }

    /// Number of channels.
    pub fn n_channels(&self) -> usize {
        self.names.len()
    }

    /// The header's `EqualSpace` flag (for tracks built here: whether the times are equally
    /// spaced).
    pub fn equal_space(&self) -> bool {
        self.equal_space
    }

    /// The other header features, in file order (`CommentChar`, `name`, `Aux_Channel_N`, ...).
    pub fn features(&self) -> &[(String, String)] {
        &self.features
    }

    /// The value of feature `key`, if the header has it.
    pub fn feature(&self, key: &str) -> Option<&str> {
        self.features
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    /// The frame rate if the times are equally spaced: `(frames - 1) / (last - first)`, each
    /// time within 5 % of a period of its place on that grid (binary files store times as
    /// 32-bit floats, which at 10 minutes are only good to 0.06 ms). `None` for fewer than 2
    /// frames or uneven times.
    pub fn rate(&self) -> Option<f64> {
        uniform_rate(&self.times)
    }

    /// A [`Track`] of this file: equally spaced times, no breaks, finite values.
    ///
    /// # Errors
    /// Fewer than 2 frames, uneven times, a break or a non-finite value (naming the frame and
    /// channel), or repeated channel names.
    pub fn to_track(&self) -> EstResult<Track> {
        let rate = self.rate().ok_or_else(|| {
            invalid(format!(
                "the {} frame times are not equally spaced (or fewer than 2)",
                self.times.len()
            ))
        })?;
        if let Some(i) = self.present.iter().position(|p| !p) {
            return Err(invalid(format!(
                "frame {i} ({} s) is a break; fill or cut the breaks first",
                self.times[i]
            )));
        }
        Ok(Track::with_start(
            self.data.clone(),
            rate,
            self.times[0],
            self.names.clone(),
        )?)
    }

    /// The file's bytes in `format` (see the module docs for the layout).
    ///
    /// # Errors
    /// None today; kept fallible for formats with limits.
    pub fn to_bytes(&self, format: EstFormat) -> EstResult<Vec<u8>> {
        let mut h = String::from("EST_File Track\n");
        match format {
            EstFormat::Ascii => h.push_str("DataType ascii\n"),
            EstFormat::Binary(bo) => {
                h.push_str("DataType binary\n");
                h.push_str(match bo {
                    ByteOrder::Little => "ByteOrder 01\n",
                    ByteOrder::Big => "ByteOrder 10\n",
                });
            }
        }
        h.push_str(&format!("NumFrames {}\n", self.n_frames()));
        h.push_str(&format!("NumChannels {}\n", self.n_channels()));
        if format == EstFormat::Ascii {
            h.push_str("NumAuxChannels 0\n");
        }
        h.push_str(&format!("EqualSpace {}\n", u8::from(self.equal_space)));
        h.push_str("BreaksPresent true\n");
        if let EstFormat::Binary(_) = format {
            h.push_str("CommentChar ;\n\n");
        }
        for (i, n) in self.names.iter().enumerate() {
            h.push_str(&format!("Channel_{i} {n}\n"));
        }
        for (k, v) in &self.features {
            if k != "CommentChar" || format == EstFormat::Ascii {
                h.push_str(&format!("{k} {v}\n"));
            }
        }
        h.push_str("EST_Header_End\n");
        let mut out = h.into_bytes();
        match format {
            EstFormat::Ascii => {
                for (t, row) in self.data.rows().into_iter().enumerate() {
                    let mut line = format!("{}\t{} \t", self.times[t], u8::from(self.present[t]));
                    for v in row {
                        line.push_str(&format!("{v} "));
                    }
                    line.push('\n');
                    out.extend_from_slice(line.as_bytes());
                }
            }
            EstFormat::Binary(bo) => {
                let put = |out: &mut Vec<u8>, v: f64| {
                    let f = v as f32;
                    out.extend_from_slice(&match bo {
                        ByteOrder::Little => f.to_le_bytes(),
                        ByteOrder::Big => f.to_be_bytes(),
                    });
                };
                out.reserve(self.n_frames() * (self.n_channels() + 2) * 4);
                for (t, row) in self.data.rows().into_iter().enumerate() {
                    put(&mut out, self.times[t]);
                    put(&mut out, if self.present[t] { 1.0 } else { 0.0 });
                    for &v in row {
                        put(&mut out, v);
                    }
                }
            }
        }
        Ok(out)
    }
}

fn invalid(detail: String) -> EstError {
    EstError::Invalid { detail }
}

fn check_text(s: &str, what: &str) -> EstResult<()> {
    if s.is_empty() || s.trim() != s || s.contains(['\n', '\r']) {
        return Err(invalid(format!(
            "{what} {s:?} is empty, has surrounding whitespace or a line break"
        )));
    }
    Ok(())
}

fn uniform_rate(times: &[f64]) -> Option<f64> {
    let n = times.len();
    if n < 2 {
        return None;
    }
    let span = times[n - 1] - times[0];
    if !(span.is_finite() && span > 0.0) {
        return None;
    }
    let period = span / (n - 1) as f64;
    let ok = times
        .iter()
        .enumerate()
        .all(|(i, &t)| (t - (times[0] + i as f64 * period)).abs() <= 0.05 * period);
    ok.then_some(1.0 / period)
}

fn equally_spaced(times: &[f64]) -> bool {
    uniform_rate(times).is_some()
}

/// Reads an EST track file (ASCII or binary, told apart by its `DataType`).
///
/// # Errors
/// An unreadable file, or anything [`parse_est`] refuses.
pub fn read_est(path: &Path) -> EstResult<EstTrack> {
    let bytes = crate::input::read_bounded(path, crate::input::MAX_READ_LEN).map_err(|source| {
        EstError::Io {
            path: path.to_path_buf(),
            source,
        }
    })?;
    parse_est(&bytes, path)
}

/// Writes `track` as an EST file in `format`, atomically (an earlier file is kept on failure).
///
/// # Errors
/// I/O errors.
pub fn write_est(path: &Path, track: &EstTrack, format: EstFormat) -> EstResult<()> {
    let bytes = track.to_bytes(format)?;
    write_atomic(path, |w| std::io::Write::write_all(w, &bytes)).map_err(|e| match e {
        TrackError::Io { path, source } => EstError::Io { path, source },
        other => EstError::Track(other),
    })
}

/// Whether `bytes` start like an EST file (`EST_File`).
pub fn is_est(bytes: &[u8]) -> bool {
    bytes.starts_with(b"EST_File")
}

/// The header of an EST track, as parsed.
struct Header {
    binary: bool,
    order: ByteOrder,
    frames: usize,
    channels: usize,
    aux: usize,
    breaks: bool,
    equal_space: bool,
    names: Vec<String>,
    features: Vec<(String, String)>,
    /// Byte offset of the first frame.
    data_start: usize,
}

fn parse_header(bytes: &[u8], path: &Path) -> EstResult<Header> {
    let herr = |detail: String| header_err(path, detail);
    check_magic(bytes, path)?;
    let (file_type, fields, data_start) = header_lines(bytes, path)?;
    match file_type.as_deref() {
        Some("Track") => {}
        Some(t) => {
            return Err(herr(format!(
                "file type {t:?} after EST_File; a track file says \"EST_File Track\""
            )))
        }
        None => return Err(herr("no file type after EST_File".into())),
    }
    let f = header_fields(&fields, path)?;
    let frames = f.frames.ok_or_else(|| herr("no NumFrames field".into()))?;
    let channels = f
        .channels
        .ok_or_else(|| herr("no NumChannels field".into()))?;
    let binary = match f.data_type {
        None | Some("ascii") => false,
        Some("binary") => true,
        Some(other) => {
            return Err(herr(format!(
                "DataType {other:?} is neither ascii nor binary"
            )))
        }
    };
    let order = match f.order {
        // speech_tools assumes its host's order; the files it writes on PCs are "01".
        None | Some("01") => ByteOrder::Little,
        Some("10") => ByteOrder::Big,
        Some(other) => {
            return Err(herr(format!(
                "ByteOrder {other:?} is neither 01 (little-endian) nor 10 (big-endian)"
            )))
        }
    };
    let aux = f.aux;
    if binary && aux > 0 {
        return Err(herr(format!(
            "NumAuxChannels {aux} in a binary file; speech_tools cannot store auxiliary channels in binary tracks"
        )));
    }
    let names = channel_names(f.named, channels, bytes.len(), path)?;
    Ok(Header {
        binary,
        order,
        frames,
        channels,
        aux,
        breaks: f.breaks,
        equal_space: f.equal_space,
        names,
        features: f.features,
        data_start,
    })
}

/// An [`EstError::Header`] for the file at `path`.
fn header_err(path: &Path, detail: String) -> EstError {
    EstError::Header {
        path: path.to_path_buf(),
        detail,
    }
}

/// Checks that `bytes` start with the `EST_File` magic, showing what they start with if not.
fn check_magic(bytes: &[u8], path: &Path) -> EstResult<()> {
    if is_est(bytes) {
        return Ok(());
    }
    let head: String = bytes
        .iter()
        .take(16)
        .map(|&b| {
            if b.is_ascii_graphic() || b == b' ' {
                b as char
            } else {
                '.'
            }
        })
        .collect();
    Err(header_err(
        path,
        format!("not an EST file: it starts with {head:?}, an EST file with \"EST_File\""),
    ))
}

/// A header line's key, value and line number.
type HeaderLine = (String, String, usize);

/// Splits the header into lines up to `EST_Header_End`: returns the file type (the rest of
/// the magic line), every other non-empty line's key, value and line number, and the byte
/// offset where the data start (after the line of `EST_Header_End`).
fn header_lines(bytes: &[u8], path: &Path) -> EstResult<(Option<String>, Vec<HeaderLine>, usize)> {
    let herr = |detail: String| header_err(path, detail);
    // Header lines, each ending at '\n'; the data start after the line of EST_Header_End.
    let mut pos = 8;
    let mut line_no = 0usize;
    let mut file_type: Option<String> = None;
    let mut fields: Vec<HeaderLine> = Vec::new();
    let data_start = loop {
        if pos >= bytes.len() {
            return Err(herr(format!(
                "no EST_Header_End line (the header has {line_no} lines and the file ends)"
            )));
        }
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |e| pos + e);
        line_no += 1;
        let raw = &bytes[pos..end];
        let next = (end + 1).min(bytes.len());
        let text = std::str::from_utf8(raw).map_err(|_| {
            herr(format!(
                "header line {line_no} is not text (bytes {raw:02X?} before EST_Header_End)",
                raw = &raw[..raw.len().min(16)]
            ))
        })?;
        let text = text.trim();
        if line_no == 1 {
            // The rest of the magic line: the file type.
            let t = text.split_whitespace().next().unwrap_or("");
            file_type = Some(t.to_string());
            pos = next;
            continue;
        }
        if text.is_empty() {
            pos = next;
            continue;
        }
        let (key, value) = match text.split_once(char::is_whitespace) {
            Some((k, v)) => (k, v.trim()),
            None => (text, ""),
        };
        if key == "EST_Header_End" {
            break next;
        }
        fields.push((key.to_string(), value.to_string(), line_no));
        pos = next;
    };
    Ok((file_type, fields, data_start))
}

/// The header's fields as read, before they are checked against one another.
struct HeaderFields<'a> {
    data_type: Option<&'a str>,
    order: Option<&'a str>,
    frames: Option<usize>,
    channels: Option<usize>,
    aux: usize,
    breaks: bool,
    equal_space: bool,
    /// `Channel_N` fields: channel number, name, line.
    named: Vec<(usize, String, usize)>,
    /// Every field that is not a layout field, in file order.
    features: Vec<(String, String)>,
}

/// Reads the header lines' layout fields (refusing one given twice or with a bad value) and
/// keeps the others as features.
fn header_fields<'a>(fields: &'a [HeaderLine], path: &Path) -> EstResult<HeaderFields<'a>> {
    let herr = |detail: String| header_err(path, detail);
    let mut seen: Vec<&str> = Vec::new();
    let mut f = HeaderFields {
        data_type: None,
        order: None,
        frames: None,
        channels: None,
        aux: 0,
        breaks: false,
        equal_space: false,
        named: Vec::new(),
        features: Vec::new(),
    };
    let count = |key: &str, v: &str, line: usize| -> EstResult<usize> {
        v.parse::<usize>().map_err(|_| {
            herr(format!(
                "line {line}: {key} {v:?} is not a whole number >= 0"
            ))
        })
    };
    for (key, value, line) in fields {
        let (key, value, line) = (key.as_str(), value.as_str(), *line);
        let is_layout = LAYOUT_KEYS.contains(&key) || key.starts_with("Channel_");
        if is_layout {
            if seen.contains(&key) {
                return Err(herr(format!("line {line}: {key} is given twice")));
            }
            seen.push(key);
        }
        match key {
            "DataType" => f.data_type = Some(value),
            "ByteOrder" => f.order = Some(value),
            "NumFrames" => f.frames = Some(count(key, value, line)?),
            "NumChannels" => f.channels = Some(count(key, value, line)?),
            "NumAuxChannels" => f.aux = count(key, value, line)?,
            "EqualSpace" => f.equal_space = value == "1" || value == "true",
            // speech_tools reads a break field whenever the key is present.
            "BreaksPresent" => f.breaks = true,
            k if k.starts_with("Channel_") => {
                let n = k["Channel_".len()..].parse::<usize>().map_err(|_| {
                    herr(format!(
                        "line {line}: {k} is not Channel_N with a channel number N"
                    ))
                })?;
                if value.is_empty() {
                    return Err(herr(format!("line {line}: {k} has no name")));
                }
                f.named.push((n, value.to_string(), line));
            }
            _ => f.features.push((key.to_string(), value.to_string())),
        }
    }
    Ok(f)
}

/// The names of `channels` channels from the `Channel_N` fields (`track_<i>` for a channel
/// not named), refusing more channels than a file of `file_len` bytes can hold and a
/// channel number beyond them.
fn channel_names(
    named: Vec<(usize, String, usize)>,
    channels: usize,
    file_len: usize,
    path: &Path,
) -> EstResult<Vec<String>> {
    let herr = |detail: String| header_err(path, detail);
    // No allocation beyond what the file can hold: every channel needs at least one byte.
    if channels > file_len {
        return Err(herr(format!(
            "NumChannels {channels} is more than the file's {file_len} bytes can hold"
        )));
    }
    let mut names: Vec<Option<String>> = vec![None; channels];
    for (n, name, line) in named {
        if n >= channels {
            return Err(herr(format!(
                "line {line}: Channel_{n} {name} but NumChannels is {channels} (channels 0..{channels})"
            )));
        }
        names[n] = Some(name);
    }
    Ok(names
        .into_iter()
        .enumerate()
        .map(|(i, n)| n.unwrap_or_else(|| format!("track_{i}")))
        .collect())
}

/// Parses the bytes of an EST track file; `path` names it in errors.
///
/// # Errors
/// [`EstError::Header`]: no `EST_File` magic, a file type other than `Track`, no
/// `EST_Header_End`, a missing or non-numeric `NumFrames` / `NumChannels`, an unknown
/// `DataType` or `ByteOrder`, a repeated layout field, a `Channel_N` beyond `NumChannels`.
/// [`EstError::Data`]: a non-numeric time, break or value (naming the frame, the field and the
/// token), fewer or more frames than `NumFrames`, a binary payload of the wrong size.
pub fn parse_est(bytes: &[u8], path: &Path) -> EstResult<EstTrack> {
    let h = parse_header(bytes, path)?;
    let derr = |detail: String| EstError::Data {
        path: path.to_path_buf(),
        detail,
    };
    let body = &bytes[h.data_start.min(bytes.len())..];
    let per_frame = 1 + usize::from(h.breaks) + h.channels;
    let mut times = Vec::new();
    let mut present = Vec::new();
    let mut values: Vec<f64> = Vec::new();
    if h.binary {
        let need = h
            .frames
            .checked_mul(per_frame)
            .and_then(|v| v.checked_mul(4))
            .ok_or_else(|| {
                derr(format!(
                    "NumFrames {} x {} fields x 4 bytes overflows",
                    h.frames, per_frame
                ))
            })?;
        if body.len() != need {
            return Err(derr(format!(
                "{} bytes of binary data, the header promises {need} (NumFrames {} x ({} fields) x 4 bytes){}",
                body.len(),
                h.frames,
                per_frame,
                if body.len() < need { ": the file is truncated" } else { ": trailing bytes" }
            )));
        }
        times.reserve(h.frames);
        present.reserve(h.frames);
        values.reserve(h.frames * h.channels);
        for frame in body.chunks_exact(per_frame * 4) {
            let mut f = frame.chunks_exact(4).map(|b| {
                let b = [b[0], b[1], b[2], b[3]];
                f64::from(match h.order {
                    ByteOrder::Little => f32::from_le_bytes(b),
                    ByteOrder::Big => f32::from_be_bytes(b),
                })
            });
            times.push(f.next().unwrap_or(f64::NAN));
            if h.breaks {
                present.push(f.next().unwrap_or(0.0) != 0.0);
            } else {
                present.push(true);
            }
            values.extend(f);
        }
    } else {
        let text = std::str::from_utf8(body).map_err(|e| {
            derr(format!(
                "ASCII data are not text (invalid byte at data offset {})",
                e.valid_up_to()
            ))
        })?;
        let mut tokens = text.split_ascii_whitespace();
        // Bounded by the file size: each token takes at least two bytes with its separator.
        let cap = h.frames.min(body.len() / 2 + 1);
        times.reserve(cap);
        present.reserve(cap);
        values.reserve(cap.saturating_mul(h.channels).min(body.len() / 2 + 1));
        let number = |tok: &str, frame: usize, field: &str| -> EstResult<f64> {
            tok.parse::<f64>().map_err(|_| {
                let shown: String = tok.chars().take(40).collect();
                derr(format!("frame {frame}: {field} {shown:?} is not a number"))
            })
        };
        for frame in 0..h.frames {
            let mut next = |field: &str| {
                tokens.next().ok_or_else(|| {
                    derr(format!(
                        "the file ends in frame {frame} (at its {field}); the header promises NumFrames {}",
                        h.frames
                    ))
                })
            };
            let t = next("time")?;
            times.push(number(t, frame, "time")?);
            if h.breaks {
                let b = next("break field")?;
                // speech_tools: the token "0" is a break, anything else a value.
                let v = number(b, frame, "break field")?;
                present.push(v != 0.0);
            } else {
                present.push(true);
            }
            for c in 0..h.channels {
                let tok = next(&format!("channel {c} ({})", h.names[c]))?;
                values.push(number(
                    tok,
                    frame,
                    &format!("channel {c} ({})", h.names[c]),
                )?);
            }
            for a in 0..h.aux {
                next(&format!("auxiliary channel {a}"))?;
            }
        }
        if let Some(extra) = tokens.next() {
            let shown: String = extra.chars().take(40).collect();
            return Err(derr(format!(
                "more data after the {} frames of NumFrames (next token {shown:?})",
                h.frames
            )));
        }
    }
    let data = Array2::from_shape_vec((h.frames, h.channels), values)
        .map_err(|e| derr(format!("internal shape: {e}")))?;
    Ok(EstTrack {
        times,
        present,
        data,
        names: h.names,
        equal_space: h.equal_space,
        features: h.features,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;
    use proptest::prelude::*;

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../fixtures/articulatory")
            .join(name)
    }

    fn small() -> EstTrack {
        EstTrack::new(
            vec![0.0, 0.005, 0.01, 0.015],
            array![
                [1.5, -2.25, 3.0],
                [1.75, -2.5, 3.125],
                [0.0, 0.0, 0.0],
                [2.25, -3.0, 3.375]
            ],
            vec!["T1_py".into(), "T1_pz".into(), "jaw_py".into()],
        )
        .unwrap()
        .with_breaks(vec![true, true, false, true])
        .unwrap()
    }

    #[test]
    fn reads_the_hand_written_ascii_file() {
        let e = read_est(&fixture("small_ascii.est")).unwrap();
        let want = small();
        assert_eq!(e.names(), want.names());
        assert_eq!(e.times(), want.times());
        assert_eq!(e.present(), want.present());
        assert_eq!(e.data(), want.data());
        assert!(e.equal_space());
        assert_eq!(e.rate(), Some(200.0));
    }

    #[test]
    fn reads_binary_written_by_ch_track() {
        // small_binary_ch_track.est: `ch_track small_ascii.est -otype est_binary` (speech_tools
        // 2.5.0); the times are float32, so compare at that precision.
        let e = read_est(&fixture("small_binary_ch_track.est")).unwrap();
        let want = small();
        assert_eq!(e.names(), want.names());
        assert_eq!(e.present(), want.present());
        for (a, b) in e.times().iter().zip(want.times()) {
            assert_eq!(*a, f64::from(*b as f32));
        }
        assert_eq!(e.data(), want.data());
        assert_eq!(e.feature("CommentChar"), Some(";"));
    }

    #[test]
    fn our_binary_is_byte_identical_to_ch_track() {
        // speech_tools' binary writer and ours agree byte for byte on this track (our writer
        // adds no features; the ch_track file has none beyond CommentChar).
        let ours = small()
            .to_bytes(EstFormat::Binary(ByteOrder::Little))
            .unwrap();
        let theirs = std::fs::read(fixture("small_binary_ch_track.est")).unwrap();
        assert_eq!(ours, theirs);
    }

    #[test]
    fn round_trips_in_every_format() {
        let mut t = small().with_feature("name", "utt_0001").unwrap();
        t.data[[1, 2]] = f64::NAN;
        for fmt in [
            EstFormat::Ascii,
            EstFormat::Binary(ByteOrder::Little),
            EstFormat::Binary(ByteOrder::Big),
        ] {
            let bytes = t.to_bytes(fmt).unwrap();
            let back = parse_est(&bytes, Path::new("mem.est")).unwrap();
            assert_eq!(back.names(), t.names());
            assert_eq!(back.present(), t.present());
            assert_eq!(back.feature("name"), Some("utt_0001"));
            for (a, b) in back.data().iter().zip(t.data()) {
                assert!(a == b || (a.is_nan() && b.is_nan()), "{fmt:?}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn track_conversion_both_ways() {
        let tr = Track::with_start(
            array![[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]],
            200.0,
            0.0025,
            vec!["a", "b"],
        )
        .unwrap();
        let e = EstTrack::from_track(&tr).unwrap();
        let bytes = e.to_bytes(EstFormat::Ascii).unwrap();
        let back = parse_est(&bytes, Path::new("m.est"))
            .unwrap()
            .to_track()
            .unwrap();
        assert!((back.rate() - 200.0).abs() < 1e-9);
        assert!((back.start() - 0.0025).abs() < 1e-12);
        assert_eq!(back.data(), tr.data());
        // A break cannot become a Track value.
        let err = small().to_track().unwrap_err().to_string();
        assert!(err.contains("frame 2") && err.contains("break"), "{err}");
    }

    #[test]
    fn missing_names_default_like_ch_track() {
        let text =
            "EST_File Track\nDataType ascii\nNumFrames 1\nNumChannels 2\nEST_Header_End\n0 5 6\n";
        let e = parse_est(text.as_bytes(), Path::new("x.est")).unwrap();
        assert_eq!(e.names(), ["track_0", "track_1"]);
        assert_eq!(e.present(), [true]);
        assert!(!e.equal_space());
    }

    #[test]
    fn aux_channels_are_skipped() {
        let text = "EST_File Track\nNumFrames 2\nNumChannels 1\nNumAuxChannels 1\nAux_Channel_0 lab\nBreaksPresent true\nEST_Header_End\n0 1 5 a\n0.01 1 6 b\n";
        let e = parse_est(text.as_bytes(), Path::new("x.est")).unwrap();
        assert_eq!(e.data(), &array![[5.0], [6.0]]);
        assert_eq!(e.feature("Aux_Channel_0"), Some("lab"));
    }

    fn err_of(text: &[u8]) -> String {
        parse_est(text, Path::new("bad.est"))
            .unwrap_err()
            .to_string()
    }

    const HEAD: &str = "EST_File Track\nDataType ascii\nNumFrames 2\nNumChannels 2\nBreaksPresent true\nChannel_0 a\nChannel_1 b\nEST_Header_End\n";

    #[test]
    fn wrong_headers_are_named() {
        let cases: [(&str, &str); 10] = [
            ("NIST_1A\n", "not an EST file"),
            ("EST_File Wave\nNumFrames 1\nEST_Header_End\n", "file type \"Wave\""),
            ("EST_File Track\nNumFrames 1\nNumChannels 1\n", "no EST_Header_End"),
            ("EST_File Track\nNumChannels 1\nEST_Header_End\n", "no NumFrames"),
            ("EST_File Track\nNumFrames 1\nEST_Header_End\n", "no NumChannels"),
            ("EST_File Track\nNumFrames two\nNumChannels 1\nEST_Header_End\n", "NumFrames \"two\""),
            ("EST_File Track\nNumFrames 1\nNumChannels -3\nEST_Header_End\n", "NumChannels \"-3\""),
            ("EST_File Track\nDataType floats\nNumFrames 1\nNumChannels 1\nEST_Header_End\n", "DataType \"floats\""),
            ("EST_File Track\nDataType binary\nByteOrder 11\nNumFrames 1\nNumChannels 1\nEST_Header_End\n", "ByteOrder \"11\""),
            ("EST_File Track\nNumFrames 1\nNumFrames 2\nNumChannels 1\nEST_Header_End\n", "NumFrames is given twice"),
        ];
        for (text, want) in cases {
            let e = err_of(text.as_bytes());
            assert!(e.contains(want), "{text:?}: {e}");
            assert!(e.contains("bad.est"), "{e}");
        }
    }

    #[test]
    fn wrong_channel_counts_are_named() {
        let e = err_of(
            b"EST_File Track\nNumFrames 1\nNumChannels 2\nChannel_2 c\nEST_Header_End\n0 1 2\n",
        );
        assert!(e.contains("Channel_2 c but NumChannels is 2"), "{e}");
        // Rows with fewer values than NumChannels: the file runs out.
        let e = err_of(format!("{HEAD}0 1 5\n0.01 1 6\n").as_bytes());
        assert!(e.contains("ends in frame 1"), "{e}");
        // More values than NumChannels x NumFrames.
        let e = err_of(format!("{HEAD}0 1 5 6 7\n0.01 1 6 7\n").as_bytes());
        assert!(e.contains("more data after the 2 frames"), "{e}");
        // Binary payload of the wrong size.
        let mut b = small()
            .to_bytes(EstFormat::Binary(ByteOrder::Little))
            .unwrap();
        b.truncate(b.len() - 3);
        let e = err_of(&b);
        assert!(e.contains("truncated"), "{e}");
        let mut b = small()
            .to_bytes(EstFormat::Binary(ByteOrder::Little))
            .unwrap();
        b.extend_from_slice(&[0, 0, 0, 0]);
        assert!(err_of(&b).contains("trailing bytes"));
    }

    #[test]
    fn non_numeric_values_are_named() {
        let e = err_of(format!("{HEAD}0 1 5 6\n0.01 1 x7 8\n").as_bytes());
        assert!(
            e.contains("frame 1: channel 0 (a) \"x7\" is not a number"),
            "{e}"
        );
        let e = err_of(format!("{HEAD}zero 1 5 6\n0.01 1 7 8\n").as_bytes());
        assert!(e.contains("frame 0: time \"zero\""), "{e}");
        let e = err_of(format!("{HEAD}0 yes 5 6\n0.01 1 7 8\n").as_bytes());
        assert!(e.contains("break field \"yes\""), "{e}");
    }

    #[test]
    fn absurd_claims_do_not_allocate() {
        // A header promising 10^15 frames of 10^6 channels in a tiny file fails fast.
        let e = err_of(b"EST_File Track\nDataType binary\nNumFrames 1000000000000000\nNumChannels 3\nEST_Header_End\n\0\0\0\0");
        assert!(e.contains("header promises"), "{e}");
        let e = err_of(b"EST_File Track\nNumFrames 1000000000000000\nNumChannels 1000000\nEST_Header_End\n0 1\n");
        assert!(e.contains("NumChannels 1000000 is more"), "{e}");
        let e = err_of(
            b"EST_File Track\nNumFrames 1000000000000000\nNumChannels 2\nEST_Header_End\n0 1 2\n",
        );
        assert!(e.contains("ends in frame 1"), "{e}");
    }

    #[test]
    fn writing_is_atomic_and_refuses_bad_names() {
        let dir = std::env::temp_dir().join(format!("hms-est-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("t.est");
        write_est(&p, &small(), EstFormat::Ascii).unwrap();
        let back = read_est(&p).unwrap();
        assert_eq!(back.data(), small().data());
        assert!(EstTrack::new(vec![0.0], array![[1.0]], vec!["a b\n".into()]).is_err());
        assert!(small().with_feature("NumFrames", "3").is_err());
        assert!(small().with_feature("ok", "two\nlines").is_err());
        // A failed write (the folder is gone) leaves no partial file.
        let gone = dir.join("missing/t.est");
        assert!(write_est(&gone, &small(), EstFormat::Ascii).is_err());
        assert!(!gone.exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A byte mutation of a valid file.
    #[derive(Debug, Clone)]
    enum Mutation {
        Flip(usize, u8),
        Truncate(usize),
        Insert(usize, u8),
        Delete(usize),
        Digits(usize, u8),
    }

    fn mutation() -> impl Strategy<Value = Mutation> {
        prop_oneof![
            (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Flip(i, b)),
            any::<usize>().prop_map(Mutation::Truncate),
            (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Insert(i, b)),
            any::<usize>().prop_map(Mutation::Delete),
            (any::<usize>(), 1u8..12).prop_map(|(i, n)| Mutation::Digits(i, n)),
        ]
    }

    fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
        let n = bytes.len().max(1);
        match *m {
            Mutation::Flip(i, b) => {
                if !bytes.is_empty() {
                    bytes[i % n] ^= b;
                }
            }
            Mutation::Truncate(i) => bytes.truncate(i % n),
            Mutation::Insert(i, b) => bytes.insert(i % (bytes.len() + 1), b),
            Mutation::Delete(i) => {
                if !bytes.is_empty() {
                    bytes.remove(i % n);
                }
            }
            // Long digit runs turn counts into huge claims.
            Mutation::Digits(i, k) => {
                let at = i % (bytes.len() + 1);
                for _ in 0..k {
                    bytes.insert(at, b'9');
                }
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(400))]
        #[test]
        fn mutated_files_never_panic_and_stay_bounded(
            binary in any::<bool>(),
            big in any::<bool>(),
            muts in proptest::collection::vec(mutation(), 1..6),
        ) {
            let fmt = if binary {
                EstFormat::Binary(if big { ByteOrder::Big } else { ByteOrder::Little })
            } else {
                EstFormat::Ascii
            };
            let mut bytes = small().with_feature("name", "u1").unwrap().to_bytes(fmt).unwrap();
            for m in &muts {
                apply(&mut bytes, m);
            }
            if let Ok(t) = parse_est(&bytes, Path::new("mut.est")) {
                // Whatever parses holds no more numbers than the file has bytes.
                let cells = t.n_frames() * (t.n_channels() + 2);
                prop_assert!(cells <= bytes.len(), "{} cells from {} bytes", cells, bytes.len());
                prop_assert_eq!(t.data().dim(), (t.n_frames(), t.n_channels()));
                prop_assert_eq!(t.present().len(), t.n_frames());
            }
        }
    }
}
