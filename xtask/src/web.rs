//! `cargo xtask web build|serve|test`: hmsynth in the browser.
//!
//! - `build [--bundle DIR] [--out DIR]`: the static site. The wasm module (`crates/web`, built
//!   for `wasm32-unknown-unknown` in release), the page (`web/*.html|js|css`), three.js from
//!   `web/node_modules` (`npm ci` in `web/` when missing) and the bundle packed into
//!   `bundle.hmspack`.
//! - `serve [--dir DIR] [--port P]`: a static file server on 127.0.0.1 (the page needs HTTP:
//!   browsers refuse to fetch a wasm module from `file://`).
//! - `test [--bundle DIR]`: the browser test. Trains a small bundle on a simulated corpus
//!   (without `--bundle`), computes the native `synth` motion of `fixtures/speech/arctic_a0007.wav`,
//!   builds and serves the site, and runs `web/test/browser.mjs` in a headless Chromium,
//!   which checks the page's motion against the native one, the head in the scene, the
//!   downloads and the hostile inputs. `--measure` adds the timing of a 4-minute recording.

use anyhow::{bail, Context, Result};
use clap::{Args as ClapArgs, Subcommand};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

/// `cargo xtask web`.
#[derive(ClapArgs)]
pub(crate) struct Args {
    #[command(subcommand)]
    command: WebCommand,
}

#[derive(Subcommand)]
enum WebCommand {
    /// Build the static site: HTML, JS, the wasm module, three.js and the packed bundle.
    Build(BuildArgs),
    /// Serve a built site on 127.0.0.1.
    Serve(ServeArgs),
    /// Test the page in a headless Chromium against the native synthesis (what .ci/web runs).
    Test(TestArgs),
}

#[derive(ClapArgs)]
struct BuildArgs {
    /// The system bundle the page loads at start (`experiment` writes them under
    /// `OUT/models/<system>/`).
    #[arg(
        long,
        default_value = "target/hmsynth-results/dnn-blstm-bn-quick/models/dnn-blstm-bn"
    )]
    bundle: PathBuf,
    /// Where the site goes (emptied first).
    #[arg(long, default_value = "target/web/site")]
    out: PathBuf,
}

#[derive(ClapArgs)]
struct ServeArgs {
    /// The site folder (`web build --out`).
    #[arg(long, default_value = "target/web/site")]
    dir: PathBuf,
    /// The port on 127.0.0.1.
    #[arg(long, default_value_t = 8000)]
    port: u16,
}

#[derive(ClapArgs)]
struct TestArgs {
    /// A bundle to test with (default: a small one trained here on a simulated corpus).
    #[arg(long)]
    bundle: Option<PathBuf>,
    /// The Chromium binary.
    #[arg(long, default_value = "/usr/bin/chromium")]
    chromium: PathBuf,
    /// Also time a 4-minute recording in the browser and natively, and report the sizes.
    #[arg(long)]
    measure: bool,
    /// Where the test works (emptied first).
    #[arg(long, default_value = "target/web/test")]
    work: PathBuf,
}

pub(crate) fn run(args: &Args) -> Result<()> {
    match &args.command {
        WebCommand::Build(a) => {
            let report = build_site(&a.bundle, &a.out)?;
            println!(
                "{}: the site ({} wasm bytes, {} gzipped; bundle {} bytes); serve it with `cargo xtask web serve --dir {}`",
                a.out.display(),
                report.wasm,
                report.wasm_gzip,
                report.bundle,
                a.out.display()
            );
            Ok(())
        }
        WebCommand::Serve(a) => {
            let listener = TcpListener::bind(("127.0.0.1", a.port))
                .with_context(|| format!("--port {}: cannot listen on 127.0.0.1", a.port))?;
            if !a.dir.join("index.html").is_file() {
                bail!(
                    "--dir {}: no index.html (build the site with `cargo xtask web build`)",
                    a.dir.display()
                );
            }
            println!(
                "serving {} on http://127.0.0.1:{}/ (Ctrl-C stops)",
                a.dir.display(),
                a.port
            );
            serve(listener, a.dir.clone());
            Ok(())
        }
        WebCommand::Test(a) => test(a),
    }
}

/// Sizes of a built site.
struct SiteReport {
    wasm: u64,
    wasm_gzip: u64,
    bundle: u64,
}

/// The workspace root (xtask lives in `<root>/xtask`).
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

fn cargo() -> String {
    std::env::var("CARGO").unwrap_or_else(|_| "cargo".into())
}

/// Builds the wasm module in release and returns its path.
fn build_wasm() -> Result<PathBuf> {
    let status = Command::new(cargo())
        .current_dir(root())
        // 128-bit SIMD (every current browser runs it): `wide`'s vectors in the networks'
        // kernels and LLVM's vectorised loops instead of scalar code.
        .env(
            "CARGO_TARGET_WASM32_UNKNOWN_UNKNOWN_RUSTFLAGS",
            "-C target-feature=+simd128",
        )
        // The library as a cdylib for this target only (a native cdylib would have to link a
        // BLAS that a workspace build turns on for ndarray).
        .args([
            "rustc",
            "--locked",
            "--release",
            "-p",
            "hms-web",
            "--lib",
            "--crate-type",
            "cdylib",
            "--target",
            "wasm32-unknown-unknown",
        ])
        .status()
        .context("running cargo build for wasm32-unknown-unknown")?;
    if !status.success() {
        bail!(
            "building crates/web for wasm32-unknown-unknown failed (is the target installed? `rustup target add wasm32-unknown-unknown`)"
        );
    }
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("target"));
    Ok(target.join("wasm32-unknown-unknown/release/hms_web.wasm"))
}

/// `web/node_modules`, installed with `npm ci` when three.js is missing.
fn node_modules() -> Result<PathBuf> {
    let web = root().join("web");
    let nm = web.join("node_modules");
    if !nm.join("three/build/three.module.js").is_file() {
        println!("web: npm ci in {}", web.display());
        let status = Command::new("npm")
            .current_dir(&web)
            .args(["ci", "--no-audit", "--no-fund"])
            .status()
            .context("running npm ci (node 18 or later and npm are needed)")?;
        if !status.success() {
            bail!("npm ci in {} failed", web.display());
        }
    }
    Ok(nm)
}

fn copy(from: &Path, to: &Path) -> Result<u64> {
    std::fs::copy(from, to)
        .with_context(|| format!("copying {} to {}", from.display(), to.display()))
}

fn gzip_len(bytes: &[u8]) -> Result<u64> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    e.write_all(bytes)?;
    Ok(e.finish()?.len() as u64)
}

/// Reads an unsigned LEB128 number at `*at`.
fn leb128(b: &[u8], at: &mut usize) -> Result<usize> {
    let mut v = 0usize;
    for shift in (0..35).step_by(7) {
        let byte = *b.get(*at).context("truncated LEB128 number")?;
        *at += 1;
        v |= usize::from(byte & 0x7f) << shift;
        if byte & 0x80 == 0 {
            return Ok(v);
        }
    }
    bail!("LEB128 number longer than 5 bytes")
}

/// The module without its custom sections (debug information, names, producers), which the
/// page does not need: the release profile keeps line tables for native backtraces.
fn strip_custom_sections(b: &[u8]) -> Result<Vec<u8>> {
    if b.get(..8) != Some(b"\0asm\x01\0\0\0".as_slice()) {
        bail!("no wasm version 1 header");
    }
    let mut out = b[..8].to_vec();
    let mut at = 8;
    while at < b.len() {
        let start = at;
        let id = b[at];
        at += 1;
        let len = leb128(b, &mut at)?;
        let end = at
            .checked_add(len)
            .filter(|&e| e <= b.len())
            .context("truncated section")?;
        if id != 0 {
            out.extend_from_slice(&b[start..end]);
        }
        at = end;
    }
    Ok(out)
}

/// The page's files in `web/`.
const PAGE: [&str; 4] = ["index.html", "style.css", "app.js", "hmsynth.js"];

/// The file `web build` and `web test` leave in the folders they write, so that a later run
/// replaces only a folder one of them wrote.
const MARKER: &str = ".hmsynth-web";

/// Checks that `dir` may be replaced by a command's output: absent, empty, or written by
/// `web build` / `web test` before (it holds [`MARKER`]). Any other folder is refused before
/// anything is removed.
fn check_fresh(flag: &str, dir: &Path) -> Result<()> {
    match std::fs::read_dir(dir) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e).with_context(|| format!("{flag} {}", dir.display())),
        Ok(mut entries) => {
            if entries.next().is_some() && !dir.join(MARKER).is_file() {
                bail!(
                    "{flag} {}: the folder exists, is not empty and was not written by `cargo xtask web` (it has no {MARKER}); choose a new or empty folder (nothing was removed)",
                    dir.display()
                );
            }
            Ok(())
        }
    }
}

/// Empties `dir` (checked by [`check_fresh`]) and marks it as this command's.
fn make_fresh(flag: &str, dir: &Path) -> Result<()> {
    check_fresh(flag, dir)?;
    if dir.exists() {
        std::fs::remove_dir_all(dir)
            .with_context(|| format!("{flag} {}: cannot empty it", dir.display()))?;
    }
    std::fs::create_dir_all(dir)
        .with_context(|| format!("{flag} {}: cannot create it", dir.display()))?;
    std::fs::write(
        dir.join(MARKER),
        "written by cargo xtask web; the next run replaces this folder\n",
    )
    .with_context(|| format!("{flag} {}", dir.display()))
}

fn build_site(bundle: &Path, out: &Path) -> Result<SiteReport> {
    crate::guard::Guard::new()
        .reads_folder("--bundle", bundle)?
        .writes_folder("--out", out)?
        .check()?;
    check_fresh("--out", out)?;
    if !bundle.join(hms_system::format::MANIFEST).is_file() {
        bail!(
            "--bundle {}: not a system bundle folder (train one with `cargo xtask experiment dnn-blstm-bn --quick`, which writes target/hmsynth-results/dnn-blstm-bn-quick/models/dnn-blstm-bn)",
            bundle.display()
        );
    }
    // Loaded and validated natively first: a bad bundle fails here, not in the page.
    hms_system::SystemBundle::load(bundle)
        .with_context(|| format!("--bundle {}", bundle.display()))?;
    let files = hms_web::bundle_files(bundle)?;
    let wasm = build_wasm()?;
    let nm = node_modules()?;
    make_fresh("--out", out)?;
    std::fs::create_dir_all(out.join("vendor"))
        .with_context(|| format!("--out {}: cannot create it", out.display()))?;
    let web = root().join("web");
    for f in PAGE {
        copy(&web.join(f), &out.join(f))?;
    }
    // three.js as its package ships it: the module and the core it imports.
    for f in ["three.module.js", "three.core.js"] {
        copy(&nm.join("three/build").join(f), &out.join("vendor").join(f))?;
    }
    copy(&nm.join("three/LICENSE"), &out.join("vendor/three.LICENSE"))?;
    let wasm_bytes = std::fs::read(&wasm).with_context(|| format!("reading {}", wasm.display()))?;
    let wasm_bytes = strip_custom_sections(&wasm_bytes)
        .with_context(|| format!("{}: not a wasm module", wasm.display()))?;
    std::fs::write(out.join("hms_web.wasm"), &wasm_bytes)?;
    let packed = hms_web::pack(&files);
    std::fs::write(out.join("bundle.hmspack"), &packed)?;
    Ok(SiteReport {
        wasm: wasm_bytes.len() as u64,
        wasm_gzip: gzip_len(&wasm_bytes)?,
        bundle: packed.len() as u64,
    })
}

/// Serves `dir` until the process ends, one thread per connection.
fn serve(listener: TcpListener, dir: PathBuf) {
    for stream in listener.incoming().flatten() {
        let dir = dir.clone();
        std::thread::spawn(move || {
            let _ = answer(stream, &dir);
        });
    }
}

fn content_type(p: &Path) -> &'static str {
    match p.extension().and_then(|e| e.to_str()) {
        Some("html") => "text/html; charset=utf-8",
        Some("js") => "text/javascript; charset=utf-8",
        Some("css") => "text/css; charset=utf-8",
        Some("wasm") => "application/wasm",
        Some("wav") => "audio/wav",
        Some("json") => "application/json",
        Some("csv" | "txt" | "bvh") => "text/plain; charset=utf-8",
        _ => "application/octet-stream",
    }
}

/// Answers one GET request with a file of `dir` (no `..`, no hidden files), or 404.
fn answer(mut stream: TcpStream, dir: &Path) -> std::io::Result<()> {
    let mut reader = BufReader::new(stream.try_clone()?);
    let mut line = String::new();
    reader.read_line(&mut line)?;
    loop {
        let mut h = String::new();
        if reader.read_line(&mut h)? == 0 || h == "\r\n" || h == "\n" {
            break;
        }
    }
    let path = line.split_whitespace().nth(1).unwrap_or("/");
    let path = path.split(['?', '#']).next().unwrap_or("/");
    let rel = if path.ends_with('/') {
        format!("{path}index.html")
    } else {
        path.to_string()
    };
    let safe = rel
        .split('/')
        .filter(|s| !s.is_empty())
        .all(|s| !s.starts_with('.'));
    let file = dir.join(rel.trim_start_matches('/'));
    let body = if safe && line.starts_with("GET ") {
        std::fs::read(&file).ok()
    } else {
        None
    };
    match body {
        Some(b) => {
            write!(
                stream,
                "HTTP/1.1 200 OK\r\nContent-Type: {}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n",
                content_type(&file),
                b.len()
            )?;
            stream.write_all(&b)?;
        }
        None => {
            let msg = b"not found";
            write!(
                stream,
                "HTTP/1.1 404 Not Found\r\nContent-Type: text/plain\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                msg.len()
            )?;
            stream.write_all(msg)?;
        }
    }
    stream.flush()
}

/// A small dnn-blstm-bn bundle (with the inversion model) trained on a simulated corpus:
/// seconds on two cores, enough to compare the two builds' arithmetic.
fn small_bundle(work: &Path) -> Result<PathBuf> {
    use hms_system::experiment::{run_experiment, ExperimentInput, NoHooks};
    use hms_system::{EmaInput, System, SystemConfig};
    let corpus_dir = work.join("corpus");
    let cfg = hms_sim::SimConfig {
        seed: 5,
        speakers: 1,
        recordings: 3,
        minutes: 0.1,
    };
    let rep = hms_sim::simulate(&corpus_dir, &cfg)?;
    let m = hms_corpus::Manifest::load(&rep.manifest)?;
    let corpus = hms_corpus::load_corpus(&m, &hms_corpus::LoadConfig::default())?;
    let mut config = SystemConfig::quick();
    config.hidden = 12;
    config.cells = 4;
    config.train.schedule.max_epochs = 1;
    config.ema = EmaInput::Inversion;
    config.inversion = hms_articulatory::InversionConfig::tiny();
    let exp = run_experiment(
        &ExperimentInput {
            corpus: &corpus,
            corpus_name: &m.name,
            manifest_sha256: None,
            systems: &[System::DnnBlstmBn],
            config: &config,
            comparisons: false,
            diagnose: false,
            jobs_at_once: 1,
        },
        &mut NoHooks,
    )?;
    let dir = work.join("bundle");
    exp.bundles
        .first()
        .context("the experiment trained no bundle")?
        .save(&dir)?;
    Ok(dir)
}

/// Runs this xtask's `synth` on `wav` into `out` for `speaker` and returns the seconds it
/// took.
fn native_synth(bundle: &Path, speaker: &str, wav: &Path, out: &Path) -> Result<f64> {
    let t0 = Instant::now();
    let status = Command::new(std::env::current_exe()?)
        .arg("synth")
        .arg("--model")
        .arg(bundle)
        .args(["--speaker", speaker])
        .arg("--wav")
        .arg(wav)
        .arg("--out")
        .arg(out)
        .arg("--quiet")
        .status()
        .context("running xtask synth")?;
    if !status.success() {
        bail!("xtask synth --wav {} failed", wav.display());
    }
    Ok(t0.elapsed().as_secs_f64())
}

/// A `seconds`-long WAV of `src` repeated (16-bit, its rate).
fn long_wav(src: &Path, out: &Path, seconds: f64) -> Result<()> {
    let audio = hms_system::read_wav(src, 0)?;
    let n = (seconds * f64::from(audio.rate)) as usize;
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: audio.rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(out, spec)?;
    for k in 0..n {
        let x = audio.samples[k % audio.samples.len()];
        w.write_sample((x * 32768.0).round().clamp(-32768.0, 32767.0) as i16)?;
    }
    w.finalize()?;
    Ok(())
}

fn test(a: &TestArgs) -> Result<()> {
    let t0 = Instant::now();
    if !a.chromium.is_file() {
        bail!(
            "--chromium {}: not found (Debian: `apt-get install chromium`)",
            a.chromium.display()
        );
    }
    let mut guard = crate::guard::Guard::new();
    if let Some(b) = &a.bundle {
        guard.reads_folder("--bundle", b)?;
    }
    guard.writes_folder("--work", &a.work)?.check()?;
    make_fresh("--work", &a.work)?;
    let work = std::fs::canonicalize(&a.work)?;
    let bundle = match &a.bundle {
        Some(b) => b.clone(),
        None => {
            println!("web test: training a small dnn-blstm-bn bundle on a simulated corpus");
            small_bundle(&work)?
        }
    };
    let site = work.join("site");
    let report = build_site(&bundle, &site)?;
    let fixture = root().join("fixtures/speech/arctic_a0007.wav");
    copy(&fixture, &site.join("fixture.wav"))?;
    // The speaker the page picks when none is named.
    let speaker = hms_web::Session::open("bundle", hms_web::bundle_files(&bundle)?)?
        .info()
        .default_speaker
        .clone();
    let reference = work.join("native.csv");
    let native_s = native_synth(&bundle, &speaker, &fixture, &reference)?;
    // Hostile inputs the page must refuse with a message.
    std::fs::write(
        site.join("not-a-wav.wav"),
        b"this is text, not RIFF audio\n",
    )?;
    let mut files = hms_web::bundle_files(&bundle)?;
    if let Some(first) = files.keys().find(|k| k.ends_with(".hmsnet")).cloned() {
        files.remove(&first);
    }
    std::fs::write(site.join("missing-model.hmspack"), hms_web::pack(&files))?;
    let mut measure = Vec::new();
    if a.measure {
        let long = site.join("long.wav");
        long_wav(&fixture, &long, 240.0)?;
        let long_ref = work.join("native-long.csv");
        let secs = native_synth(&bundle, &speaker, &long, &long_ref)?;
        measure = vec![
            "--long-url".to_string(),
            "long.wav".to_string(),
            "--long-native-seconds".to_string(),
            format!("{secs}"),
        ];
    }
    let listener = TcpListener::bind(("127.0.0.1", 0))?;
    let port = listener.local_addr()?.port();
    let served = site.clone();
    std::thread::spawn(move || serve(listener, served));
    let nm = node_modules()?;
    let script = root().join("web/test/browser.mjs");
    let result = work.join("browser.json");
    let status = Command::new("node")
        .env("NODE_PATH", &nm)
        .arg(&script)
        .args(["--url", &format!("http://127.0.0.1:{port}/")])
        .arg("--chromium")
        .arg(&a.chromium)
        .arg("--reference")
        .arg(&reference)
        .arg("--native-seconds")
        .arg(format!("{native_s}"))
        .arg("--site")
        .arg(&site)
        .arg("--out")
        .arg(&result)
        .args(&measure)
        .status()
        .context("running node web/test/browser.mjs")?;
    let mut text = String::new();
    if let Ok(mut f) = std::fs::File::open(&result) {
        f.read_to_string(&mut text)?;
    }
    println!("{}", text.trim());
    if !status.success() {
        bail!(
            "the browser test failed (details above; the work folder is {})",
            work.display()
        );
    }
    println!(
        "web test: passed in {:.1} s (wasm {} bytes, {} gzipped)",
        t0.elapsed().as_secs_f64(),
        report.wasm,
        report.wasm_gzip
    );
    Ok(())
}
