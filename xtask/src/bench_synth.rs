//! `cargo xtask bench synth`: the real-time factor of `xtask synth` per system (seconds of
//! audio per second of wall time, the whole process, 4 minutes of 44.1 kHz speech, both
//! cores) against the FLOP-bound factor computed from the sgemm ceiling measured in the same
//! run, and the peak memory of one hour of audio.

use anyhow::{bail, Context, Result};
use hms_system::experiment::{run_experiment, ExperimentInput, NoHooks};
use hms_system::{System, SystemBundle, SystemConfig};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// Flags of `bench synth`.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct SynthArgs {
    /// Trained paper-size bundles (an experiment's `OUT/models`); without it, bundles of the
    /// paper's sizes trained for one epoch are made (the compute of synthesis does not depend
    /// on how well the networks are trained).
    #[arg(long)]
    models: Option<PathBuf>,
    /// Trained quick bundles (`experiment all --quick`'s `OUT/models`); without it, they are
    /// trained here (about a minute).
    #[arg(long)]
    quick_models: Option<PathBuf>,
    /// Skip the one-hour memory measurement.
    #[arg(long)]
    no_hour: bool,
}

/// A 4-minute, 44.1 kHz recording of the simulated corpus (its test recording of speaker 1).
fn four_minutes(root: &Path) -> Result<PathBuf> {
    let m = crate::experiment::default_corpus(
        root,
        &crate::experiment::sim_config(2016, false),
        crate::simulate::SimVersion::default(),
    )?;
    let dir = m.parent().context("corpus folder")?;
    Ok(dir.join("audio/spk1_rec4.wav"))
}

/// Trains every system with `cfg` on the simulated corpus of `quick` size and saves the
/// bundles under `out`.
fn make_bundles(root: &Path, cfg: &SystemConfig, quick: bool, out: &Path) -> Result<()> {
    let m = crate::experiment::default_corpus(
        root,
        &crate::experiment::sim_config(2016, quick),
        crate::simulate::SimVersion::default(),
    )?;
    let manifest = hms_corpus::Manifest::load(&m)?;
    let corpus = hms_corpus::load_corpus(
        &manifest,
        &hms_corpus::LoadConfig {
            cache_dir: m.parent().map(|p| p.join(".cache")),
            ..hms_corpus::LoadConfig::default()
        },
    )?;
    let exp = run_experiment(
        &ExperimentInput {
            corpus: &corpus,
            corpus_name: &manifest.name,
            manifest_sha256: None,
            systems: &System::ALL,
            config: cfg,
            comparisons: false,
            diagnose: false,
            jobs_at_once: 1,
        },
        &mut NoHooks,
    )?;
    for b in &exp.bundles {
        b.save(&out.join(b.system().name()))?;
    }
    Ok(())
}

/// Runs `xtask synth` once; returns its wall time and its peak resident memory (bytes, read
/// from /proc while it runs).
fn run_synth(model: &Path, wav: &Path, out: &Path) -> Result<(f64, u64)> {
    let exe = std::env::current_exe().context("the xtask binary")?;
    let t0 = Instant::now();
    let mut child = Command::new(exe)
        .args(["synth", "--quiet", "--speaker", "spk1", "--model"])
        .arg(model)
        .arg("--wav")
        .arg(wav)
        .arg("--out")
        .arg(out)
        .spawn()
        .context("starting xtask synth")?;
    let status_path = format!("/proc/{}/status", child.id());
    let mut peak = 0u64;
    let status = loop {
        if let Ok(text) = std::fs::read_to_string(&status_path) {
            if let Some(kb) = text
                .lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse::<u64>().ok())
            {
                peak = peak.max(kb * 1024);
            }
        }
        if let Some(s) = child.try_wait()? {
            break s;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let secs = t0.elapsed().as_secs_f64();
    if !status.success() {
        bail!("xtask synth --model {} failed ({status})", model.display());
    }
    Ok((secs, peak))
}

/// Writes `wav` repeated to `minutes` of audio (same format).
fn tile_wav(wav: &Path, minutes: f64, out: &Path) -> Result<()> {
    let mut r = hound::WavReader::open(wav).with_context(|| wav.display().to_string())?;
    let spec = r.spec();
    let samples: Vec<i16> = r.samples::<i16>().collect::<std::result::Result<_, _>>()?;
    let want = (minutes * 60.0 * spec.sample_rate as f64) as usize * spec.channels as usize;
    let mut w = hound::WavWriter::create(out, spec)?;
    for s in samples.iter().cycle().take(want) {
        w.write_sample(*s)?;
    }
    w.finalize()?;
    Ok(())
}

pub(crate) fn run(args: &SynthArgs, repeats: usize) -> Result<()> {
    let root = crate::validate::project_root();
    let work = root.join("target/hmsynth-bench-synth");
    std::fs::create_dir_all(&work)?;
    let wav = four_minutes(&root)?;
    let audio_s = {
        let r = hound::WavReader::open(&wav)?;
        r.duration() as f64 / r.spec().sample_rate as f64
    };
    let paper_dir = match &args.models {
        Some(d) => d.clone(),
        None => {
            let d = work.join("paper-1-epoch");
            if !d.join("dnn-blstm-bn/manifest.json").exists() {
                eprintln!(
                    "training paper-size bundles for one epoch into {} ...",
                    d.display()
                );
                let mut cfg = SystemConfig::paper();
                cfg.train.schedule.max_epochs = 1;
                cfg.inversion.dnn.train.schedule.max_epochs = 1;
                cfg.inversion.blstm.train.schedule.max_epochs = 1;
                make_bundles(&root, &cfg, false, &d)?;
            }
            d
        }
    };
    let quick_dir = match &args.quick_models {
        Some(d) => d.clone(),
        None => {
            let d = work.join("quick");
            if !d.join("dnn-blstm-bn/manifest.json").exists() {
                eprintln!("training quick bundles into {} ...", d.display());
                make_bundles(&root, &SystemConfig::quick(), true, &d)?;
            }
            d
        }
    };
    let ceiling = hms_bench::measure(
        &hms_bench::CeilingOptions::for_config(&SystemConfig::paper())?,
        crate::blas_threads(),
    )?;
    let peak = ceiling.peak();
    println!(
        "hmsynth synth benchmark: {:.0} s of 44.1 kHz speech ({}), whole `xtask synth` process, median of {} runs; sgemm ceiling {peak:.1} GFLOP/s ({:.1} per thread x {} threads), measured now; CPU {}",
        audio_s,
        wav.display(),
        repeats.max(1),
        ceiling.single_thread(),
        rayon::current_num_threads(),
        crate::experiment::cpu_model()
    );
    println!("| system | size | MFLOP / frame | BLSTM inference | real-time factor | FLOP-bound factor | share |");
    println!("|---|---|---|---|---|---|---|");
    for (size, dir) in [("paper", &paper_dir), ("quick", &quick_dir)] {
        for s in System::ALL {
            let model = dir.join(s.name());
            let b = SystemBundle::load(&model)?;
            let flops = b.flops_per_frame("spk1")?;
            let inference = match b.speaker("spk1")?.inference {
                hms_nets::Inference::Whole => "whole".to_string(),
                hms_nets::Inference::Windows { window, overlap } => {
                    format!("windows {window}/{overlap}")
                }
            };
            let mut times = Vec::new();
            for _ in 0..repeats.max(1) {
                let (t, _) = run_synth(&model, &wav, &work.join("out.csv"))?;
                times.push(t);
            }
            times.sort_by(f64::total_cmp);
            let t = times[times.len() / 2];
            let rtf = audio_s / t;
            let limit = peak * 1e9 / (flops * 100.0);
            println!(
                "| {s} | {size} | {:.2} | {} | {rtf:.0}x | {limit:.0}x | {:.0}% |",
                flops / 1e6,
                if s.is_recurrent() {
                    inference.as_str()
                } else {
                    "-"
                },
                100.0 * rtf / limit
            );
        }
    }
    if !args.no_hour {
        let hour = work.join("hour.wav");
        if !hour.exists() {
            tile_wav(&wav, 60.0, &hour)?;
        }
        let model = paper_dir.join("dnn-blstm-bn");
        let (t, mem) = run_synth(&model, &hour, &work.join("hour.csv"))?;
        println!(
            "one hour of 44.1 kHz speech through paper-size dnn-blstm-bn: {t:.0} s ({:.0}x real time), peak resident memory {:.0} MB",
            3600.0 / t,
            mem as f64 / 1e6
        );
    }
    Ok(())
}
