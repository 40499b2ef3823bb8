//! Tests of `live`'s loop, inputs and outputs with the deterministic test engine.

use super::engine::test_engine::EnergyEngine;
use super::engine::LiveFrame;
use super::input::{open_file, open_stream, StreamWav};
use super::*;
use std::io::Read;
use std::net::UdpSocket;
use std::sync::Arc;

/// A scratch folder of this test.
fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hms-live-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Seeded test speech: a few bursts of tone and noise, `n` samples in [-0.8, 0.8].
fn speech(n: usize, rate: u32) -> Vec<f64> {
    let mut s = 0x9E37_79B9_7F4A_7C15u64;
    (0..n)
        .map(|i| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let noise = ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0;
            let t = i as f64 / f64::from(rate);
            let env = (0.5 + 0.5 * (t * 7.0).sin()).powi(2);
            (0.5 * (t * 2.0 * std::f64::consts::PI * 180.0).sin() + 0.3 * noise) * env
        })
        .collect()
}

/// 16-bit PCM quantised as the WAV holds it.
fn q16(x: &[f64]) -> Vec<i16> {
    x.iter().map(|v| (v * 32767.0).round() as i16).collect()
}

/// A WAV stream header (`riff`/`data` sizes as given: streaming writers put 0xFFFFFFFF).
fn header(rate: u32, channels: u16, code: u16, bits: u16, riff: u32, data: u32) -> Vec<u8> {
    let align = channels * bits / 8;
    let mut h = Vec::new();
    h.extend(b"RIFF");
    h.extend(riff.to_le_bytes());
    h.extend(b"WAVE");
    h.extend(b"LIST");
    h.extend(4u32.to_le_bytes());
    h.extend(b"INFO");
    h.extend(b"fmt ");
    h.extend(16u32.to_le_bytes());
    h.extend(code.to_le_bytes());
    h.extend(channels.to_le_bytes());
    h.extend(rate.to_le_bytes());
    h.extend((rate * u32::from(align)).to_le_bytes());
    h.extend(align.to_le_bytes());
    h.extend(bits.to_le_bytes());
    h.extend(b"data");
    h.extend(data.to_le_bytes());
    h
}

fn wav16(rate: u32, samples: &[i16], data: u32) -> Vec<u8> {
    let mut b = header(rate, 1, 1, 16, 0xFFFF_FFFF, data);
    for s in samples {
        b.extend(s.to_le_bytes());
    }
    b
}

/// A reader handing out its bytes in pieces of varying sizes (as a pipe does).
struct Trickle {
    bytes: Vec<u8>,
    at: usize,
    k: usize,
}

impl Read for Trickle {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.k += 1;
        let piece = [1, 7, 333, 64, 2048, 5][self.k % 6];
        let n = piece.min(buf.len()).min(self.bytes.len() - self.at);
        buf[..n].copy_from_slice(&self.bytes[self.at..self.at + n]);
        self.at += n;
        Ok(n)
    }
}

fn no_outputs() -> Outputs {
    Outputs {
        vmc: None,
        csv: None,
        record: None,
    }
}

fn read_npy_angles(p: &Path) -> Vec<[f64; 3]> {
    let (t, _) = hms_track::Track::read_npy(p).unwrap();
    t.data()
        .rows()
        .into_iter()
        .map(|r| [r[0], r[1], r[2]])
        .collect()
}

#[test]
fn streamed_frames_equal_the_engine_fed_the_whole_file_at_once() {
    let rate = 16_000;
    let x = q16(&speech(rate as usize * 2 + 123, rate));
    let decoded: Vec<f64> = x.iter().map(|&v| f64::from(v) / 32768.0).collect();
    let want = EnergyEngine::offline(rate, &decoded);
    let d = tmp("equal");
    // stdin-like, in irregular pieces.
    let rec = d.join("a.npy");
    let input = open_stream(
        Trickle {
            bytes: wav16(rate, &x, 0xFFFF_FFFF),
            at: 0,
            k: 0,
        },
        "stdin",
        0,
    )
    .unwrap();
    let out = Outputs {
        record: Some(record::Recording::new(&rec).unwrap()),
        ..no_outputs()
    };
    let r = run(
        &mut EnergyEngine::new(rate, 3),
        input,
        out,
        &AtomicBool::new(false),
    )
    .unwrap();
    assert_eq!(r.frames, want.len());
    assert_eq!(r.samples, x.len() as u64);
    let got = read_npy_angles(&rec);
    assert_eq!(got, want.iter().map(|f| f.angles).collect::<Vec<_>>());
    // A file, --fast.
    let wav = d.join("in.wav");
    std::fs::write(&wav, wav16(rate, &x, (x.len() * 2) as u32)).unwrap();
    let rec2 = d.join("b.npy");
    let out = Outputs {
        record: Some(record::Recording::new(&rec2).unwrap()),
        ..no_outputs()
    };
    let input = open_file(&wav, 0, true, None).unwrap();
    run(
        &mut EnergyEngine::new(rate, 3),
        input,
        out,
        &AtomicBool::new(false),
    )
    .unwrap();
    assert_eq!(read_npy_angles(&rec2), got);
}

#[test]
fn a_loopback_receiver_decodes_the_vmc_bundles_of_every_frame() {
    use rosc::{OscPacket, OscType};
    let rate = 16_000;
    let x = q16(&speech(rate as usize / 2, rate));
    let decoded: Vec<f64> = x.iter().map(|&v| f64::from(v) / 32768.0).collect();
    let want = EnergyEngine::offline(rate, &decoded);
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    let addr = rx.local_addr().unwrap();
    for neck in [false, true] {
        let input = open_stream(std::io::Cursor::new(wav16(rate, &x, 0)), "stdin", 0).unwrap();
        let out = Outputs {
            vmc: Some(vmc::VmcSender::start(addr, neck, 10_000).unwrap()),
            ..no_outputs()
        };
        let r = run(
            &mut EnergyEngine::new(rate, 3),
            input,
            out,
            &AtomicBool::new(false),
        )
        .unwrap();
        let s = r.send.unwrap();
        assert_eq!((s.sent, s.dropped, s.errors), (want.len() as u64, 0, 0));
        let mut buf = [0u8; 4096];
        for f in &want {
            let n = rx.recv(&mut buf).unwrap();
            let (_, p) = rosc::decoder::decode_udp(&buf[..n]).unwrap();
            let OscPacket::Bundle(b) = p else {
                panic!("not a bundle")
            };
            let msgs: Vec<_> = b
                .content
                .iter()
                .map(|p| match p {
                    OscPacket::Message(m) => m.clone(),
                    OscPacket::Bundle(_) => panic!("nested bundle"),
                })
                .collect();
            let addrs: Vec<&str> = msgs.iter().map(|m| m.addr.as_str()).collect();
            let bones = if neck { 2 } else { 1 };
            let mut expect = vec!["/VMC/Ext/Bone/Pos"; bones];
            expect.extend(["/VMC/Ext/OK", "/VMC/Ext/T"]);
            assert_eq!(addrs, expect);
            let q = vmc::unity_quaternion(f.angles);
            for (i, m) in msgs[..bones].iter().enumerate() {
                let name = if neck { ["Neck", "Head"][i] } else { "Head" };
                assert_eq!(m.args.len(), 8);
                assert_eq!(m.args[0], OscType::String(name.into()));
                let v: Vec<f64> = m.args[1..]
                    .iter()
                    .map(|a| match a {
                        OscType::Float(v) => f64::from(*v),
                        other => panic!("type tag of {other:?} is not f"),
                    })
                    .collect();
                assert_eq!(&v[..3], &[0.0, 0.0, 0.0]);
                let share = if neck { [1.0 / 3.0, 2.0 / 3.0][i] } else { 1.0 };
                let qs = vmc::quat_power(q, share);
                for c in 0..4 {
                    assert!((v[3 + c] - qs[c]).abs() < 1e-6, "{name} {v:?} {qs:?}");
                }
            }
            assert_eq!(msgs[bones].args, vec![OscType::Int(1)]);
            assert_eq!(
                msgs[bones + 1].args,
                vec![OscType::Float(f.frame as f32 / 100.0)]
            );
        }
        // The bundle's head quaternion is the rotation of the Euler angles sent.
        let f = want[want.len() / 2];
        let [qx, qy, qz, qw] = vmc::unity_quaternion(f.angles);
        let m = hms_mocap::rotation::matrix_from_quat(&[qw, qx, qy, qz]);
        let u = vmc::unity_matrix(f.angles);
        for i in 0..3 {
            for j in 0..3 {
                assert!((m[i][j] - u[i][j]).abs() < 1e-12);
            }
        }
    }
}

#[test]
fn no_receiver_or_a_full_queue_never_slows_the_audio_path_and_is_counted() {
    let rate = 16_000;
    let d = tmp("noreceiver");
    let x = q16(&speech(rate as usize, rate));
    let wav = d.join("in.wav");
    std::fs::write(&wav, wav16(rate, &x, (x.len() * 2) as u32)).unwrap();
    // A port nobody listens on: a socket bound and closed.
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    let t = Instant::now();
    let input = open_file(&wav, 0, false, None).unwrap();
    let out = Outputs {
        vmc: Some(vmc::VmcSender::start(port, false, 4).unwrap()),
        ..no_outputs()
    };
    let r = run(
        &mut EnergyEngine::new(rate, 3),
        input,
        out,
        &AtomicBool::new(false),
    )
    .unwrap();
    let took = t.elapsed().as_secs_f64();
    assert!((0.95..3.0).contains(&took), "paced 1 s took {took} s");
    let s = r.send.unwrap();
    assert_eq!(s.sent + s.errors + s.dropped, r.frames as u64);
    assert!(s.errors > 0, "refused sends are counted: {s:?}");
    // A receiver that never reads, a queue of one frame, frames as fast as they come.
    let silent = UdpSocket::bind("127.0.0.1:0").unwrap();
    let sender = vmc::VmcSender::start(silent.local_addr().unwrap(), false, 1).unwrap();
    let t = Instant::now();
    let now = Instant::now();
    let n = 20_000;
    for k in 0..n {
        sender.offer(vmc::Outgoing {
            frame: LiveFrame {
                frame: k,
                angles: [1.0, 2.0, 3.0],
            },
            centre_arrival: now,
            last_arrival: now,
        });
    }
    let offered = t.elapsed().as_secs_f64();
    let s = sender.finish().unwrap();
    assert_eq!(s.sent + s.errors + s.dropped, n as u64);
    assert!(s.dropped > 0, "{s:?}");
    assert!(offered < 0.5, "offering {n} frames took {offered} s");
}

#[test]
fn stdin_closing_mid_stream_ends_cleanly_with_the_recording_written() {
    let rate = 16_000;
    let x = q16(&speech(rate as usize, rate));
    let d = tmp("eof");
    // Unknown sizes as ffmpeg writes them (0xFFFFFFFF) or 0, or arecord's placeholder of
    // about 2 GB; half the data and a torn sample frame, then EOF.
    for (ext, size) in [("bvh", 0xFFFF_FFFF), ("csv", 0x7FFF_FFF0), ("npy", 0)] {
        let mut bytes = wav16(rate, &x, size);
        bytes.truncate(bytes.len() - x.len() + 1);
        let rec = d.join(format!("take.{ext}"));
        let input = open_stream(std::io::Cursor::new(bytes.clone()), "stdin", 0).unwrap();
        let out = Outputs {
            record: Some(record::Recording::new(&rec).unwrap()),
            ..no_outputs()
        };
        let r = run(
            &mut EnergyEngine::new(rate, 3),
            input,
            out,
            &AtomicBool::new(false),
        )
        .unwrap();
        assert_eq!(r.samples, (x.len() / 2) as u64);
        assert_eq!(r.recorded, 50);
        match ext {
            "bvh" => {
                let b = hms_mocap::read_bvh(&rec).unwrap();
                assert_eq!(b.n_frames(), 50);
            }
            "csv" => {
                let text = std::fs::read_to_string(&rec).unwrap();
                assert_eq!(text.lines().count(), 51);
                assert!(text.starts_with("time_s,pitch_deg,yaw_deg,roll_deg\n0.000000,"));
            }
            _ => assert_eq!(read_npy_angles(&rec).len(), 50),
        }
    }
    // No stray temporaries beside the recordings.
    let names: Vec<String> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| !n.ends_with(".json"))
        .collect();
    assert_eq!(names.len(), 3, "{names:?}");
}

/// Silence forever, 10 ms at a time, at about real time.
struct Endless {
    header: Vec<u8>,
}

impl Read for Endless {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if !self.header.is_empty() {
            let n = self.header.len().min(buf.len());
            buf[..n].copy_from_slice(&self.header[..n]);
            self.header.drain(..n);
            return Ok(n);
        }
        std::thread::sleep(Duration::from_millis(10));
        let n = buf.len().min(320);
        buf[..n].fill(0);
        Ok(n)
    }
}

#[test]
fn a_stop_request_finishes_the_engine_and_writes_the_recording() {
    let d = tmp("stop");
    let rec = d.join("take.csv");
    let input = open_stream(
        Endless {
            header: header(16_000, 1, 1, 16, 0xFFFF_FFFF, 0xFFFF_FFFF),
        },
        "stdin",
        0,
    )
    .unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let t = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(300));
        s.store(true, Ordering::SeqCst);
    });
    let out = Outputs {
        record: Some(record::Recording::new(&rec).unwrap()),
        ..no_outputs()
    };
    let r = run(&mut EnergyEngine::new(16_000, 3), input, out, &stop).unwrap();
    t.join().unwrap();
    assert!(r.interrupted);
    assert!(r.frames > 5, "{r:?}");
    let text = std::fs::read_to_string(&rec).unwrap();
    assert_eq!(text.lines().count(), r.frames + 1);
}

#[test]
fn an_engine_at_another_rate_is_refused() {
    let x = q16(&speech(1600, 16_000));
    let input = open_stream(std::io::Cursor::new(wav16(16_000, &x, 0)), "stdin", 0).unwrap();
    let e = run(
        &mut EnergyEngine::new(48_000, 3),
        input,
        no_outputs(),
        &AtomicBool::new(false),
    )
    .unwrap_err();
    assert!(e.to_string().contains("16000 Hz"), "{e}");
}

fn parse_err(bytes: Vec<u8>) -> String {
    match StreamWav::open(std::io::Cursor::new(bytes), "stdin", 0) {
        Ok(_) => panic!("accepted"),
        Err(e) => format!("{e:#}"),
    }
}

#[test]
fn bad_headers_are_clear_errors_naming_the_field() {
    let good = header(16_000, 1, 1, 16, 0xFFFF_FFFF, 0xFFFF_FFFF);
    for cut in [0, 3, 11, 20, 30, good.len() - 1] {
        let e = parse_err(good[..cut].to_vec());
        assert!(e.contains("stdin: WAV header truncated"), "{cut}: {e}");
    }
    assert!(parse_err(b"hello, this is not a WAV at all".to_vec()).contains("not \"RIFF\""));
    let mut b = good.clone();
    b[8..12].copy_from_slice(b"AVI ");
    assert!(parse_err(b).contains("not \"WAVE\""));
    let e = parse_err(header(16_000, 1, 2, 16, 0, 0));
    assert!(e.contains("format code 0x0002"), "{e}");
    let e = parse_err(header(16_000, 0, 1, 16, 0, 0));
    assert!(e.contains("channels is 0"), "{e}");
    let e = parse_err(header(0, 1, 1, 16, 0, 0));
    assert!(e.contains("sample rate is 0"), "{e}");
    let e = parse_err(header(16_000, 1, 1, 12, 0, 0));
    assert!(e.contains("bits per sample 12"), "{e}");
    let e = match StreamWav::open(
        std::io::Cursor::new(header(16_000, 2, 1, 16, 0, 0)),
        "stdin",
        2,
    ) {
        Ok(_) => panic!("accepted"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("--channel 2"), "{e}");
}

#[test]
fn decodes_24_and_32_bit_int_float_and_extensible_taking_one_channel() {
    // Two channels: the second is the test signal.
    let v = [0.5f64, -0.25, 0.125, -1.0];
    let mut f32s = header(8_000, 2, 3, 32, 0, 0);
    let mut i24 = header(8_000, 2, 1, 24, 0, 0);
    let mut i32s = header(8_000, 2, 1, 32, 0, 0);
    for x in v {
        f32s.extend(0f32.to_le_bytes());
        f32s.extend((x as f32).to_le_bytes());
        i24.extend([0u8; 3]);
        i24.extend(&((x * 8_388_608.0).max(-8_388_608.0) as i32).to_le_bytes()[..3]);
        i32s.extend(0i32.to_le_bytes());
        i32s.extend(((x * 2_147_483_648.0).max(-2_147_483_648.0) as i32).to_le_bytes());
    }
    // WAVE_FORMAT_EXTENSIBLE, 16-bit PCM subformat, mono.
    let mut ext = Vec::new();
    ext.extend(b"RIFF\xff\xff\xff\xffWAVEfmt ");
    ext.extend(40u32.to_le_bytes());
    ext.extend(0xFFFEu16.to_le_bytes());
    ext.extend(1u16.to_le_bytes());
    ext.extend(8_000u32.to_le_bytes());
    ext.extend(16_000u32.to_le_bytes());
    ext.extend(2u16.to_le_bytes());
    ext.extend(16u16.to_le_bytes());
    ext.extend(22u16.to_le_bytes());
    ext.extend(16u16.to_le_bytes());
    ext.extend(4u32.to_le_bytes());
    ext.extend(1u16.to_le_bytes());
    ext.extend([0, 0, 0, 0, 0x10, 0, 0x80, 0, 0, 0xAA, 0, 0x38, 0x9B, 0x71]);
    ext.extend(b"data\xff\xff\xff\xff");
    for x in v {
        ext.extend(((x * 32768.0).max(-32768.0) as i16).to_le_bytes());
    }
    // A NaN in the float stream is refused, naming the stream, its frame and channel.
    let mut nan = f32s.clone();
    let at = nan.len() - 4;
    nan[at..].copy_from_slice(&f32::NAN.to_le_bytes());
    for (bytes, ch) in [(f32s, 1), (i24, 1), (i32s, 1), (ext, 0)] {
        let mut w = StreamWav::open(std::io::Cursor::new(bytes), "stdin", ch).unwrap();
        assert_eq!(w.rate(), 8_000);
        let mut out = Vec::new();
        while w.read_some(&mut out).unwrap() {}
        assert_eq!(out, v.to_vec());
    }
    let mut w = StreamWav::open(std::io::Cursor::new(nan), "stdin", 1).unwrap();
    let mut out = Vec::new();
    let e = loop {
        match w.read_some(&mut out) {
            Ok(true) => {}
            Ok(false) => panic!("the NaN was read"),
            Err(e) => break e.to_string(),
        }
    };
    assert!(
        e.contains("stdin")
            && e.contains("NaN")
            && e.contains("frame 3")
            && e.contains("channel 1"),
        "{e}"
    );
}

#[test]
fn alive_and_seed_default_to_the_deterministic_motion_and_refuse_bad_values() {
    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        args: Args,
    }
    let parse = |extra: &[&str]| {
        let mut v = vec!["live", "--model", "m"];
        v.extend_from_slice(extra);
        <Cli as clap::Parser>::try_parse_from(v).map(|c| c.args)
    };
    let a = parse(&[]).unwrap();
    assert_eq!((a.alive, a.seed), (0.0, 0));
    let a = parse(&["--alive", "1", "--seed", "9"]).unwrap();
    assert_eq!((a.alive, a.seed), (1.0, 9));
    for bad in ["-1", "NaN", "inf", "10.5"] {
        let e = parse(&[&format!("--alive={bad}")])
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("alive"), "{bad}: {e}");
    }
    assert!(parse(&["--seed", "-1"]).is_err());
}
