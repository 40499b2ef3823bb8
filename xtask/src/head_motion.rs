//! `cargo xtask head-motion`: a marker file (C3D, Motive CSV, TRC) in, the 9 head-motion
//! columns out (float64 `.npy` with a JSON sidecar), and optionally a BVH of the head.

use anyhow::{Context, Result};
use hms_mocap::{head_rotation, read_markers, write_bvh, HeadConfig, UpAxis};
use serde_json::json;
use std::path::PathBuf;

/// The lab up axis on the command line.
#[derive(Clone, Copy, clap::ValueEnum)]
pub(crate) enum Up {
    /// +X up.
    X,
    /// +Y up (Motive, OpenSim).
    Y,
    /// +Z up (most C3D files).
    Z,
}

/// Flags of `head-motion`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// Marker file: .c3d, .csv (OptiTrack Motive export 1.23) or .trc.
    #[arg(long)]
    input: PathBuf,
    /// Head markers, comma-separated (at least 3; labels or the part after the subject prefix).
    #[arg(long, value_delimiter = ',', required = true)]
    markers: Vec<String>,
    /// Front head markers (forward = front minus back).
    #[arg(long, value_delimiter = ',', required = true)]
    front: Vec<String>,
    /// Back head markers.
    #[arg(long, value_delimiter = ',', required = true)]
    back: Vec<String>,
    /// Lab up axis.
    #[arg(long, value_enum, default_value = "z")]
    up: Up,
    /// Output frame rate (rotations resampled by SLERP).
    #[arg(long, default_value_t = 100.0)]
    rate: f64,
    /// Output .npy (frames x 9); the sidecar .json is written next to it.
    #[arg(long)]
    out: PathBuf,
    /// Also write the head rotation as a single-joint BVH (Y up, ZXY channels) at --rate.
    #[arg(long)]
    bvh: Option<PathBuf>,
}

pub(crate) fn run(args: &Args) -> Result<()> {
    let set = read_markers(&args.input)?;
    let up = match args.up {
        Up::X => UpAxis::X,
        Up::Y => UpAxis::Y,
        Up::Z => UpAxis::Z,
    };
    let names = |v: &[String]| v.iter().map(|s| s.trim().to_string()).collect::<Vec<_>>();
    let (m, f, b) = (names(&args.markers), names(&args.front), names(&args.back));
    fn refs(v: &[String]) -> Vec<&str> {
        v.iter().map(String::as_str).collect()
    }
    let cfg = HeadConfig::new(&refs(&m), &refs(&f), &refs(&b), up)?;
    let head = head_rotation(&set, &cfg)
        .with_context(|| format!("{}: head rotation", args.input.display()))?;
    let track = head.head_track(args.rate)?;
    let counts = head.counts();
    let span = head.span();
    let extra = json!({
        "source": args.input, "source_rate": set.rate, "source_frames": set.n_frames(),
        "source_units": set.source_units,
        "head_markers": cfg.markers(), "front": f, "back": b,
        "up": format!("{:?}", up),
        "reference_frame": head.reference_frame,
        "first_fully_visible_frame": head.first_fully_visible,
        "counts": counts,
        "fitted_span_source_frames": span.map(|(a, b)| [a, b]),
        "reflection_fixes": head.reflections,
        "conventions": "R_head = Rz(yaw) Ry(pitch) Rx(roll); pitch>0 nods down, yaw>0 turns left, roll>0 tilts right; degrees, unwrapped; d_ = SPTK delta -d -0.5 0 0.5, dd_ = [1,-2,1]",
        "tool": format!("hmsynth {}", env!("CARGO_PKG_VERSION")),
    });
    let extra = crate::json_object(extra);
    track.write_npy(&args.out, extra)?;
    println!(
        "{}: {} frames at {} Hz, reference frame {}; fitted {} + {} subset, {} SLERP-filled, {} missing -> {} frames x 9 at {} Hz from {:.3} s -> {}",
        args.input.display(),
        set.n_frames(),
        set.rate,
        head.reference_frame,
        counts.fitted_all,
        counts.fitted_subset,
        counts.slerp_filled,
        counts.missing,
        track.n_frames(),
        args.rate,
        track.start(),
        args.out.display()
    );
    if let Some(bvh) = &args.bvh {
        let (_, rots) = head.resample(args.rate)?;
        write_bvh(bvh, "Head", &rots, args.rate)?;
        println!("wrote {} ({} frames)", bvh.display(), rots.len());
    }
    Ok(())
}
