//! `cargo xtask experiment <system|all>`: the paper's systems end to end through
//! `hms-system`: corpus -> features -> (bottleneck net) -> stacking -> speaker-dependent
//! networks -> synthesis of the test recordings -> post-processing -> global and local CCA,
//! with the untrained controls and the linear baselines scored alike.
//!
//! Without `--corpus` the built-in simulated corpus is used (generated once under
//! `target/hmsynth-corpus/`). `--quick` is the quick recipe on a small corpus. Results go to
//! `OUT/`: `results.json`, the trained systems under `models/<system>/`, the synthesised
//! test motion under `motion/`, and resumable steps under `steps/` (rerun the same command
//! after an interruption and it continues after the last completed step).

use crate::progress::{steps_dir, Mode, RunHooks};
use anyhow::{bail, Context, Result};
use hms_corpus::{load_corpus, simulate, LoadConfig, Manifest, SimConfig};
use hms_nets::LrHalving;
use hms_system::{
    check_baseline, check_baseline_settings, run_experiment, Baseline, EmaInput, Entry,
    ExperimentInput, Results, System, SystemConfig, SystemError,
};
use hms_track::Track;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Flags of `experiment`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// The system to run (dnn, dnn-bn, dnn-blstm, dnn-blstm-bn), or `all` for the four (the
    /// bottleneck net is then trained once and shared by dnn-bn and dnn-blstm-bn).
    system: String,
    /// A corpus manifest (default: the simulated corpus).
    #[arg(long)]
    corpus: Option<PathBuf>,
    /// Results folder (default: `target/hmsynth-results/SYSTEM`, with `-quick` for --quick).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Seed of initialisation and shuffling (and of the simulated corpus).
    #[arg(long, default_value_t = 2016)]
    seed: u64,
    /// Maximum epochs (default: the recipe's; 25 for the paper's).
    #[arg(long)]
    epochs: Option<usize>,
    /// BLSTM cells per direction (default: the recipe's; 256 for the paper's, 32 for quick).
    #[arg(long)]
    cells: Option<usize>,
    /// The quick recipe (layers of 128, 32 cells, a short schedule) on a small simulated
    /// corpus: a smoke run that learns, in about a minute.
    #[arg(long)]
    quick: bool,
    /// The training recipe: `paper` (the default, for reproduction) or `best` (the
    /// bottleneck taps 5 frames apart; frame-wise nets with the paper's SGD, BLSTM nets with
    /// Adam at lr 0.0003, clipping, forget-gate bias 1, longer patience: chosen on the
    /// validation recordings, docs/RESULTS.md). Ignored with --quick. The recipe flags below
    /// change every network's recipe.
    #[arg(long, default_value = "paper")]
    recipe: String,
    /// Optimiser: `sgd` (SGD with the schedule's momentum, the paper's) or `adam`.
    #[arg(long)]
    optimizer: Option<String>,
    /// Initial learning rate.
    #[arg(long)]
    lr: Option<f64>,
    /// Clip each update's gradient to this global L2 norm.
    #[arg(long)]
    clip_norm: Option<f64>,
    /// Initial forget-gate bias of the BLSTM layers.
    #[arg(long, allow_negative_numbers = true)]
    forget_bias: Option<f64>,
    /// Early-stopping patience in epochs.
    #[arg(long)]
    patience: Option<usize>,
    /// The BLSTM nets alone train for exactly N epochs and keep the last (no early stopping);
    /// the frame-wise nets and the bottleneck net keep their schedule (and stored steps).
    #[arg(long)]
    blstm_fixed_epochs: Option<usize>,
    /// What every network keeps: `best` (its best-validated epoch, with early stopping; the
    /// paper's), `last` (the last of its --epochs epochs: a fixed schedule, no early
    /// stopping, validation still measured and reported) or `common` (the speaker networks
    /// of each system all at one epoch: the one with the lowest validation loss averaged
    /// over the speakers in a first, early-stopped pass, then trained again for that many
    /// epochs; the bottleneck net keeps its best).
    #[arg(long, value_parser = ["best", "last", "common"])]
    keep: Option<String>,
    /// Speaker networks learn the residual of the +-1 s linear map (the baseline's ridge map,
    /// fitted per speaker on the training recordings), which is added to their outputs and
    /// saved with the model: `on` or `off` (the recipe's; the paper's is off).
    #[arg(long, value_parser = ["on", "off"])]
    linear_base: Option<String>,
    /// Speaker networks start from a pooled network, trained first with the same recipe on
    /// all speakers' training recordings (each normalised as its own speaker net sees it) and
    /// early-stopped on all their validation recordings: `on` or `off` (the recipe's; the
    /// paper's is off: each speaker net from a random start).
    #[arg(long, value_parser = ["on", "off"])]
    pooled_init: Option<String>,
    /// What the speaker networks are trained to predict: `all` (the paper's 9 columns,
    /// pitch, yaw, roll and their first and second deltas) or `angles` (pitch, yaw, roll).
    #[arg(long, value_parser = ["all", "angles"])]
    targets: Option<String>,
    /// What the speaker networks' early stopping watches on the validation recordings:
    /// `loss` (the paper's), `angle-loss` (the loss of the pitch, yaw and roll columns alone)
    /// or `local-cca` (their local CCA after post-processing, the score the systems are
    /// compared by).
    #[arg(long, value_parser = ["loss", "angle-loss", "local-cca"])]
    select: Option<String>,
    /// Standard deviation of Gaussian noise added to the BLSTM speaker nets' training inputs
    /// (z-normalised, so in standard deviations; a regulariser). Only the recurrent recipe
    /// gets it: the frame-wise nets keep none.
    #[arg(long)]
    input_noise: Option<f64>,
    /// Polyak averaging of the BLSTM speaker nets' parameters: the decay per update of the
    /// moving average that is validated and kept (for example 0.99). The decay is ramped in
    /// as `min(D, (1 + n) / (10 + n))` at update n, so it reaches D only after
    /// (10 D - 1) / (1 - D) updates (890 for 0.99); until then the average is held mostly by
    /// about the last tenth of the updates. Only the recurrent recipe gets it.
    #[arg(long)]
    weight_average: Option<f64>,
    /// BLSTM windows per update (the paper: 1).
    #[arg(long)]
    batch_windows: Option<usize>,
    /// Frames between the stacked bottleneck taps (the paper: 1, 41 contiguous frames; 5
    /// spreads the same 41 taps over +-100 frames).
    #[arg(long)]
    bn_stack_step: Option<usize>,
    /// The two readings of "halved after 10 epochs": once (the default) or every-epoch.
    #[arg(long, value_parser = parse_halving)]
    lr_halving: Option<LrHalving>,
    /// Articulatory inputs: `inversion` (EMA estimated from the audio by an inversion model
    /// trained on the training recordings' measured EMA, 52 columns, the paper's input),
    /// `truth` (the corpus's measured EMA, 52 columns; such systems cannot synthesise from new
    /// speech) or `none` (28 acoustic columns). Default: inversion when every recording has
    /// EMA, else none.
    #[arg(long)]
    ema: Option<String>,
    /// Skip the untrained controls and the linear baselines.
    #[arg(long)]
    no_comparisons: bool,
    /// Diagnose every speaker network: gradient norms per layer and epoch, its losses beside
    /// a linear map's, saturation of its tanh layers, its BLSTM forget gates (in results.json
    /// and results.md).
    #[arg(long)]
    diagnose: bool,
    /// Regression guard: a baseline JSON file (e.g. `fixtures/experiment/cca_baseline.json`),
    /// checked against the settings before training; fail if a mean CCA score falls more
    /// than its tolerance below the baseline's.
    #[arg(long)]
    baseline: Option<PathBuf>,
    /// Write this run's mean scores as a new baseline file (to renew
    /// `fixtures/experiment/cca_baseline.json` after a deliberate change of the pipeline).
    #[arg(long)]
    write_baseline: Option<PathBuf>,
    /// The tolerance recorded by --write-baseline.
    #[arg(long, default_value_t = 0.01)]
    tolerance: f64,
    /// Replace the results in OUT of a run with other settings (without it, such a folder is
    /// refused; its stored steps are kept and reused where they match).
    #[arg(long)]
    force: bool,
    /// The folder of stored steps (default OUT/steps); several runs may share one, so that a
    /// step they have in common (the inversion model, say) is trained once.
    #[arg(long)]
    steps: Option<PathBuf>,
    /// Ignore stored steps in OUT/steps (train everything again).
    #[arg(long)]
    fresh: bool,
    /// No progress output (errors and the final summary only).
    #[arg(long)]
    quiet: bool,
    /// OpenBLAS threads per call: 1 (default) makes BLAS single-threaded and lets hms-nets
    /// split the large GEMMs over rayon's threads itself; 0 keeps OpenBLAS's own threading.
    #[arg(long, default_value_t = 1)]
    blas_threads: usize,
    /// Jobs (the bottleneck net; each system with its pooled and speaker nets) run at once,
    /// at most one per thread: 2 (default) lets a thread that waits at one network's split
    /// product work on another job's; 1 runs them one after the other. The results are the
    /// same bits either way.
    /// With --blas-threads other than 1 the jobs run one at a time (BLAS threads each
    /// product then, and two jobs would only oversubscribe the cores).
    #[arg(long, default_value_t = 2)]
    jobs_at_once: usize,
    /// Measure the machine's sgemm ceiling (about 1 s, before training) and report the
    /// training's FLOP-bound limit at it; off by default, so that a run probes nothing.
    #[arg(long)]
    measure: bool,
}

fn parse_halving(s: &str) -> std::result::Result<LrHalving, String> {
    s.parse()
}

/// The simulated corpus of the given size, generated once under `target/hmsynth-corpus/`.
pub(crate) fn default_corpus(root: &Path, cfg: &SimConfig) -> Result<PathBuf> {
    let dir = root.join("target/hmsynth-corpus").join(format!(
        "seed{}-{}x{}x{}min",
        cfg.seed, cfg.speakers, cfg.recordings, cfg.minutes
    ));
    let manifest = dir.join("manifest.toml");
    if !manifest.exists() {
        eprintln!("generating the simulated corpus into {} ...", dir.display());
        simulate(&dir, cfg)?;
    }
    Ok(manifest)
}

/// The simulated corpus of a run: 3 speakers x 4 recordings (2 train, 1 valid, 1 test) of 4
/// minutes, or of 1 minute for `--quick`.
pub(crate) fn sim_config(seed: u64, quick: bool) -> SimConfig {
    SimConfig {
        seed,
        minutes: if quick { 1.0 } else { 4.0 },
        ..SimConfig::default()
    }
}

/// The systems named on the command line.
pub(crate) fn parse_systems(s: &str) -> Result<Vec<System>> {
    if s == "all" {
        return Ok(System::ALL.to_vec());
    }
    Ok(vec![s.parse::<System>().map_err(|_| {
        anyhow::anyhow!("unknown system {s:?}: use dnn, dnn-bn, dnn-blstm, dnn-blstm-bn or all")
    })?])
}

/// The configuration the flags ask for.
fn config(args: &Args, has_ema: bool) -> Result<SystemConfig> {
    let mut cfg = match (args.quick, args.recipe.as_str()) {
        (true, _) => SystemConfig::quick(),
        (false, "paper") => SystemConfig::paper(),
        (false, "best") => SystemConfig::best(),
        (false, other) => bail!("--recipe {other:?} is not one of paper, best"),
    };
    cfg.set_seed(args.seed);
    let base = cfg.clone();
    if let (Some("last"), Some(p)) = (args.keep.as_deref(), args.patience) {
        bail!("--keep last runs every epoch of --epochs: it takes no --patience (got {p})");
    }
    if args.epochs == Some(0) {
        bail!("--epochs 0 trains nothing; the untrained controls are scored in every run (use --epochs 1 or more)");
    }
    if let Some(c) = args.cells {
        cfg.cells = c;
    }
    let optimizer = match args.optimizer.as_deref() {
        None => None,
        Some("sgd") => Some(hms_nets::Optimizer::SgdMomentum),
        Some("adam") => Some(hms_nets::Optimizer::adam()),
        Some(o) => bail!("--optimizer {o:?} is not one of sgd, adam"),
    };
    // A recipe flag changes the recipe of every network (the frame-wise and, where it has
    // its own, the recurrent one).
    for t in cfg.trains_mut() {
        if let Some(e) = args.epochs {
            t.schedule.max_epochs = e;
        }
        if let Some(h) = args.lr_halving {
            t.schedule.halving = h;
        }
        if let Some(o) = optimizer {
            t.optimizer = o;
        }
        if let Some(lr) = args.lr {
            t.schedule.lr = lr;
        }
        if args.clip_norm.is_some() {
            t.clip_norm = args.clip_norm;
        }
        if let Some(p) = args.patience {
            t.patience = Some(p);
        }
        if let Some(b) = args.batch_windows {
            t.batch_windows = b;
        }
        if args.keep.as_deref() == Some("last") {
            t.keep_last = true;
            t.patience = None;
        }
    }
    // The BLSTM-only settings go into the recurrent recipe, made from the frame-wise one if
    // the recipe has none. Noise 0 on such a recipe changes nothing (and so leaves the recipe
    // and its stored steps as they are).
    let train = cfg.train;
    if let Some(sd) = args.input_noise {
        if sd != 0.0 || cfg.recurrent_train.is_some() {
            cfg.recurrent_train.get_or_insert(train).input_noise = sd;
        }
    }
    if let Some(d) = args.weight_average {
        cfg.recurrent_train.get_or_insert(train).weight_average = Some(d);
    }
    if let Some(n) = args.blstm_fixed_epochs {
        if n == 0 {
            bail!("--blstm-fixed-epochs 0 trains nothing (use 1 or more)");
        }
        let r = cfg.recurrent_train.get_or_insert(train);
        r.schedule.max_epochs = n;
        r.keep_last = true;
        r.patience = None;
    }
    if args.forget_bias.is_some() {
        cfg.forget_bias = args.forget_bias;
    }
    if let Some(l) = args.linear_base.as_deref() {
        cfg.linear_base = l == "on";
    }
    if let Some(p) = args.pooled_init.as_deref() {
        cfg.pooled_init = p == "on";
    }
    if let Some(t) = args.targets.as_deref() {
        cfg.angle_targets = t == "angles";
    }
    if let Some(t) = args.select.as_deref() {
        cfg.select_on_local_cca = t == "local-cca";
        cfg.select_on_angle_loss = t == "angle-loss";
    }
    if let Some(k) = args.keep.as_deref() {
        cfg.common_epoch = k == "common";
    }
    if let Some(st) = args.bn_stack_step {
        cfg.bottleneck.stack_step = st;
    }
    cfg.ema = match args.ema.as_deref() {
        None if has_ema => EmaInput::Inversion,
        None | Some("none") => EmaInput::None,
        Some("truth") if has_ema => EmaInput::Truth,
        Some("inversion") if has_ema => EmaInput::Inversion,
        Some(e @ ("truth" | "inversion")) => {
            bail!("--ema {e}: the corpus has recordings without an EMA track (use --ema none)")
        }
        Some(other) => bail!("--ema {other:?} is not one of inversion, truth, none"),
    };
    if cfg.train != base.train
        || cfg.recurrent_train != base.recurrent_train
        || cfg.cells != base.cells
        || cfg.forget_bias != base.forget_bias
        || cfg.linear_base != base.linear_base
        || cfg.angle_targets != base.angle_targets
        || cfg.select_on_local_cca != base.select_on_local_cca
        || cfg.select_on_angle_loss != base.select_on_angle_loss
        || cfg.common_epoch != base.common_epoch
        || cfg.pooled_init != base.pooled_init
        || cfg.bottleneck != base.bottleneck
    {
        cfg.recipe = hms_system::Recipe::Custom;
    }
    cfg.check()?;
    Ok(cfg)
}

fn sha256_file(p: &Path) -> Result<String> {
    let bytes = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
    Ok(Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

fn read_baseline(p: &Path) -> Result<Baseline> {
    let text = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
    serde_json::from_slice(&text).with_context(|| format!("{}: not a baseline file", p.display()))
}

/// The CPU model from /proc/cpuinfo, for the results' environment.
pub(crate) fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

/// One table row per entry: the paper's four scores.
pub(crate) fn summary_table(results: &Results) -> String {
    let mut s = String::from(
        "| entry | global CCA | after post | local CCA | after post |\n|---|---|---|---|---|\n",
    );
    let row = |e: &Entry| {
        format!(
            "| {} | {:.3} | {:.3} | {:.3} | {:.3} |\n",
            e.name,
            e.mean.global_cca,
            e.mean.global_cca_post,
            e.mean.local_cca,
            e.mean.local_cca_post
        )
    };
    for e in results.entries() {
        s.push_str(&row(e));
    }
    s
}

pub(crate) fn run(args: &Args) -> Result<()> {
    crate::configure_blas(args.blas_threads);
    let t_start = Instant::now();
    let root = crate::validate::project_root();
    let systems = parse_systems(&args.system)?;
    let manifest_path = match &args.corpus {
        Some(p) => p.clone(),
        None => default_corpus(&root, &sim_config(args.seed, args.quick))?,
    };
    let manifest = Manifest::load(&manifest_path)?;
    let has_ema = manifest.recordings.iter().all(|r| r.ema.is_some());
    let cfg = config(args, has_ema)?;
    let baseline = match &args.baseline {
        Some(p) => {
            let b = read_baseline(p)?;
            check_baseline_settings(&cfg, &manifest.name, &b)
                .with_context(|| format!("baseline {}", p.display()))?;
            Some((p.clone(), b))
        }
        None => None,
    };
    let name = if systems.len() == 1 {
        systems[0].to_string()
    } else {
        "all".to_string()
    };
    let out = args.out.clone().unwrap_or_else(|| {
        root.join("target/hmsynth-results").join(if args.quick {
            format!("{name}-quick")
        } else {
            name.clone()
        })
    });
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mode = Mode::detect(args.quiet);
    let steps = args.steps.clone().unwrap_or_else(|| steps_dir(&out));
    if args.fresh {
        let _ = std::fs::remove_dir_all(&steps);
    }
    let mut hooks = RunHooks::new(mode, Some(steps.clone()));
    if let Ok(text) = std::fs::read(out.join("results.json")) {
        let differs = match Results::from_json(&text) {
            Ok(old) => {
                let old_systems: Vec<System> = old
                    .systems
                    .iter()
                    .filter_map(|e| match e.kind {
                        hms_system::EntryKind::System(s) => Some(s),
                        _ => None,
                    })
                    .collect();
                let mut what = Vec::new();
                if old.corpus.name != manifest.name {
                    what.push(format!(
                        "corpus {} (now {})",
                        old.corpus.name, manifest.name
                    ));
                }
                if old_systems != systems {
                    let n: Vec<&str> = old_systems.iter().map(|s| s.name()).collect();
                    what.push(format!("systems {}", n.join(", ")));
                }
                if old.config != cfg {
                    what.push("other settings".into());
                }
                what
            }
            Err(e) => vec![format!("unreadable results ({e})")],
        };
        if !differs.is_empty() {
            if !args.force {
                bail!(
                    "{} holds the results of another run ({}); choose another --out, or add --force to replace them (stored steps that match are reused either way)",
                    out.display(),
                    differs.join("; ")
                );
            }
            for d in ["models", "motion", "plots", "results.json", "results.md"] {
                let p = out.join(d);
                let r = if p.is_dir() {
                    std::fs::remove_dir_all(&p)
                } else {
                    std::fs::remove_file(&p)
                };
                if let Err(e) = r {
                    if e.kind() != std::io::ErrorKind::NotFound {
                        return Err(e).with_context(|| format!("removing {}", p.display()));
                    }
                }
            }
            hooks.line(&format!(
                "replacing the results of another run in {} ({})",
                out.display(),
                differs.join("; ")
            ));
        }
    }
    hooks.line(&format!(
        "experiment {name}: corpus {} ({} recordings, {}), recipe {}, results in {}",
        manifest.name,
        manifest.recordings.len(),
        manifest_path.display(),
        cfg.recipe,
        out.display()
    ));
    let t_load = Instant::now();
    let cache = manifest_path
        .parent()
        .map(|p| p.join(".cache"))
        .unwrap_or_else(|| root.join("target/hmsynth-cache"));
    let corpus = load_corpus(
        &manifest,
        &LoadConfig {
            frontend: cfg.frontend,
            cache_dir: Some(cache),
            ..LoadConfig::default()
        },
    )?;
    let load_seconds = t_load.elapsed().as_secs_f64();
    hooks.line(&format!(
        "loaded {} recordings in {load_seconds:.1} s (speech {} columns{})",
        corpus.len(),
        corpus.first().map_or(0, |r| r.speech.n_dims()),
        if cfg.ema == EmaInput::Truth {
            " + 12 measured EMA"
        } else {
            ""
        }
    ));
    let manifest_sha = sha256_file(&manifest_path)?;
    let input = ExperimentInput {
        corpus: &corpus,
        corpus_name: &manifest.name,
        manifest_sha256: Some(&manifest_sha),
        systems: &systems,
        config: &cfg,
        comparisons: !args.no_comparisons,
        diagnose: args.diagnose,
        jobs_at_once: args.jobs_at_once,
    };
    // The machine's sgemm ceiling, only if asked: one quick probe on the paper's large
    // products, before training.
    let ceiling = if args.measure {
        let opts = hms_bench::CeilingOptions::quick_for(&SystemConfig::paper())?;
        Some(hms_bench::measure(&opts, crate::blas_threads())?)
    } else {
        None
    };
    let exp = match run_experiment(&input, &mut hooks) {
        Ok(e) => e,
        Err(SystemError::Cancelled { stage }) => {
            hooks.clear();
            eprintln!(
                "interrupted during {stage}. The steps completed so far are stored in {}; run the same command again to continue after them.",
                steps.display()
            );
            std::process::exit(130);
        }
        Err(e) => return Err(e.into()),
    };
    hooks.clear();
    let mut results = exp.results;
    if let Some(c) = &ceiling {
        let peak = c.peak();
        results.timings.sgemm_gflops = Some(peak);
        results.timings.flop_limit_seconds = Some(results.timings.training_flops / (peak * 1e9));
        results.environment.insert(
            "sgemm_ceiling".into(),
            format!(
                "{:.1} GFLOP/s before the run ({:.1} per thread x {} threads; OpenBLAS's own threading {:.1})",
                peak,
                c.single_thread(),
                c.threads,
                c.blas_threaded()
            ),
        );
    }
    results
        .timings
        .phases
        .insert("loading".into(), load_seconds);
    let env = &mut results.environment;
    env.insert("hmsynth".into(), env!("CARGO_PKG_VERSION").into());
    env.insert("cpu".into(), cpu_model());
    env.insert(
        "rayon_threads".into(),
        rayon::current_num_threads().to_string(),
    );
    env.insert("blas_threads".into(), hms_blas::num_threads().to_string());
    env.insert("blas_backend".into(), hms_blas::backend_name().into());
    env.insert("blas_core".into(), hms_blas::core_name());
    env.insert(
        "gemm_split_by_hms_nets".into(),
        hms_nets::single_threaded_blas().to_string(),
    );
    env.insert(
        "command".into(),
        std::env::args().collect::<Vec<_>>().join(" "),
    );
    if !hooks.reused.is_empty() {
        env.insert("reused_steps".into(), hooks.reused.join(", "));
    }
    // Outputs: models, motion, then results.json last (its presence means a complete run).
    for b in &exp.bundles {
        let dir = out.join("models").join(b.system().name());
        b.save(&dir)
            .with_context(|| format!("writing {}", dir.display()))?;
    }
    write_motion(&out, &exp.motion, &systems)?;
    results.timings.total_seconds = t_start.elapsed().as_secs_f64();
    let path = out.join("results.json");
    let text = serde_json::to_vec_pretty(&results)?;
    hms_track::write_atomic(&path, |w| std::io::Write::write_all(w, &text))?;
    let report = crate::report::write(&out, &results, false)?;
    println!("{}", summary_table(&results));
    println!("report: {}", report.display());
    println!(
        "{name}: results in {} (models in {}, {:.0} s)",
        path.display(),
        out.join("models").display(),
        results.timings.total_seconds
    );
    if let Some(p) = &args.write_baseline {
        let b = Baseline {
            what: "CCA regression baseline: mean scores over the speakers of cargo xtask experiment all --quick (the four systems of Haag & Shimodaira 2016) on the simulated quick corpus, and of their untrained controls".into(),
            source: format!(
                "hmsynth xtask experiment (this repository) {}, measured on {} with {}",
                env!("CARGO_PKG_VERSION"),
                cpu_model(),
                hms_blas::backend_name()
            ),
            renew: "cargo xtask experiment all --quick --out DIR --write-baseline fixtures/experiment/cca_baseline.json; renew only for a deliberate change of the pipeline and say so in the commit".into(),
            tolerance: args.tolerance,
            tolerance_why: "see fixtures/README.md: a run fails if a mean score falls more than this below the baseline".into(),
            corpus: results.corpus.name.clone(),
            config: results.config.clone(),
            systems: results.systems.iter().map(|e| (e.name.clone(), e.mean)).collect(),
            controls: results
                .controls
                .iter()
                .filter_map(|e| match e.kind {
                    hms_system::EntryKind::Untrained(s) => Some((s.to_string(), e.mean)),
                    _ => None,
                })
                .collect(),
        };
        let text = serde_json::to_vec_pretty(&b)?;
        hms_track::write_atomic(p, |w| std::io::Write::write_all(w, &text))?;
        println!("baseline written to {}", p.display());
    }
    if let Some((file, b)) = &baseline {
        let checks =
            check_baseline(&results, b).with_context(|| format!("baseline {}", file.display()))?;
        println!(
            "CCA scores within the baseline {} (tolerance {}):",
            file.display(),
            b.tolerance
        );
        for c in checks {
            println!(
                "  {:<13} {:<16} {:.4} vs {:.4} ({:+.4})",
                c.system,
                c.score,
                c.value,
                c.baseline,
                c.value - c.baseline
            );
        }
    }
    Ok(())
}

/// Writes the synthesised test motion of the systems (post-processed, `.npy` + sidecar and
/// BVH) and the original motion, under `out/motion/`.
fn write_motion(out: &Path, motion: &[hms_system::TestMotion], systems: &[System]) -> Result<()> {
    let names: Vec<&str> = systems.iter().map(|s| s.name()).collect();
    let mut originals = std::collections::BTreeSet::new();
    for m in motion {
        if originals.insert(m.recording.clone()) {
            let t = Track::with_start(
                m.original.clone(),
                100.0,
                m.start,
                vec!["pitch", "yaw", "roll"],
            )?;
            let p = out
                .join("motion/original")
                .join(format!("{}.npy", m.recording));
            std::fs::create_dir_all(p.parent().unwrap_or(out))?;
            t.write_npy(&p, serde_json::Map::new())?;
        }
        if !names.contains(&m.entry.as_str()) {
            continue;
        }
        let dir = out.join("motion").join(&m.entry);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let t = Track::with_start(m.post.clone(), 100.0, m.start, vec!["pitch", "yaw", "roll"])?;
        let mut extra = serde_json::Map::new();
        extra.insert("system".into(), m.entry.clone().into());
        extra.insert("speaker".into(), m.speaker.clone().into());
        extra.insert("post_processed".into(), true.into());
        t.write_npy(&dir.join(format!("{}.npy", m.recording)), extra)?;
        crate::synth::write_bvh_file(&dir.join(format!("{}.bvh", m.recording)), &m.post, 100.0)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn systems_parse_by_name_or_all() {
        assert_eq!(parse_systems("all").unwrap().len(), 4);
        assert_eq!(
            parse_systems("dnn-blstm-bn").unwrap(),
            vec![System::DnnBlstmBn]
        );
        let e = parse_systems("lstm").unwrap_err().to_string();
        assert!(e.contains("lstm") && e.contains("dnn-bn"), "{e}");
    }

    /// `experiment` flags as the command line gives them.
    fn args(flags: &[&str]) -> Args {
        use clap::{Args as _, FromArgMatches};
        let cmd = Args::augment_args(clap::Command::new("experiment"));
        let m = cmd
            .try_get_matches_from(std::iter::once("experiment").chain(flags.iter().copied()))
            .unwrap();
        Args::from_arg_matches(&m).unwrap()
    }

    #[test]
    fn recipe_flags_reach_the_networks_they_name() {
        let best = config(&args(&["all", "--recipe", "best"]), true).unwrap();
        // The BLSTM nets alone get the fixed schedule; the frame-wise recipe (and so the
        // bottleneck net) is untouched.
        let fixed = config(
            &args(&["all", "--recipe", "best", "--blstm-fixed-epochs", "4"]),
            true,
        )
        .unwrap();
        assert_eq!(fixed.train, best.train);
        let r = fixed.recurrent_train.unwrap();
        assert_eq!(
            (r.schedule.max_epochs, r.keep_last, r.patience),
            (4, true, None)
        );
        assert_eq!(
            r.weight_average,
            best.recurrent_train.unwrap().weight_average
        );
        // `--keep last` is every network's, and refuses a patience.
        let last = config(&args(&["all", "--epochs", "6", "--keep", "last"]), true).unwrap();
        assert!(std::iter::once(&last.train)
            .chain(last.recurrent_train.as_ref())
            .all(|t| t.keep_last && t.patience.is_none()));
        let e = config(&args(&["all", "--keep", "last", "--patience", "3"]), true)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--patience") && e.contains("3"), "{e}");
        let e = config(&args(&["all", "--blstm-fixed-epochs", "0"]), true)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--blstm-fixed-epochs 0"), "{e}");
        // `--keep common` leaves every recipe as it is and sets the two-pass choice; it
        // refuses a fixed schedule and a second way of choosing the epoch.
        let common = config(
            &args(&["all", "--recipe", "best", "--keep", "common"]),
            true,
        )
        .unwrap();
        assert!(common.common_epoch && !best.common_epoch);
        assert_eq!(
            (common.train, common.recurrent_train),
            (best.train, best.recurrent_train)
        );
        assert_eq!(common.recipe, hms_system::Recipe::Custom);
        // Its second pass trains the speaker nets as the by-hand flags do.
        let blstm = config(
            &args(&["all", "--recipe", "best", "--blstm-fixed-epochs", "8"]),
            true,
        )
        .unwrap();
        let second = best.at_common_epoch(System::DnnBlstm, 8);
        assert_eq!(
            (second.train, second.recurrent_train),
            (blstm.train, blstm.recurrent_train)
        );
        let frame = config(&args(&["all", "--epochs", "8", "--keep", "last"]), true).unwrap();
        let paper = config(&args(&["all"]), true).unwrap();
        assert_eq!(paper.at_common_epoch(System::Dnn, 8).train, frame.train);
        for bad in [
            &["all", "--keep", "common", "--blstm-fixed-epochs", "4"][..],
            &["all", "--keep", "common", "--select", "local-cca"][..],
        ] {
            let e = config(&args(bad), true).unwrap_err().to_string();
            assert!(e.contains("common_epoch"), "{bad:?}: {e}");
        }
        // `best` starts its speaker nets from a pooled net; `--pooled-init off` takes that
        // and nothing else away, `on` gives it to the paper's recipe.
        let own = config(
            &args(&["all", "--recipe", "best", "--pooled-init", "off"]),
            true,
        )
        .unwrap();
        assert!(best.pooled_init && !own.pooled_init);
        assert_eq!(
            (own.train, own.recurrent_train),
            (best.train, best.recurrent_train)
        );
        assert_eq!(own.recipe, hms_system::Recipe::Custom);
        let paper_pooled = config(&args(&["all", "--pooled-init", "on"]), true).unwrap();
        assert!(paper_pooled.pooled_init && !paper.pooled_init);
        assert_eq!(paper_pooled.train, paper.train);
    }
}
