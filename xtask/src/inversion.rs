//! `cargo xtask train-inversion`: trains the acoustic-to-articulatory inversion model
//! (hms-articulatory) on the parallel audio + EMA recordings of a corpus manifest: the
//! training recordings train, the validation recordings early-stop and choose between the DNN
//! and the BLSTM, the test recordings are scored (RMSE in mm, per-coordinate correlation).
//! Writes the model and a JSON report beside it (`MODEL.json`), both atomically.

use anyhow::{bail, Context, Result};
use hms_articulatory::{
    evaluate, train_inversion, InversionConfig, InversionReport, InversionScores, NetChoice,
    NetKind,
};
use hms_corpus::{load_corpus, LoadConfig, LoadedRecording, Manifest, Split};
use hms_nets::{EpochReport, Monitor};
use hms_track::Track;
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

/// Which inversion network to train.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum, Debug)]
pub(crate) enum Net {
    /// Feed-forward net on stacked frames.
    Dnn,
    /// DNN-BLSTM over the recording.
    Blstm,
    /// Both; keep the lower validation RMSE.
    Best,
}

/// Flags of `train-inversion`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// A corpus manifest whose recordings have `ema` files (default: the simulated corpus
    /// under `target/hmsynth-corpus/`, generated as `experiment` generates it).
    #[arg(long)]
    corpus: Option<PathBuf>,
    /// The model file to write (a JSON report is written beside it, `MODEL.json`).
    #[arg(long)]
    out: PathBuf,
    /// Smaller networks and fewer epochs (and, without --corpus, the 1-minute corpus).
    #[arg(long)]
    quick: bool,
    /// Seed of initialisation and shuffling (and of the simulated corpus).
    #[arg(long, default_value_t = 2016)]
    seed: u64,
    /// Which network to train.
    #[arg(long, value_enum, default_value_t = Net::Best)]
    net: Net,
    /// Maximum epochs per network (default: the recipe's).
    #[arg(long, value_parser = crate::limited::<usize>(&hms_system::limits::EPOCHS))]
    epochs: Option<usize>,
    /// OpenBLAS threads per call (see `experiment --blas-threads`).
    #[arg(long, default_value_t = 1,
          value_parser = crate::limited::<usize>(&hms_system::limits::BLAS_THREADS))]
    blas_threads: usize,
}

/// Prints one line per epoch with RMSEs in mm (the losses it hears are in mm², summed over the
/// 12 coordinates).
struct Progress {
    kinds: Vec<NetKind>,
    current: usize,
    started: bool,
}

impl Monitor for Progress {
    fn on_epoch(&mut self, r: &EpochReport) {
        if r.epoch == 1 && self.started {
            self.current += 1;
        }
        self.started = true;
        let kind = self
            .kinds
            .get(self.current)
            .copied()
            .unwrap_or(NetKind::Dnn);
        println!(
            "  [{kind}] epoch {:>2}: train RMSE {:.3} mm, valid RMSE {:.3} mm (lr {}, {} updates, {:.1} s)",
            r.epoch,
            (r.train_loss / 12.0).sqrt(),
            (r.valid_loss / 12.0).sqrt(),
            r.lr,
            r.updates,
            r.seconds
        );
    }
}

fn pairs<'a>(recs: &[&'a LoadedRecording]) -> Vec<(&'a Track, &'a Track)> {
    recs.iter()
        .filter_map(|r| r.ema.as_ref().map(|e| (&r.speech, e)))
        .collect()
}

fn print_scores(title: &str, s: &InversionScores) {
    println!(
        "{title}: RMSE {:.3} mm, mean correlation {} ({} recordings, {} frames)",
        s.rmse,
        s.mean_correlation
            .map_or("-".to_string(), |r| format!("{r:.3}")),
        s.recordings,
        s.frames
    );
    for c in &s.channels {
        println!(
            "  {:<10} RMSE {:>6.3} mm  r {}",
            c.name,
            c.rmse,
            c.correlation.map_or("-".to_string(), |r| format!("{r:.3}"))
        );
    }
}

pub(crate) fn run(args: &Args) -> Result<()> {
    crate::configure_blas(args.blas_threads);
    let root = crate::validate::project_root();
    let manifest_path = match &args.corpus {
        Some(p) => p.clone(),
        None => crate::experiment::default_corpus(
            &root,
            &crate::experiment::sim_config(args.seed, args.quick),
            crate::simulate::SimVersion::default(),
        )?,
    };
    let manifest = Manifest::load(&manifest_path)?;
    let cache = manifest_path
        .parent()
        .map(|p| p.join(".cache"))
        .unwrap_or_else(|| root.join("target/hmsynth-cache"));
    let side = args.out.with_extension("json");
    crate::guard::Guard::new()
        .reads_corpus("--corpus", &manifest_path, &manifest, &cache)?
        .writes("--out", &args.out)?
        .writes("the report beside --out", &side)?
        .check()?;
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let load = LoadConfig {
        cache_dir: Some(cache),
        ..LoadConfig::default()
    };
    let t0 = Instant::now();
    let corpus = load_corpus(&manifest, &load)?;
    let by = |split: Split| -> Vec<&LoadedRecording> {
        corpus.iter().filter(|r| r.split == split).collect()
    };
    let (train_r, valid_r, test_r) = (by(Split::Train), by(Split::Valid), by(Split::Test));
    let without: Vec<&str> = corpus
        .iter()
        .filter(|r| r.ema.is_none())
        .map(|r| r.id.as_str())
        .collect();
    if !without.is_empty() {
        println!(
            "{} recording(s) without EMA are left out: {}",
            without.len(),
            without.join(", ")
        );
    }
    let (tr, va, te) = (pairs(&train_r), pairs(&valid_r), pairs(&test_r));
    if tr.is_empty() {
        bail!(
            "{}: no training recording has an `ema` file; inversion needs parallel audio + EMA",
            manifest_path.display()
        );
    }
    println!(
        "corpus {} ({}): {} train / {} valid / {} test recordings with EMA, loaded in {:.1} s",
        manifest.name,
        manifest_path.display(),
        tr.len(),
        va.len(),
        te.len(),
        t0.elapsed().as_secs_f64()
    );
    let mut cfg = if args.quick {
        InversionConfig::quick()
    } else {
        InversionConfig::paper()
    };
    cfg.frontend = load.frontend;
    cfg.seed = args.seed;
    cfg.choice = match args.net {
        Net::Dnn => NetChoice::Dnn,
        Net::Blstm => NetChoice::Blstm,
        Net::Best => NetChoice::Best,
    };
    if let Some(e) = args.epochs {
        cfg.dnn.train.schedule.max_epochs = e;
        cfg.blstm.train.schedule.max_epochs = e;
    }
    if va.is_empty() && cfg.choice == NetChoice::Best {
        println!("no validation recordings with EMA: training the DNN only");
        cfg.choice = NetChoice::Dnn;
    }
    cfg.check()?;
    let mut progress = Progress {
        kinds: cfg.candidates(),
        current: 0,
        started: false,
    };
    let t1 = Instant::now();
    let (model, report) = train_inversion(&tr, &va, &cfg, &mut progress)?;
    let train_seconds = t1.elapsed().as_secs_f64();
    summarise(&report);
    let test = if te.is_empty() {
        println!("no test recordings with EMA: nothing to score");
        None
    } else {
        let s = evaluate(&model, &te)?;
        print_scores(&format!("test ({})", report.chosen), &s);
        Some(s)
    };
    model
        .save(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    let doc = json!({
        "corpus": manifest_path, "corpus_name": manifest.name, "seed": args.seed, "quick": args.quick,
        "config": cfg, "report": report, "test": test, "train_seconds": train_seconds,
        "model": args.out, "tool": format!("hmsynth {}", env!("CARGO_PKG_VERSION")),
    });
    let text = serde_json::to_vec_pretty(&doc)?;
    hms_track::write_atomic(&side, |w| std::io::Write::write_all(w, &text))?;
    println!(
        "model ({}) -> {}, report -> {} (training {:.0} s)",
        report.chosen,
        args.out.display(),
        side.display(),
        train_seconds
    );
    Ok(())
}

fn summarise(report: &InversionReport) {
    for c in &report.candidates {
        println!(
            "{}: {} parameters, best epoch {} of {}, {:.0} s",
            c.kind,
            c.params,
            c.train.best_epoch,
            c.train.epochs.len(),
            c.seconds
        );
        print_scores(&format!("validation ({})", c.kind), &c.valid);
    }
    println!("chosen: {} (lower validation RMSE)", report.chosen);
}
