//! `cargo xtask features`: a WAV file in, the frames x 28 acoustic feature matrix out (52 with
//! `--inversion`), as float64 `.npy` with a JSON sidecar naming the columns, frame rate and
//! parameters.

use anyhow::{Context, Result};
use hms_articulatory::InversionModel;
use hms_speech::{read_wav, Frontend, FrontendConfig, DEFAULT_MCEP_FLOOR};
use serde_json::json;
use std::path::PathBuf;

/// Flags of `features`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// Input WAV (8/16/24/32-bit integer or 32-bit float, any rate, any channels).
    #[arg(long)]
    wav: PathBuf,
    /// Channel to analyse (0-based).
    #[arg(long, default_value_t = 0)]
    channel: usize,
    /// Periodogram floor of the mel-cepstral analysis (SPTK -e); 0 gives SPTK's exact
    /// behaviour, including its error on digital silence.
    #[arg(long, default_value_t = DEFAULT_MCEP_FLOOR)]
    mcep_floor: f64,
    /// Inversion model (`cargo xtask train-inversion`): add its 12 estimated EMA coordinates
    /// and their deltas, the paper's 52 columns (statics, EMA, deltas, EMA deltas).
    #[arg(long)]
    inversion: Option<PathBuf>,
    /// Output .npy (the sidecar .json is written next to it).
    #[arg(long)]
    out: PathBuf,
}

pub(crate) fn run(args: &Args) -> Result<()> {
    let inversion = args
        .inversion
        .as_deref()
        .map(InversionModel::load)
        .transpose()?;
    let audio = read_wav(&args.wav, args.channel)?;
    let mut cfg = FrontendConfig::default();
    cfg.mcep.floor = args.mcep_floor;
    let fe = Frontend::new(cfg)?;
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
    track.write_npy(&args.out, extra)?;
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
