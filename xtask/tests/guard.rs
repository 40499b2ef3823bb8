//! Outputs onto inputs, per command: each case names an output that is one of the command's
//! inputs (directly, through a sidecar, a symbolic or hard link, or a folder), and checks
//! that the run fails with a message naming both paths, that the input's bytes are unchanged,
//! and that nothing new appeared. The cases are those of the hostile-input probe of 815 cases
//! that found commands destroying their inputs with exit status 0.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Output;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hms-xguard-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn xtask(args: &[&Path]) -> Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(args)
        .output()
        .unwrap()
}

/// `&str`s as `&Path`s for [`xtask`].
fn p(s: &str) -> &Path {
    Path::new(s)
}

/// Every file under `dir` with its bytes (symbolic links read through), sorted.
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let path = e.path();
            if path.is_dir() {
                out.push((path.clone(), b"<dir>".to_vec()));
                todo.push(path);
            } else {
                out.push((path.clone(), std::fs::read(&path).unwrap_or_default()));
            }
        }
    }
    out.sort();
    out
}

/// Runs `args`, expecting a refusal that names `needles` (paths and flags), with every file
/// under `dir` as it was.
fn refused(dir: &Path, args: &[&Path], needles: &[&str]) {
    let before = snapshot(dir);
    let o = xtask(args);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{args:?} succeeded: {e}");
    for n in needles {
        assert!(e.contains(n), "{args:?}: {n:?} not in {e}");
    }
    assert!(e.contains("nothing was written"), "{e}");
    let after = snapshot(dir);
    assert!(
        before == after,
        "{args:?} changed files under {}",
        dir.display()
    );
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// The smallest simulated corpus (1 speaker, 3 recordings of 12 s) in `TMP/c` of a fresh
/// temporary folder named `name`; returns `TMP/c`.
fn corpus(name: &str) -> PathBuf {
    let dir = tmp(name).join("c");
    let o = xtask(&[
        p("simulate"),
        p("--out"),
        &dir,
        p("--speakers"),
        p("1"),
        p("--recordings"),
        p("3"),
        p("--minutes"),
        p("0.2"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    dir
}

fn c3d_fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../fixtures/mocap/kinematics_tennis_serve.c3d")
}

#[test]
fn head_motion_refuses_outputs_on_its_input() {
    let d = tmp("hm");
    let c3d = d.join("take.c3d");
    std::fs::copy(c3d_fixture(), &c3d).unwrap();
    let bvh = d.join("h.bvh");
    std::fs::write(&bvh, "HIERARCHY\nROOT Head\n{\n\tOFFSET 0 0 0\n\tCHANNELS 3 Zrotation Xrotation Yrotation\n\tEnd Site\n\t{\n\t\tOFFSET 0 10 0\n\t}\n}\nMOTION\nFrames: 2\nFrame Time: 0.01\n0 0 0\n0 0 0\n").unwrap();
    let hm = |input: &Path, rest: &[&Path]| {
        let mut a = vec![p("head-motion"), p("--input"), input];
        a.extend_from_slice(rest);
        a.iter().map(|x| x.to_path_buf()).collect::<Vec<_>>()
    };
    let run = |args: Vec<PathBuf>, needles: &[&str]| {
        let refs: Vec<&Path> = args.iter().map(PathBuf::as_path).collect();
        refused(&d, &refs, needles);
    };
    // --out naming its own C3D used to turn the C3D into an NPY.
    run(
        hm(&c3d, &[p("--out"), &c3d]),
        &["--out", "--input", &s(&c3d)],
    );
    // The same through `./` and `..` spellings and a hard link.
    let dotted = d.join("./x/../take.c3d");
    std::fs::create_dir_all(d.join("x")).unwrap();
    run(hm(&c3d, &[p("--out"), &dotted]), &["--input", &s(&c3d)]);
    let hard = d.join("hard.npy");
    std::fs::hard_link(&c3d, &hard).unwrap();
    run(
        hm(&c3d, &[p("--out"), &hard]),
        &["--out", &s(&hard), &s(&c3d)],
    );
    std::fs::remove_file(&hard).unwrap();
    // --bvh naming the input BVH used to replace the skeleton.
    let o = d.join("o.npy");
    run(
        hm(&bvh, &[p("--out"), &o, p("--bvh"), &bvh]),
        &["--bvh", "--input", &s(&bvh)],
    );
    // --bvh onto the sidecar of --out: two outputs on one place.
    run(
        hm(&bvh, &[p("--out"), &o, p("--bvh"), &d.join("o.json")]),
        &["the sidecar of --out", "--bvh"],
    );
    // --bvh naming an existing folder used to move the folder aside and put a file there.
    let folder = d.join("x");
    std::fs::write(folder.join("keep.txt"), b"kept").unwrap();
    run(
        hm(&bvh, &[p("--out"), &o, p("--bvh"), &folder]),
        &["--bvh", &s(&folder), "existing folder"],
    );
    // An input named like a journal of the output: the sweep would have finished or removed it.
    let journal = d.join(".o.npy.hms-old-4000000");
    std::fs::copy(&c3d, &journal).unwrap();
    run(
        hm(&journal, &[p("--out"), &o]),
        &["working file", &s(&journal)],
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn features_refuses_outputs_on_its_wav_and_model() {
    let d = tmp("features");
    let wav = d.join("a.wav");
    std::fs::copy(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../fixtures/speech/arctic_a0007.wav"),
        &wav,
    )
    .unwrap();
    let model = d.join("inv.hmsinv");
    std::fs::write(&model, b"a model").unwrap();
    // --out could overwrite its --inversion model.
    refused(
        &d,
        &[
            p("features"),
            p("--wav"),
            &wav,
            p("--inversion"),
            &model,
            p("--out"),
            &model,
        ],
        &["--out", "--inversion", &s(&model)],
    );
    // --out X.npy whose sidecar X.json is the WAV.
    let json_wav = d.join("x.json");
    std::fs::copy(&wav, &json_wav).unwrap();
    refused(
        &d,
        &[
            p("features"),
            p("--wav"),
            &json_wav,
            p("--out"),
            &d.join("x.npy"),
        ],
        &["the sidecar of --out", "--wav", &s(&json_wav)],
    );
    // A symbolic link to the WAV as the output.
    let link = d.join("link.npy");
    std::os::unix::fs::symlink(&wav, &link).unwrap();
    refused(
        &d,
        &[p("features"), p("--wav"), &wav, p("--out"), &link],
        &["--out", &s(&link), "--wav"],
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn synth_refuses_outputs_on_its_wav_and_bundle() {
    let d = tmp("synth");
    let bundle = d.join("bundle");
    std::fs::create_dir_all(&bundle).unwrap();
    std::fs::write(bundle.join("manifest.json"), b"{\"format\": \"a bundle\"}").unwrap();
    let wav = d.join("x.json");
    std::fs::write(&wav, b"RIFF a wav").unwrap();
    // --out X.npy wrote the sidecar X.json without checking it: --wav X.json lost the WAV.
    refused(
        &d,
        &[
            p("synth"),
            p("--model"),
            &bundle,
            p("--wav"),
            &wav,
            p("--out"),
            &d.join("x.npy"),
        ],
        &["the sidecar of --out", "--wav", &s(&wav)],
    );
    // --out BUNDLE/manifest.npy lost the bundle's manifest.
    let into = bundle.join("manifest.npy");
    refused(
        &d,
        &[
            p("synth"),
            p("--model"),
            &bundle,
            p("--wav"),
            &wav,
            p("--out"),
            &into,
        ],
        &["--out", &s(&into), "--model", &s(&bundle)],
    );
    // The WAV itself, spelled through `..`.
    let csv = d.join("w.csv");
    std::fs::write(&csv, b"a wav named .csv").unwrap();
    refused(
        &d,
        &[
            p("synth"),
            p("--model"),
            &bundle,
            p("--wav"),
            &csv,
            p("--out"),
            &bundle.join("../w.csv"),
        ],
        &["--out", "--wav", &s(&csv)],
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn cca_and_bench_refuse_outputs_on_their_inputs() {
    let d = tmp("cca");
    for f in ["a.npy", "a.json", "b.npy", "t.json"] {
        std::fs::write(d.join(f), f.as_bytes()).unwrap();
    }
    // cca --out onto a sidecar of an input.
    refused(
        &d,
        &[
            p("cca"),
            p("--a"),
            &d.join("a.npy"),
            p("--b"),
            &d.join("b.npy"),
            p("--out"),
            &d.join("a.json"),
        ],
        &["--out", "the sidecar of --a", &s(&d.join("a.json"))],
    );
    // bench --out (appended to) onto --torch.
    refused(
        &d,
        &[
            p("bench"),
            p("nets"),
            p("--torch"),
            &d.join("t.json"),
            p("--out"),
            &d.join("./t.json"),
        ],
        &["--out", "--torch", &s(&d.join("t.json"))],
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn report_refuses_to_write_over_its_results() {
    let d = tmp("report");
    let results = d.join("results.json");
    std::fs::write(&results, b"{\"results\": true}").unwrap();
    // RESULTS given as results.md (a hard link of the results): the report would replace it.
    let md = d.join("results.md");
    std::fs::hard_link(&results, &md).unwrap();
    refused(
        &d,
        &[p("report"), &md],
        &["the report beside RESULTS", "RESULTS", &s(&md)],
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn simulate_refuses_a_file_as_its_folder() {
    let d = tmp("simulate");
    let file = d.join("corpus");
    std::fs::write(&file, b"not a folder").unwrap();
    refused(
        &d,
        &[p("simulate"), p("--out"), &file, p("--minutes"), p("0.2")],
        &["--out", &s(&file), "existing file"],
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn train_inversion_refuses_outputs_on_the_corpus() {
    let corpus = corpus("inversion");
    let c = corpus.as_path();
    let manifest = c.join("manifest.toml");
    let train = |out: &Path| {
        vec![
            p("train-inversion").to_path_buf(),
            p("--corpus").to_path_buf(),
            manifest.clone(),
            p("--out").to_path_buf(),
            out.to_path_buf(),
            p("--quick").to_path_buf(),
        ]
    };
    let run = |out: &Path, needles: &[&str]| {
        let a = train(out);
        let refs: Vec<&Path> = a.iter().map(PathBuf::as_path).collect();
        refused(c, &refs, needles);
    };
    // --out replacing an EMA input.
    let ema = c.join("ema/spk1_rec1.npy");
    run(&ema, &["--out", "the EMA of recording spk1_rec1", &s(&ema)]);
    // The report beside --out (MODEL.json) replacing the EMA's sidecar.
    let beside = c.join("ema/spk1_rec2.model");
    run(
        &beside,
        &[
            "the report beside --out",
            "the EMA sidecar of recording spk1_rec2",
        ],
    );
    // --out onto the manifest itself.
    run(&manifest, &["--out", "--corpus", &s(&manifest)]);
    std::fs::remove_dir_all(c.parent().unwrap()).unwrap();
}

#[test]
fn experiment_refuses_outputs_on_the_corpus_before_training() {
    let corpus = corpus("experiment");
    let c = corpus.as_path();
    let manifest = c.join("manifest.toml");
    let out = c.parent().unwrap().join("run");
    let exp = |extra: &[&Path]| {
        let mut a: Vec<PathBuf> = [
            p("experiment"),
            p("dnn"),
            p("--quick"),
            p("--quiet"),
            p("--corpus"),
            &manifest,
            p("--out"),
            &out,
        ]
        .iter()
        .map(|x| x.to_path_buf())
        .collect();
        a.extend(extra.iter().map(|x| x.to_path_buf()));
        a
    };
    let run = |extra: &[&Path], needles: &[&str]| {
        let a = exp(extra);
        let refs: Vec<&Path> = a.iter().map(PathBuf::as_path).collect();
        refused(c.parent().unwrap(), &refs, needles);
        assert!(!out.exists(), "the results folder was created");
    };
    // --write-baseline could overwrite the corpus manifest (after the whole run).
    run(
        &[p("--write-baseline"), &manifest],
        &["--write-baseline", "--corpus", &s(&manifest)],
    );
    // The corpus inside the folder of stored steps (which --fresh empties).
    run(
        &[p("--steps"), c.parent().unwrap()],
        &["--steps", "folder written over", &s(&manifest)],
    );
    // A new baseline among the results.
    let into = out.join("models/b.json");
    run(
        &[p("--write-baseline"), &into],
        &["--write-baseline", "--out's models/"],
    );
    // The noise-free and speech-determined head tracks the manifest names are inputs too.
    let truth = c.join("truth/spk1_rec1_head_speech.npy");
    run(
        &[p("--write-baseline"), &truth],
        &[
            "--write-baseline",
            "speech-determined head motion",
            &s(&truth),
        ],
    );
    std::fs::remove_dir_all(c.parent().unwrap()).unwrap();
}
