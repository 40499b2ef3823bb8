//! Two jobs of an experiment at once on a two-thread pool give the bits of one job at a
//! time: with BLAS single-threaded, the networks split their products over the pool as
//! before, and a thread waiting at one job's split works on the other's. A failing job
//! ends the run with its own error. In its own test binary, since it sets the process-wide
//! single-threaded-BLAS switch.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_blas as _;
use hms_corpus::LoadedRecording;
use hms_system::experiment::{run_experiment, Event, Experiment, ExperimentInput, Hooks, StepKey};
use hms_system::{EmaInput, System, SystemConfig, SystemError};
use std::path::PathBuf;
use std::sync::OnceLock;

mod common;

fn tmp(name: &str) -> PathBuf {
    common::tmp("hms-system-jobs", name)
}

/// A tiny simulated corpus (2 speakers, 3 recordings each of 12 s).
fn corpus() -> &'static [LoadedRecording] {
    static C: OnceLock<Vec<LoadedRecording>> = OnceLock::new();
    C.get_or_init(|| common::simulated(&tmp("corpus"), &common::tiny()).1)
}

/// Settings whose products are large enough to be split over two threads (minibatches of
/// 256 frames by 160 x 160 weights), so that two jobs' networks share them; BLAS on one
/// thread and hms-nets splitting the products itself, as `experiment` runs.
fn split_config() -> SystemConfig {
    hms_blas::set_num_threads(1);
    hms_nets::set_single_threaded_blas(true);
    let mut cfg = SystemConfig::quick();
    cfg.hidden = 160;
    cfg.cells = 16;
    cfg.train.schedule.max_epochs = 2;
    cfg.ema = EmaInput::None;
    cfg
}

/// Runs `systems` on [`corpus`] in a two-thread pool.
fn run(
    systems: &[System],
    cfg: &SystemConfig,
    jobs_at_once: usize,
    hooks: &mut dyn Hooks,
) -> hms_system::Result<Experiment> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    pool.install(|| {
        run_experiment(
            &ExperimentInput {
                corpus: corpus(),
                corpus_name: "tiny",
                manifest_sha256: None,
                systems,
                config: cfg,
                comparisons: true,
                diagnose: false,
                jobs_at_once,
            },
            hooks,
        )
    })
}

/// Records the steps a run announces and ends, in order.
#[derive(Default)]
struct StepOrder {
    started: Vec<(usize, String)>,
    /// `(started, name)`: `true` for a start, `false` for an end.
    events: Vec<(bool, String)>,
}

impl Hooks for StepOrder {
    fn event(&mut self, event: Event<'_>) {
        match event {
            Event::StepStarted { step, index, .. } => {
                self.started.push((index, step.to_string()));
                self.events.push((true, step.to_string()));
            }
            Event::StepDone { step, .. } => {
                self.events.push((false, step.to_string()));
            }
            _ => {}
        }
    }
}

/// The job a step belongs to: `bottleneck`, or its system.
fn job_of(step: &str) -> &str {
    step.split('/').next().unwrap_or(step)
}

/// `v` without the wall times (every key that ends in `seconds`, and the timings), which
/// differ from run to run.
fn without_times(mut v: serde_json::Value) -> serde_json::Value {
    fn strip(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Object(m) => {
                m.retain(|k, _| !k.ends_with("seconds") && k != "timings");
                m.values_mut().for_each(strip);
            }
            serde_json::Value::Array(a) => a.iter_mut().for_each(strip),
            _ => {}
        }
    }
    strip(&mut v);
    v
}

/// The files of a saved bundle, sorted, with their bytes.
fn saved(b: &hms_system::SystemBundle, name: &str) -> Vec<(std::ffi::OsString, Vec<u8>)> {
    let d = tmp(name);
    b.save(&d).unwrap();
    let mut f: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    f.sort();
    f.iter()
        .map(|p| (p.file_name().unwrap().to_owned(), std::fs::read(p).unwrap()))
        .collect()
}

#[test]
fn two_jobs_at_once_give_the_bits_of_one_at_a_time_and_do_overlap() {
    let cfg = split_config();
    let systems = [System::Dnn, System::DnnBn, System::DnnBlstm];
    let (mut one_order, mut two_order) = (StepOrder::default(), StepOrder::default());
    let one = run(&systems, &cfg, 1, &mut one_order).unwrap();
    let two = run(&systems, &cfg, 2, &mut two_order).unwrap();
    // The same predictions of every entry on every test recording, bit for bit.
    assert_eq!(one.motion.len(), two.motion.len());
    assert!(one.motion == two.motion, "the synthesised motion differs");
    let (a, b) = (&one.results, &two.results);
    assert_eq!(a.timings.jobs_at_once, 1);
    assert_eq!(b.timings.jobs_at_once, 2);
    // Every score, loss, epoch and choice in the results, the wall times aside.
    assert_eq!(
        without_times(serde_json::to_value(a).unwrap()),
        without_times(serde_json::to_value(b).unwrap())
    );
    assert_eq!(a.systems.len(), 3);
    // The saved bundles are the same files, byte for byte.
    assert_eq!(one.bundles.len(), two.bundles.len());
    for (k, (x, y)) in one.bundles.iter().zip(&two.bundles).enumerate() {
        let (fx, fy) = (saved(x, &format!("one-{k}")), saved(y, &format!("two-{k}")));
        assert_eq!(fx.len(), fy.len());
        for ((n, p), (m, q)) in fx.iter().zip(&fy) {
            assert_eq!(n, m);
            assert!(p == q, "{n:?} differs");
        }
    }
    // Every step keeps its number, whatever order the lanes took the jobs in.
    let mut numbered = two_order.started.clone();
    numbered.sort();
    assert_eq!(numbered, one_order.started);
    // One at a time, each step ends before the next begins; two at once, some step of one
    // job begins while a step of another runs.
    let overlaps = |events: &[(bool, String)]| {
        let mut running: Vec<&str> = Vec::new();
        let mut overlap = false;
        for (start, step) in events {
            if *start {
                overlap |= running.iter().any(|r| job_of(r) != job_of(step));
                running.push(step);
            } else {
                running.retain(|r| r != step);
            }
        }
        overlap
    };
    assert!(!overlaps(&one_order.events), "{:?}", one_order.events);
    assert!(overlaps(&two_order.events), "{:?}", two_order.events);
}

/// Hooks whose step store fails to store one step.
struct FailingStore {
    fails: &'static str,
}

impl Hooks for FailingStore {
    fn save_step(&mut self, key: &StepKey, _bytes: &[u8]) -> hms_system::Result<()> {
        if key.name == self.fails {
            Err(SystemError::Store(format!("{}: disk full", key.name)))
        } else {
            Ok(())
        }
    }
}

#[test]
fn a_failing_job_ends_the_run_with_its_own_error_not_the_cancellation_it_causes() {
    let cfg = split_config();
    // The bottleneck net's lane fails while the other trains the BLSTM system; and the
    // other way round.
    for fails in ["bottleneck", "dnn-blstm/spk1"] {
        let err = run(
            &[System::DnnBn, System::DnnBlstm],
            &cfg,
            2,
            &mut FailingStore { fails },
        )
        .unwrap_err();
        match err {
            SystemError::Store(m) => assert_eq!(m, format!("{fails}: disk full")),
            other => panic!("{fails}: {other:?}"),
        }
    }
}

#[test]
fn a_system_that_waits_for_the_bottleneck_alone_still_runs_with_two_lanes() {
    let cfg = split_config();
    // The second lane finds nothing it can start while the bottleneck net trains, and
    // ends; the lane that trained the net then takes the system.
    let mut order = StepOrder::default();
    let exp = run(&[System::DnnBn], &cfg, 2, &mut order).unwrap();
    assert_eq!(exp.results.timings.jobs_at_once, 2);
    assert_eq!(exp.results.systems.len(), 1);
    let one = run(&[System::DnnBn], &cfg, 1, &mut StepOrder::default()).unwrap();
    assert!(one.motion == exp.motion, "the synthesised motion differs");
    // With one system and no bottleneck net there is one job, so one lane.
    let single = run(&[System::Dnn], &cfg, 2, &mut StepOrder::default()).unwrap();
    assert_eq!(single.results.timings.jobs_at_once, 1);
}
