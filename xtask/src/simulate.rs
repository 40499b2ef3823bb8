//! `cargo xtask simulate`: write the simulated talker corpus; `cargo xtask corpus-stats`:
//! load a corpus (timing the first and the cached load) and measure how much of the head
//! motion a linear map from the speech features explains, frame-wise and with +-1 s context.

use anyhow::Result;
use hms_cca::{global_cca, local_cca, LocalCcaConfig};
use hms_corpus::{load_corpus, LoadConfig, Manifest, Split};
use hms_sim::{simulate_with, SimConfig, SimMocap, SimOptions, SimTalkers};
use hms_system::limits;
use ndarray::s;
use std::path::PathBuf;
use std::time::Instant;

// The simulator's limits live in hms-sim (hms-system's table does not depend on it); these
// entries read them there, in the same form as the table's.

/// Speakers of the simulated corpus.
const SIM_SPEAKERS: limits::Limit = limits::Limit::count("speakers", 1, hms_sim::SIM_MAX_COUNT, "");

/// Recordings per speaker of the simulated corpus (train, valid and test need 3).
const SIM_RECORDINGS: limits::Limit =
    limits::Limit::count("recordings", 3, hms_sim::SIM_MAX_COUNT, "per speaker");

/// Minutes per recording of the simulated corpus.
const SIM_MINUTES: limits::Limit =
    limits::Limit::real("minutes", 0.1, hms_sim::SIM_MAX_MINUTES, "minutes");

/// Head-motion files of the simulated corpus.
#[derive(Clone, Copy, clap::ValueEnum)]
pub(crate) enum Mocap {
    /// C3D with 4 head markers.
    C3d,
    /// A full-body-style BVH skeleton (Hips, Spine, Neck, Head).
    Bvh,
    /// Both (manifest.toml: C3D, manifest_bvh.toml: BVH).
    Both,
    /// An SMPL-X .npz archive (BEAT2's layout, Y up), read by manifest.toml.
    Smplx,
}

/// Which simulated talkers a corpus has (`--sim-version`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum SimVersion {
    /// The first talkers (the corpus of the results before the calibration).
    #[value(name = "1")]
    V1,
    /// Talkers calibrated against a real one (docs/CORPUS.md).
    #[default]
    #[value(name = "2")]
    V2,
}

impl SimVersion {
    /// The simulator's talkers of this version.
    pub(crate) fn talkers(self) -> SimTalkers {
        match self {
            SimVersion::V1 => SimTalkers::V1,
            SimVersion::V2 => SimTalkers::V2,
        }
    }

    /// Its number, as the flag takes it.
    pub(crate) fn number(self) -> u32 {
        match self {
            SimVersion::V1 => 1,
            SimVersion::V2 => 2,
        }
    }
}

/// Flags of `simulate`.
#[derive(clap::Args)]
pub(crate) struct SimArgs {
    /// Output folder (created; written complete or not at all).
    #[arg(long)]
    out: PathBuf,
    /// Head-motion files to write.
    #[arg(long, value_enum, default_value = "c3d")]
    mocap: Mocap,
    /// Replace an existing non-empty output folder.
    #[arg(long)]
    force: bool,
    /// The talkers' model of head motion: 2, calibrated against a real talker (the default;
    /// docs/CORPUS.md), or 1, the first talkers (to reproduce results made before).
    #[arg(long, value_enum, default_value = "2")]
    sim_version: SimVersion,
    /// Seed.
    #[arg(long, default_value_t = 2016)]
    seed: u64,
    /// Speakers (1..=100).
    #[arg(long, default_value_t = 3, value_parser = crate::limited::<usize>(&SIM_SPEAKERS))]
    speakers: usize,
    /// Recordings per speaker (3..=100; the last is test, the one before validation).
    #[arg(long, default_value_t = 4, value_parser = crate::limited::<usize>(&SIM_RECORDINGS))]
    recordings: usize,
    /// Minutes per recording (0.1 to 30).
    #[arg(long, default_value_t = 4.0, value_parser = crate::limited::<f64>(&SIM_MINUTES))]
    minutes: f64,
}

pub(crate) fn run_simulate(a: &SimArgs) -> Result<()> {
    crate::guard::Guard::new()
        .writes_folder("--out", &a.out)?
        .check()?;
    let t0 = Instant::now();
    let cfg = SimConfig {
        seed: a.seed,
        speakers: a.speakers,
        recordings: a.recordings,
        minutes: a.minutes,
    };
    let opts = SimOptions {
        mocap: match a.mocap {
            Mocap::C3d => SimMocap::C3d,
            Mocap::Bvh => SimMocap::Bvh,
            Mocap::Both => SimMocap::Both,
            Mocap::Smplx => SimMocap::Smplx,
        },
        force: a.force,
        talkers: a.sim_version.talkers(),
    };
    let rep = simulate_with(&a.out, &cfg, &opts)?;
    println!(
        "wrote {} recordings ({} speakers x {} x {} min) in {:.1} s; manifest {}{}",
        rep.recordings.len(),
        a.speakers,
        a.recordings,
        a.minutes,
        t0.elapsed().as_secs_f64(),
        rep.manifest.display(),
        rep.bvh_manifest
            .map(|m| format!(", BVH manifest {}", m.display()))
            .unwrap_or_default()
    );
    Ok(())
}

/// Flags of `corpus-stats`.
#[derive(clap::Args)]
pub(crate) struct StatsArgs {
    /// The corpus manifest.
    #[arg(long)]
    manifest: PathBuf,
    /// Feature cache folder (default: `.cache` beside the manifest).
    #[arg(long)]
    cache: Option<PathBuf>,
}

pub(crate) fn run_stats(a: &StatsArgs) -> Result<()> {
    let m = Manifest::load(&a.manifest)?;
    for w in &m.warnings {
        eprintln!("warning: {}: {w}", a.manifest.display());
    }
    let cache = a.cache.clone().unwrap_or_else(|| {
        a.manifest
            .parent()
            .map(|p| p.join(".cache"))
            .unwrap_or_default()
    });
    let cfg = LoadConfig {
        cache_dir: Some(cache.clone()),
        ..LoadConfig::default()
    };
    let t0 = Instant::now();
    let corpus = load_corpus(&m, &cfg)?;
    let first = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let _ = load_corpus(&m, &cfg)?;
    let second = t1.elapsed().as_secs_f64();
    let frames: usize = corpus.iter().map(|r| r.head.n_frames()).sum();
    println!(
        "{}: {} recordings, {} frames; load {:.2} s ({}), again {:.2} s (cache {})",
        m.name,
        corpus.len(),
        frames,
        first,
        if corpus
            .iter()
            .all(|r| r.speech_source == hms_corpus::Source::Cached)
        {
            "from cache"
        } else {
            "computed"
        },
        second,
        cache.display()
    );
    let reports: Vec<_> = corpus
        .iter()
        .filter_map(|r| r.ema_report.as_ref().map(|e| (r, e)))
        .collect();
    if !reports.is_empty() {
        let filled: usize = reports.iter().map(|(_, e)| e.filled_samples()).sum();
        let breaks: usize = reports.iter().map(|(_, e)| e.break_frames).sum();
        let (worst, longest) = reports
            .iter()
            .map(|(r, e)| (r.id.as_str(), e.longest_gap()))
            .fold(("-", 0.0f64), |a, b| if b.1 > a.1 { b } else { a });
        println!(
            "measured EMA: {} recordings, {breaks} break frames in the sources, {filled} samples filled over all channels, longest filled gap {longest:.3} s ({worst})",
            reports.len()
        );
    }
    println!("| speaker | frame-wise linear: local CCA (global) | +-1 s context linear: local CCA (global) |");
    println!("|---|---|---|");
    for spk in m.speakers() {
        let pick = |split: Split| {
            corpus
                .iter()
                .filter(|r| r.speaker == spk && r.split == split)
                .collect::<Vec<_>>()
        };
        let (train, test) = (pick(Split::Train), pick(Split::Test));
        let pairs: Vec<(&hms_track::Track, &hms_track::Track)> =
            train.iter().map(|r| (&r.speech, &r.head)).collect();
        let mut cells = Vec::new();
        // The experiment's linear baselines (ridge on z-normalised acoustic features):
        // frame-wise, and +-1 s of context every 100 ms.
        for reach in [0, 100] {
            let map = hms_system::LinearMap::fit(&pairs, reach, 10)?;
            let mut scores = Vec::new();
            for r in &test {
                let pred = map.predict(&r.speech)?;
                let orig = r.head.data().slice(s![.., ..3]).to_owned();
                let g = global_cca(&orig, &pred)?;
                let l = local_cca(&orig, &pred, &g, &LocalCcaConfig::default())?;
                scores.push((l.score, g.mean()));
            }
            let n = scores.len().max(1) as f64;
            cells.push(format!(
                "{:.3} ({:.3})",
                scores.iter().map(|s| s.0).sum::<f64>() / n,
                scores.iter().map(|s| s.1).sum::<f64>() / n
            ));
        }
        println!("| {spk} | {} | {} |", cells[0], cells[1]);
    }
    Ok(())
}
