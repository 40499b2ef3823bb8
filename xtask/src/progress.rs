//! Progress of long commands: bars on a terminal (indicatif), a plain line per step when
//! output goes to a file or a CI log, nothing with `--quiet`; Ctrl-C handling; the folder of
//! resumable steps. This is where `hms_system::experiment::Hooks` meets the terminal and the disk.

use hms_system::experiment::{Event, Hooks, StepKey};
use hms_system::SystemError;
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// How progress is shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Mode {
    /// Bars (stderr is a terminal).
    Bars,
    /// One line per step and epoch (logs).
    Lines,
    /// Nothing.
    Quiet,
}

impl Mode {
    /// Bars on a terminal, lines otherwise, nothing if `quiet`.
    pub(crate) fn detect(quiet: bool) -> Self {
        if quiet {
            Mode::Quiet
        } else if std::io::stderr().is_terminal() {
            Mode::Bars
        } else {
            Mode::Lines
        }
    }
}

/// Installs the Ctrl-C handler once; the flag turns true on the first Ctrl-C. A second
/// Ctrl-C ends the process at once.
pub(crate) fn interrupt_flag() -> Arc<AtomicBool> {
    static FLAG: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();
    FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        let f = flag.clone();
        // If a handler cannot be installed, Ctrl-C keeps its default effect (the results
        // already written are complete files either way).
        let _ = ctrlc::set_handler(move || {
            if f.swap(true, Ordering::SeqCst) {
                std::process::exit(130);
            }
        });
        flag
    })
    .clone()
}

fn bar_style() -> ProgressStyle {
    ProgressStyle::with_template("{prefix:>18} [{bar:30}] {percent:>3}% {msg} (eta {eta})")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ")
}

/// Progress, cancellation and the step store of one `experiment` run.
pub(crate) struct RunHooks {
    mode: Mode,
    multi: MultiProgress,
    overall: Option<ProgressBar>,
    /// One bar per network training now (two with two jobs at once).
    nets: BTreeMap<String, ProgressBar>,
    /// Steps begun.
    begun: usize,
    steps: Option<PathBuf>,
    interrupted: Arc<AtomicBool>,
    started: Instant,
    /// Steps reused from the store.
    pub(crate) reused: Vec<String>,
}

impl RunHooks {
    /// Hooks showing progress as `mode` says, storing steps under `steps` (if given).
    pub(crate) fn new(mode: Mode, steps: Option<PathBuf>) -> Self {
        let multi = MultiProgress::with_draw_target(if mode == Mode::Bars {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        });
        Self {
            mode,
            multi,
            overall: None,
            nets: BTreeMap::new(),
            begun: 0,
            steps,
            interrupted: interrupt_flag(),
            started: Instant::now(),
            reused: Vec::new(),
        }
    }

    /// Prints a line above the bars (or as a line in line mode).
    pub(crate) fn line(&self, text: &str) {
        match self.mode {
            Mode::Bars => {
                let _ = self.multi.println(text);
            }
            Mode::Lines => println!("{text}"),
            Mode::Quiet => {}
        }
    }

    /// Removes the bars.
    pub(crate) fn clear(&mut self) {
        for b in std::mem::take(&mut self.nets).into_values() {
            b.finish_and_clear();
        }
        if let Some(b) = self.overall.take() {
            b.finish_and_clear();
        }
    }

    /// Whether Ctrl-C was pressed.
    pub(crate) fn was_interrupted(&self) -> bool {
        self.interrupted.load(Ordering::SeqCst)
    }

    fn step_path(&self, key: &StepKey) -> Option<PathBuf> {
        let stem: String = key
            .name
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        self.steps
            .as_ref()
            .map(|d| d.join(format!("{stem}-{}.step", &key.hash[..16])))
    }
}

impl Hooks for RunHooks {
    fn event(&mut self, e: Event<'_>) {
        match e {
            Event::StepStarted {
                step,
                index,
                of,
                reused,
                trains: _,
            } => {
                let how = if reused {
                    " (stored result reused)"
                } else {
                    ""
                };
                if reused {
                    self.reused.push(step.to_string());
                }
                match self.mode {
                    Mode::Bars => {
                        let o = self.overall.get_or_insert_with(|| {
                            let b = self.multi.add(ProgressBar::new(of as u64));
                            b.set_style(bar_style());
                            b.set_prefix("steps");
                            b
                        });
                        // Steps begun so far: with jobs at once, step numbers do not
                        // come in order.
                        o.set_position(self.begun as u64);
                        o.set_message(format!("{step}{how}"));
                    }
                    Mode::Lines => println!(
                        "[{}/{of}] {step}{how} ({:.0} s into the run)",
                        index + 1,
                        self.started.elapsed().as_secs_f64()
                    ),
                    Mode::Quiet => {}
                }
                self.begun += 1;
            }
            Event::Update {
                step,
                progress,
                max_epochs,
            } => {
                if self.mode == Mode::Bars {
                    let total = (max_epochs * progress.of) as u64;
                    let b = self.nets.entry(step.to_string()).or_insert_with(|| {
                        let b = self.multi.add(ProgressBar::new(total));
                        b.set_style(bar_style());
                        b.set_prefix(step.to_string());
                        b
                    });
                    if b.length() != Some(total) {
                        b.set_length(total);
                    }
                    b.set_position(((progress.epoch - 1) * progress.of + progress.done) as u64);
                }
            }
            Event::Epoch {
                step,
                report,
                max_epochs,
            } => {
                let text = format!(
                    "  [{step}] epoch {:>2}/{max_epochs}: train {:.4}, valid {:.4} (lr {}, momentum {}, {} updates, {:.1} s, {:.0} frames/s)",
                    report.epoch,
                    report.train_loss,
                    report.valid_loss,
                    report.lr,
                    report.momentum,
                    report.updates,
                    report.seconds,
                    report.frames as f64 / report.seconds.max(1e-9)
                );
                if let Some(b) = self.nets.get(step) {
                    b.set_message(format!(
                        "epoch {}/{max_epochs} train {:.3} valid {:.3}",
                        report.epoch, report.train_loss, report.valid_loss
                    ));
                }
                self.line(&text);
            }
            Event::StepDone { step, seconds } => {
                if let Some(b) = self.nets.remove(step) {
                    b.finish_and_clear();
                }
                if self.mode == Mode::Lines {
                    println!("  [{step}] done in {seconds:.1} s");
                }
            }
            Event::Retrains { step } => {
                // Announced as reused, it trains after all: it is not reused.
                self.reused.retain(|s| s != step);
            }
            Event::Note { step, message } => self.line(&format!("  [{step}] {message}")),
        }
    }

    fn cancelled(&self) -> bool {
        self.was_interrupted()
    }

    fn load_step(&mut self, key: &StepKey) -> Option<Vec<u8>> {
        hms_track::read_bounded(&self.step_path(key)?, hms_track::MAX_READ_LEN).ok()
    }

    fn save_step(&mut self, key: &StepKey, bytes: &[u8]) -> hms_system::Result<()> {
        let Some(path) = self.step_path(key) else {
            return Ok(());
        };
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)
                .map_err(|e| SystemError::Store(format!("{}: {e}", dir.display())))?;
        }
        hms_track::write_atomic(&path, |w| std::io::Write::write_all(w, bytes))
            .map_err(|e| SystemError::Store(e.to_string()))
    }
}

/// A bar for reading or writing `total` units (or lines every 10% when not on a terminal).
pub(crate) struct Meter {
    bar: Option<ProgressBar>,
    mode: Mode,
    total: u64,
    next_line: u64,
    what: String,
}

impl Meter {
    pub(crate) fn new(mode: Mode, total: u64, what: &str) -> Self {
        let bar = (mode == Mode::Bars).then(|| {
            let b = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
            b.set_style(bar_style());
            b.set_prefix(what.to_string());
            b
        });
        Self {
            bar,
            mode,
            total,
            next_line: 0,
            what: what.to_string(),
        }
    }

    pub(crate) fn set(&mut self, done: u64) {
        if let Some(b) = &self.bar {
            b.set_position(done);
        } else if self.mode == Mode::Lines && self.total > 0 && done >= self.next_line {
            println!("{}: {}%", self.what, 100 * done / self.total);
            self.next_line = done + self.total / 10;
        }
    }

    pub(crate) fn finish(self) {
        if let Some(b) = self.bar {
            b.finish_and_clear();
        }
    }
}

/// The folder of stored steps of a results folder.
pub(crate) fn steps_dir(out: &Path) -> PathBuf {
    out.join("steps")
}
