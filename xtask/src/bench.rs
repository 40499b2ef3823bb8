//! `cargo xtask bench nets`: one training epoch of 48,000 frames and inference for each
//! network of PIPELINE.md (float32), with frames/s, achieved GFLOP/s and the PyTorch anchors.
//! `cargo xtask bench speech`: the whole speech front-end on 4 minutes of 16 kHz speech, with
//! the ratio to pysptk's mcep (and openSMILE) on the anchors or side by side.

use anyhow::{bail, Result};
use hms_nets::{predict, train, NetConfig, Network, Schedule, Sequence, TrainConfig};
use ndarray::Array2;
use std::time::Instant;

/// Flags of `bench`.
#[derive(clap::Args)]
pub(crate) struct Args {
    /// What to benchmark (`nets` or `speech`).
    what: String,
    /// Epochs to time per network (the best is reported).
    #[arg(long, default_value_t = 2)]
    repeats: usize,
    /// Only these networks (dnn, bndnn, dnnbn2, blstm); all by default.
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// PyTorch figures measured side by side on this machine: the JSON lines that
    /// `shared/refs/perf/bench_torch.py --out FILE` writes (2-thread records are used);
    /// without it the ratios are against the anchors of results.md (another machine).
    #[arg(long)]
    torch: Option<std::path::PathBuf>,
    /// The machine's 2-thread sgemm ceiling in GFLOP/s (default: results.md's, ~205 on a
    /// Zen 4 machine; measure yours with `bench_gemm.py --lib sysopenblas`).
    #[arg(long, default_value_t = SGEMM_CEILING)]
    ceiling: f64,
    /// pysptk and openSMILE timings measured side by side on this machine: the JSON that
    /// `shared/refs/speech/bench_speed.py` prints (saved to a file); without it the ratios
    /// are against the anchors of the Zen 4 machine (pysptk 7.2 s, openSMILE 0.53 s).
    #[arg(long)]
    pysptk: Option<std::path::PathBuf>,
    /// `nets`: OpenBLAS threads per call, as `experiment` takes it: 1 (default) makes BLAS
    /// single-threaded and lets hms-nets split the large GEMMs over rayon's threads itself;
    /// 0 keeps OpenBLAS's own threading.
    #[arg(long, default_value_t = 1)]
    blas_threads: usize,
}

/// pysptk 1.0.1 `mcep` on the 4-minute tiled fixture and openSMILE 3.0.1 energy + voicing on
/// it, in seconds, on the Zen 4 machine of `shared/refs/perf` (`refs/speech/README.md`).
const PYSPTK_MCEP_S: f64 = 7.2;
const OPENSMILE_S: f64 = 0.53;

/// `(pysptk mcep seconds, openSMILE in-process seconds)` from `bench_speed.py`'s JSON (each a
/// `[median, [runs]]` pair).
fn read_pysptk(path: &std::path::Path) -> Result<(f64, f64)> {
    use anyhow::Context;
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not the JSON of bench_speed.py", path.display()))?;
    let get = |key: &str| {
        v[key][0].as_f64().filter(|s| *s > 0.0).with_context(|| {
            format!(
                "{}: field `{key}` missing or not a positive [median, runs] pair",
                path.display()
            )
        })
    };
    Ok((get("pysptk_mcep_total_s")?, get("opensmile_inprocess_s")?))
}

/// `bench speech`: `Frontend::extract` on the CMU ARCTIC fixture tiled to 4 minutes (as the
/// criterion benchmark `extract_4min` and `bench_speed.py` do), one warm-up run, then the
/// median and best of at least 5 runs.
fn run_speech(args: &Args) -> Result<()> {
    use hms_speech::{read_wav, Frontend, FrontendConfig};
    let wav = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../fixtures/speech/arctic_a0007.wav");
    let a = read_wav(&wav, 0)?;
    let n = 4 * 60 * 16_000;
    let x: Vec<f64> = a.samples.iter().copied().cycle().take(n).collect();
    let fe = Frontend::new(FrontendConfig::default())?;
    let frames = fe.extract(&x, 16_000)?.n_frames();
    let mut runs = Vec::new();
    for _ in 0..args.repeats.max(5) {
        let t0 = Instant::now();
        let t = fe.extract(&x, 16_000)?;
        runs.push(t0.elapsed().as_secs_f64());
        if t.n_frames() != frames {
            bail!("extract gave {} frames, then {frames}", t.n_frames());
        }
    }
    runs.sort_by(f64::total_cmp);
    let median = runs[runs.len() / 2];
    let (pysptk, smile, source) = match &args.pysptk {
        Some(p) => {
            let (a, b) = read_pysptk(p)?;
            (a, b, format!("measured on this machine ({})", p.display()))
        }
        None => (
            PYSPTK_MCEP_S,
            OPENSMILE_S,
            "the anchors of the Zen 4 machine (compare side by side with --pysptk)".into(),
        ),
    };
    println!(
        "hmsynth speech benchmark: 240 s of 16 kHz speech ({frames} frames, 28 columns), rayon threads {}",
        rayon::current_num_threads()
    );
    println!("reference timings: {source}");
    println!(
        "extract_4min: median {:.1} ms, best {:.1} ms over {} runs ({:.0}x real time)",
        1e3 * median,
        1e3 * runs[0],
        runs.len(),
        240.0 / median
    );
    println!(
        "vs pysptk mcep ({pysptk:.2} s): {:.1}x; vs pysptk + openSMILE ({:.2} s): {:.1}x",
        pysptk / median,
        pysptk + smile,
        (pysptk + smile) / median
    );
    Ok(())
}

/// 2-thread PyTorch training and inference frames/s per network from `bench_torch.py`'s JSON
/// lines (the last record of each network wins).
fn read_torch(path: &std::path::Path) -> Result<Vec<(String, f64, Option<f64>)>> {
    use anyhow::Context;
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out: Vec<(String, f64, Option<f64>)> = Vec::new();
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let v: serde_json::Value = serde_json::from_str(line)
            .with_context(|| format!("{}: line {}: not JSON", path.display(), i + 1))?;
        if v["bench"] != "torch_net" || v["threads"] != 2 {
            continue;
        }
        let (Some(net), Some(fps)) = (v["net"].as_str(), v["train"]["frames_per_s"].as_f64())
        else {
            bail!(
                "{}: line {}: a torch_net record without `net` or `train.frames_per_s`",
                path.display(),
                i + 1
            );
        };
        let infer = if net == "blstm" {
            v["infer"]["sequence_1x24000"]["frames_per_s"].as_f64()
        } else {
            v["infer"]["batch_4096"]["frames_per_s"].as_f64()
        };
        out.retain(|(n, _, _)| n != net);
        out.push((net.to_string(), fps, infer));
    }
    if out.is_empty() {
        bail!("{}: no 2-thread torch_net records", path.display());
    }
    Ok(out)
}

/// PyTorch 2.15 (MKL/oneDNN), 2 threads, training frames/s: best medians quoted in the issue
/// from shared/refs/perf/results.md (measured 2026-12-12 on this kind of machine).
const TORCH_TRAIN: [(&str, f64); 4] = [
    ("dnn", 15_800.0),
    ("bndnn", 18_200.0),
    ("dnnbn2", 12_700.0),
    ("blstm", 8_800.0),
];
/// The 2-thread sgemm ceiling of the anchors' machine (results.md).
const SGEMM_CEILING: f64 = 205.0;

pub(crate) fn run(args: &Args) -> Result<()> {
    match args.what.as_str() {
        "nets" => run_nets(args),
        "speech" => run_speech(args),
        other => bail!("unknown benchmark {other:?}; available: nets, speech"),
    }
}

/// `bench nets`.
fn run_nets(args: &Args) -> Result<()> {
    crate::configure_blas(args.blas_threads);
    let nets = [
        ("dnn", NetConfig::dnn(572, &[768; 3], 9)?),
        ("bndnn", NetConfig::bottleneck(572, 768, 4, 16, 2, 9)?),
        ("dnnbn2", NetConfig::dnn(708, &[768; 3], 9)?),
        ("blstm", NetConfig::dnn_blstm(52, &[768; 2], 256, 9)?),
    ];
    println!(
        "hmsynth nets benchmark: float32, 48,000 training frames per epoch (2 x 24,000), backend {}, \
         OpenBLAS threads {} (OPENBLAS_NUM_THREADS={}), rayon threads {}, GEMMs split by hms-nets: {}",
        hms_blas::backend_name(),
        hms_blas::num_threads(),
        std::env::var("OPENBLAS_NUM_THREADS").unwrap_or_else(|_| "unset".into()),
        rayon::current_num_threads(),
        hms_nets::single_threaded_blas()
    );
    let side_by_side = match &args.torch {
        Some(p) => Some(read_torch(p)?),
        None => None,
    };
    println!(
        "PyTorch figures: {}",
        match &args.torch {
            Some(p) => format!("measured on this machine ({})", p.display()),
            None => "the anchors of shared/refs/perf/results.md (another machine: compare side by side with --torch)".into(),
        }
    );
    println!("| network | params | train frames/s | PyTorch | vs PyTorch | train GFLOP/s | % of {} | inference frames/s | PyTorch inference |", args.ceiling);
    println!("|---|---|---|---|---|---|---|---|---|");
    for (name, cfg) in nets {
        if !args.only.is_empty() && !args.only.iter().any(|o| o == name) {
            continue;
        }
        let n = 24_000;
        let make = |seed: usize, cols: usize| {
            Array2::<f32>::from_shape_fn((n, cols), |(t, j)| {
                (((t * 7 + j * 13 + seed * 31) % 97) as f32 / 97.0 - 0.5) * 2.0
            })
        };
        let (x1, x2) = (make(1, cfg.input()), make(2, cfg.input()));
        let (y1, y2) = (make(3, 9), make(4, 9));
        let data = [
            Sequence {
                x: x1.view(),
                y: y1.view(),
            },
            Sequence {
                x: x2.view(),
                y: y2.view(),
            },
        ];
        let mut net = Network::<f32>::new(&cfg, 1)?;
        let tc = TrainConfig {
            schedule: Schedule {
                max_epochs: 1,
                ..Schedule::default()
            },
            patience: None,
            ..TrainConfig::default()
        };
        let mut best = f64::INFINITY;
        for _ in 0..args.repeats.max(1) {
            let mut secs = 0.0;
            train(&mut net, &data, &[], &tc, |r| secs = r.seconds)?;
            best = best.min(secs);
        }
        let fps = 48_000.0 / best;
        let gflops = cfg.train_flops_per_frame() * fps / 1e9;
        let (torch, torch_infer) = match &side_by_side {
            Some(list) => list
                .iter()
                .find(|(k, _, _)| k == name)
                .map(|(_, v, i)| (*v, *i))
                .unwrap_or((f64::NAN, None)),
            None => (
                TORCH_TRAIN
                    .iter()
                    .find(|(k, _)| *k == name)
                    .map(|(_, v)| *v)
                    .unwrap_or(f64::NAN),
                None,
            ),
        };
        let t0 = Instant::now();
        let _ = predict(&net, x1.view())?;
        let ifps = n as f64 / t0.elapsed().as_secs_f64();
        let igflops = cfg.infer_flops_per_frame() * ifps / 1e9;
        println!(
            "| {name} | {} | {fps:.0} | {torch:.0} | {:.2}x | {gflops:.1} | {:.0}% | {ifps:.0} ({igflops:.1} GFLOP/s) | {} |",
            net.n_params(),
            fps / torch,
            100.0 * gflops / args.ceiling,
            torch_infer.map_or("-".into(), |v| format!("{v:.0} ({:.2}x)", ifps / v))
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::read_pysptk;

    #[test]
    fn reads_bench_speed_json_and_names_bad_fields() {
        let dir = std::env::temp_dir().join(format!("hms-bench-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("good.json");
        std::fs::write(
            &good,
            r#"{"pysptk_mcep_total_s": [12.05, [12.1, 12.0, 12.05]],
                "opensmile_inprocess_s": [0.98, [0.98, 0.97, 0.99]]}"#,
        )
        .unwrap();
        assert_eq!(read_pysptk(&good).unwrap(), (12.05, 0.98));
        let bad = dir.join("bad.json");
        std::fs::write(&bad, r#"{"pysptk_mcep_total_s": [0, []]}"#).unwrap();
        let e = read_pysptk(&bad).unwrap_err().to_string();
        assert!(
            e.contains("pysptk_mcep_total_s") && e.contains("bad.json"),
            "{e}"
        );
        std::fs::write(&bad, "not json").unwrap();
        assert!(read_pysptk(&bad)
            .unwrap_err()
            .to_string()
            .contains("bench_speed.py"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
