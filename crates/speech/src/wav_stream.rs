//! Reading one channel of a WAV file block by block, for recordings too long to hold in
//! memory (an hour at 44.1 kHz is 1.3 GB of f64 samples): the one decoder of WAV samples,
//! which [`crate::read_wav`] also uses, behind the validated RIFF walk of `audio.rs`.

use crate::audio::{describe, open_wav, WavView};
use crate::error::{Result, SpeechError};
use std::path::{Path, PathBuf};

/// An open WAV file delivering one channel's samples in blocks.
pub struct WavStream {
    path: PathBuf,
    reader: WavView,
    channel: usize,
    channels: usize,
    rate: u32,
    frames: u64,
    read: u64,
    scale: Option<f64>,
    format: String,
}

impl std::fmt::Debug for WavStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WavStream")
            .field("path", &self.path)
            .field("channel", &self.channel)
            .field("rate", &self.rate)
            .field("frames", &self.frames)
            .field("read", &self.read)
            .finish()
    }
}

impl WavStream {
    /// Opens `path` to read channel `channel` (0-based).
    ///
    /// # Errors
    /// A missing, truncated or non-WAV file, a chunk claiming more than the file holds, an
    /// unsupported format, a sample rate out of range, or a channel out of range.
    pub fn open(path: &Path, channel: usize) -> Result<Self> {
        let wav_err = |detail: String| SpeechError::Wav {
            path: path.to_path_buf(),
            detail,
        };
        let reader = open_wav(path)?;
        let spec = reader.spec();
        let channels = spec.channels as usize;
        if channel >= channels {
            return Err(SpeechError::Channel {
                path: path.to_path_buf(),
                channel,
                channels,
            });
        }
        let (scale, format) = match (spec.sample_format, spec.bits_per_sample) {
            (hound::SampleFormat::Int, bits @ (8 | 16 | 24 | 32)) => {
                (Some(1.0 / (1u64 << (bits - 1)) as f64), format!("int{bits}"))
            }
            (hound::SampleFormat::Float, 32) => (None, "float32".to_string()),
            (fmt, bits) => {
                return Err(wav_err(format!(
                    "unsupported sample format {fmt:?} with {bits} bits (supported: 8/16/24/32-bit int, 32-bit float)"
                )))
            }
        };
        let frames = u64::from(reader.duration());
        Ok(Self {
            path: path.to_path_buf(),
            reader,
            channel,
            channels,
            rate: spec.sample_rate,
            frames,
            read: 0,
            scale,
            format,
        })
    }

    /// Bits per sample and format, e.g. "int16", "float32".
    pub fn format(&self) -> &str {
        &self.format
    }

    /// Sample rate in Hz.
    pub fn rate(&self) -> u32 {
        self.rate
    }

    /// Channels in the file.
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// Sample frames the header declares.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Sample frames read so far.
    pub fn frames_read(&self) -> u64 {
        self.read
    }

    /// Replaces `out` with up to `max` further samples of the channel; an empty `out` means
    /// the end of the file.
    ///
    /// # Errors
    /// A truncated file (fewer samples than the header declares), a read error, or a
    /// non-finite float sample; messages name the file.
    pub fn next_block(&mut self, max: usize, out: &mut Vec<f64>) -> Result<()> {
        out.clear();
        let want = (self.frames - self.read).min(max as u64) as usize;
        let n = want * self.channels;
        let path = &self.path;
        let wav_err = |detail: String| SpeechError::Wav {
            path: path.clone(),
            detail,
        };
        let (ch, chs) = (self.channel, self.channels);
        match self.scale {
            Some(scale) => {
                // `k` is the channel of sample `i` (a counter: a division per sample costs
                // more than the decoding).
                let mut k = 0;
                for (i, s) in self.reader.samples::<i32>().take(n).enumerate() {
                    let s = s.map_err(|e| wav_err(format!("sample {i}: {}", describe(&e))))?;
                    if k == ch {
                        out.push(s as f64 * scale);
                    }
                    k += 1;
                    if k == chs {
                        k = 0;
                    }
                }
            }
            None => {
                for (i, s) in self.reader.samples::<f32>().take(n).enumerate() {
                    let s = s.map_err(|e| wav_err(format!("sample {i}: {}", describe(&e))))?;
                    if i % chs == ch {
                        if !s.is_finite() {
                            return Err(wav_err(format!(
                                "non-finite sample {s} at frame {} of channel {ch}",
                                self.read + (i / chs) as u64
                            )));
                        }
                        out.push(f64::from(s));
                    }
                }
            }
        }
        if out.len() < want {
            return Err(wav_err(format!(
                "truncated: header declares {} frames, data holds {}",
                self.frames,
                self.read + out.len() as u64
            )));
        }
        self.read += out.len() as u64;
        Ok(())
    }
}
