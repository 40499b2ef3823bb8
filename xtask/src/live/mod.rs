//! `cargo xtask live`: head motion while someone speaks. Audio comes in (a microphone, a WAV
//! stream on stdin, or a WAV file paced at real time), a causal engine turns it into one head
//! rotation per 10 ms frame, and each frame goes out as it becomes final: to an avatar tool
//! over the VMC protocol (`--vmc`), as CSV lines (`--csv`), and into a recording written
//! atomically at the end (`--record`).
//!
//! The parts: [`engine`] (the trait the synthesiser implements), [`input`] (the sources),
//! [`vmc`] (the OSC sender and the angle conversion), [`sink`] (CSV), [`record`] (the
//! recording), [`latency`] (what a run measures). The audio path never waits on an output:
//! the VMC sender has its own thread behind a bounded queue, and frames that do not fit are
//! dropped and counted. A run ends at the audio's end (stdin closing included), on Ctrl-C, or
//! on an error; each way, the engine is finished and the recording written.

pub(crate) mod engine;
pub(crate) mod input;
pub(crate) mod latency;
pub(crate) mod record;
pub(crate) mod sink;
pub(crate) mod vmc;

use anyhow::{bail, Context, Result};
use engine::{centre_sample, LiveEngine, LiveFrame};
use input::{Input, Msg};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::RecvTimeoutError;
use std::time::{Duration, Instant};

/// Flags of `live`.
#[derive(clap::Args, Debug)]
pub(crate) struct Args {
    /// A trained causal system bundle folder (a non-causal one is refused).
    #[arg(long, required_unless_present = "list_devices")]
    model: Option<PathBuf>,
    /// Whose head-motion style (a speaker of the bundle; see `synth --speaker`).
    #[arg(long)]
    speaker: Option<String>,
    /// The audio: `-` for a WAV stream on stdin (`arecord -t wav`, `ffmpeg -f wav -`), or a
    /// WAV file played at real time; without it, the microphone.
    #[arg(long)]
    input: Option<String>,
    /// With `--input FILE`: no pacing, the file as fast as the engine takes it.
    #[arg(long)]
    fast: bool,
    /// The channel of the speaker in a WAV input (0-based).
    #[arg(long, default_value_t = 0,
          value_parser = crate::limited::<usize>(&hms_system::limits::CHANNEL))]
    channel: usize,
    /// The microphone by name (see `--list-devices`; default: the default input device).
    #[arg(long)]
    device: Option<String>,
    /// Print the input devices and their supported configs, and exit.
    #[arg(long)]
    list_devices: bool,
    /// Stream the head rotation over the VMC protocol (OSC over UDP) to HOST:PORT, or HOST
    /// on port 39539 (VSeeFace's, VNyan's and VMC4B's default).
    #[arg(long, value_parser = parse_vmc)]
    vmc: Option<SocketAddr>,
    /// With `--vmc`: also drive the `Neck` bone, which takes a third of the rotation.
    #[arg(long, requires = "vmc")]
    neck: bool,
    /// Print `time_s,pitch_deg,yaw_deg,roll_deg` lines as frames are made: `-` for stdout,
    /// or a file.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Write everything emitted to OUT.bvh, OUT.csv or OUT.npy (+ `.json` sidecar) when the
    /// run ends (audio end, stdin closing, Ctrl-C), atomically.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Alive motion: replace the fast part of the causal output by K times a sample of the
    /// bundle's motion model (see `synth --alive`), with the live path's causal high band and
    /// pauses; 0 (the default) is the deterministic motion; 0..=10.
    #[arg(long, default_value_t = 0.0,
          value_parser = crate::limited::<f64>(&hms_system::limits::ALIVE))]
    alive: f64,
    /// Seed of the alive motion (the same seed and audio give the same motion).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// No summary at the end.
    #[arg(long)]
    quiet: bool,
}

fn parse_vmc(s: &str) -> std::result::Result<SocketAddr, String> {
    vmc::parse_addr(s).map_err(|e| format!("{e:#}"))
}

/// Opens `args.model` (with `args.speaker`, or the bundle's default speaker) as the causal
/// synthesiser at `rate` Hz, refusing a bundle that is not causal (naming its system).
///
/// The bundle is loaded once and lives as long as the process (the `live` command runs one
/// stream and exits), so the synthesiser can borrow it.
///
/// # Errors
/// The model cannot be loaded, is not causal, or lacks the speaker.
pub(crate) fn open_engine(args: &Args, rate: u32) -> Result<Box<dyn LiveEngine>> {
    let Some(model) = args.model.as_deref() else {
        bail!("--model DIR is needed (a causal system bundle)");
    };
    let bundle = match &args.speaker {
        Some(s) => hms_system::SystemBundle::load_speaker(model, s),
        None => hms_system::SystemBundle::load_default(model),
    }
    .with_context(|| format!("--model {}", model.display()))?;
    let bundle: &'static hms_system::SystemBundle = Box::leak(Box::new(bundle));
    let speaker = match &args.speaker {
        Some(s) => s.clone(),
        None => bundle.default_speaker()?.to_string(),
    };
    let opts = hms_system::SynthOptions {
        alive: args.alive,
        alive_seed: args.seed,
        ..hms_system::SynthOptions::default()
    };
    let live = bundle
        .live(rate, &speaker, &opts)
        .with_context(|| format!("--model {}", model.display()))?;
    Ok(Box::new(live))
}

/// Where the frames go.
pub(crate) struct Outputs {
    pub(crate) vmc: Option<vmc::VmcSender>,
    pub(crate) csv: Option<sink::CsvSink>,
    pub(crate) record: Option<record::Recording>,
}

/// What a run did.
#[derive(Debug)]
pub(crate) struct RunReport {
    /// Frames emitted.
    pub(crate) frames: usize,
    /// Input samples consumed.
    pub(crate) samples: u64,
    /// Wall seconds from the start of the loop to the end of the outputs.
    pub(crate) wall_seconds: f64,
    /// Process CPU time over the run as a share of one core (NaN if unknown).
    pub(crate) cpu_share: f64,
    /// The VMC sender's counts, with `--vmc`.
    pub(crate) send: Option<vmc::SendStats>,
    /// Input blocks dropped because the queue was full (the microphone).
    pub(crate) overflow: u64,
    /// Whether Ctrl-C (or `stop`) ended the run.
    pub(crate) interrupted: bool,
    /// Frames written to `--record`.
    pub(crate) recorded: usize,
}

/// Hands each frame to the outputs, checking that frames come in order from 0.
struct Emitter<'a> {
    outputs: &'a mut Outputs,
    next: usize,
    rate: u32,
    lookahead: u64,
}

impl Emitter<'_> {
    fn emit(&mut self, frames: &[LiveFrame], log: &latency::ArrivalLog) -> Result<()> {
        for f in frames {
            if f.frame != self.next {
                bail!(
                    "the engine emitted frame {} where frame {} was due",
                    f.frame,
                    self.next
                );
            }
            self.next += 1;
            if let Some(r) = self.outputs.record.as_mut() {
                r.push(f);
            }
            if let Some(v) = &self.outputs.vmc {
                let c = centre_sample(f.frame, self.rate);
                let now = Instant::now();
                v.offer(vmc::Outgoing {
                    frame: *f,
                    centre_arrival: log.arrival(c).unwrap_or(now),
                    last_arrival: log.arrival(c + self.lookahead).unwrap_or(now),
                });
            }
            if let Some(c) = self.outputs.csv.as_mut() {
                if let Err(e) = c.frame(f) {
                    self.outputs.csv = None;
                    return Err(e);
                }
            }
        }
        Ok(())
    }
}

/// The loop of a run: blocks from `input` into `engine`, frames to `outputs`, until the
/// input ends, `stop` turns true, or something fails; then the engine is finished, the VMC
/// queue drained and the recording written, whichever way the loop ended.
///
/// # Errors
/// The engine's rate is not the input's, a read or decode error of the input, the engine's
/// errors, a CSV write error, the recording's write error (the first of these is returned,
/// after the recording has been written if it can be).
pub(crate) fn run<E: LiveEngine + ?Sized>(
    engine: &mut E,
    input: Input,
    mut outputs: Outputs,
    stop: &AtomicBool,
) -> Result<RunReport> {
    if engine.rate() != input.rate {
        bail!(
            "{}: {} Hz audio, but the engine was opened for {} Hz",
            input.name,
            input.rate,
            engine.rate()
        );
    }
    let t0 = Instant::now();
    let cpu0 = latency::cpu_seconds();
    let rate = input.rate;
    let mut log = latency::ArrivalLog::default();
    let mut frames = Vec::new();
    let mut failure: Option<anyhow::Error> = None;
    let mut interrupted = false;
    let mut em = Emitter {
        outputs: &mut outputs,
        next: 0,
        rate,
        lookahead: engine.lookahead_samples() as u64,
    };
    input.start()?;
    loop {
        if stop.load(Ordering::SeqCst) {
            interrupted = true;
            break;
        }
        match input.rx.recv_timeout(Duration::from_millis(50)) {
            Ok(Msg::Block(samples, at)) => {
                log.push(samples.len(), at);
                frames.clear();
                if let Err(e) = engine
                    .push(&samples, &mut frames)
                    .and_then(|()| em.emit(&frames, &log))
                {
                    failure = Some(e);
                    break;
                }
                log.forget_before(centre_sample(em.next, rate));
                input.give_back(samples);
            }
            Ok(Msg::End) | Err(RecvTimeoutError::Disconnected) => break,
            Ok(Msg::Error(e)) => {
                failure = Some(e);
                break;
            }
            Err(RecvTimeoutError::Timeout) => {}
        }
    }
    frames.clear();
    let fin = engine
        .finish(&mut frames)
        .and_then(|()| em.emit(&frames, &log));
    if let Err(e) = fin {
        failure.get_or_insert(e);
    }
    let frames_out = em.next;
    let send = match outputs.vmc.take() {
        Some(v) => Some(v.finish()?),
        None => None,
    };
    let mut recorded = 0;
    if let Some(r) = &outputs.record {
        match r.write(&input.name) {
            Ok(()) => recorded = r.len(),
            Err(e) => {
                failure.get_or_insert(e);
            }
        }
    }
    if let Some(e) = failure {
        return Err(e);
    }
    let wall_seconds = t0.elapsed().as_secs_f64();
    let cpu_share = match (cpu0, latency::cpu_seconds()) {
        (Some(a), Some(b)) => (b - a) / wall_seconds.max(1e-9),
        _ => f64::NAN,
    };
    Ok(RunReport {
        frames: frames_out,
        samples: log.total(),
        wall_seconds,
        cpu_share,
        send,
        overflow: input.overflow.load(Ordering::Relaxed),
        interrupted,
        recorded,
    })
}

/// Fails early (before any audio is read) if `out`'s folder does not exist or cannot be
/// written, or `out` is a folder.
fn check_writable(flag: &str, out: &Path) -> Result<()> {
    let dir = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if !dir.is_dir() {
        bail!(
            "{flag} {}: folder {} does not exist",
            out.display(),
            dir.display()
        );
    }
    if out.is_dir() {
        bail!("{flag} {} is a folder", out.display());
    }
    hms_track::check_writable(out).with_context(|| {
        format!(
            "{flag} {}: cannot write in {}",
            out.display(),
            dir.display()
        )
    })
}

/// `cargo xtask live`.
pub(crate) fn main(args: &Args) -> Result<()> {
    if args.list_devices {
        let devices = input::list_devices()?;
        if devices.is_empty() {
            eprintln!("live: the audio host has no input devices");
        }
        for (name, configs) in devices {
            println!("{name}");
            for c in configs {
                println!("    {c}");
            }
        }
        return Ok(());
    }
    let Some(model) = &args.model else {
        bail!("--model DIR is needed (a causal system bundle)");
    };
    let file = args
        .input
        .as_deref()
        .filter(|s| *s != "-")
        .map(PathBuf::from);
    if args.fast && file.is_none() {
        bail!(
            "--fast applies to --input FILE only (stdin and the microphone come at their own pace)"
        );
    }
    if args.device.is_some() && args.input.is_some() {
        bail!("--device chooses a microphone; it cannot go with --input");
    }
    let csv_file = args.csv.as_deref().filter(|p| p.as_os_str() != "-");
    let mut guard = crate::guard::Guard::new();
    guard.reads_folder("--model", model)?;
    if let Some(f) = &file {
        guard.reads("--input", f)?;
    }
    if let Some(c) = csv_file {
        guard.writes("--csv", c)?;
    }
    if let Some(r) = &args.record {
        match record::format_of(r)? {
            record::Format::Npy => guard.writes_track("--record", r)?,
            _ => guard.writes("--record", r)?,
        };
    }
    guard.check()?;
    if let Some(c) = csv_file {
        check_writable("--csv", c)?;
    }
    if let Some(r) = &args.record {
        check_writable("--record", r)?;
    }
    let recording = args
        .record
        .as_deref()
        .map(record::Recording::new)
        .transpose()?;
    let input = match (&file, args.input.as_deref()) {
        (Some(f), _) => input::open_file(f, args.channel, args.fast, None)?,
        (None, Some(_)) => input::open_stream(std::io::stdin(), "stdin", args.channel)?,
        (None, None) => input::open_microphone(args.device.as_deref())?,
    };
    let mut engine = open_engine(args, input.rate)?;
    let vmc = match args.vmc {
        Some(a) => Some(vmc::VmcSender::start(a, args.neck, vmc::QUEUE_FRAMES)?),
        None => None,
    };
    let csv = match &args.csv {
        Some(p) if p.as_os_str() == "-" => {
            Some(sink::CsvSink::new(Box::new(std::io::stdout()), "-")?)
        }
        Some(p) => {
            let f = std::fs::File::create(p).with_context(|| format!("--csv {}", p.display()))?;
            Some(sink::CsvSink::new(Box::new(f), &p.display().to_string())?)
        }
        None => None,
    };
    let name = input.name.clone();
    let rate = input.rate;
    let stop = crate::progress::interrupt_flag();
    let outputs = Outputs {
        vmc,
        csv,
        record: recording,
    };
    let r = run(&mut engine, input, outputs, &stop)?;
    if !args.quiet {
        summary(&name, rate, &r, args.record.as_deref());
    }
    Ok(())
}

/// The end-of-run summary, on stderr (stdout may be carrying the CSV).
fn summary(name: &str, rate: u32, r: &RunReport, record: Option<&Path>) {
    eprintln!(
        "live: {} frames from {:.2} s of {name} in {:.2} s{}; CPU {:.0}% of a core",
        r.frames,
        r.samples as f64 / f64::from(rate),
        r.wall_seconds,
        if r.interrupted { " (interrupted)" } else { "" },
        r.cpu_share * 100.0
    );
    if r.overflow > 0 {
        eprintln!(
            "live: {} input blocks dropped (the queue was full)",
            r.overflow
        );
    }
    if let Some(s) = &r.send {
        let lat: Vec<f64> = s.latencies.iter().map(|l| l.0 * 1e3).collect();
        let comp: Vec<f64> = s.latencies.iter().map(|l| l.1 * 1e3).collect();
        let (m, p) = latency::median_p99(&lat);
        let (cm, cp) = latency::median_p99(&comp);
        eprintln!(
            "live: VMC {} sent, {} dropped, {} send errors{}; latency median {m:.1} ms, p99 {p:.1} ms (compute+queue {cm:.1} / {cp:.1} ms)",
            s.sent,
            s.dropped,
            s.errors,
            s.first_error
                .as_deref()
                .map(|e| format!(" (first: {e})"))
                .unwrap_or_default()
        );
    }
    if let Some(p) = record {
        eprintln!("live: {} frames recorded to {}", r.recorded, p.display());
    }
}

#[cfg(test)]
mod tests;
