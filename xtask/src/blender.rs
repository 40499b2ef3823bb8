//! `cargo xtask blender-check --bvh FILE`: imports a BVH (hms-mocap's single-joint head file or
//! a full-body skeleton) into a real Blender (headless) and checks that every imported bone
//! turns exactly as hms-mocap's reader composes it, and at the file's frame rate.
//!
//! Optional (CI does not need Blender): `apt-get install -y --no-install-recommends blender`.
//! Blender maps BVH Y-up to its Z-up with `K = [[1,0,0],[0,0,-1],[0,1,0]]`, so a bone's world
//! rotation relative to the first frame must equal `K G(t) G(0)^T K^T`, with `G` the joint's
//! global orientation in the BVH.

use anyhow::{bail, Context, Result};
use hms_mocap::read_bvh;
use hms_mocap::rotation::{angle_between, mul, transpose, Mat3};
use std::path::{Path, PathBuf};
use std::process::Command;

/// Flags of `blender-check`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// The BVH file to import.
    #[arg(long)]
    bvh: PathBuf,
    /// The Blender executable.
    #[arg(long, default_value = "blender")]
    blender: String,
    /// Largest rotation difference that passes, in degrees.
    #[arg(long, default_value_t = 1e-4)]
    tolerance: f64,
}

/// Removes its files when dropped: the dump and its partial file go on every path out.
struct TempFiles(Vec<PathBuf>);

impl Drop for TempFiles {
    fn drop(&mut self) {
        for p in &self.0 {
            let _ = std::fs::remove_file(p);
        }
    }
}

fn matrix(v: &serde_json::Value) -> Option<Mat3> {
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = v.get(i)?.get(j)?.as_f64()?;
        }
    }
    Some(m)
}

/// Per bone (by name), its world rotation in every frame of Blender's scene range.
type Bones = Vec<(String, Vec<Mat3>)>;

/// The Blender dump: fps and the bones.
fn read_dump(path: &Path) -> Result<(f64, Bones)> {
    let dump: serde_json::Value = serde_json::from_slice(
        &std::fs::read(path)
            .with_context(|| format!("reading Blender's dump {}", path.display()))?,
    )
    .with_context(|| format!("Blender's dump {} is not JSON", path.display()))?;
    let fps = dump["fps"]
        .as_f64()
        .context("Blender's dump has no numeric fps")?;
    let bones = dump["bones"]
        .as_object()
        .context("Blender's dump has no bones")?;
    let mut out = Vec::new();
    for (name, frames) in bones {
        let frames = frames
            .as_array()
            .with_context(|| format!("bone {name}: no frames in Blender's dump"))?;
        let mats = frames
            .iter()
            .enumerate()
            .map(|(t, f)| {
                matrix(f).with_context(|| format!("bone {name}, frame {t}: not a 3x3 matrix"))
            })
            .collect::<Result<Vec<_>>>()?;
        out.push((name.clone(), mats));
    }
    Ok((fps, out))
}

pub(crate) fn run(args: &Args) -> Result<()> {
    // The reader rejects Frame Time <= 0, NaN and infinite values, truncated motion.
    let bvh = read_bvh(&args.bvh)?;
    if bvh.n_frames() == 0 {
        bail!("{}: no frames to check", args.bvh.display());
    }
    let script = crate::validate::project_root().join("xtask/blender/bvh_dump.py");
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    let out = std::env::temp_dir().join(format!("hms-blender-{}-{stamp}.json", std::process::id()));
    let part = PathBuf::from(format!("{}.part", out.display()));
    let _cleanup = TempFiles(vec![out.clone(), part]);
    let status = Command::new(&args.blender)
        .args(["-b", "--factory-startup", "--python"])
        .arg(&script)
        .arg("--")
        .arg(&args.bvh)
        .arg(&out)
        .output()
        .with_context(|| {
            format!(
                "running {} (install Blender to use this check)",
                args.blender
            )
        })?;
    if !status.status.success() || !out.exists() {
        let err = String::from_utf8_lossy(&status.stderr);
        let last: Vec<&str> = err.lines().rev().take(6).collect();
        bail!(
            "{}: Blender could not import it: {}",
            args.bvh.display(),
            last.into_iter().rev().collect::<Vec<_>>().join("\n")
        );
    }
    let (fps, bones) = read_dump(&out)?;
    if bones.is_empty() {
        bail!("{}: Blender imported no bones", args.bvh.display());
    }
    // Blender sets fps / fps_base to 1 / Frame Time exactly (float32 fps_base).
    let file_fps = 1.0 / bvh.frame_time;
    if !(fps.is_finite() && ((fps - file_fps) / file_fps).abs() < 1e-5) {
        bail!(
            "{}: Blender plays it at {fps} fps, the file says {file_fps} (Frame Time {})",
            args.bvh.display(),
            bvh.frame_time
        );
    }
    let k: Mat3 = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]];
    let mut worst = 0.0_f64;
    let mut worst_at = String::new();
    let mut checked = 0;
    let mut scene_frames = 0;
    for (j, joint) in bvh.joints.iter().enumerate() {
        let Some((_, mats)) = bones.iter().find(|(n, _)| *n == joint.name) else {
            bail!(
                "{}: Blender has no bone {:?} (it has {})",
                args.bvh.display(),
                joint.name,
                bones
                    .iter()
                    .map(|b| b.0.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        };
        // Blender's scene range after import ends one frame past the motion (it holds the
        // last pose); every frame of the file must be there.
        if mats.len() < bvh.n_frames() {
            bail!(
                "{}: Blender imported {} frames of bone {}, the file has {}",
                args.bvh.display(),
                mats.len(),
                joint.name,
                bvh.n_frames()
            );
        }
        scene_frames = mats.len();
        let g = bvh.global_rotations(j)?;
        let b0 = transpose(&mats[0]);
        let g0 = transpose(&g[0]);
        for (t, gt) in g.iter().enumerate() {
            let blender_rel = mul(&mats[t], &b0);
            let ours_rel = mul(&mul(&k, &mul(gt, &g0)), &transpose(&k));
            let d = angle_between(&blender_rel, &ours_rel).to_degrees();
            // f64::max ignores NaN: a non-finite difference fails on its own.
            if !d.is_finite() {
                bail!(
                    "{}: bone {}, frame {t}: the rotation difference is {d} (non-finite matrices)",
                    args.bvh.display(),
                    joint.name
                );
            }
            if d > worst {
                worst = d;
                worst_at = format!("bone {}, frame {t}", joint.name);
            }
        }
        checked += 1;
    }
    println!(
        "{}: Blender imported {} bone(s) x {} frames (scene range {scene_frames}) at {fps:.4} fps (file: {file_fps:.4}); max rotation difference {worst:.2e} deg{}",
        args.bvh.display(),
        checked,
        bvh.n_frames(),
        if worst_at.is_empty() { String::new() } else { format!(" ({worst_at})") }
    );
    if worst > args.tolerance {
        bail!(
            "{}: Blender's rotation differs from the file by {worst} deg at {worst_at}",
            args.bvh.display()
        );
    }
    Ok(())
}
