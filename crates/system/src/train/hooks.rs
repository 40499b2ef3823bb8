//! What a run tells and asks its caller: progress events, cancellation and the step store
//! behind [`Hooks`], with the identity of a resumable step ([`StepKey`]).

use crate::error::Result;
#[cfg(doc)]
use crate::{experiment::ExperimentInput, SystemError};
use hms_nets::{BatchProgress, EpochReport};

/// The identity of a resumable step: a readable name and a hash of everything it depends on
/// (settings and input data), so a changed setting or input gives another key.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct StepKey {
    /// `bottleneck` or `<system>/<speaker>`.
    pub name: String,
    /// Hex SHA-256 of its inputs and settings.
    pub hash: String,
}

/// Something that happened during a run.
#[derive(Debug, Clone, Copy)]
pub enum Event<'a> {
    /// A step begins (`index` of `of`, numbered as in a run of one job at a time, so with
    /// jobs at once not announced in increasing order); `reused` when a stored result will
    /// be used.
    StepStarted {
        /// Its name.
        step: &'a str,
        /// 0-based.
        index: usize,
        /// Steps in the run.
        of: usize,
        /// Whether its result comes from the step store.
        reused: bool,
        /// Whether it trains a network in this run (not reused, and not a closed-form fit
        /// such as the linear baselines).
        trains: bool,
    },
    /// A network finished an epoch.
    Epoch {
        /// The step.
        step: &'a str,
        /// The epoch's report.
        report: &'a EpochReport,
        /// The schedule's maximum.
        max_epochs: usize,
    },
    /// A network made an update.
    Update {
        /// The step.
        step: &'a str,
        /// Progress through the epoch.
        progress: &'a BatchProgress,
        /// The schedule's maximum.
        max_epochs: usize,
    },
    /// A step finished.
    StepDone {
        /// The step.
        step: &'a str,
        /// Its wall time in seconds.
        seconds: f64,
    },
    /// A step announced as reused (`StepStarted` with `reused`) trains after all: its stored
    /// result could not be read, or was made for another layout. A [`Event::Note`] before it
    /// says so in words.
    Retrains {
        /// The step.
        step: &'a str,
    },
    /// Something worth telling (a stored step that could not be read, a choice made).
    Note {
        /// The step.
        step: &'a str,
        /// What happened.
        message: &'a str,
    },
}

/// What a run tells and asks its caller. Every method has a default that does nothing.
/// The jobs after the inversion call it from rayon's threads (from several at once with
/// [`ExperimentInput::jobs_at_once`] above 1), one call at a time, so it is `Send`. A hook
/// must not wait for work on rayon's pool (`rayon::broadcast`, say): the call holds the
/// lock the other lanes' calls wait for.
pub trait Hooks: Send {
    /// Progress.
    fn event(&mut self, _event: Event<'_>) {}
    /// Asked between updates; `true` stops the run with [`SystemError::Cancelled`].
    fn cancelled(&self) -> bool {
        false
    }
    /// The stored result of a step, if there is one (resume).
    fn load_step(&mut self, _key: &StepKey) -> Option<Vec<u8>> {
        None
    }
    /// Stores a completed step's result.
    ///
    /// # Errors
    /// The store's own failures.
    fn save_step(&mut self, _key: &StepKey, _bytes: &[u8]) -> Result<()> {
        Ok(())
    }
}

/// Hooks that do nothing.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoHooks;

impl Hooks for NoHooks {}
