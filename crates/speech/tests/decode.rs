//! The block decoder of `WavStream` / `read_wav` gives, for every supported encoding and
//! channel, exactly the samples hound's own per-sample reader gives (hound 3.5.1, the crate
//! that also writes these files), across read-buffer boundaries and in blocks of any size;
//! 24-bit samples in the 4-byte containers of `WAVE_FORMAT_EXTENSIBLE` as scipy reads them
//! (in the container's top three bytes), in those of plain PCM from the low three bytes.
#![allow(clippy::unwrap_used)]

use hms_blas as _;
use hms_speech::{read_wav, WavStream};

/// A deterministic sample stream over the whole range of `bits` (xorshift, seeded).
fn values(n: usize, bits: u16, seed: u64) -> Vec<i32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let v = (s >> 11) as i64 % (1i64 << bits);
            (v - (1i64 << (bits - 1))) as i32
        })
        .collect()
}

#[test]
fn every_encoding_decodes_as_hound_does() {
    let dir = std::env::temp_dir().join(format!("hms-decode-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // 40,000 frames: more than two of the decoder's 16,384-frame reads.
    let frames = 40_000;
    for (bits, fmt) in [
        (8u16, hound::SampleFormat::Int),
        (16, hound::SampleFormat::Int),
        (24, hound::SampleFormat::Int),
        (32, hound::SampleFormat::Int),
        (32, hound::SampleFormat::Float),
    ] {
        for channels in [1u16, 3] {
            let p = dir.join(format!("{fmt:?}{bits}x{channels}.wav"));
            let spec = hound::WavSpec {
                channels,
                sample_rate: 22_050,
                bits_per_sample: bits,
                sample_format: fmt,
            };
            let raw = values(
                frames * channels as usize,
                bits.min(24),
                u64::from(bits) + 7,
            );
            let mut w = hound::WavWriter::create(&p, spec).unwrap();
            for &v in &raw {
                match (fmt, bits) {
                    (hound::SampleFormat::Float, _) => {
                        w.write_sample(v as f32 / (1 << 23) as f32).unwrap()
                    }
                    (_, 8) => w.write_sample(v as i8).unwrap(),
                    (_, 16) => w.write_sample(v as i16).unwrap(),
                    (_, 32) => w.write_sample(v.wrapping_mul(251)).unwrap(),
                    _ => w.write_sample(v).unwrap(),
                }
            }
            w.finalize().unwrap();
            let mut reference = hound::WavReader::open(&p).unwrap();
            let all: Vec<f64> = match fmt {
                hound::SampleFormat::Float => reference
                    .samples::<f32>()
                    .map(|s| f64::from(s.unwrap()))
                    .collect(),
                hound::SampleFormat::Int => reference
                    .samples::<i32>()
                    .map(|s| f64::from(s.unwrap()) / (1u64 << (bits - 1)) as f64)
                    .collect(),
            };
            for ch in 0..channels as usize {
                let want: Vec<f64> = all
                    .iter()
                    .skip(ch)
                    .step_by(channels as usize)
                    .copied()
                    .collect();
                let got = read_wav(&p, ch).unwrap();
                assert_eq!(
                    got.samples, want,
                    "{fmt:?} {bits} bits, channel {ch} of {channels}"
                );
                let mut s = WavStream::open(&p, ch).unwrap();
                let mut pieces = Vec::new();
                let mut block = Vec::new();
                for max in [1usize, 999, 20_000].into_iter().cycle() {
                    s.next_block(max, &mut block).unwrap();
                    if block.is_empty() {
                        break;
                    }
                    pieces.extend_from_slice(&block);
                }
                assert_eq!(pieces, want, "blocks: {fmt:?} {bits} bits, channel {ch}");
            }
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// A mono WAV file with a plain PCM `fmt ` chunk (format tag 1) of the given block size and
/// bits per sample, and `data` as its samples.
fn mono_pcm(rate: u32, block_align: u16, bits: u16, data: &[u8]) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend_from_slice(b"RIFF");
    b.extend_from_slice(&(4u32 + 24 + 8 + data.len() as u32).to_le_bytes());
    b.extend_from_slice(b"WAVEfmt ");
    b.extend_from_slice(&16u32.to_le_bytes());
    b.extend_from_slice(&1u16.to_le_bytes()); // PCM
    b.extend_from_slice(&1u16.to_le_bytes()); // channels
    b.extend_from_slice(&rate.to_le_bytes());
    b.extend_from_slice(&(rate * u32::from(block_align)).to_le_bytes());
    b.extend_from_slice(&block_align.to_le_bytes());
    b.extend_from_slice(&bits.to_le_bytes());
    b.extend_from_slice(b"data");
    b.extend_from_slice(&(data.len() as u32).to_le_bytes());
    b.extend_from_slice(data);
    b
}

#[test]
fn a_sample_width_hound_cannot_decode_is_refused_when_opened() {
    let dir = std::env::temp_dir().join(format!("hms-decode-w-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("int16in4.wav");
    // A PCM fmt chunk declaring 16-bit samples in 4-byte blocks per channel.
    let b = mono_pcm(16_000, 4, 16, &[0u8; 16]);
    std::fs::write(&p, &b).unwrap();
    let e = WavStream::open(&p, 0).unwrap_err().to_string();
    assert!(
        e.contains("int16in4.wav") && e.contains("16 bits in 4-byte"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// 24 valid bits in 32-bit containers (`WAVE_FORMAT_EXTENSIBLE`): that format puts the valid
/// bits in the most significant bytes, and scipy 1.17.1's `scipy.io.wavfile.read`
/// reads the container as int32, so sample `v` is `v / 2^23` of full scale
/// (`fixtures/speech/make_ext24in32.py` wrote the file and checked scipy's reading).
#[test]
fn samples_of_24_bits_in_32_bit_containers_read_as_scipy_reads_them() {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fixtures/speech/ext24in32.wav");
    let vals: [i32; 8] = [-(1 << 23), (1 << 23) - 1, 0, 1, -1, 12345, -54321, 4194304];
    let left: Vec<f64> = vals
        .iter()
        .map(|&v| f64::from(v) / f64::from(1 << 23))
        .collect();
    let right: Vec<f64> = vals
        .iter()
        .map(|&v| if v == -(1 << 23) { (1 << 23) - 1 } else { -v })
        .map(|v| f64::from(v) / f64::from(1 << 23))
        .collect();
    let l = read_wav(&p, 0).unwrap();
    assert_eq!(l.rate, 16_000);
    assert_eq!(l.samples, left);
    assert_eq!(read_wav(&p, 1).unwrap().samples, right);
    let mut s = WavStream::open(&p, 1).unwrap();
    let mut block = Vec::new();
    s.next_block(3, &mut block).unwrap();
    assert_eq!(block, right[..3]);
}

/// A plain PCM `fmt ` chunk with 24-bit samples in 4-byte blocks: the low three bytes hold
/// the sample (hound's writer, `x & 0x00ffffff`, and ALSA's `arecord -f S24_LE`), the top
/// byte whatever the writer left there.
#[test]
fn pcm_24_bits_in_4_bytes_read_from_the_low_three_bytes() {
    let dir = std::env::temp_dir().join(format!("hms-decode-24-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("pcm24in4.wav");
    let vals: [i32; 6] = [-96, 96, -(1 << 23), (1 << 23) - 1, 0, -1];
    let mut data = Vec::new();
    for (k, v) in vals.iter().enumerate() {
        let mut b = v.to_le_bytes();
        // hound clears the top byte; another writer may sign-extend: both read the same.
        b[3] = if k % 2 == 0 { 0 } else { b[3] };
        data.extend_from_slice(&b);
    }
    let b = mono_pcm(48_000, 4, 24, &data);
    std::fs::write(&p, &b).unwrap();
    let want: Vec<f64> = vals
        .iter()
        .map(|&v| f64::from(v) / f64::from(1 << 23))
        .collect();
    assert_eq!(read_wav(&p, 0).unwrap().samples, want);
    std::fs::remove_dir_all(&dir).ok();
}
