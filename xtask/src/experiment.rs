//! `cargo xtask experiment <system>`: the four systems of Haag & Shimodaira (2016), end to
//! end: corpus -> features -> (bottleneck net) -> stacking -> speaker-dependent networks ->
//! synthesis of the test recordings -> post-processing -> global and local CCA.
//!
//! Without `--corpus` the built-in simulated corpus is used (generated once under
//! `target/hmsynth-corpus/`). `--quick` shrinks corpus, layers and epochs for a smoke run.

use anyhow::{bail, Context, Result};
use hms_cca::{global_cca, local_cca, LocalCcaConfig};
use hms_corpus::{load_corpus, simulate, LoadConfig, LoadedRecording, Manifest, SimConfig, Split};
use hms_nets::{predict, train, ModelFile, NetConfig, Network, Schedule, Sequence, TrainConfig};
use hms_post::{Edge, SavitzkyGolay, VarianceRescaler};
use hms_stack::stack_context;
use hms_track::{Normaliser, Track};
use ndarray::{s, Array2};
use serde_json::json;
use std::path::{Path, PathBuf};

/// The systems of the paper (section 3.3).
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum, Debug)]
pub(crate) enum System {
    /// Speech features stacked over 11 frames, 3 tanh layers of 768.
    Dnn,
    /// Speech features + stacked bottleneck features, 3 tanh layers of 768.
    DnnBn,
    /// Speech features, 2 tanh layers of 768, one BLSTM layer.
    DnnBlstm,
    /// Speech features + stacked bottleneck features, 2 tanh layers, one BLSTM layer.
    DnnBlstmBn,
}

/// Flags of `experiment`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// The system to run.
    #[arg(value_enum)]
    system: System,
    /// A corpus manifest (default: the simulated corpus).
    #[arg(long)]
    corpus: Option<PathBuf>,
    /// Results folder (default: `target/hmsynth-results/SYSTEM`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Seed of initialisation and shuffling (and of the simulated corpus).
    #[arg(long, default_value_t = 2016)]
    seed: u64,
    /// Maximum epochs (default: the paper's 25; 3 with --quick).
    #[arg(long)]
    epochs: Option<usize>,
    /// BLSTM cells per direction (the paper does not say; 256).
    #[arg(long, default_value_t = 256)]
    cells: usize,
    /// Smoke run: a 1-minute, 3-recordings-per-speaker corpus, layers of 128, 3 epochs.
    #[arg(long)]
    quick: bool,
    /// Regression guard: a baseline JSON file (e.g. `fixtures/experiment/cca_baseline.json`);
    /// fail if a mean CCA score falls more than its tolerance below the baseline's.
    #[arg(long)]
    baseline: Option<PathBuf>,
    /// OpenBLAS threads per call: 1 (default) makes BLAS single-threaded and lets hms-nets
    /// split the large GEMMs over rayon's threads itself (1-8% faster training on a 2-core
    /// AMD Zen 1, `cargo xtask bench nets`); 0 keeps OpenBLAS's own threading.
    #[arg(long, default_value_t = 1)]
    blas_threads: usize,
}

/// The mean scores that `results.json` reports and a baseline guards.
const SCORE_KEYS: [&str; 4] = [
    "global_cca",
    "local_cca",
    "global_cca_post",
    "local_cca_post",
];

/// Compares the mean scores of `result` (a `results.json` value) with the entry for its system
/// in `baseline` (the JSON of `fixtures/experiment/cca_baseline.json`); returns one line per
/// score, or an error naming every score that fell more than the tolerance below its baseline,
/// or a baseline made under other settings (system, quick mode, seed, epochs).
fn check_baseline(
    result: &serde_json::Value,
    baseline: &serde_json::Value,
    file: &Path,
) -> Result<Vec<String>> {
    let f = file.display();
    let system = result["system"].as_str().unwrap_or("?");
    let tol = baseline["tolerance"]
        .as_f64()
        .filter(|t| t.is_finite() && *t >= 0.0)
        .with_context(|| format!("{f}: field `tolerance` is missing or not a number >= 0"))?;
    let entry = &baseline["systems"][system];
    if !entry.is_object() {
        bail!("{f}: no entry `systems.{system}`");
    }
    for key in ["quick", "seed", "max_epochs"] {
        let want = &baseline["settings"][key];
        let got = if key == "max_epochs" {
            &result["sizes"][key]
        } else {
            &result[key]
        };
        if want != got {
            bail!("{f}: the baseline was measured with {key} = {want}, this run has {key} = {got}");
        }
    }
    let mut lines = Vec::new();
    let mut failed = Vec::new();
    for key in SCORE_KEYS {
        let base = entry[key]
            .as_f64()
            .with_context(|| format!("{f}: field `systems.{system}.{key}` is missing"))?;
        let got = result["mean"][key]
            .as_f64()
            .with_context(|| format!("results: field `mean.{key}` is missing"))?;
        let ok = got.is_finite() && got >= base - tol;
        lines.push(format!(
            "  {key:<16} {got:.4} vs baseline {base:.4} ({:+.4}) {}",
            got - base,
            if ok { "ok" } else { "REGRESSION" }
        ));
        if !ok {
            failed.push(format!(
                "{key} = {got:.4} is below the baseline {base:.4} - tolerance {tol}"
            ));
        }
    }
    if !failed.is_empty() {
        bail!(
            "{system}: CCA regression against {f}:\n{}\n{}",
            lines.join("\n"),
            failed.join("\n")
        );
    }
    Ok(lines)
}

struct Sizes {
    hidden: usize,
    cells: usize,
    bottleneck: usize,
    epochs: usize,
}

fn to_f32(x: &Array2<f64>) -> Array2<f32> {
    x.mapv(|v| v as f32)
}

fn default_corpus(root: &Path, seed: u64, quick: bool) -> Result<PathBuf> {
    let cfg = if quick {
        SimConfig {
            seed,
            speakers: 3,
            recordings: 3,
            minutes: 1.0,
        }
    } else {
        SimConfig {
            seed,
            ..SimConfig::default()
        }
    };
    let dir = root.join("target/hmsynth-corpus").join(format!(
        "seed{}-{}x{}x{}min",
        seed, cfg.speakers, cfg.recordings, cfg.minutes
    ));
    let manifest = dir.join("manifest.toml");
    if !manifest.exists() {
        println!("generating the simulated corpus into {} ...", dir.display());
        simulate(&dir, &cfg)?;
    }
    Ok(manifest)
}

/// Trains one network with progress lines; returns it with its report.
fn fit(
    name: &str,
    cfg: &NetConfig,
    train_set: &[(Array2<f32>, Array2<f32>)],
    valid: &[(Array2<f32>, Array2<f32>)],
    sizes: &Sizes,
    seed: u64,
) -> Result<(Network<f32>, hms_nets::TrainReport)> {
    let mut net = Network::<f32>::new(cfg, seed)?;
    let tr: Vec<Sequence<'_, f32>> = train_set
        .iter()
        .map(|(x, y)| Sequence {
            x: x.view(),
            y: y.view(),
        })
        .collect();
    let va: Vec<Sequence<'_, f32>> = valid
        .iter()
        .map(|(x, y)| Sequence {
            x: x.view(),
            y: y.view(),
        })
        .collect();
    let tc = TrainConfig {
        schedule: Schedule {
            max_epochs: sizes.epochs,
            ..Schedule::default()
        },
        seed,
        // The recipe as it was before the paper's was read right (16 windows per update,
        // the element-mean loss); the CI baseline was measured with it.
        batch_windows: 16,
        loss: hms_nets::Loss::ElementMean,
        ..TrainConfig::default()
    };
    let report = train(&mut net, &tr, &va, &tc, |r| {
        println!(
            "  [{name}] epoch {:>2}: train {:.4}, valid {:.4} (lr {}, momentum {}, {:.1} s, {:.0} frames/s)",
            r.epoch, r.train_loss, r.valid_loss, r.lr, r.momentum, r.seconds, r.frames as f64 / r.seconds
        );
    })?;
    println!(
        "  [{name}] best epoch {} (valid {:.4})",
        report.best_epoch, report.best_valid_loss
    );
    Ok((net, report))
}

fn scores(orig: &Array2<f64>, synth: &Array2<f64>) -> Result<serde_json::Value> {
    let g = global_cca(orig, synth)?;
    let l = local_cca(orig, synth, &g, &LocalCcaConfig::default())?;
    Ok(
        json!({"global_cca_mean": g.mean(), "global_cca_first": g.first(), "correlations": g.correlations.to_vec(), "local_cca": l.score}),
    )
}

pub(crate) fn run(args: &Args) -> Result<()> {
    crate::configure_blas(args.blas_threads);
    let root = crate::validate::project_root();
    let sizes = if args.quick {
        Sizes {
            hidden: 128,
            cells: 32,
            bottleneck: 16,
            epochs: args.epochs.unwrap_or(3),
        }
    } else {
        Sizes {
            hidden: 768,
            cells: args.cells,
            bottleneck: 16,
            epochs: args.epochs.unwrap_or(25),
        }
    };
    let manifest_path = match &args.corpus {
        Some(p) => p.clone(),
        None => default_corpus(&root, args.seed, args.quick)?,
    };
    let manifest = Manifest::load(&manifest_path)?;
    let cache = manifest_path
        .parent()
        .map(|p| p.join(".cache"))
        .unwrap_or_else(|| root.join("target/hmsynth-cache"));
    let mut corpus = load_corpus(
        &manifest,
        &LoadConfig {
            cache_dir: Some(cache),
            ..LoadConfig::default()
        },
    )?;
    // The measured EMA joins the acoustic columns (52 inputs, as in the paper).
    for r in &mut corpus {
        if let Some(e) = &r.ema {
            r.speech = hms_speech::join_ema(&r.speech, e)?;
        }
    }
    let name = format!("{:?}", args.system)
        .to_lowercase()
        .replace("dnnblstmbn", "dnn-blstm-bn")
        .replace("dnnblstm", "dnn-blstm")
        .replace("dnnbn", "dnn-bn");
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| root.join("target/hmsynth-results").join(&name));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    println!(
        "system {name}: corpus {} ({} recordings), results in {}",
        manifest.name,
        corpus.len(),
        out.display()
    );
    let by = |spk: Option<&str>, split: Split| -> Vec<&LoadedRecording> {
        corpus
            .iter()
            .filter(|r| r.split == split && spk.map(|s| r.speaker == s).unwrap_or(true))
            .collect()
    };
    let speech_dim = corpus
        .first()
        .map(|r| r.speech.n_dims())
        .context("empty corpus")?;
    let uses_bn = matches!(args.system, System::DnnBn | System::DnnBlstmBn);
    // Bottleneck features (trained on the training data of all speakers).
    let mut bn_feats: Vec<Option<Track>> = vec![None; corpus.len()];
    if uses_bn {
        let train_all = by(None, Split::Train);
        let norm = Normaliser::fit(&train_all.iter().map(|r| &r.speech).collect::<Vec<_>>())?;
        let hnorm = Normaliser::fit(&train_all.iter().map(|r| &r.head).collect::<Vec<_>>())?;
        let prep = |r: &LoadedRecording| -> Result<(Array2<f32>, Array2<f32>)> {
            let x = stack_context(&norm.apply(&r.speech)?, 5, 5)?;
            Ok((to_f32(x.data()), to_f32(hnorm.apply(&r.head)?.data())))
        };
        let tr = train_all
            .iter()
            .map(|r| prep(r))
            .collect::<Result<Vec<_>>>()?;
        let va = by(None, Split::Valid)
            .iter()
            .map(|r| prep(r))
            .collect::<Result<Vec<_>>>()?;
        let h = sizes.hidden;
        let cfg = NetConfig::bottleneck(11 * speech_dim, h, 4, sizes.bottleneck, 2, 9)?;
        let (bn_net, _) = fit("bottleneck", &cfg, &tr, &va, &sizes, args.seed)?;
        ModelFile::new(&bn_net, Some(norm.clone()), Some(hnorm.clone()))
            .save(&out.join("bottleneck.hmsnet"))?;
        for (i, r) in corpus.iter().enumerate() {
            let x = stack_context(&norm.apply(&r.speech)?, 5, 5)?;
            let mut z = Array2::<f32>::zeros((x.n_frames(), sizes.bottleneck));
            for start in (0..x.n_frames()).step_by(4096) {
                let end = (start + 4096).min(x.n_frames());
                let xs = to_f32(&x.data().slice(s![start..end, ..]).to_owned());
                let b = bn_net.forward_to(
                    xs.view(),
                    hms_nets::SeqShape::frames(end - start),
                    Some(2),
                )?;
                z.slice_mut(s![start..end, ..]).assign(&b);
            }
            let names: Vec<String> = (0..sizes.bottleneck).map(|k| format!("bn{k}")).collect();
            let t = Track::with_start(z.mapv(f64::from), 100.0, r.speech.start(), names)?;
            bn_feats[i] = Some(stack_context(&t, 20, 20)?);
        }
    }
    let input_of = |i: usize| -> Result<Track> {
        let r = &corpus[i];
        let base = if matches!(args.system, System::Dnn) {
            stack_context(&r.speech, 5, 5)?
        } else {
            r.speech.clone()
        };
        match &bn_feats[i] {
            Some(b) => Ok(Track::concat(&[&base, b])?),
            None => Ok(base),
        }
    };
    let mut per_speaker = serde_json::Map::new();
    let mut means = [0.0f64; 4];
    let speakers = manifest.speakers();
    let sg = SavitzkyGolay::paper_default()?;
    for spk in &speakers {
        let idx = |split: Split| -> Vec<usize> {
            (0..corpus.len())
                .filter(|&i| corpus[i].speaker == *spk && corpus[i].split == split)
                .collect()
        };
        let (tri, vai, tei) = (idx(Split::Train), idx(Split::Valid), idx(Split::Test));
        let inputs: Vec<Track> = (0..corpus.len())
            .map(|i| {
                if corpus[i].speaker == *spk {
                    input_of(i)
                } else {
                    Ok(corpus[i].speech.clone())
                }
            })
            .collect::<Result<_>>()?;
        let xnorm = Normaliser::fit(&tri.iter().map(|&i| &inputs[i]).collect::<Vec<_>>())?;
        let ynorm = Normaliser::fit(&tri.iter().map(|&i| &corpus[i].head).collect::<Vec<_>>())?;
        let prep = |i: usize| -> Result<(Array2<f32>, Array2<f32>)> {
            Ok((
                to_f32(xnorm.apply(&inputs[i])?.data()),
                to_f32(ynorm.apply(&corpus[i].head)?.data()),
            ))
        };
        let tr = tri.iter().map(|&i| prep(i)).collect::<Result<Vec<_>>>()?;
        let va = vai.iter().map(|&i| prep(i)).collect::<Result<Vec<_>>>()?;
        let din = inputs[tri[0]].n_dims();
        let h = sizes.hidden;
        let cfg = match args.system {
            System::Dnn | System::DnnBn => NetConfig::dnn(din, &[h, h, h], 9)?,
            System::DnnBlstm | System::DnnBlstmBn => {
                NetConfig::dnn_blstm(din, &[h, h], sizes.cells, 9)?
            }
        };
        println!("speaker {spk}: {} train / {} valid / {} test recordings, input {din} columns, {} parameters", tri.len(), vai.len(), tei.len(), Network::<f32>::new(&cfg, 0)?.n_params());
        let (net, report) = fit(spk, &cfg, &tr, &va, &sizes, args.seed)?;
        let mut model = ModelFile::new(&net, Some(xnorm.clone()), Some(ynorm.clone()));
        model.meta.insert("system".into(), name.clone());
        model.meta.insert("speaker".into(), spk.clone());
        model.save(&out.join(format!("{spk}.hmsnet")))?;
        // Training statistics of the angles for variance rescaling.
        let train_angles: Vec<Array2<f64>> = tri
            .iter()
            .map(|&i| corpus[i].head.data().slice(s![.., ..3]).to_owned())
            .collect();
        let views: Vec<_> = train_angles.iter().map(|a| a.view()).collect();
        let rescaler =
            VarianceRescaler::fit(ndarray::concatenate(ndarray::Axis(0), &views)?.view())?;
        let mut recs = Vec::new();
        for &i in &tei {
            let (x, _) = prep(i)?;
            let y = predict(&net, x.view())?;
            let pred = ynorm.invert_matrix(y.mapv(f64::from).view())?;
            let synth = pred.slice(s![.., ..3]).to_owned();
            let orig = corpus[i].head.data().slice(s![.., ..3]).to_owned();
            let post = sg.apply(rescaler.apply(synth.view())?.view(), Edge::Interp)?;
            let raw_s = scores(&orig, &synth)?;
            let post_s = scores(&orig, &post)?;
            let track = Track::with_start(
                post.clone(),
                100.0,
                corpus[i].head.start(),
                vec!["pitch", "yaw", "roll"],
            )?;
            track.write_npy(
                &out.join(format!("{}_synth.npy", corpus[i].id)),
                serde_json::Map::new(),
            )?;
            let rots: Vec<_> = (0..post.nrows())
                .map(|t| {
                    hms_mocap::rotation::from_pitch_yaw_roll(
                        post[[t, 0]].to_radians(),
                        post[[t, 1]].to_radians(),
                        post[[t, 2]].to_radians(),
                    )
                })
                .collect();
            hms_mocap::write_bvh(
                &out.join(format!("{}_synth.bvh", corpus[i].id)),
                "Head",
                &rots,
                100.0,
            )?;
            recs.push(json!({"recording": corpus[i].id, "frames": post.nrows(), "raw": raw_s, "post": post_s}));
        }
        let avg = |k: &str, which: &str| {
            recs.iter()
                .map(|r| r[which][k].as_f64().unwrap_or(f64::NAN))
                .sum::<f64>()
                / recs.len().max(1) as f64
        };
        let s4 = [
            avg("global_cca_mean", "raw"),
            avg("local_cca", "raw"),
            avg("global_cca_mean", "post"),
            avg("local_cca", "post"),
        ];
        for k in 0..4 {
            means[k] += s4[k] / speakers.len() as f64;
        }
        println!("  [{spk}] global CCA {:.3} -> {:.3}, local CCA {:.3} -> {:.3} (before -> after post-processing)", s4[0], s4[2], s4[1], s4[3]);
        per_speaker.insert(spk.clone(), json!({"best_epoch": report.best_epoch, "best_valid_loss": report.best_valid_loss, "test": recs,
            "global_cca": s4[0], "local_cca": s4[1], "global_cca_post": s4[2], "local_cca_post": s4[3]}));
    }
    if speakers.is_empty() {
        bail!("the corpus has no speakers");
    }
    let result = json!({
        "system": name, "corpus": manifest.name, "manifest": manifest_path, "seed": args.seed, "quick": args.quick,
        "sizes": {"hidden": sizes.hidden, "cells": sizes.cells, "bottleneck": sizes.bottleneck, "max_epochs": sizes.epochs},
        "threads": {"blas": hms_blas::num_threads(), "rayon": rayon::current_num_threads(), "gemm_split_by_hms_nets": hms_nets::single_threaded_blas()},
        "speakers": per_speaker,
        "mean": {"global_cca": means[0], "local_cca": means[1], "global_cca_post": means[2], "local_cca_post": means[3]},
    });
    let path = out.join("results.json");
    let text = serde_json::to_vec_pretty(&result)?;
    hms_track::write_atomic(&path, |w| std::io::Write::write_all(w, &text))?;
    println!(
        "{name}: mean global CCA {:.3} (post {:.3}), local CCA {:.3} (post {:.3}) -> {}",
        means[0],
        means[2],
        means[1],
        means[3],
        path.display()
    );
    if let Some(file) = &args.baseline {
        let text = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
        let baseline: serde_json::Value = serde_json::from_slice(&text)
            .with_context(|| format!("{}: not valid JSON", file.display()))?;
        let lines = check_baseline(&result, &baseline, file)?;
        println!("{name}: CCA scores within the baseline {}:", file.display());
        for l in lines {
            println!("{l}");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn result(local_post: f64) -> serde_json::Value {
        json!({"system": "dnn", "quick": true, "seed": 2016, "sizes": {"max_epochs": 3},
            "mean": {"global_cca": 0.15, "local_cca": 0.10, "global_cca_post": 0.18, "local_cca_post": local_post}})
    }

    fn baseline() -> serde_json::Value {
        json!({"tolerance": 0.02, "settings": {"quick": true, "seed": 2016, "max_epochs": 3},
            "systems": {"dnn": {"global_cca": 0.15, "local_cca": 0.10, "global_cca_post": 0.18, "local_cca_post": 0.13}}})
    }

    #[test]
    fn baseline_passes_within_tolerance_and_fails_below_it() {
        let f = Path::new("b.json");
        assert_eq!(
            check_baseline(&result(0.115), &baseline(), f)
                .unwrap()
                .len(),
            4
        );
        let e = check_baseline(&result(0.105), &baseline(), f)
            .unwrap_err()
            .to_string();
        assert!(e.contains("local_cca_post = 0.1050"), "{e}");
        assert!(e.contains("b.json"), "{e}");
        assert!(check_baseline(&result(f64::NAN), &baseline(), f).is_err());
    }

    #[test]
    fn baseline_of_other_settings_or_system_is_refused() {
        let f = Path::new("b.json");
        let mut r = result(0.13);
        r["seed"] = json!(7);
        let e = check_baseline(&r, &baseline(), f).unwrap_err().to_string();
        assert!(e.contains("seed = 2016") && e.contains("seed = 7"), "{e}");
        let mut r = result(0.13);
        r["system"] = json!("dnn-bn");
        let e = check_baseline(&r, &baseline(), f).unwrap_err().to_string();
        assert!(e.contains("systems.dnn-bn"), "{e}");
        let mut b = baseline();
        b["tolerance"] = json!("big");
        assert!(check_baseline(&result(0.13), &b, f).is_err());
    }
}
