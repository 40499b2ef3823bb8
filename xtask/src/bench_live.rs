//! `cargo xtask bench live`: the latency and load of live synthesis with each trained causal
//! bundle of an `experiment causal` run, played at real time from a WAV at 16 kHz into the
//! causal synthesiser, every frame sent over VMC to a loopback receiver
//! ([`crate::live::latency::measure_live`]).
//!
//! Latency of a frame: from the arrival of the audio sample at its centre to the moment its
//! packet left the socket (the look-ahead, the 10 ms audio block, the computation and the
//! queue); and from the arrival of the last sample it needs (the computation and the queue
//! alone). Load: the process's CPU time over the run as a share of one core. The speech is
//! the ARCTIC fixture (`fixtures/speech/arctic_a0007.wav`, 16 kHz) repeated to the length
//! asked for: a new voice, as live use has.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

/// Flags of `bench live`.
#[derive(clap::Args)]
pub(crate) struct LiveArgs {
    /// `live`: the results folder of an `experiment causal` run whose causal bundles
    /// (`models/<system>-<L>ms`) are measured (default: `target/hmsynth-results/causal-quick`,
    /// what `cargo xtask experiment causal --quick --lookahead-ms 0,50,100,200` writes).
    #[arg(long)]
    live_results: Option<PathBuf>,
    /// `live`: seconds of speech played into each bundle.
    #[arg(long, default_value_t = 240.0)]
    live_seconds: f64,
    /// `live`: the causal system measured at each look-ahead (`causal-dnn`, `causal-dnn-bn`,
    /// `causal-lstm-bn`, or `all`).
    #[arg(long, default_value = "causal-lstm-bn")]
    live_system: String,
}

/// The speech played: the ARCTIC fixture repeated to `seconds`, written at 16 kHz.
fn speech_wav(root: &Path, seconds: f64) -> Result<PathBuf> {
    let a = hms_speech::read_wav(&root.join("fixtures/speech/arctic_a0007.wav"), 0)?;
    if a.rate != 16_000 {
        bail!("the ARCTIC fixture is at {} Hz, not 16 kHz", a.rate);
    }
    let n = (seconds * 16_000.0).ceil() as usize;
    let dir = root.join("target/tmp");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join(format!("bench-live-{n}.wav"));
    if !path.exists() {
        let spec = hound::WavSpec {
            channels: 1,
            sample_rate: 16_000,
            bits_per_sample: 16,
            sample_format: hound::SampleFormat::Int,
        };
        let tmp = path.with_extension("wav.part");
        let mut w = hound::WavWriter::create(&tmp, spec)
            .with_context(|| format!("creating {}", tmp.display()))?;
        for v in a.samples.iter().cycle().take(n) {
            w.write_sample((v * 32767.0).round().clamp(-32768.0, 32767.0) as i16)?;
        }
        w.finalize()?;
        std::fs::rename(&tmp, &path)?;
    }
    Ok(path)
}

/// `bench live`: one row per causal bundle found, by look-ahead.
pub(crate) fn run(args: &LiveArgs) -> Result<()> {
    if !(args.live_seconds.is_finite() && (1.0..=3600.0).contains(&args.live_seconds)) {
        bail!(
            "--live-seconds {}: must be within 1..=3600",
            args.live_seconds
        );
    }
    let root = crate::validate::project_root();
    let results = args
        .live_results
        .clone()
        .unwrap_or_else(|| root.join("target/hmsynth-results/causal-quick"));
    let models = results.join("models");
    let mut bundles: Vec<(u32, String, PathBuf)> = Vec::new();
    let entries = std::fs::read_dir(&models).with_context(|| {
        format!(
            "--live-results {}: no models folder; train causal bundles first (cargo xtask experiment causal --quick --lookahead-ms 0,50,100,200)",
            results.display()
        )
    })?;
    for e in entries {
        let e = e?;
        let name = e.file_name().to_string_lossy().into_owned();
        let Ok(sys) = name.parse::<hms_system::System>() else {
            continue;
        };
        let Some(l) = sys.lookahead() else { continue };
        if args.live_system != "all" && sys.kind_name() != args.live_system {
            continue;
        }
        bundles.push((l.ms(), name, e.path()));
    }
    bundles.sort();
    if bundles.is_empty() {
        bail!(
            "{}: no {} bundle (folders named like causal-lstm-bn-100ms)",
            models.display(),
            args.live_system
        );
    }
    let wav = speech_wav(&root, args.live_seconds)?;
    println!(
        "live synthesis paced at real time, {:.0} s of 16 kHz speech per bundle, frames sent over VMC to a loopback receiver; {} rayon threads",
        args.live_seconds,
        rayon::current_num_threads()
    );
    println!("| system | look-ahead L | engine look-ahead (ms) | latency from centre: median / p99 (ms) | goal p99 <= L + 30 | compute + queue: median / p99 (ms) | CPU (share of a core) | frames sent / dropped |");
    println!("|---|---|---|---|---|---|---|---|");
    for (ms, name, dir) in bundles {
        // The pooled model, or the only speaker's; a bundle of several speakers without
        // one measures its first.
        let bundle = hms_system::SystemBundle::load(&dir)
            .with_context(|| format!("loading {}", dir.display()))?;
        let speaker = match bundle.default_speaker() {
            Ok(s) => s.to_string(),
            Err(_) => bundle
                .speakers()
                .first()
                .map(|s| s.to_string())
                .context("a bundle without speakers")?,
        };
        let mut live = bundle.live(16_000, &speaker, &hms_system::SynthOptions::default())?;
        let engine_ms = live.lookahead_samples() as f64 / 16.0;
        let r = crate::live::latency::measure_live(&mut live, &wav, args.live_seconds)?;
        let goal = f64::from(ms) + 30.0;
        println!(
            "| {name} | {ms} ms | {engine_ms:.1} | {:.1} / {:.1} | {} | {:.2} / {:.2} | {:.3} | {} / {} |",
            r.centre_ms.0,
            r.centre_ms.1,
            if r.centre_ms.1 <= goal { "met" } else { "missed" },
            r.compute_ms.0,
            r.compute_ms.1,
            r.cpu_share,
            r.received,
            r.dropped
        );
    }
    Ok(())
}
