//! `cargo xtask cca`: global and local CCA plus motion metrics of an original and a
//! synthesised head-motion matrix (`.npy`, frames x angles).

use anyhow::{bail, Context, Result};
use hms_cca::{
    frechet_distance, global_cca, hellinger_histograms, local_cca, motion_stats, LocalCcaConfig,
};
use serde_json::json;
use std::path::{Path, PathBuf};

/// Flags of `cca`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// Original motion, frames x angles (float64 .npy; a sidecar .json is used if present).
    #[arg(long)]
    a: PathBuf,
    /// Synthesised motion, same shape.
    #[arg(long)]
    b: PathBuf,
    /// Local CCA window in frames.
    #[arg(long, default_value_t = 300)]
    window: usize,
    /// Local CCA hop in frames.
    #[arg(long, default_value_t = 1)]
    hop: usize,
    /// Frame rate in frames per second (for velocity, acceleration and jerk).
    #[arg(long, default_value_t = 100.0)]
    rate: f64,
    /// Use only the first N columns (e.g. 3 for pitch, yaw, roll of a 9-column head track).
    #[arg(long)]
    columns: Option<usize>,
    /// Histogram bins for the Hellinger distances.
    #[arg(long, default_value_t = 50)]
    bins: usize,
    /// Window (frames) of the Fréchet distance between Gaussian fits.
    #[arg(long, default_value_t = 30)]
    fd_window: usize,
    /// Write the results as JSON here (atomically).
    #[arg(long)]
    out: Option<PathBuf>,
}

fn load(path: &Path, columns: Option<usize>) -> Result<ndarray::Array2<f64>> {
    let x = hms_track::read_matrix_npy(path)?;
    match columns {
        Some(c) if c == 0 || c > x.ncols() => bail!(
            "{}: --columns {c} is out of range; the matrix has {} columns",
            path.display(),
            x.ncols()
        ),
        Some(c) => Ok(x.slice(ndarray::s![.., ..c]).to_owned()),
        None => Ok(x),
    }
}

pub(crate) fn run(args: &Args) -> Result<()> {
    let a = load(&args.a, args.columns)?;
    let b = load(&args.b, args.columns)?;
    if a.dim() != b.dim() {
        bail!(
            "{} is {} x {} but {} is {} x {} (frames x columns); trim them to one length first",
            args.a.display(),
            a.nrows(),
            a.ncols(),
            args.b.display(),
            b.nrows(),
            b.ncols()
        );
    }
    let cfg = LocalCcaConfig::new(args.window, args.hop)?;
    let g = global_cca(&a, &b).context("global CCA")?;
    let l = local_cca(&a, &b, &g, &cfg).context("local CCA")?;
    let sa = motion_stats(a.view(), args.rate)?;
    let sb = motion_stats(b.view(), args.rate)?;
    let hv = hellinger_histograms(a.view(), b.view(), args.rate, 1, args.bins, None)?;
    let ha = hellinger_histograms(a.view(), b.view(), args.rate, 2, args.bins, None)?;
    let fd = frechet_distance(a.view(), b.view(), args.fd_window, 1)?;

    println!("frames {} x columns {}", a.nrows(), a.ncols());
    println!(
        "global CCA: mean {:.4}, first {:.4}, per pair [{}]",
        g.mean(),
        g.first(),
        g.correlations
            .iter()
            .map(|c| format!("{c:.4}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!(
        "local CCA (window {}, hop {}): {:.4} over {} windows{}",
        cfg.window(),
        cfg.hop(),
        l.score,
        l.n_windows(),
        if l.degenerate_windows > 0 {
            format!(
                " ({} with a constant variate, scored 0)",
                l.degenerate_windows
            )
        } else {
            String::new()
        }
    );
    println!(
        "mean velocity / acceleration / jerk: original {:.3} / {:.3} / {:.3}, synthesised {:.3} / {:.3} / {:.3} (units/s^k)",
        sa.mean_velocity, sa.mean_acceleration, sa.mean_jerk, sb.mean_velocity, sb.mean_acceleration, sb.mean_jerk
    );
    println!(
        "Hellinger distance: velocity {:.4}, acceleration {:.4}; Fréchet distance ({}-frame windows): {:.4}",
        hv.hellinger, ha.hellinger, args.fd_window, fd
    );

    if let Some(out) = &args.out {
        let report = json!({
            "original": args.a, "synthesised": args.b,
            "frames": a.nrows(), "columns": a.ncols(), "rate": args.rate,
            "global_cca": {"mean": g.mean(), "first": g.first(), "correlations": g.correlations.to_vec()},
            "local_cca": {"window": cfg.window(), "hop": cfg.hop(), "score": l.score,
                          "windows": l.n_windows(), "per_pair": l.per_pair.to_vec(),
                          "degenerate_windows": l.degenerate_windows},
            "motion": {"original": sa, "synthesised": sb},
            "hellinger": {"bins": args.bins, "velocity": hv.hellinger, "acceleration": ha.hellinger},
            "frechet": {"window": args.fd_window, "distance": fd},
        });
        let text = serde_json::to_vec_pretty(&report)?;
        hms_track::write_atomic(out, |w| std::io::Write::write_all(w, &text))?;
        println!("wrote {}", out.display());
    }
    Ok(())
}
