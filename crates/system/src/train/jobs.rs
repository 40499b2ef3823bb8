//! Jobs run at once: the bottleneck net's job and each system's, taken by lanes from a
//! shared board on rayon's one pool, with the hooks shared one call at a time.

use super::bottleneck::{fit_bottleneck, TrainedBottleneck};
use super::hooks::{Event, Hooks, StepKey};
use super::speakers::{run_system, SystemRun};
use super::steps::Steps;
use super::{ExperimentInput, Prepared};
use crate::error::{Result, SystemError};
use crate::plan::SystemPlan;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

/// A job of a run after the inversion: the bottleneck net, which the systems that read it
/// wait for, or one system (its index in [`ExperimentInput::systems`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Job {
    Bottleneck,
    System(usize),
}

/// What the lanes share: the jobs not yet taken, and what the finished ones produced.
struct Board {
    pending: Vec<Job>,
    bottleneck: Option<Arc<TrainedBottleneck>>,
    systems: Vec<Option<SystemRun>>,
}

/// The run's hooks shared by its lanes, one call at a time. `stop` is set when a lane
/// fails: the other lanes' networks then see a cancelled run and end.
struct SharedHooks<'h> {
    inner: Mutex<&'h mut dyn Hooks>,
    stop: AtomicBool,
}

/// One lane's handle on [`SharedHooks`].
struct LaneHooks<'s, 'h>(&'s SharedHooks<'h>);

/// The guard of `m`, also after a lane panicked holding it (the panic itself reaches the
/// caller when the lanes are joined).
fn lock<T: ?Sized>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Hooks for LaneHooks<'_, '_> {
    fn event(&mut self, event: Event<'_>) {
        lock(&self.0.inner).event(event);
    }
    fn cancelled(&self) -> bool {
        self.0.stop.load(Ordering::Relaxed) || lock(&self.0.inner).cancelled()
    }
    fn load_step(&mut self, key: &StepKey) -> Option<Vec<u8>> {
        lock(&self.0.inner).load_step(key)
    }
    fn save_step(&mut self, key: &StepKey, bytes: &[u8]) -> Result<()> {
        lock(&self.0.inner).save_step(key, bytes)
    }
}

/// One lane: takes the first job in `board` whose inputs are ready and runs it, until no
/// job is left that it could start (a job waiting for the bottleneck net is then taken by
/// the lane training that net, after it). It returns rather than waits: rayon may run a
/// lane on top of another's stack on one thread, where waiting for the other would never
/// end. A failure or a panic stops the other lanes.
fn lane(
    ctx: &Prepared<'_>,
    board: &Mutex<Board>,
    hooks: &SharedHooks<'_>,
    first_step: usize,
    of: usize,
) -> Result<()> {
    let uses_bn = ctx.reads_bottleneck();
    let mut h = LaneHooks(hooks);
    loop {
        let (job, bn) = {
            let mut b = lock(board);
            if hooks.stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            let ready = b.pending.iter().position(|j| match *j {
                Job::Bottleneck => true,
                Job::System(i) => !ctx.plans[i].reads_bottleneck || b.bottleneck.is_some(),
            });
            let Some(k) = ready else {
                return Ok(());
            };
            (b.pending.remove(k), b.bottleneck.clone())
        };
        // Steps are numbered in the order of a run of one job at a time, whatever order
        // the lanes take them in.
        let done = match job {
            Job::Bottleneck => {
                let mut steps = Steps {
                    index: first_step,
                    of,
                };
                fit_bottleneck(ctx, &mut h, &mut steps).map(|t| {
                    lock(board).bottleneck = Some(Arc::new(t));
                })
            }
            Job::System(i) => {
                let plan = &ctx.plans[i];
                let before: usize = ctx.plans[..i]
                    .iter()
                    .map(|p| p.steps(ctx.speakers.len()))
                    .sum();
                let mut steps = Steps {
                    index: first_step + usize::from(uses_bn) + before,
                    of,
                };
                let bn = bn.as_deref().filter(|_| plan.reads_bottleneck);
                run_system(ctx, plan, bn, &mut h, &mut steps).map(|r| {
                    lock(board).systems[i] = Some(r);
                })
            }
        };
        if let Err(e) = done {
            hooks.stop.store(true, Ordering::Relaxed);
            return Err(e);
        }
    }
}

impl ExperimentInput<'_> {
    /// The jobs that run at once: [`ExperimentInput::jobs_at_once`], at least 1, at most one
    /// per thread of the current rayon pool and at most the run's jobs (the bottleneck net
    /// if a system reads it, and the systems). 1 unless hms-nets splits the products itself
    /// ([`hms_nets::single_threaded_blas`]): with BLAS threading each product, two jobs
    /// would only oversubscribe the cores.
    pub fn lanes(&self) -> usize {
        if !hms_nets::single_threaded_blas() {
            return 1;
        }
        let reads_bn = self
            .systems
            .iter()
            .any(|&s| SystemPlan::new(s, self.config).reads_bottleneck);
        let jobs = self.systems.len() + usize::from(reads_bn);
        self.jobs_at_once
            .min(rayon::current_num_threads())
            .min(jobs)
            .max(1)
    }
}

/// Sets the lanes' `stop` when dropped in a panic, so that the other lanes end their job
/// instead of running every job left before the panic reaches the caller.
struct StopOnPanic<'a>(&'a AtomicBool);

impl Drop for StopOnPanic<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.store(true, Ordering::Relaxed);
        }
    }
}

/// Runs the bottleneck net's job and every system's, [`ExperimentInput::jobs_at_once`] at
/// a time on rayon's pool (one after the other when it has one thread), and returns the
/// bottleneck net with the systems' runs in the order asked. Steps are numbered from
/// `first_step`, of `of`.
pub(super) fn run_jobs(
    ctx: &Prepared<'_>,
    hooks: &mut dyn Hooks,
    first_step: usize,
    of: usize,
) -> Result<(Option<Arc<TrainedBottleneck>>, Vec<SystemRun>)> {
    let systems = ctx.input.systems;
    let lanes = ctx.input.lanes();
    let mut pending: Vec<Job> = ctx
        .reads_bottleneck()
        .then_some(Job::Bottleneck)
        .into_iter()
        .chain((0..systems.len()).map(Job::System))
        .collect();
    if lanes > 1 {
        // The longest jobs first, so that the run does not end on one long job alone: the
        // bottleneck net, then the recurrent systems (their networks take the longest), the
        // bottleneck's readers before the others. Those wait for the net, so while it trains
        // the other lane takes the first system that does not read it. The order changes no
        // result.
        pending.sort_by_key(|j| match *j {
            Job::Bottleneck => (0, 0, 0),
            Job::System(i) => {
                let (a, b) = ctx.plans[i].job_rank();
                (1, a, b)
            }
        });
    }
    let board = Mutex::new(Board {
        pending,
        bottleneck: None,
        systems: (0..systems.len()).map(|_| None).collect(),
    });
    let shared = SharedHooks {
        inner: Mutex::new(hooks),
        stop: AtomicBool::new(false),
    };
    let errors = Mutex::new(Vec::new());
    let run_lane = || {
        let _stop = StopOnPanic(&shared.stop);
        if let Err(e) = lane(ctx, &board, &shared, first_step, of) {
            lock(&errors).push(e);
        }
    };
    rayon::scope(|s| {
        for _ in 1..lanes {
            s.spawn(|_| run_lane());
        }
        run_lane();
    });
    let mut errors = errors.into_inner().unwrap_or_else(PoisonError::into_inner);
    if !errors.is_empty() {
        // The failure itself, rather than the cancellation it caused in the other lanes.
        let k = errors
            .iter()
            .position(|e| !matches!(e, SystemError::Cancelled { .. }))
            .unwrap_or(0);
        return Err(errors.swap_remove(k));
    }
    let board = board.into_inner().unwrap_or_else(PoisonError::into_inner);
    let runs = board
        .systems
        .into_iter()
        .zip(systems)
        .map(|(r, s)| r.ok_or_else(|| SystemError::Input(format!("system {s} was never trained"))))
        .collect::<Result<Vec<_>>>()?;
    Ok((board.bottleneck, runs))
}
