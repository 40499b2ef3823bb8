//! Audio in: WAV decoding (a RIFF chunk walk of our own, hound for the `fmt ` chunk, samples
//! decoded in blocks by `WavStream`) with an explicit channel,
//! and resampling to 16 kHz with rubato's FFT resampler (anti-aliased; delay compensated).

use crate::error::{Result, SpeechError};
use rubato::{FftFixedIn, Resampler};
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::Path;

/// One channel of a recording, as `f64` samples in [-1, 1) (integers scaled by `2^(bits-1)`,
/// so int16 is `x / 32768` as PIPELINE.md states).
#[derive(Debug, Clone, PartialEq)]
pub struct Audio {
    /// Samples of the chosen channel.
    pub samples: Vec<f64>,
    /// Sample rate in Hz.
    pub rate: u32,
    /// Channels in the file.
    pub channels: usize,
    /// The channel that was read.
    pub channel: usize,
    /// Bits per sample and format, e.g. "int16", "float32".
    pub format: String,
}

/// Lowest sample rate [`crate::read_wav`] accepts, in Hz (telephone speech is 8 kHz).
pub const MIN_SAMPLE_RATE: u32 = 4_000;
/// Highest sample rate [`crate::read_wav`] accepts, in Hz (the highest common studio rate).
pub const MAX_SAMPLE_RATE: u32 = 768_000;

/// The data length a writer leaves when it cannot seek back to fill it in (ffmpeg or sox
/// writing to a pipe): the samples run to the end of the file.
const STREAMED_LEN: u32 = u32::MAX;

/// Longest `fmt ` chunk accepted, in bytes (`WAVE_FORMAT_EXTENSIBLE` needs 40).
const MAX_FMT_LEN: u32 = 1024;

/// Where the parts of a RIFF/WAVE file are, found by walking its chunks.
#[derive(Debug, Clone, PartialEq, Eq)]
struct RiffLayout {
    /// The body of the `fmt ` chunk.
    fmt: Vec<u8>,
    /// Offset of the first data byte.
    data_offset: u64,
    /// Bytes of sample data, cut to whole frames (more than `u32::MAX` for a streamed file
    /// whose data runs to its end).
    data_len: u64,
}

/// The fields of a `fmt ` chunk that are checked before decoding.
#[derive(Debug, Clone, Copy)]
struct FmtFields {
    /// The format tag: 1 PCM, 3 IEEE float, 0xFFFE `WAVE_FORMAT_EXTENSIBLE`.
    tag: u16,
    channels: u16,
    rate: u32,
    block_align: u16,
    bits: u16,
}

/// The format tag of `WAVE_FORMAT_EXTENSIBLE`.
const WAVE_FORMAT_EXTENSIBLE: u16 = 0xFFFE;

fn fmt_fields(fmt: &[u8]) -> FmtFields {
    let u16_at = |i: usize| u16::from_le_bytes([fmt[i], fmt[i + 1]]);
    FmtFields {
        tag: u16_at(0),
        channels: u16_at(2),
        rate: u32::from_le_bytes([fmt[4], fmt[5], fmt[6], fmt[7]]),
        block_align: u16_at(12),
        bits: u16_at(14),
    }
}

/// True for a plausible chunk id: four printable ASCII characters.
fn plausible_id(id: &[u8]) -> bool {
    id.len() == 4 && id.iter().all(|b| (0x20..=0x7e).contains(b))
}

/// The 8-byte chunk header (id, little-endian length) at byte `at`.
fn chunk_header_at<R: Read + Seek>(r: &mut R, at: u64) -> std::result::Result<[u8; 8], String> {
    let mut h = [0u8; 8];
    r.seek(SeekFrom::Start(at)).map_err(|e| e.to_string())?;
    r.read_exact(&mut h).map_err(|e| e.to_string())?;
    Ok(h)
}

/// Walks the RIFF chunks of a WAVE file of `file_len` bytes, following RIFF's rule that a
/// chunk of odd length is followed by one pad byte (and accepting writers that forget the
/// pad, when the unpadded position is where the next chunk id is). Nothing is allocated from
/// a length field before it is checked against the file's length.
fn walk_riff<R: Read + Seek>(r: &mut R, file_len: u64) -> std::result::Result<RiffLayout, String> {
    check_riff_header(r, file_len)?;
    let mut pos: u64 = 12;
    let mut fmt: Option<Vec<u8>> = None;
    let mut data: Option<(u64, u64)> = None;
    let mut prev_odd = false;
    // The walk goes on past the data chunk to the end of the file: a second data chunk is an
    // error (its samples would be lost), other chunks after the samples are skipped.
    while pos + 8 <= file_len {
        let both = fmt.is_some() && data.is_some();
        let (at, h) = next_chunk_header(r, pos, prev_odd)?;
        pos = at;
        let id = [h[0], h[1], h[2], h[3]];
        let len = u32::from_le_bytes([h[4], h[5], h[6], h[7]]);
        let body = pos + 8;
        let end = body + len as u64;
        let name = String::from_utf8_lossy(&id).into_owned();
        match &id {
            b"fmt " => fmt = Some(read_fmt_chunk(r, pos, len, file_len, fmt.is_some())?),
            b"data" => {
                let (extent, streamed) = data_extent(pos, len, file_len, fmt.is_some(), data)?;
                data = Some(extent);
                if streamed {
                    break;
                }
            }
            _ => {
                if end > file_len && both {
                    // Trailing bytes after the samples that are not a whole chunk (padding
                    // some writers leave): nothing more to read.
                    break;
                }
                if end > file_len {
                    return Err(format!(
                        "not a valid WAV file: chunk {name:?} at byte {pos} declares {len} bytes, past the end of the file ({file_len} bytes)"
                    ));
                }
            }
        }
        prev_odd = len % 2 == 1;
        pos = end + u64::from(prev_odd);
    }
    finish_layout(fmt, data)
}

/// Reads the 12-byte RIFF header of a file of `file_len` bytes and checks that it starts a
/// little-endian RIFF WAVE file.
fn check_riff_header<R: Read + Seek>(r: &mut R, file_len: u64) -> std::result::Result<(), String> {
    if file_len == 0 {
        return Err("empty file (0 bytes)".into());
    }
    let mut head = [0u8; 12];
    if file_len < 12 {
        return Err(format!(
            "not a valid WAV file: {file_len} bytes, too short for a RIFF header"
        ));
    }
    r.read_exact(&mut head).map_err(|e| e.to_string())?;
    match &head[..4] {
        b"RIFF" => {}
        b"RIFX" | b"RF64" | b"BW64" => {
            return Err(format!(
                "unsupported WAV variant {:?} (only little-endian RIFF WAVE is read)",
                String::from_utf8_lossy(&head[..4])
            ))
        }
        _ => return Err("not a valid WAV file: no RIFF tag at the start".into()),
    }
    if &head[8..12] != b"WAVE" {
        return Err("not a valid WAV file: a RIFF file, but not WAVE".into());
    }
    Ok(())
}

/// The chunk header at byte `pos`, or one byte earlier when the previous chunk was of odd
/// length and its writer left out the pad byte; returns the header's position and bytes.
fn next_chunk_header<R: Read + Seek>(
    r: &mut R,
    pos: u64,
    prev_odd: bool,
) -> std::result::Result<(u64, [u8; 8]), String> {
    let h = chunk_header_at(r, pos)?;
    if prev_odd && !plausible_id(&h[..4]) {
        // A writer that left out the pad byte: the chunk starts one byte earlier.
        let alt = chunk_header_at(r, pos - 1)?;
        if plausible_id(&alt[..4]) {
            return Ok((pos - 1, alt));
        }
    }
    Ok((pos, h))
}

/// Reads the body of the `fmt ` chunk whose header is at byte `pos` and declares `len` bytes,
/// checking that it is the first (`seen` is false), of a plausible length, and inside the file.
fn read_fmt_chunk<R: Read + Seek>(
    r: &mut R,
    pos: u64,
    len: u32,
    file_len: u64,
    seen: bool,
) -> std::result::Result<Vec<u8>, String> {
    if seen {
        return Err(format!(
            "not a valid WAV file: a second fmt chunk at byte {pos}"
        ));
    }
    if !(16..=MAX_FMT_LEN).contains(&len) {
        return Err(format!(
            "not a valid WAV file: the fmt chunk declares {len} bytes (16..={MAX_FMT_LEN} expected)"
        ));
    }
    let end = pos + 8 + len as u64;
    if end > file_len {
        return Err(format!(
            "truncated file: the fmt chunk at byte {pos} declares {len} bytes, the file ends at byte {file_len}"
        ));
    }
    let mut b = vec![0u8; len as usize];
    r.read_exact(&mut b).map_err(|e| e.to_string())?;
    Ok(b)
}

/// The offset and length of the samples of the `data` chunk whose header is at byte `pos` and
/// declares `len` bytes, and whether it is a streamed chunk whose samples run to the end of
/// the file. `prior` is an earlier data chunk (an error), `have_fmt` whether a fmt chunk
/// precedes it.
fn data_extent(
    pos: u64,
    len: u32,
    file_len: u64,
    have_fmt: bool,
    prior: Option<(u64, u64)>,
) -> std::result::Result<((u64, u64), bool), String> {
    let body = pos + 8;
    let end = body + len as u64;
    if let Some((first, _)) = prior {
        return Err(format!(
            "not a valid WAV file: a second data chunk at byte {pos} (the first's samples start at byte {first}); join the two into one data chunk"
        ));
    }
    if len == STREAMED_LEN && end != file_len && end + 1 != file_len {
        // Written to a pipe (ffmpeg, sox): the length was never filled in, and
        // the samples run to the end of the file, shorter or longer than 4 GiB
        // (nothing after them could be told apart from samples). A chunk of
        // exactly 0xFFFFFFFF bytes that ends the file is read as declared.
        if !have_fmt {
            return Err(format!(
                "not a valid WAV file: the data chunk at byte {pos} has no length (0xFFFFFFFF, as written to a pipe) and no fmt chunk precedes it"
            ));
        }
        return Ok(((body, file_len - body), true));
    }
    if end > file_len {
        return Err(format!(
            "truncated: the data chunk declares {len} bytes, the file holds {} after its header",
            file_len - body
        ));
    }
    Ok(((body, u64::from(len)), false))
}

/// Checks that the walk found both a fmt and a data chunk and that the format's channels and
/// block size are usable, and cuts the samples to whole frames.
fn finish_layout(
    fmt: Option<Vec<u8>>,
    data: Option<(u64, u64)>,
) -> std::result::Result<RiffLayout, String> {
    let Some(fmt) = fmt else {
        return Err("not a valid WAV file: no fmt chunk".into());
    };
    let Some((data_offset, data_len)) = data else {
        return Err("not a valid WAV file: no data chunk".into());
    };
    let f = fmt_fields(&fmt);
    if f.channels == 0 {
        return Err("not a valid WAV file: the fmt chunk declares 0 channels".into());
    }
    if f.block_align == 0 || !f.block_align.is_multiple_of(f.channels) || f.bits == 0 {
        return Err(format!(
            "not a valid WAV file: fmt declares {} channels of {} bits in blocks of {} bytes",
            f.channels, f.bits, f.block_align
        ));
    }
    // A partial frame at the end (an odd stray byte, a cut file) is dropped, as other readers do.
    let data_len = data_len - data_len % u64::from(f.block_align);
    Ok(RiffLayout {
        fmt,
        data_offset,
        data_len,
    })
}

/// A minimal RIFF header of just `fmt ` and an empty `data`, from which hound reads the format.
fn clean_header(layout: &RiffLayout) -> Vec<u8> {
    let fmt_len = layout.fmt.len() as u32;
    let pad = fmt_len % 2;
    // hound reads only this header for the format, so its data chunk is empty (the samples
    // are decoded by WavStream, which knows the true length, also beyond 32 bits).
    let data_len = 0u32;
    let riff_len = 4 + 8 + fmt_len + pad + 8;
    let mut h = Vec::with_capacity(44 + layout.fmt.len());
    h.extend_from_slice(b"RIFF");
    h.extend_from_slice(&riff_len.to_le_bytes());
    h.extend_from_slice(b"WAVEfmt ");
    h.extend_from_slice(&fmt_len.to_le_bytes());
    h.extend_from_slice(&layout.fmt);
    if pad == 1 {
        h.push(0);
    }
    h.extend_from_slice(b"data");
    h.extend_from_slice(&data_len.to_le_bytes());
    h
}

/// A WAV file opened for decoding: hound's reading of the `fmt ` chunk (format, bits,
/// channels, rate), the width of one sample in bytes, the frames of the `data` chunk, and
/// the file positioned at its first sample byte. The samples themselves are decoded in
/// blocks by `WavStream` (hound's per-sample iterator cost a quarter of `synth`'s
/// wall time).
pub(crate) struct WavView {
    pub(crate) spec: hound::WavSpec,
    pub(crate) bytes_per_sample: usize,
    /// The `fmt ` chunk is `WAVE_FORMAT_EXTENSIBLE` (where samples narrower than their
    /// container sit in its most significant bits).
    pub(crate) extensible: bool,
    pub(crate) frames: u64,
    pub(crate) data: std::io::Take<BufReader<File>>,
}

/// Opens `path` for decoding: walks the RIFF chunks (pad bytes after odd-sized chunks such as
/// `LIST` honoured, every length checked against the file's size before anything is
/// allocated), checks the sample rate, lets hound read a clean `fmt ` + `data` header, and
/// leaves the file at the first sample byte.
pub(crate) fn open_wav(path: &Path) -> Result<WavView> {
    let wav_err = |detail: String| SpeechError::Wav {
        path: path.to_path_buf(),
        detail,
    };
    // Opened once, without blocking: a FIFO, `/dev/stdin` or a device is refused as "not a
    // regular file" (its length cannot be checked), not read as an empty file.
    let (file, meta) = hms_track::open_regular(path).map_err(|e| wav_err(e.to_string()))?;
    let file_len = meta.len();
    let mut file = BufReader::with_capacity(1 << 16, file);
    let layout = walk_riff(&mut file, file_len).map_err(wav_err)?;
    let f = fmt_fields(&layout.fmt);
    if !(MIN_SAMPLE_RATE..=MAX_SAMPLE_RATE).contains(&f.rate) {
        return Err(wav_err(format!(
            "sample rate {} Hz is outside the supported {MIN_SAMPLE_RATE}..={MAX_SAMPLE_RATE} Hz",
            f.rate
        )));
    }
    let header = hound::WavReader::new(std::io::Cursor::new(clean_header(&layout)))
        .map_err(|e| wav_err(describe(&e)))?;
    let spec = header.spec();
    // walk_riff checked that the block is a whole number of samples per channel.
    let bytes_per_sample = usize::from(f.block_align / f.channels);
    let frames = layout.data_len / u64::from(f.block_align);
    file.seek(SeekFrom::Start(layout.data_offset))
        .map_err(|e| wav_err(e.to_string()))?;
    Ok(WavView {
        spec,
        bytes_per_sample,
        extensible: f.tag == WAVE_FORMAT_EXTENSIBLE,
        frames,
        data: file.take(layout.data_len),
    })
}

pub(crate) fn describe(e: &hound::Error) -> String {
    match e {
        hound::Error::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            "truncated file (unexpected end of data)".into()
        }
        hound::Error::FormatError(m) if m.contains("enough bytes") => {
            format!("truncated file ({m})")
        }
        hound::Error::FormatError(m) => format!("not a valid WAV file: {m}"),
        hound::Error::Unsupported => "unsupported WAV variant".into(),
        other if other.to_string().contains("enough bytes") => {
            format!("truncated file ({other})")
        }
        other => other.to_string(),
    }
}

/// Resamples `x` from `from` Hz to `to` Hz with rubato's synchronous FFT resampler (a
/// windowed low-pass at the lower Nyquist frequency), compensating its delay, so output
/// sample `k` is at time `k / to`. Length: `round(len * to / from)`.
///
/// # Errors
/// A rate outside [`MIN_SAMPLE_RATE`]..=[`MAX_SAMPLE_RATE`] (a 1 Hz input asked rubato for
/// gigabytes), or a resampler failure.
pub fn resample(x: &[f64], from: u32, to: u32) -> Result<Vec<f64>> {
    let rs_err = |detail: String| SpeechError::Resample { from, to, detail };
    let range = MIN_SAMPLE_RATE..=MAX_SAMPLE_RATE;
    if !range.contains(&from) || !range.contains(&to) {
        return Err(rs_err(format!(
            "sample rates must lie in {MIN_SAMPLE_RATE}..={MAX_SAMPLE_RATE} Hz"
        )));
    }
    if from == to {
        return Ok(x.to_vec());
    }
    let chunk = 4096;
    let mut r = FftFixedIn::<f64>::new(from as usize, to as usize, chunk, 2, 1)
        .map_err(|e| rs_err(e.to_string()))?;
    let delay = r.output_delay();
    let want = ((x.len() as u128 * to as u128 + from as u128 / 2) / from as u128) as usize;
    let mut out: Vec<f64> = Vec::with_capacity(want + delay + chunk);
    let mut buf = r.output_buffer_allocate(true);
    let mut pos = 0;
    while x.len() - pos >= r.input_frames_next() {
        let n = r.input_frames_next();
        let (_, written) = r
            .process_into_buffer(&[&x[pos..pos + n]], &mut buf, None)
            .map_err(|e| rs_err(e.to_string()))?;
        out.extend_from_slice(&buf[0][..written]);
        pos += n;
    }
    if pos < x.len() {
        let (_, written) = r
            .process_partial_into_buffer(Some(&[&x[pos..]]), &mut buf, None)
            .map_err(|e| rs_err(e.to_string()))?;
        out.extend_from_slice(&buf[0][..written]);
    }
    while out.len() < want + delay {
        let (_, written) = r
            .process_partial_into_buffer(None::<&[&[f64]]>, &mut buf, None)
            .map_err(|e| rs_err(e.to_string()))?;
        if written == 0 {
            break;
        }
        out.extend_from_slice(&buf[0][..written]);
    }
    let mut y: Vec<f64> = out.into_iter().skip(delay).take(want).collect();
    y.resize(want, 0.0);
    Ok(y)
}
