//! Audio in: WAV decoding (hound) with an explicit channel, and resampling to 16 kHz with
//! rubato's FFT resampler (anti-aliased; delay compensated).

use crate::error::{Result, SpeechError};
use rubato::{FftFixedIn, Resampler};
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

/// Reads channel `channel` (0-based) of a WAV file: 8/16/24/32-bit integer or 32-bit float,
/// any rate, any channel count.
///
/// # Errors
/// A missing, empty, truncated or non-WAV file; an unsupported format; a channel out of
/// range; a non-finite float sample. Messages name the file.
pub fn read_wav(path: &Path, channel: usize) -> Result<Audio> {
    let wav_err = |detail: String| SpeechError::Wav {
        path: path.to_path_buf(),
        detail,
    };
    let mut reader = hound::WavReader::open(path).map_err(|e| wav_err(describe(&e)))?;
    let spec = reader.spec();
    let channels = spec.channels as usize;
    if channel >= channels {
        return Err(SpeechError::Channel {
            path: path.to_path_buf(),
            channel,
            channels,
        });
    }
    let declared = reader.duration() as usize;
    let format;
    let mut samples = Vec::with_capacity(declared);
    match (spec.sample_format, spec.bits_per_sample) {
        (hound::SampleFormat::Int, bits @ (8 | 16 | 24 | 32)) => {
            format = format!("int{bits}");
            let scale = 1.0 / (1u64 << (bits - 1)) as f64;
            for (i, s) in reader.samples::<i32>().enumerate() {
                let s = s.map_err(|e| wav_err(format!("sample {i}: {}", describe(&e))))?;
                if i % channels == channel {
                    samples.push(s as f64 * scale);
                }
            }
        }
        (hound::SampleFormat::Float, 32) => {
            format = "float32".into();
            for (i, s) in reader.samples::<f32>().enumerate() {
                let s = s.map_err(|e| wav_err(format!("sample {i}: {}", describe(&e))))?;
                if i % channels == channel {
                    if !s.is_finite() {
                        return Err(wav_err(format!(
                            "non-finite sample {s} at frame {} of channel {channel}",
                            i / channels
                        )));
                    }
                    samples.push(s as f64);
                }
            }
        }
        (fmt, bits) => {
            return Err(wav_err(format!(
                "unsupported sample format {fmt:?} with {bits} bits (supported: 8/16/24/32-bit int, 32-bit float)"
            )))
        }
    }
    if samples.len() < declared {
        return Err(wav_err(format!(
            "truncated: header declares {declared} frames, data holds {}",
            samples.len()
        )));
    }
    if samples.is_empty() {
        return Err(wav_err("no audio samples".into()));
    }
    Ok(Audio {
        samples,
        rate: spec.sample_rate,
        channels,
        channel,
        format,
    })
}

fn describe(e: &hound::Error) -> String {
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
/// A zero rate, or a resampler failure.
pub fn resample(x: &[f64], from: u32, to: u32) -> Result<Vec<f64>> {
    let rs_err = |detail: String| SpeechError::Resample { from, to, detail };
    if from == 0 || to == 0 {
        return Err(rs_err("sample rates must be > 0".into()));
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
