//! `cargo xtask synth --model DIR --wav IN.wav --out OUT.{csv,npy,bvh}`: head motion for new
//! speech from a trained system bundle (written by `experiment` under `OUT/models/<system>/`),
//! streamed through the WAV file in bounded memory.

use crate::progress::{Meter, Mode};
use anyhow::{bail, Context, Result};
use hms_speech::WavStream;
use hms_system::{limits, SynthOptions, SystemBundle};
use hms_track::Track;
use ndarray::Array2;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Flags of `synth`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// A trained system bundle folder (e.g. `OUT/models/dnn-blstm-bn`).
    #[arg(long)]
    model: PathBuf,
    /// The speech recording (WAV: 8/16/24/32-bit int or 32-bit float, any rate).
    #[arg(long)]
    wav: PathBuf,
    /// The channel of the speaker in the WAV (0-based).
    #[arg(long, default_value_t = 0, value_parser = crate::limited::<usize>(&limits::CHANNEL))]
    channel: usize,
    /// Whose head-motion style: a speaker of the bundle, or `(pooled)` for the network
    /// trained on all of them (what is used without this flag when the bundle holds one, as
    /// the `best` recipe's do; otherwise needed when the bundle has several speakers).
    #[arg(long)]
    speaker: Option<String>,
    /// The output: `.csv` (time_s,pitch_deg,yaw_deg,roll_deg), `.npy` (+ `.json` sidecar), or
    /// `.bvh` (one head joint, for Blender and other animation tools).
    #[arg(long)]
    out: PathBuf,
    /// Multiply the motion amplitude around its mean (1 = as synthesised), 0..=100.
    #[arg(long, default_value_t = 1.0, value_parser = crate::limited::<f64>(&limits::SCALE))]
    scale: f64,
    /// Alive motion: replace the fast part of the deterministic output by K times a sample
    /// of the bundle's motion model (autoregressive, keeps the head moving in pauses); 0
    /// (the default) is the paper's deterministic motion, 1 the original's amplitude; 0..=10.
    #[arg(long, default_value_t = 0.0, value_parser = crate::limited::<f64>(&limits::ALIVE))]
    alive: f64,
    /// Seed of the alive motion (the same seed gives the same motion).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Savitzky-Golay window in frames (odd in 5..=1001, 0 = off; default: the bundle's, 11).
    #[arg(long, value_parser = crate::limited::<usize>(&limits::SMOOTH_WINDOW))]
    smooth: Option<usize>,
    /// Output frame rate (e.g. 24, 25, 30, 50, 60; default 100, the synthesis grid), by
    /// band-limited interpolation; 0.1..=10000.
    #[arg(long, value_parser = crate::limited::<f64>(&limits::MOTION_RATE))]
    rate: Option<f64>,
    /// Seconds of audio per synthesis chunk (bounded memory for long audio: an hour through a
    /// paper-size system peaks below 300 MB with the default); 1..=3600.
    #[arg(long, default_value_t = 50.0,
          value_parser = crate::limited::<f64>(&limits::CHUNK_SECONDS))]
    chunk_seconds: f64,
    /// Seconds of extra context on each side of a chunk for a BLSTM run on whole sequences
    /// (its recurrent state carried across the seam; the inversion BLSTM gets as much again);
    /// 0..=3600.
    #[arg(long, default_value_t = hms_system::format::BLSTM_WHOLE_HALO as f64 / 100.0,
          value_parser = crate::limited::<f64>(&limits::BLSTM_HALO_SECONDS))]
    blstm_halo_seconds: f64,
    /// No progress output.
    #[arg(long)]
    quiet: bool,
    /// OpenBLAS threads per call (see `experiment --blas-threads`).
    #[arg(long, default_value_t = 1, value_parser = crate::limited::<usize>(&limits::BLAS_THREADS))]
    blas_threads: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Csv,
    Npy,
    Bvh,
}

fn format_of(p: &Path) -> Result<Format> {
    match p
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("csv") => Ok(Format::Csv),
        Some("npy") => Ok(Format::Npy),
        Some("bvh") => Ok(Format::Bvh),
        _ => bail!(
            "--out {}: unsupported output type; use .csv, .npy or .bvh",
            p.display()
        ),
    }
}

/// Fails early (before any work) if `out`'s folder does not exist or cannot be written.
fn check_writable(out: &Path) -> Result<()> {
    let dir = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if !dir.is_dir() {
        bail!(
            "--out {}: folder {} does not exist",
            out.display(),
            dir.display()
        );
    }
    // A temporary named like the output's own: one left by a kill here is swept by the
    // next run that writes the output.
    hms_track::check_writable(out)
        .with_context(|| format!("--out {}: cannot write in {}", out.display(), dir.display()))?;
    if out.is_dir() {
        bail!("--out {} is a folder", out.display());
    }
    Ok(())
}

/// Writes pitch, yaw, roll (degrees, frames x 3 at `rate`) as a single-joint BVH, atomically.
pub(crate) fn write_bvh_file(path: &Path, angles: &Array2<f64>, rate: f64) -> Result<()> {
    let rots = hms_mocap::rotation::from_angle_rows_deg(angles.view());
    hms_mocap::write_bvh(path, "Head", &rots, rate)
        .with_context(|| format!("writing {}", path.display()))
}

pub(crate) fn csv_text(angles: &Array2<f64>, rate: f64) -> String {
    let mut s = String::from("time_s,pitch_deg,yaw_deg,roll_deg\n");
    for (k, r) in angles.rows().into_iter().enumerate() {
        s.push_str(&format!(
            "{:.6},{:.6},{:.6},{:.6}\n",
            k as f64 / rate,
            r[0],
            r[1],
            r[2]
        ));
    }
    s
}

pub(crate) fn run(args: &Args) -> Result<()> {
    crate::configure_blas(args.blas_threads);
    let t0 = Instant::now();
    let format = format_of(&args.out)?;
    let mut guard = crate::guard::Guard::new();
    guard
        .reads_folder("--model", &args.model)?
        .reads("--wav", &args.wav)?;
    match format {
        Format::Npy => guard.writes_track("--out", &args.out)?,
        Format::Csv | Format::Bvh => guard.writes("--out", &args.out)?,
    };
    guard.check()?;
    check_writable(&args.out)?;
    // Only the chosen speaker's network is read (the others' are 13 MB each at paper size);
    // without --speaker, the pooled network's if the bundle holds one, else its only
    // speaker's.
    let bundle = match &args.speaker {
        Some(s) => SystemBundle::load_speaker(&args.model, s),
        None => SystemBundle::load_default(&args.model),
    }
    .with_context(|| format!("{}", args.model.display()))?;
    let speaker = match &args.speaker {
        Some(s) => s.clone(),
        None => bundle.default_speaker()?.to_string(),
    };
    let mut wav = WavStream::open(&args.wav, args.channel)?;
    let rate = wav.rate();
    let opts = SynthOptions {
        chunk_frames: (args.chunk_seconds * 100.0) as usize,
        blstm_halo: (args.blstm_halo_seconds * 100.0).round() as usize,
        scale: args.scale,
        smooth_window: args.smooth,
        alive: args.alive,
        alive_seed: args.seed,
        ..SynthOptions::default()
    };
    let mut synth = bundle
        .synthesiser(rate, &speaker, opts)
        .with_context(|| format!("{}", args.model.display()))?;
    let mode = Mode::detect(args.quiet);
    // A progress display only for recordings long enough to wait for (a minute or more).
    let long = wav.frames() >= 60 * u64::from(rate);
    let mut meter = Meter::new(
        if long { mode } else { Mode::Quiet },
        wav.frames(),
        "synthesis",
    );
    let mut block = Vec::new();
    loop {
        wav.next_block(rate as usize, &mut block)?;
        if block.is_empty() {
            break;
        }
        synth.push(&block)?;
        meter.set(wav.frames_read());
    }
    meter.finish();
    let motion = synth
        .finish()
        .with_context(|| format!("synthesising from {}", args.wav.display()))?;
    let (angles, out_rate) = match args.rate {
        Some(r) if r != 100.0 => (hms_post::resample_motion(motion.view(), 100.0, r)?, r),
        _ => (motion.data().clone(), 100.0),
    };
    match format {
        Format::Csv => {
            let text = csv_text(&angles, out_rate);
            hms_track::write_atomic(&args.out, |w| std::io::Write::write_all(w, text.as_bytes()))?
        }
        Format::Npy => {
            let t = Track::new(angles.clone(), out_rate, vec!["pitch", "yaw", "roll"])?;
            let mut extra = serde_json::Map::new();
            extra.insert("system".into(), bundle.system().name().into());
            extra.insert("speaker".into(), speaker.clone().into());
            extra.insert("model".into(), args.model.display().to_string().into());
            extra.insert("wav".into(), args.wav.display().to_string().into());
            extra.insert("units".into(), "degrees".into());
            t.write_npy(&args.out, extra)?;
        }
        Format::Bvh => write_bvh_file(&args.out, &angles, out_rate)?,
    }
    let seconds = t0.elapsed().as_secs_f64();
    let audio_s = wav.frames_read() as f64 / rate as f64;
    if mode != Mode::Quiet {
        println!(
            "{}: {} frames at {out_rate} fps from {audio_s:.1} s of speech ({} speaker {speaker}) in {seconds:.2} s ({:.0}x real time)",
            args.out.display(),
            angles.nrows(),
            bundle.system(),
            audio_s / seconds.max(1e-9)
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `synth` flags as the command line gives them, or clap's message.
    fn parse(flags: &[&str]) -> std::result::Result<Args, String> {
        use clap::{Args as _, FromArgMatches};
        let cmd = Args::augment_args(clap::Command::new("synth"));
        let base = ["synth", "--model", "m", "--wav", "a.wav", "--out", "o.csv"];
        let m = cmd
            .try_get_matches_from(base.iter().chain(flags).copied())
            .map_err(|e| e.to_string())?;
        Args::from_arg_matches(&m).map_err(|e| e.to_string())
    }

    #[test]
    fn alive_and_seed_default_to_the_deterministic_output_and_refuse_bad_values() {
        let a = parse(&[]).unwrap();
        assert_eq!((a.alive, a.seed), (0.0, 0));
        let a = parse(&["--alive", "1.5", "--seed", "7"]).unwrap();
        assert_eq!((a.alive, a.seed), (1.5, 7));
        for bad in ["-1", "NaN", "inf", "11", "1e300", "x"] {
            let e = parse(&[&format!("--alive={bad}")])
                .err()
                .unwrap_or_default();
            assert!(e.contains("alive"), "{bad}: {e}");
        }
        assert!(parse(&["--seed", "-1"]).is_err());
    }
}
