//! The step store's side of training: the keys of resumable steps (a hash of everything a
//! step depends on), what a stored network step holds, and the numbering of the steps a run
//! announces.

use super::hooks::{Event, Hooks, StepKey};
use crate::config::{LINEAR_BASE_REACH, LINEAR_BASE_STEP};
use crate::results::InferenceChoice;
use hms_nets::TrainReport;
use hms_track::Track;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::time::Instant;

/// What a stored net step holds.
#[derive(Serialize, Deserialize)]
pub(super) struct StoredNet {
    pub(super) model: Vec<u8>,
    pub(super) report: TrainReport,
    pub(super) seconds: f64,
    pub(super) flops: f64,
    pub(super) inference: Option<InferenceChoice>,
}

/// The part of the bottleneck configuration the bottleneck net's training step is keyed on:
/// its fields as they were before `stack_step` existed (which only changes how its features
/// are stacked afterwards), serialised the same way, so that a run with another step reuses
/// the stored bottleneck net.
#[derive(Serialize)]
pub(super) struct BottleneckNetKey {
    units: usize,
    hidden_layers: usize,
    position: usize,
    stack: usize,
}

impl BottleneckNetKey {
    pub(super) fn of(b: &crate::config::BottleneckConfig) -> Self {
        BottleneckNetKey {
            units: b.units,
            hidden_layers: b.hidden_layers,
            position: b.position,
            stack: b.stack,
        }
    }
}

/// Version of the stored-step encoding (part of every key).
const STEP_VERSION: &str = "hmsynth-step-1";

/// Hashes what a step depends on into its key.
pub(super) struct KeyHasher(Sha256);

impl KeyHasher {
    /// The settings of the linear map under the speaker nets ([`crate::SystemConfig::linear_base`]),
    /// fixed by code rather than held by the configuration.
    pub(super) fn linear_base(&mut self) {
        self.json(&(
            "linear-base",
            LINEAR_BASE_REACH,
            LINEAR_BASE_STEP,
            crate::eval::RIDGE,
        ));
    }

    pub(super) fn new(kind: &str) -> Self {
        let mut h = Sha256::new();
        h.update(STEP_VERSION);
        h.update(kind);
        KeyHasher(h)
    }
    pub(super) fn json(&mut self, v: &impl Serialize) {
        self.0.update(serde_json::to_vec(v).unwrap_or_default());
    }
    pub(super) fn text(&mut self, t: &str) {
        self.0.update((t.len() as u64).to_le_bytes());
        self.0.update(t);
    }
    pub(super) fn finish(self, name: &str) -> StepKey {
        StepKey {
            name: name.to_string(),
            hash: self
                .0
                .finalize()
                .iter()
                .map(|b| format!("{b:02x}"))
                .collect(),
        }
    }
}

/// Hex SHA-256 of a track's names, rate, start and values.
pub(super) fn track_hash(t: &Track) -> String {
    let mut h = Sha256::new();
    for n in t.names() {
        h.update((n.len() as u64).to_le_bytes());
        h.update(n);
    }
    h.update(t.rate().to_le_bytes());
    h.update(t.start().to_le_bytes());
    h.update((t.n_frames() as u64).to_le_bytes());
    for v in t.data().iter() {
        h.update(v.to_le_bytes());
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// Numbers the steps of a run and announces them to the hooks.
pub(super) struct Steps {
    pub(super) index: usize,
    pub(super) of: usize,
}

impl Steps {
    /// Announces the step `name` (keyed by `key` when its result can be stored) and returns
    /// its stored result, if any, with its start time.
    pub(super) fn begin(
        &mut self,
        hooks: &mut dyn Hooks,
        name: &str,
        key: Option<&StepKey>,
    ) -> (Option<Vec<u8>>, Instant) {
        let stored = key.and_then(|k| hooks.load_step(k));
        hooks.event(Event::StepStarted {
            step: name,
            index: self.index,
            of: self.of,
            reused: stored.is_some(),
            trains: key.is_some() && stored.is_none(),
        });
        self.index += 1;
        (stored, Instant::now())
    }
}
