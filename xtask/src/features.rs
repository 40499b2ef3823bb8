//! `cargo xtask features`: a WAV file in, the frames x 28 acoustic feature matrix out (52 with
//! `--inversion`), as float64 `.npy` with a JSON sidecar naming the columns, frame rate and
//! parameters.
//!
//! The output path is checked before any work (it must not end in `.json`, be the WAV or the
//! inversion model, nor have its sidecar there, or lie in a missing folder), and the matrix and its sidecar are written as one unit
//! ([`hms_track::OutputSet`]): an error or an interruption leaves an earlier result whole.

use anyhow::{Context, Result};
use hms_articulatory::InversionModel;
use hms_speech::{read_wav, Frontend, FrontendConfig, DEFAULT_MCEP_FLOOR};
use hms_system::limits;
use hms_track::{OutputSet, Track};
use serde_json::json;
use std::path::PathBuf;

/// Flags of `features`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// Input WAV (8/16/24/32-bit integer or 32-bit float, 4 kHz to 768 kHz, any channels).
    #[arg(long)]
    wav: PathBuf,
    /// Channel to analyse (0-based).
    #[arg(long, default_value_t = 0, value_parser = crate::limited::<usize>(&limits::CHANNEL))]
    channel: usize,
    /// Periodogram floor of the mel-cepstral analysis (SPTK -e), within 0..=0.001; 0 gives
    /// SPTK's exact behaviour, including its error on digital silence. A higher floor is
    /// louder than quiet speech and flattens the mel-cepstra.
    #[arg(long, default_value_t = DEFAULT_MCEP_FLOOR, allow_negative_numbers = true,
          value_parser = crate::limited::<f64>(&limits::MCEP_FLOOR))]
    mcep_floor: f64,
    /// Inversion model (`cargo xtask train-inversion`): add its 12 estimated EMA coordinates
    /// and their deltas, the paper's 52 columns (statics, EMA, deltas, EMA deltas).
    #[arg(long)]
    inversion: Option<PathBuf>,
    /// Output .npy (the sidecar .json is written next to it; the name must not end in .json).
    #[arg(long)]
    out: PathBuf,
}

pub(crate) fn run(args: &Args) -> Result<()> {
    let mut guard = crate::guard::Guard::new();
    guard
        .reads("--wav", &args.wav)?
        .writes_track("--out", &args.out)?;
    if let Some(m) = &args.inversion {
        guard.reads("--inversion", m)?;
    }
    guard.check()?;
    let mut outputs = OutputSet::new();
    Track::reserve_npy(&mut outputs, &args.out).context("--out")?;
    let inversion = args
        .inversion
        .as_deref()
        .map(InversionModel::load)
        .transpose()?;
    let mut cfg = FrontendConfig::default();
    cfg.mcep.floor = args.mcep_floor;
    let fe = Frontend::new(cfg).with_context(|| format!("--mcep-floor {}", args.mcep_floor))?;
    let audio = read_wav(&args.wav, args.channel)?;
    let started = std::time::Instant::now();
    let track = fe
        .extract(&audio.samples, audio.rate)
        .with_context(|| format!("{}: channel {}", args.wav.display(), args.channel))?;
    let track = match (&inversion, &args.inversion) {
        (Some(m), Some(p)) => m
            .features(&track, &cfg)
            .with_context(|| format!("{}: inversion model {}", args.wav.display(), p.display()))?,
        _ => track,
    };
    let seconds = started.elapsed().as_secs_f64();
    let m = &cfg.mcep;
    let extra = json!({
        "source": args.wav, "channel": args.channel, "source_rate": audio.rate,
        "source_channels": audio.channels, "source_format": audio.format,
        "analysis_rate": hms_speech::RATE,
        "framing": "centred: frame t covers samples [160t-200, 160t+200) at 16 kHz, zeros outside",
        "mcep": {"order": m.order, "alpha": m.alpha, "fft_len": m.fft_len, "window": "SPTK Blackman 400, power-normalised",
                 "min_iter": m.min_iter, "max_iter": m.max_iter, "threshold": m.threshold,
                 "min_det": m.min_det, "periodogram_floor": m.floor, "columns": "c1..c12"},
        "voicing": "openSMILE 3.0.1 cPitchACF voiceProb, Hamming frame, ACF cut-off 31",
        "energy": "openSMILE 3.0.1 cEnergy LOG on the unwindowed frame, int16/32768 scaling",
        "smoothing": {"columns": ["voicing", "energy"], "openSMILE_smaWin": cfg.smooth_window},
        "deltas": "SPTK delta -d -0.5 0 0.5, edges clamped",
        "tool": format!("hmsynth {}", env!("CARGO_PKG_VERSION")),
        "inversion": args.inversion.as_ref().map(|p| json!({"model": p,
            "columns": "14 acoustic statics, 12 estimated EMA (mm), 14 acoustic deltas, 12 EMA deltas"})),
    });
    let extra = crate::json_object(extra);
    track.stage_npy(&mut outputs, &args.out, extra)?;
    outputs.commit()?;
    println!(
        "{}: {} frames x {} columns ({:.2} s of audio at {} Hz, channel {}) in {:.3} s -> {}",
        args.wav.display(),
        track.n_frames(),
        track.n_dims(),
        audio.samples.len() as f64 / audio.rate as f64,
        audio.rate,
        args.channel,
        seconds,
        args.out.display()
    );
    Ok(())
}
