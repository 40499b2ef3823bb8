//! BVH out (one head joint, Y up, `Zrotation Xrotation Yrotation`) and a BVH reader for
//! round-trip checks.
//!
//! The BVH frame has X = left, Y = up, Z = forward: `R_bvh = M R_head M^T` with
//! `M = [[0,1,0],[0,0,1],[1,0,0]]` (FORMATS.md). Blender imports the channel order natively.

use crate::error::{MocapError, Result};
use crate::rotation::{from_zxy, mul, transpose, unwrap, zxy, Mat3};
use std::fmt::Write as _;
use std::path::Path;

const M: Mat3 = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]];

/// Head-frame rotation to the BVH frame.
pub fn head_to_bvh(r_head: &Mat3) -> Mat3 {
    mul(&mul(&M, r_head), &transpose(&M))
}

/// BVH-frame rotation back to the head frame.
pub fn bvh_to_head(r_bvh: &Mat3) -> Mat3 {
    mul(&mul(&transpose(&M), r_bvh), &M)
}

/// A parsed single-joint BVH motion.
#[derive(Debug, Clone, PartialEq)]
pub struct BvhMotion {
    /// The joint name.
    pub joint: String,
    /// Channel names in file order.
    pub channels: Vec<String>,
    /// Seconds per frame.
    pub frame_time: f64,
    /// One row of channel values per frame.
    pub frames: Vec<Vec<f64>>,
}

impl BvhMotion {
    /// Head-frame rotation of each frame (needs channels `Zrotation Xrotation Yrotation`).
    ///
    /// # Errors
    /// Another channel layout.
    pub fn head_rotations(&self) -> Result<Vec<Mat3>> {
        if self.channels != ["Zrotation", "Xrotation", "Yrotation"] {
            return Err(MocapError::Parameter {
                name: "channels",
                value: self.channels.join(" "),
                why: "head rotations need exactly Zrotation Xrotation Yrotation",
            });
        }
        Ok(self
            .frames
            .iter()
            .map(|f| {
                bvh_to_head(&from_zxy(
                    f[0].to_radians(),
                    f[1].to_radians(),
                    f[2].to_radians(),
                ))
            })
            .collect())
    }
}

/// The BVH text for head-frame rotations sampled at `rate` frames per second: one ROOT joint
/// with 3 rotation channels, angles unwrapped, 9 decimals (round trip well below 1e-6 deg) and
/// the frame time written with full precision (`1/120` is not `0.008333`).
///
/// # Errors
/// No frames or a bad rate.
pub fn bvh_string(joint: &str, rotations: &[Mat3], rate: f64) -> Result<String> {
    if rotations.is_empty() {
        return Err(MocapError::TooFewFrames {
            fitted: 0,
            needed: 1,
        });
    }
    if !(rate.is_finite() && rate > 0.0) {
        return Err(MocapError::Parameter {
            name: "rate",
            value: rate.to_string(),
            why: "must be finite and > 0",
        });
    }
    let mut angles: Vec<[f64; 3]> = rotations.iter().map(|r| zxy(&head_to_bvh(r))).collect();
    unwrap(&mut angles);
    let mut s = String::with_capacity(64 * rotations.len() + 256);
    let _ = write!(
        s,
        "HIERARCHY\nROOT {joint}\n{{\n\tOFFSET 0.000000 0.000000 0.000000\n\tCHANNELS 3 Zrotation Xrotation Yrotation\n\tEnd Site\n\t{{\n\t\tOFFSET 0.000000 10.000000 0.000000\n\t}}\n}}\nMOTION\nFrames: {}\nFrame Time: {}\n",
        rotations.len(),
        1.0 / rate
    );
    for a in &angles {
        let _ = writeln!(
            s,
            "{:.9} {:.9} {:.9}",
            a[0].to_degrees(),
            a[1].to_degrees(),
            a[2].to_degrees()
        );
    }
    Ok(s)
}

/// Writes [`bvh_string`] to `path` atomically.
///
/// # Errors
/// As [`bvh_string`], and I/O errors.
pub fn write_bvh(path: &Path, joint: &str, rotations: &[Mat3], rate: f64) -> Result<()> {
    let text = bvh_string(joint, rotations, rate)?;
    hms_track::write_atomic(path, |w| std::io::Write::write_all(w, text.as_bytes()))?;
    Ok(())
}

/// Reads a single-joint BVH file (ROOT with CHANNELS, then MOTION).
///
/// # Errors
/// A missing file, a file without HIERARCHY / ROOT / CHANNELS / MOTION, a frame count or frame
/// time that does not parse, or a motion row with the wrong number of values (named by line).
pub fn read_bvh(path: &Path) -> Result<BvhMotion> {
    let text = std::fs::read_to_string(path).map_err(|source| MocapError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let err = |d: String| MocapError::Format {
        path: path.to_path_buf(),
        detail: d,
    };
    let lines: Vec<&str> = text.lines().collect();
    if lines.first().map(|l| l.trim()) != Some("HIERARCHY") {
        return Err(err("line 1 must be HIERARCHY".into()));
    }
    let mut joint = None;
    let mut channels: Option<Vec<String>> = None;
    let mut motion = None;
    for (i, l) in lines.iter().enumerate() {
        let toks: Vec<&str> = l.split_whitespace().collect();
        match toks.first().copied() {
            Some("ROOT") if joint.is_none() => joint = toks.get(1).map(|s| s.to_string()),
            Some("JOINT") => {
                return Err(err(format!(
                    "line {}: more than one joint; only single-joint files are read",
                    i + 1
                )))
            }
            Some("CHANNELS") if channels.is_none() => {
                let n: usize = toks
                    .get(1)
                    .and_then(|v| v.parse().ok())
                    .ok_or_else(|| err(format!("line {}: CHANNELS count", i + 1)))?;
                let ch: Vec<String> = toks.iter().skip(2).map(|s| s.to_string()).collect();
                if ch.len() != n {
                    return Err(err(format!(
                        "line {}: CHANNELS says {n}, lists {}",
                        i + 1,
                        ch.len()
                    )));
                }
                channels = Some(ch);
            }
            Some("MOTION") => {
                motion = Some(i);
                break;
            }
            _ => {}
        }
    }
    let joint = joint.ok_or_else(|| err("no ROOT joint".into()))?;
    let channels = channels.ok_or_else(|| err("no CHANNELS line".into()))?;
    let k = motion.ok_or_else(|| err("no MOTION section".into()))?;
    let frames_line = lines.get(k + 1).copied().unwrap_or("");
    let ft_line = lines.get(k + 2).copied().unwrap_or("");
    let n: usize = frames_line
        .strip_prefix("Frames:")
        .and_then(|v| v.trim().parse().ok())
        .ok_or_else(|| {
            err(format!(
                "line {}: expected 'Frames: N', got {frames_line:?}",
                k + 2
            ))
        })?;
    let frame_time: f64 = ft_line
        .strip_prefix("Frame Time:")
        .and_then(|v| v.trim().parse().ok())
        .ok_or_else(|| {
            err(format!(
                "line {}: expected 'Frame Time: dt', got {ft_line:?}",
                k + 3
            ))
        })?;
    let mut frames = Vec::with_capacity(n);
    for (i, l) in lines.iter().enumerate().skip(k + 3) {
        if l.trim().is_empty() {
            continue;
        }
        let row: std::result::Result<Vec<f64>, _> =
            l.split_whitespace().map(str::parse::<f64>).collect();
        let row = row.map_err(|_| err(format!("line {}: not a row of numbers", i + 1)))?;
        if row.len() != channels.len() {
            return Err(err(format!(
                "line {}: {} values for {} channels",
                i + 1,
                row.len(),
                channels.len()
            )));
        }
        frames.push(row);
    }
    if frames.len() != n {
        return Err(err(format!("Frames: {n} but {} motion rows", frames.len())));
    }
    Ok(BvhMotion {
        joint,
        channels,
        frame_time,
        frames,
    })
}
