//! `cargo xtask blender-check --bvh FILE`: imports a BVH written by hms-mocap into a real
//! Blender (headless) and checks that the imported bone turns exactly as the file says.
//!
//! Optional (CI does not need Blender): `apt-get install -y --no-install-recommends blender`.
//! Blender maps BVH Y-up to its Z-up with `K = [[1,0,0],[0,0,-1],[0,1,0]]`, so the bone's
//! rotation relative to the first frame must equal `K R_bvh(t) R_bvh(0)^T K^T`.

use anyhow::{bail, Context, Result};
use hms_mocap::read_bvh;
use hms_mocap::rotation::{angle_between, from_zxy, mul, transpose, Mat3};
use std::path::PathBuf;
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
}

pub(crate) fn run(args: &Args) -> Result<()> {
    let motion = read_bvh(&args.bvh)?;
    let script = crate::validate::project_root().join("xtask/blender/bvh_dump.py");
    let out = std::env::temp_dir().join(format!("hms-blender-{}.json", std::process::id()));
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
        bail!(
            "Blender failed: {}",
            String::from_utf8_lossy(&status.stderr)
        );
    }
    let dump: serde_json::Value = serde_json::from_slice(&std::fs::read(&out)?)?;
    let _ = std::fs::remove_file(&out);
    let frames = dump["frames"]
        .as_array()
        .context("no frames in Blender's dump")?;
    let mat = |v: &serde_json::Value| -> Mat3 {
        let mut m = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] = v[i][j].as_f64().unwrap_or(f64::NAN);
            }
        }
        m
    };
    // Blender's scene range after import ends one frame past the motion (it holds the last
    // pose); every frame of the file must be there.
    if frames.len() < motion.frames.len() {
        bail!(
            "Blender imported {} frames, the file has {}",
            frames.len(),
            motion.frames.len()
        );
    }
    let k: Mat3 = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]];
    let rb: Vec<Mat3> = motion
        .frames
        .iter()
        .map(|f| from_zxy(f[0].to_radians(), f[1].to_radians(), f[2].to_radians()))
        .collect();
    let b0 = mat(&frames[0]);
    let mut worst = 0.0_f64;
    for (t, fr) in frames.iter().take(rb.len()).enumerate() {
        let blender_rel = mul(&mat(fr), &transpose(&b0));
        let ours_rel = mul(&mul(&k, &mul(&rb[t], &transpose(&rb[0]))), &transpose(&k));
        worst = worst.max(angle_between(&blender_rel, &ours_rel).to_degrees());
    }
    let fps = dump["fps"].as_f64().unwrap_or(f64::NAN);
    println!(
        "{}: Blender imported {} frames (scene range {}) at {fps:.4} fps (file: {:.4}); max rotation difference {worst:.2e} deg",
        args.bvh.display(),
        rb.len(),
        frames.len(),
        1.0 / motion.frame_time
    );
    if worst > 1e-4 {
        bail!("Blender's rotation differs from the file by {worst} deg");
    }
    Ok(())
}
