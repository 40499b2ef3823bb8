//! Hostile WAV files, built by hand byte by byte: RIFF pad bytes, lying length fields, absurd
//! rates, and mutations of a valid file. `read_wav` returns an error naming the file or a
//! valid result, never panics, and never makes a single allocation above 256 MiB (this test
//! binary's allocator refuses those, which aborts it). Also: EMA tracks that do not cover
//! the audio get a short, specific error.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;

use hms_speech::{read_wav, Frontend, FrontendConfig, SpeechError, WavStream, EMA_COLUMNS};
use hms_track::Track;
use ndarray::Array2;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};
use std::path::PathBuf;

/// Largest single allocation this test binary allows.
const CAP: usize = 256 << 20;

/// This test binary's allocator: single allocations above `CAP` are refused (the process then
/// aborts, failing the run); it records the largest request and each thread's peak.
#[global_allocator]
static ALLOC: hms_testkit::CappedAllocator = hms_testkit::CappedAllocator::new(CAP);

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hms-speech-hostile-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

/// A chunk: id, body, an optional lying length, and whether the writer pads odd bodies.
fn chunk(id: &[u8; 4], body: &[u8], declared: Option<u32>, pad: bool) -> Vec<u8> {
    let mut c = id.to_vec();
    c.extend_from_slice(&declared.unwrap_or(body.len() as u32).to_le_bytes());
    c.extend_from_slice(body);
    if pad && body.len() % 2 == 1 {
        c.push(0);
    }
    c
}

fn riff(chunks: &[Vec<u8>]) -> Vec<u8> {
    let body: Vec<u8> = chunks.concat();
    let mut out = b"RIFF".to_vec();
    out.extend_from_slice(&(4 + body.len() as u32).to_le_bytes());
    out.extend_from_slice(b"WAVE");
    out.extend_from_slice(&body);
    out
}

fn fmt(channels: u16, rate: u32, bits: u16) -> Vec<u8> {
    let block = channels * bits / 8;
    let mut b = 1u16.to_le_bytes().to_vec();
    b.extend_from_slice(&channels.to_le_bytes());
    b.extend_from_slice(&rate.to_le_bytes());
    b.extend_from_slice(&(rate * block as u32).to_le_bytes());
    b.extend_from_slice(&block.to_le_bytes());
    b.extend_from_slice(&bits.to_le_bytes());
    chunk(b"fmt ", &b, None, true)
}

fn pcm(n: usize) -> Vec<i16> {
    (0..n).map(|i| ((i * 37) % 2000) as i16 - 1000).collect()
}

fn bytes(s: &[i16]) -> Vec<u8> {
    s.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn read_bytes(name: &str, b: &[u8]) -> hms_speech::Result<hms_speech::Audio> {
    let p = tmp(name);
    std::fs::write(&p, b).unwrap();
    read_wav(&p, 0)
}

#[test]
fn odd_chunks_are_padded_as_riff_says() {
    let s = pcm(1000);
    let want: Vec<f64> = s.iter().map(|&v| v as f64 / 32768.0).collect();
    // ffmpeg writes a LIST/INFO chunk of 17 bytes (odd), then the pad byte, then data.
    let list = chunk(b"LIST", b"INFOISFT\x05\0\0\0Lavf\0", None, true);
    assert_eq!(list.len(), 8 + 17 + 1);
    let w = riff(&[
        fmt(1, 16_000, 16),
        list,
        chunk(b"data", &bytes(&s), None, true),
    ]);
    assert_eq!(read_bytes("list.wav", &w).unwrap().samples, want);
    // A writer that forgot the pad: still read (the next chunk id is where it should be).
    let junk = chunk(b"junk", b"abc", None, false);
    let w = riff(&[
        fmt(1, 16_000, 16),
        junk,
        chunk(b"data", &bytes(&s), None, true),
    ]);
    assert_eq!(read_bytes("nopad.wav", &w).unwrap().samples, want);
    // Odd-sized data, padded, then a trailing chunk: the stray byte is not a whole frame.
    let mut odd = bytes(&s);
    odd.push(7);
    let w = riff(&[
        fmt(1, 16_000, 16),
        chunk(b"data", &odd, None, true),
        chunk(b"LIST", b"INFO", None, true),
    ]);
    assert_eq!(read_bytes("odddata.wav", &w).unwrap().samples, want);
    // fmt after data, and a fact chunk longer than hound expects.
    let w = riff(&[chunk(b"data", &bytes(&s), None, true), fmt(1, 16_000, 16)]);
    assert_eq!(read_bytes("late-fmt.wav", &w).unwrap().samples, want);
    let w = riff(&[
        fmt(1, 16_000, 16),
        chunk(b"fact", &[0; 8], None, true),
        chunk(b"data", &bytes(&s), None, true),
    ]);
    assert_eq!(read_bytes("fact.wav", &w).unwrap().samples, want);
}

#[test]
fn a_wav_written_to_a_pipe_reads_to_its_end() {
    // `ffmpeg -i in.mp3 -f wav - > out.wav` cannot seek back to fill in the lengths: RIFF and
    // data say 0xFFFFFFFF, and the samples run to the end of the file (an odd stray byte,
    // half a frame, is dropped as for any file).
    let s = pcm(1001);
    let want: Vec<f64> = s.iter().map(|&v| v as f64 / 32768.0).collect();
    let list = chunk(b"LIST", b"INFOISFT\x05\0\0\0Lavf\0", None, true);
    let mut data = bytes(&s);
    data.push(7);
    let mut w = riff(&[
        fmt(1, 16_000, 16),
        list,
        chunk(b"data", &data, Some(u32::MAX), false),
    ]);
    w[4..8].copy_from_slice(&u32::MAX.to_le_bytes());
    let a = read_bytes("piped.wav", &w).unwrap();
    assert_eq!(a.samples, want);
    let mut st = WavStream::open(&tmp("piped.wav"), 0).unwrap();
    assert_eq!(st.frames(), 1001);
    let mut block = Vec::new();
    st.next_block(600, &mut block).unwrap();
    assert_eq!(block.len(), 600);
}

#[test]
fn a_piped_wav_beyond_4_gib_opens_with_all_its_frames() {
    // A sparse file (no disk space used): a 16-bit stereo header with the pipe's 0xFFFFFFFF
    // data length, then 5 GiB of zero samples.
    let mut w = riff(&[
        fmt(2, 16_000, 16),
        chunk(b"data", &[], Some(u32::MAX), false),
    ]);
    w[4..8].copy_from_slice(&u32::MAX.to_le_bytes());
    let p = tmp("piped5g.wav");
    std::fs::write(&p, &w).unwrap();
    let len = 5u64 << 30;
    std::fs::OpenOptions::new()
        .write(true)
        .open(&p)
        .unwrap()
        .set_len(len)
        .unwrap();
    let mut st = WavStream::open(&p, 1).unwrap();
    assert_eq!(st.frames(), (len - w.len() as u64) / 4);
    let mut block = Vec::new();
    st.next_block(1000, &mut block).unwrap();
    assert_eq!(block, vec![0.0; 1000]);
    std::fs::remove_file(&p).ok();
    // A data chunk of unknown length before any fmt chunk is refused, saying so.
    let w = riff(&[chunk(b"data", &bytes(&pcm(10)), Some(u32::MAX), false)]);
    let msg = read_bytes("piped-nofmt.wav", &w).unwrap_err().to_string();
    assert!(msg.contains("no fmt chunk precedes it"), "{msg}");
}

#[test]
fn lying_lengths_and_absurd_rates_are_clear_errors() {
    let s = bytes(&pcm(400));
    // The case: a 1 KB file whose data chunk claims 4 GiB.
    let w = riff(&[
        fmt(1, 16_000, 16),
        chunk(b"data", &s, Some(0xffff_fff0), true),
    ]);
    assert!(w.len() < 1024);
    let msg = read_bytes("4g.wav", &w).unwrap_err().to_string();
    assert!(
        msg.contains("4g.wav") && msg.contains("truncated") && msg.contains("4294967280"),
        "{msg}"
    );
    let w = riff(&[
        fmt(1, 16_000, 16),
        chunk(b"junk", &[0; 4], Some(u32::MAX), true),
        chunk(b"data", &s, None, true),
    ]);
    let msg = read_bytes("junk4g.wav", &w).unwrap_err().to_string();
    assert!(
        msg.contains("\"junk\"") && msg.contains("past the end"),
        "{msg}"
    );
    let mut big_fmt = fmt(1, 16_000, 16);
    big_fmt[4..8].copy_from_slice(&u32::MAX.to_le_bytes());
    let w = riff(&[big_fmt, chunk(b"data", &s, None, true)]);
    assert!(read_bytes("fmt4g.wav", &w)
        .unwrap_err()
        .to_string()
        .contains("fmt chunk declares 4294967295"));
    // A WAV at 1 Hz asked for gigabytes in the resampler; now the rate is checked first.
    for rate in [0, 1, 3999, 768_001, u32::MAX / 4] {
        let w = riff(&[fmt(1, rate, 16), chunk(b"data", &s, None, true)]);
        let msg = read_bytes("rate.wav", &w).unwrap_err().to_string();
        assert!(
            msg.contains(&format!("sample rate {rate} Hz")) && msg.contains("4000..=768000"),
            "{msg}"
        );
    }
    // The same limits hold for audio that never was a file.
    for rate in [0, 1, 768_001] {
        let msg = hms_speech::resample(&[0.0; 100], rate, 16_000)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("4000..=768000"), "{msg}");
    }
    let fe = Frontend::new(FrontendConfig::default()).unwrap();
    assert!(fe.extract(&[0.0; 1000], 1).is_err());
    for rate in [4000, 768_000] {
        let w = riff(&[fmt(1, rate, 16), chunk(b"data", &s, None, true)]);
        assert_eq!(read_bytes("okrate.wav", &w).unwrap().rate, rate);
    }
    // Zero channels, no fmt, no data, two fmt chunks, big-endian RIFX.
    let mut zero = fmt(1, 16_000, 16);
    zero[10..12].copy_from_slice(&0u16.to_le_bytes());
    for (name, w, want) in [
        (
            "zero.wav",
            riff(&[zero, chunk(b"data", &s, None, true)]),
            "0 channels",
        ),
        (
            "nofmt.wav",
            riff(&[chunk(b"data", &s, None, true)]),
            "no fmt",
        ),
        ("nodata.wav", riff(&[fmt(1, 16_000, 16)]), "no data"),
        (
            "twofmt.wav",
            riff(&[
                fmt(1, 16_000, 16),
                fmt(1, 8000, 16),
                chunk(b"data", &s, None, true),
            ]),
            "second fmt",
        ),
    ] {
        let msg = read_bytes(name, &w).unwrap_err().to_string();
        assert!(msg.contains(name) && msg.contains(want), "{msg}");
    }
    let mut rifx = riff(&[fmt(1, 16_000, 16), chunk(b"data", &s, None, true)]);
    rifx[3] = b'X';
    assert!(read_bytes("rifx.wav", &rifx)
        .unwrap_err()
        .to_string()
        .contains("unsupported WAV variant"));
    assert!(hms_testkit::largest() <= CAP);
}

fn seeded(cases: u32, seed: u64) -> Config {
    Config {
        cases,
        rng_seed: RngSeed::Fixed(seed),
        failure_persistence: None,
        ..Config::default()
    }
}

proptest! {
    #![proptest_config(seeded(400, 0x7761_7631))]

    /// Truncations, bit flips (mostly in the 44-byte header), extreme 32-bit fields and
    /// inserted junk: an error naming the file or samples the file can hold.
    #[test]
    fn mutated_wavs_never_panic(
        kind in 0u8..4, at in 0usize..3000, val in any::<u32>(),
        flips in proptest::collection::vec(any::<u16>(), 1..5),
    ) {
        let list = chunk(b"LIST", b"INFOISFT\x05\0\0\0Lavf\0", None, true);
        let base = riff(&[fmt(2, 16_000, 16), list, chunk(b"data", &bytes(&pcm(1200)), None, true)]);
        let mut b = base.clone();
        let n = b.len();
        match kind {
            0 => b.truncate(at % n),
            1 => for &f in &flips {
                let i = f as usize % if f % 3 == 0 { n } else { 80 };
                b[i] ^= 1 << (f % 8);
            },
            2 => {
                let i = (at % 80).min(n - 4);
                let v = [0, 1, 0x7fff_ffff, u32::MAX, 0x8000_0000, val][(val % 6) as usize];
                b[i..i + 4].copy_from_slice(&v.to_le_bytes());
            }
            _ => {
                let i = at % n;
                b.splice(i..i, (0..(val % 40) as u8).map(|k| k.wrapping_mul(91)));
            }
        }
        let name = format!("mut{}.wav", at % 5);
        match read_bytes(&name, &b) {
            Ok(a) => {
                prop_assert!(a.samples.len() <= b.len());
                prop_assert!(a.samples.iter().all(|v| v.is_finite() && v.abs() <= 1.0));
                prop_assert!((4000..=768_000).contains(&a.rate));
            }
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(msg.contains(&name), "{}", msg);
                prop_assert!(msg.len() < 300, "{}", msg);
            }
        }
        prop_assert!(hms_testkit::largest() <= CAP);
    }
}

#[test]
fn ema_that_does_not_cover_the_audio_is_a_short_specific_error() {
    let fe = Frontend::new(FrontendConfig::default()).unwrap();
    let x: Vec<f64> = (0..16_000)
        .map(|i| 0.2 * (i as f64 * 0.07).sin() + 0.01 * ((i * 13) % 7) as f64)
        .collect();
    let ema = |frames: usize, start: f64| {
        Track::with_start(
            Array2::from_shape_fn((frames, 12), |(t, j)| (t + j) as f64 * 0.01),
            100.0,
            start,
            EMA_COLUMNS.to_vec(),
        )
        .unwrap()
    };
    // 100 frames of audio; EMA for only the first 60.
    let e = fe
        .extract_with_ema(&x, 16_000, Some(&ema(60, 0.0)))
        .unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, SpeechError::Ema { .. }), "{msg}");
    assert!(
        msg.len() < 250
            && msg.contains("60 frames")
            && msg.contains("100 frames")
            && msg.contains("frames 60.."),
        "{msg}"
    );
    // A few frames short (rounding of two streams' lengths): cut to the EMA's length.
    let t = fe
        .extract_with_ema(&x, 16_000, Some(&ema(97, 0.0)))
        .unwrap();
    assert_eq!((t.n_frames(), t.n_dims()), (97, 52));
    // Longer EMA: cut to the audio.
    let t = fe
        .extract_with_ema(&x, 16_000, Some(&ema(130, 0.0)))
        .unwrap();
    assert_eq!(t.n_frames(), 100);
    // An EMA that starts elsewhere on the clock is not silently shifted to 0 s.
    let msg = fe
        .extract_with_ema(&x, 16_000, Some(&ema(100, 0.5)))
        .unwrap_err()
        .to_string();
    assert!(msg.contains("starts at 0.5 s"), "{msg}");
}

#[test]
fn a_second_data_chunk_is_an_error_not_lost_samples() {
    // The probe's WAV with two data chunks lost the second one's samples silently.
    let b = riff(&[
        fmt(1, 16_000, 16),
        chunk(b"data", &bytes(&pcm(800)), None, true),
        chunk(b"data", &bytes(&pcm(800)), None, true),
    ]);
    let e = read_bytes("two_data.wav", &b).unwrap_err().to_string();
    assert!(e.contains("a second data chunk at byte"), "{e}");
    assert!(e.contains("two_data.wav"), "{e}");
    // Chunks after the samples that are not data (a LIST) are still fine, and so are a few
    // stray bytes at the end.
    let mut b = riff(&[
        fmt(1, 16_000, 16),
        chunk(b"data", &bytes(&pcm(800)), None, true),
        chunk(b"LIST", b"INFOISFT\x05\0\0\0lavf\0", None, true),
    ]);
    b.extend_from_slice(&[0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10]);
    assert_eq!(read_bytes("list_after.wav", &b).unwrap().samples.len(), 800);
}

#[cfg(unix)]
#[test]
fn fifos_devices_and_stdin_are_not_regular_files() {
    // The probe: a FIFO or /dev/stdin was "empty file (0 bytes)", and a FIFO named as a WAV
    // could hang; a symlink to /dev/zero is a device. Each is refused at once, by name.
    let fifo = tmp("a_fifo.wav");
    let _ = std::fs::remove_file(&fifo);
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    let zero = tmp("link_to_dev_zero.wav");
    let _ = std::fs::remove_file(&zero);
    std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
    let mut paths = vec![zero, PathBuf::from("/dev/null")];
    if made.is_ok_and(|s| s.success()) {
        paths.push(fifo);
    }
    for p in &paths {
        for e in [
            read_wav(p, 0).unwrap_err().to_string(),
            WavStream::open(p, 0).unwrap_err().to_string(),
        ] {
            assert!(e.contains("not a regular file"), "{}: {e}", p.display());
            assert!(!e.contains("empty file"), "{e}");
            assert!(e.contains(&p.display().to_string()), "{e}");
        }
    }
}

#[test]
fn absurd_frontend_sizes_are_refused_before_allocating() {
    // The probe's fft_len of 2^30 aborted on a 4 GiB allocation; this binary's allocator
    // refuses anything above 256 MiB, so reaching the allocation would abort the test.
    let base = FrontendConfig::default();
    for (name, cfg) in [
        ("fft_len", {
            let mut c = base;
            c.mcep.fft_len = 1 << 30;
            c
        }),
        ("order", {
            let mut c = base;
            c.mcep.order = 1 << 20;
            c
        }),
        ("max_iter", {
            let mut c = base;
            c.mcep.max_iter = usize::MAX;
            c
        }),
        ("smooth_window", {
            let mut c = base;
            c.smooth_window = 1 << 40;
            c
        }),
    ] {
        let e = Frontend::new(cfg).unwrap_err().to_string();
        assert!(
            e.contains(name) && e.contains("at most") || e.contains("1..="),
            "{e}"
        );
    }
    let mut c = base;
    c.mcep.fft_len = hms_speech::MAX_FFT_LEN;
    assert!(Frontend::new(c).is_ok());
}
