//! `cargo xtask cca`: global and local CCA plus motion metrics of an original and a
//! synthesised head-motion matrix (`.npy`, frames x angles).
//!
//! A sidecar `.json` next to an input (as `features`, `head-motion` and `experiment` write
//! them) is used: its hash must match the matrix, its column names appear in messages, and
//! its frame rate is the one used (a `--rate` that disagrees is refused). Without sidecars
//! the rate is `--rate`, or 100 frames per second. Inputs are checked for non-finite values
//! and constant columns first, so that every error names the file and the column.

use anyhow::{anyhow, bail, Context, Result};
use hms_cca::{
    frechet_distance, global_cca, hellinger_histograms, local_cca, motion_stats, CcaError,
    LocalCcaConfig, RATE_RANGE,
};
use hms_system::limits;
use hms_track::{sidecar_path, OutputSet, Track};
use ndarray::Array2;
use serde_json::json;
use std::path::{Path, PathBuf};

/// Frame rate assumed when neither a sidecar nor `--rate` gives one.
const DEFAULT_RATE: f64 = 100.0;

/// Flags of `cca`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// Original motion, frames x angles (float64 .npy; a sidecar .json is used if present).
    #[arg(long)]
    a: PathBuf,
    /// Synthesised motion, same shape.
    #[arg(long)]
    b: PathBuf,
    /// Local CCA window in frames (at least 3, at most the number of frames).
    #[arg(long, default_value_t = 300, value_parser = crate::limited::<usize>(&limits::LOCAL_CCA_WINDOW))]
    window: usize,
    /// Local CCA hop in frames (at least 1).
    #[arg(long, default_value_t = 1, value_parser = crate::limited::<usize>(&limits::LOCAL_CCA_HOP))]
    hop: usize,
    /// Frame rate in frames per second (1..=10000), for velocity, acceleration and jerk. The
    /// sidecars' rate is used when they have one; a --rate that differs from it is refused.
    /// Without either, 100.
    #[arg(long, allow_negative_numbers = true, value_parser = crate::limited::<f64>(&limits::SCORE_RATE))]
    rate: Option<f64>,
    /// Use only the first N columns (e.g. 3 for pitch, yaw, roll of a 9-column head track).
    #[arg(long, value_parser = crate::limited::<usize>(&limits::SCORE_COLUMNS))]
    columns: Option<usize>,
    /// Histogram bins for the Hellinger distances (1..=100000).
    #[arg(long, default_value_t = 50, value_parser = crate::limited::<usize>(&limits::HISTOGRAM_BINS))]
    bins: usize,
    /// Window (frames) of the Fréchet distance between Gaussian fits; window x columns must
    /// be at most 1024.
    #[arg(long, default_value_t = 30, value_parser = crate::limited::<usize>(&limits::FRECHET_WINDOW))]
    fd_window: usize,
    /// Write the results as JSON here (atomically; not one of the inputs or their sidecars).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// One input matrix with what its sidecar says, if it has one.
struct Input {
    path: PathBuf,
    data: Array2<f64>,
    names: Option<Vec<String>>,
    rate: Option<f64>,
}

impl Input {
    /// `column 2 ("roll")`, or `column 2` without a sidecar.
    fn column(&self, j: usize) -> String {
        match self.names.as_ref().and_then(|n| n.get(j)) {
            Some(name) => format!("column {j} ({name:?})"),
            None => format!("column {j}"),
        }
    }
}

fn load(path: &Path, columns: Option<usize>) -> Result<Input> {
    let (data, names, rate) = if sidecar_path(path).exists() {
        let (t, _) = Track::read_npy(path)?;
        let (rate, names) = (t.rate(), t.names().to_vec());
        (t.into_data(), Some(names), Some(rate))
    } else {
        (hms_track::read_matrix_npy(path)?, None, None)
    };
    let mut input = Input {
        path: path.to_path_buf(),
        data,
        names,
        rate,
    };
    if let Some(c) = columns {
        if c == 0 || c > input.data.ncols() {
            bail!(
                "{}: --columns {c} is out of range; the matrix has {} columns",
                path.display(),
                input.data.ncols()
            );
        }
        input.data = input.data.slice(ndarray::s![.., ..c]).to_owned();
        if let Some(n) = &mut input.names {
            n.truncate(c);
        }
    }
    if input.data.ncols() == 0 || input.data.nrows() == 0 {
        bail!(
            "{}: the matrix is {} x {} (frames x columns); CCA needs frames and columns",
            path.display(),
            input.data.nrows(),
            input.data.ncols()
        );
    }
    for ((t, j), &v) in input.data.indexed_iter() {
        if !v.is_finite() {
            bail!(
                "{}: non-finite value {v} at frame {t}, {}",
                path.display(),
                input.column(j)
            );
        }
    }
    for (j, col) in input.data.columns().into_iter().enumerate() {
        let first = col[0];
        if col.iter().all(|&v| v == first) {
            bail!(
                "{}: {} is constant ({first} in all {} frames); CCA is undefined for it: drop \
                 it (--columns) or fix the file",
                path.display(),
                input.column(j),
                col.len()
            );
        }
    }
    Ok(input)
}

/// The frame rate: the sidecars', `--rate`, or the default; conflicts are errors.
fn frame_rate(a: &Input, b: &Input, flag: Option<f64>) -> Result<(f64, &'static str)> {
    if let (Some(ra), Some(rb)) = (a.rate, b.rate) {
        if (ra - rb).abs() > 1e-9 * ra.max(rb) {
            bail!(
                "{} is at {ra:?} Hz but {} at {rb:?} Hz (their sidecars); resample one first",
                sidecar_path(&a.path).display(),
                sidecar_path(&b.path).display()
            );
        }
    }
    let side = a
        .rate
        .map(|r| (r, &a.path))
        .or(b.rate.map(|r| (r, &b.path)));
    let (rate, source) = match (side, flag) {
        (Some((r, p)), Some(f)) if (r - f).abs() > 1e-9 * r.max(f.abs()) => bail!(
            "--rate {f:?} conflicts with the {r:?} Hz in {}; drop --rate (the sidecar's rate is used)",
            sidecar_path(p).display()
        ),
        (Some((r, _)), _) => (r, "sidecar"),
        (None, Some(f)) => (f, "--rate"),
        (None, None) => (DEFAULT_RATE, "default (no sidecar, no --rate)"),
    };
    if !RATE_RANGE.contains(&rate) {
        bail!(
            "frame rate {rate:?} ({source}) is outside {}..={} frames per second",
            RATE_RANGE.start(),
            RATE_RANGE.end()
        );
    }
    Ok((rate, source))
}

/// Puts the file and column names into a CCA error about "X" or "Y".
fn name_cca_error(e: CcaError, a: &Input, b: &Input) -> anyhow::Error {
    let input = |which: &str| if which == "Y" { b } else { a };
    let (which, column, what) = match &e {
        CcaError::RankDeficient { which, column, .. } => (
            *which,
            *column,
            "is a linear combination of the columns before it; CCA is undefined for it: drop it \
             (--columns) or fix the file"
                .to_string(),
        ),
        CcaError::Scale {
            which,
            column,
            r_max,
            ..
        } => (
            *which,
            *column,
            format!(
                "varies by less than 1e-10 of the largest column (norm {r_max:.3e}); the columns' \
                 scales differ too much: rescale them"
            ),
        ),
        CcaError::Overflow { which, column } => (
            *which,
            *column,
            "holds values too large for CCA (its sum of squares overflows)".to_string(),
        ),
        CcaError::NonFinite {
            which,
            frame,
            column,
            value,
        } => (
            *which,
            *column,
            format!("non-finite value {value} at frame {frame}"),
        ),
        _ => return anyhow!(e),
    };
    let i = input(which);
    anyhow!("{}: {} {what}", i.path.display(), i.column(column))
}

pub(crate) fn run(args: &Args) -> Result<()> {
    let mut guard = crate::guard::Guard::new();
    for (flag, input) in [("--a", &args.a), ("--b", &args.b)] {
        guard
            .reads(flag, input)?
            .reads(&format!("the sidecar of {flag}"), &sidecar_path(input))?;
    }
    if let Some(out) = &args.out {
        guard.writes("--out", out)?;
    }
    guard.check()?;
    let mut outputs = OutputSet::new();
    if let Some(out) = &args.out {
        outputs.reserve(out).context("--out")?;
    }
    let a = load(&args.a, args.columns)?;
    let b = load(&args.b, args.columns)?;
    if a.data.dim() != b.data.dim() {
        bail!(
            "{} is {} x {} but {} is {} x {} (frames x columns); trim them to one length first",
            args.a.display(),
            a.data.nrows(),
            a.data.ncols(),
            args.b.display(),
            b.data.nrows(),
            b.data.ncols()
        );
    }
    let (rate, rate_source) = frame_rate(&a, &b, args.rate)?;
    let cfg = LocalCcaConfig::new(args.window, args.hop)
        .with_context(|| format!("--window {} --hop {}", args.window, args.hop))?;
    let g = global_cca(&a.data, &b.data)
        .map_err(|e| name_cca_error(e, &a, &b).context("global CCA"))?;
    let l = local_cca(&a.data, &b.data, &g, &cfg).map_err(|e| {
        name_cca_error(e, &a, &b).context(format!("local CCA (--window {})", cfg.window()))
    })?;
    let sa = motion_stats(a.data.view(), rate).with_context(|| format!("{}", args.a.display()))?;
    let sb = motion_stats(b.data.view(), rate).with_context(|| format!("{}", args.b.display()))?;
    let hist = |order| {
        hellinger_histograms(a.data.view(), b.data.view(), rate, order, args.bins, None)
            .with_context(|| format!("Hellinger distance (--bins {})", args.bins))
    };
    let hv = hist(1)?;
    let ha = hist(2)?;
    let fd = frechet_distance(a.data.view(), b.data.view(), args.fd_window, 1)
        .with_context(|| format!("Fréchet distance (--fd-window {})", args.fd_window))?;

    println!(
        "frames {} x columns {} at {rate} Hz ({rate_source})",
        a.data.nrows(),
        a.data.ncols()
    );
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
            "frames": a.data.nrows(), "columns": a.data.ncols(), "rate": rate,
            "rate_source": rate_source,
            "column_names": a.names.as_ref().or(b.names.as_ref()),
            "global_cca": {"mean": g.mean(), "first": g.first(), "correlations": g.correlations.to_vec()},
            "local_cca": {"window": cfg.window(), "hop": cfg.hop(), "score": l.score,
                          "windows": l.n_windows(), "per_pair": l.per_pair.to_vec(),
                          "degenerate_windows": l.degenerate_windows},
            "motion": {"original": sa, "synthesised": sb},
            "hellinger": {"bins": args.bins, "velocity": hv.hellinger, "acceleration": ha.hellinger},
            "frechet": {"window": args.fd_window, "distance": fd},
        });
        let text = serde_json::to_vec_pretty(&report)?;
        outputs.stage_bytes(out, &text)?;
        outputs.commit()?;
        println!("wrote {}", out.display());
    }
    Ok(())
}
