//! Packs, zips and WAV bytes as the page hands them over, good and hostile.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use super::*;

fn files() -> BTreeMap<String, Vec<u8>> {
    let mut f = BTreeMap::new();
    f.insert("manifest.json".to_string(), b"{\"format\": 1}".to_vec());
    f.insert("speaker-a.hmsnet".to_string(), (0..=255u8).collect());
    f.insert("empty".to_string(), Vec::new());
    f
}

#[test]
fn packs_round_trip() {
    let f = files();
    assert_eq!(unpack("b.hmspack", &pack(&f)).unwrap(), f);
}

#[test]
fn damaged_packs_are_refused_with_the_file_named() {
    let good = pack(&files());
    for cut in [9, 12, 17, 30, good.len() - 1] {
        let e = unpack("b.hmspack", &good[..cut]).unwrap_err().to_string();
        assert!(e.starts_with("b.hmspack: truncated"), "{cut}: {e}");
    }
    let mut long = good.clone();
    long.push(0);
    let e = unpack("b.hmspack", &long).unwrap_err().to_string();
    assert!(e.contains("1 bytes after the last file"), "{e}");
    let mut v2 = good.clone();
    v2[8] = 2;
    let e = unpack("b.hmspack", &v2).unwrap_err().to_string();
    assert!(e.contains("pack version 2"), "{e}");
    let e = unpack("speech.wav", b"RIFF\0\0\0\0WAVE")
        .unwrap_err()
        .to_string();
    assert!(e.contains("speech.wav: neither a bundle pack"), "{e}");
    let mut no_manifest = files();
    no_manifest.remove("manifest.json");
    let e = unpack("b.hmspack", &pack(&no_manifest))
        .unwrap_err()
        .to_string();
    assert!(e.contains("no manifest.json"), "{e}");
}

/// A stored (uncompressed) zip of `members`, as `zip -0` writes it.
fn stored_zip(members: &[(&str, &[u8])]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut central = Vec::new();
    for (name, data) in members {
        let crc = crc32(data);
        let offset = out.len() as u32;
        let mut local = Vec::new();
        local.extend_from_slice(b"PK\x03\x04");
        local.extend_from_slice(&[20, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
        local.extend_from_slice(&crc.to_le_bytes());
        local.extend_from_slice(&(data.len() as u32).to_le_bytes());
        local.extend_from_slice(&(data.len() as u32).to_le_bytes());
        local.extend_from_slice(&(name.len() as u16).to_le_bytes());
        local.extend_from_slice(&0u16.to_le_bytes());
        local.extend_from_slice(name.as_bytes());
        out.extend_from_slice(&local);
        out.extend_from_slice(data);
        central.extend_from_slice(b"PK\x01\x02");
        central.extend_from_slice(&[20, 0, 20, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
        central.extend_from_slice(&crc.to_le_bytes());
        central.extend_from_slice(&(data.len() as u32).to_le_bytes());
        central.extend_from_slice(&(data.len() as u32).to_le_bytes());
        central.extend_from_slice(&(name.len() as u16).to_le_bytes());
        central.extend_from_slice(&[0; 8]);
        central.extend_from_slice(&[0; 4]);
        central.extend_from_slice(&offset.to_le_bytes());
        central.extend_from_slice(name.as_bytes());
    }
    let cd_offset = out.len() as u32;
    out.extend_from_slice(&central);
    out.extend_from_slice(b"PK\x05\x06");
    out.extend_from_slice(&[0; 4]);
    out.extend_from_slice(&(members.len() as u16).to_le_bytes());
    out.extend_from_slice(&(members.len() as u16).to_le_bytes());
    out.extend_from_slice(&(central.len() as u32).to_le_bytes());
    out.extend_from_slice(&cd_offset.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out
}

fn crc32(data: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in data {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

#[test]
fn zips_of_a_bundle_folder_unpack_at_the_top_or_one_folder_down() {
    let top = stored_zip(&[("manifest.json", b"{}"), ("speaker-a.hmsnet", b"net")]);
    let f = unpack("b.zip", &top).unwrap();
    assert_eq!(
        f.keys().collect::<Vec<_>>(),
        ["manifest.json", "speaker-a.hmsnet"]
    );
    let nested = stored_zip(&[
        ("dnn-bn/manifest.json", b"{}"),
        ("dnn-bn/speaker-a.hmsnet", b"net"),
        ("dnn-bn/deeper/x", b"left out"),
        ("README", b"left out"),
    ]);
    let f = unpack("b.zip", &nested).unwrap();
    assert_eq!(f["speaker-a.hmsnet"], b"net");
    assert_eq!(f.len(), 2);
    let e = unpack("b.zip", &stored_zip(&[("speaker-a.hmsnet", b"net")]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("no manifest.json"), "{e}");
    let mut broken = top.clone();
    broken.truncate(top.len() - 10);
    let e = unpack("b.zip", &broken).unwrap_err().to_string();
    assert!(e.starts_with("b.zip: not a readable zip"), "{e}");
}

fn wav_bytes(
    spec: hound::WavSpec,
    write: impl FnOnce(&mut hound::WavWriter<std::io::Cursor<&mut Vec<u8>>>),
) -> Vec<u8> {
    let mut bytes = Vec::new();
    let mut w = hound::WavWriter::new(std::io::Cursor::new(&mut bytes), spec).unwrap();
    write(&mut w);
    w.finalize().unwrap();
    bytes
}

#[test]
fn wav_bytes_decode_as_the_native_reader_reads_the_file() {
    let dir = std::env::temp_dir().join(format!("hms-web-wav-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (bits, format) in [
        (16, hound::SampleFormat::Int),
        (24, hound::SampleFormat::Int),
        (32, hound::SampleFormat::Float),
    ] {
        let spec = hound::WavSpec {
            channels: 2,
            sample_rate: 22_050,
            bits_per_sample: bits,
            sample_format: format,
        };
        let bytes = wav_bytes(spec, |w| {
            for k in 0..1000i32 {
                let x = ((k as f64) * 0.01).sin() * 0.9;
                match format {
                    hound::SampleFormat::Float => {
                        w.write_sample(x as f32).unwrap();
                        w.write_sample(-x as f32).unwrap();
                    }
                    hound::SampleFormat::Int => {
                        let m = f64::from((1i32 << (bits - 1)) - 1);
                        w.write_sample((x * m) as i32).unwrap();
                        w.write_sample((-x * m) as i32).unwrap();
                    }
                }
            }
        });
        let path = dir.join(format!("w{bits}.wav"));
        std::fs::write(&path, &bytes).unwrap();
        for channel in 0..2 {
            let native = hms_speech_read(&path, channel);
            let (samples, rate) = decode_wav("w.wav", &bytes, channel).unwrap();
            assert_eq!(rate, 22_050);
            assert_eq!(samples, native, "{bits} bits, channel {channel}");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

fn hms_speech_read(path: &Path, channel: usize) -> Vec<f64> {
    hms_system::read_wav(path, channel).unwrap().samples
}

#[test]
fn hostile_wav_bytes_are_refused_with_the_file_named() {
    let e = decode_wav("x.wav", b"not a wav at all", 0)
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("x.wav: not a WAV file"), "{e}");
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: 16_000,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let empty = wav_bytes(spec, |_| {});
    let e = decode_wav("x.wav", &empty, 0).unwrap_err().to_string();
    assert!(e.contains("no audio samples"), "{e}");
    let one = wav_bytes(spec, |w| w.write_sample(1i16).unwrap());
    let e = decode_wav("x.wav", &one, 1).unwrap_err().to_string();
    assert!(e.contains("channel 1 asked for, the file has 1"), "{e}");
    let spec_f = hound::WavSpec {
        bits_per_sample: 32,
        sample_format: hound::SampleFormat::Float,
        ..spec
    };
    let nan = wav_bytes(spec_f, |w| {
        w.write_sample(0.5f32).unwrap();
        w.write_sample(f32::NAN).unwrap();
    });
    let e = decode_wav("x.wav", &nan, 0).unwrap_err().to_string();
    assert!(e.contains("non-finite sample NaN at frame 1"), "{e}");
}

#[test]
fn downloads_are_what_synth_writes() {
    let data = ndarray::Array2::from_shape_fn((3, 3), |(t, j)| t as f64 - j as f64 * 0.5);
    let t = Track::new(data, 100.0, vec!["pitch", "yaw", "roll"]).unwrap();
    assert_eq!(
        motion_csv(&t),
        "time_s,pitch_deg,yaw_deg,roll_deg\n\
         0.000000,0.000000,-0.500000,-1.000000\n\
         0.010000,1.000000,0.500000,0.000000\n\
         0.020000,2.000000,1.500000,1.000000\n"
    );
    let bvh = motion_bvh(&t).unwrap();
    let parsed = hms_mocap::parse_bvh(&bvh, Path::new("m.bvh")).unwrap();
    assert_eq!(parsed.n_frames(), 3);
    let j = parsed.joint_index("Head").unwrap();
    let rots = parsed.global_rotations(j).unwrap();
    for (r, want) in rots.iter().zip(t.data().rows()) {
        let got = hms_mocap::rotation::pitch_yaw_roll(&hms_mocap::bvh_to_head(r));
        for k in 0..3 {
            assert!(
                (got[k].to_degrees() - want[k]).abs() < 1e-6,
                "{got:?} vs {want}"
            );
        }
    }
}

#[test]
fn options_default_to_synths() {
    let o: WebOptions = serde_json::from_str("{}").unwrap();
    assert_eq!(o, WebOptions::default());
    assert!(serde_json::from_str::<WebOptions>("{\"scael\": 2}").is_err());
}
