//! Fitting one network: from its seeded start (or a given one) with the hooks watching, or
//! from the step store; early stopping on the validation loss or on a score, and the BLSTM
//! inference chosen on the validation recordings.

use super::hooks::{Event, Hooks, StepKey};
use super::steps::StoredNet;
use crate::config::SystemConfig;
use crate::error::{Result, SystemError};
use crate::pipeline::to_f32;
use crate::results::{InferenceChoice, NetSummary};
use hms_nets::{
    evaluate, evaluate_predictions, train_monitored, BatchProgress, EpochReport, Inference,
    ModelFile, Monitor, NetConfig, NetError, Network, Sequence, TrainConfig, TrainReport,
};
use hms_track::Track;
use ndarray::Array2;
use std::time::Instant;

/// A score of a network's validation predictions (one array per validation recording, in
/// the network's normalised output space), higher is better.
pub(super) type Scorer<'s> = &'s dyn Fn(&[Array2<f64>]) -> Result<f64>;

/// Hands a network's progress to the hooks, and scores its validation predictions when a
/// scorer is given (the first scoring error is kept and ends the step after training).
pub(super) struct NetMonitor<'h, 's> {
    pub(super) hooks: &'h mut dyn Hooks,
    pub(super) step: String,
    pub(super) max_epochs: usize,
    pub(super) scorer: Option<Scorer<'s>>,
    pub(super) error: Option<SystemError>,
    /// The scores given, in order (initial parameters first).
    pub(super) scores: Vec<f64>,
}

impl Monitor for NetMonitor<'_, '_> {
    fn on_epoch(&mut self, report: &EpochReport) {
        self.hooks.event(Event::Epoch {
            step: &self.step,
            report,
            max_epochs: self.max_epochs,
        });
    }
    fn on_batch(&mut self, progress: &BatchProgress) {
        self.hooks.event(Event::Update {
            step: &self.step,
            progress,
            max_epochs: self.max_epochs,
        });
    }
    fn cancelled(&self) -> bool {
        self.hooks.cancelled() || self.error.is_some()
    }
    fn scores(&self) -> bool {
        self.scorer.is_some()
    }
    fn score(&mut self, predictions: &[Array2<f64>]) -> Option<f64> {
        let f = self.scorer?;
        match f(predictions) {
            Ok(v) => {
                self.scores.push(v);
                Some(v)
            }
            Err(e) => {
                self.error.get_or_insert(e);
                Some(f64::NAN)
            }
        }
    }
}

/// Minus the validation loss of the three angle columns (pitch, yaw, roll): the per-frame
/// squared error summed over them, averaged over all validation frames, between the
/// predictions and the targets of `valid` (one pair per recording, normalised output space).
pub(super) fn angle_score(
    preds: &[Array2<f64>],
    valid: &[(Array2<f32>, Array2<f32>)],
) -> Result<f64> {
    if preds.len() != valid.len() {
        return Err(SystemError::Input(format!(
            "{} predictions for {} validation recordings",
            preds.len(),
            valid.len()
        )));
    }
    let (mut sum, mut frames) = (0.0, 0usize);
    for (k, (p, (_, y))) in preds.iter().zip(valid).enumerate() {
        let cols = 3;
        if p.dim() != y.dim() || y.ncols() < cols {
            return Err(SystemError::Input(format!(
                "validation recording {k}: predictions of {:?} for targets of {:?}",
                p.dim(),
                y.dim()
            )));
        }
        for (pr, yr) in p.rows().into_iter().zip(y.rows()) {
            for c in 0..cols {
                let d = pr[c] - f64::from(yr[c]);
                sum += d * d;
            }
        }
        frames += y.nrows();
    }
    if frames == 0 {
        return Err(SystemError::Input(
            "no validation frames to score the angle loss on".into(),
        ));
    }
    Ok(-sum / frames as f64)
}

pub(super) fn f32_pair(x: &Track, y: &Track) -> (Array2<f32>, Array2<f32>) {
    (to_f32(x.data()), to_f32(y.data()))
}

pub(super) fn seqs(v: &[(Array2<f32>, Array2<f32>)]) -> Vec<Sequence<'_, f32>> {
    v.iter()
        .map(|(x, y)| Sequence {
            x: x.view(),
            y: y.view(),
        })
        .collect()
}

/// A network as its training starts: seeded initialisation, the configured forget-gate
/// bias, and for a speaker net over a linear map ([`crate::SystemConfig::linear_base`]) an output
/// layer of zeros, so that the system starts as the linear map itself and early stopping
/// (which also weighs the untrained network) keeps the map wherever training does not
/// improve on it on validation data. The hidden layers keep their random initialisation: the
/// output weights' gradient is not zero, and theirs follows after the first update.
pub(super) fn initial_net(
    layout: &NetConfig,
    cfg: &SystemConfig,
    speaker: bool,
) -> Result<Network<f32>> {
    let mut net = Network::<f32>::new(layout, cfg.seed())?;
    if let Some(b) = cfg.forget_bias {
        net.set_forget_bias(b as f32);
    }
    if speaker && cfg.linear_base {
        let mut t = net.tensors_mut();
        let k = t.len();
        // The last layer is the dense output layer: its weights, then its bias.
        for v in t.iter_mut().skip(k.saturating_sub(2)) {
            v.fill(0.0);
        }
    }
    Ok(net)
}

/// A network's (inputs, targets) per recording, frames x columns.
pub(super) type NetData = [(Array2<f32>, Array2<f32>)];

/// A fitted network with its summary and, for a BLSTM speaker net, its inference choice.
pub(super) type Fitted = (Network<f32>, NetSummary, Option<InferenceChoice>);

/// Where a network's training starts.
#[derive(Clone, Copy)]
pub(super) enum Start<'a> {
    /// The seeded initialisation ([`initial_net`]).
    Seeded {
        /// A speaker or pooled net: its output layer starts at zero when the configuration
        /// puts a linear map under it.
        speaker: bool,
    },
    /// A copy of this network (a pooled net).
    From(&'a Network<f32>),
}

/// One network to fit: its step, its layout and recipe, where it starts, and what chooses
/// its epoch and (for a BLSTM speaker net) its inference.
pub(super) struct NetFit<'a> {
    /// The step's key (its name names the network in events and errors).
    pub(super) key: &'a StepKey,
    /// Its layout.
    pub(super) layout: &'a NetConfig,
    /// Its recipe.
    pub(super) train: TrainConfig,
    /// Whether gradient norms are recorded.
    pub(super) diagnose: bool,
    /// The inference candidates it is chosen among on its validation recordings after
    /// training (empty: none is chosen).
    pub(super) choose: Vec<Inference>,
    /// Early stopping watches this score of the validation predictions instead of the
    /// validation loss (and it chooses the inference).
    pub(super) scorer: Option<Scorer<'a>>,
    /// Its start.
    pub(super) start: Start<'a>,
}

/// Trains one net (or takes it from the step store, `stored`), reporting through the hooks.
/// `cfg` gives the seed, the forget-gate bias, the linear map and the inference early
/// stopping watches (the first candidate).
pub(super) fn fit_net(
    hooks: &mut dyn Hooks,
    fit: &NetFit<'_>,
    stored: Option<Vec<u8>>,
    cfg: &SystemConfig,
    (train, valid): (&NetData, &NetData),
) -> Result<Fitted> {
    let (key, layout) = (fit.key, fit.layout);
    let train_frames: usize = train.iter().map(|(x, _)| x.nrows()).sum();
    let valid_frames: usize = valid.iter().map(|(x, _)| x.nrows()).sum();
    if let Some(bytes) = stored {
        if let Some(found) = from_store(fit, &bytes, train_frames)? {
            return Ok(found);
        }
        hooks.event(Event::Note {
            step: &key.name,
            message: "the stored result could not be read or is for another layout; training again",
        });
        hooks.event(Event::Retrains { step: &key.name });
    }
    let t0 = Instant::now();
    let mut net = match fit.start {
        Start::From(n) => n.clone(),
        Start::Seeded { speaker } => initial_net(layout, cfg, speaker)?,
    };
    let tr = seqs(train);
    let va = seqs(valid);
    let mut tc = fit.train;
    tc.grad_norms = tc.grad_norms || fit.diagnose;
    // Early stopping watches what synthesis will do: the first inference candidate.
    tc.inference = cfg
        .inference_candidates()
        .first()
        .copied()
        .unwrap_or(Inference::Whole);
    let (report, valid_scores) = train_watched(hooks, fit, &mut net, (&tr, &va), &tc)?;
    let inference = if fit.choose.is_empty() {
        None
    } else {
        Some(choose_inference(&net, fit, &va, &tc)?)
    };
    let epochs = report.epochs.len() as f64;
    let n_candidates = inference.as_ref().map_or(0, |c| c.candidates.len()) as f64;
    let flops = layout.train_flops_per_frame() * train_frames as f64 * epochs
        + layout.infer_flops_per_frame() * valid_frames as f64 * (epochs + 1.0 + n_candidates);
    let seconds = t0.elapsed().as_secs_f64();
    let stored = StoredNet {
        model: ModelFile::new(&net, None, None).to_bytes()?,
        report: report.clone(),
        seconds,
        flops,
        inference: inference.clone(),
    };
    let bytes = bincode::serialize(&stored)
        .map_err(|e| SystemError::Store(format!("encoding step {}: {e}", key.name)))?;
    hooks.save_step(key, &bytes)?;
    Ok((
        net,
        NetSummary {
            name: key.name.clone(),
            layout: layout.clone(),
            params: layout.n_params(),
            train_frames,
            report,
            seconds,
            flops,
            reused: false,
            valid_scores,
        },
        inference,
    ))
}

/// The network a stored step holds, if it can be read and has the layout asked for.
fn from_store(fit: &NetFit<'_>, bytes: &[u8], train_frames: usize) -> Result<Option<Fitted>> {
    let (key, layout) = (fit.key, fit.layout);
    let decoded = bincode::deserialize::<StoredNet>(bytes).ok().and_then(|s| {
        let m = ModelFile::from_bytes(&s.model, std::path::Path::new(&key.name)).ok()?;
        (m.config == *layout).then_some((m, s))
    });
    let Some((m, s)) = decoded else {
        return Ok(None);
    };
    let net = m.network()?;
    let summary = NetSummary {
        name: key.name.clone(),
        layout: layout.clone(),
        params: layout.n_params(),
        train_frames,
        report: s.report,
        seconds: s.seconds,
        flops: s.flops,
        reused: true,
        valid_scores: Vec::new(),
    };
    Ok(Some((net, summary, s.inference)))
}

/// Trains `net` with the hooks watching: its report and the validation scores given (with
/// a scorer).
fn train_watched<'s>(
    hooks: &mut dyn Hooks,
    fit: &NetFit<'_>,
    net: &mut Network<f32>,
    (tr, va): (&[Sequence<'s, f32>], &[Sequence<'s, f32>]),
    tc: &TrainConfig,
) -> Result<(TrainReport, Vec<f64>)> {
    let key = fit.key;
    let mut mon = NetMonitor {
        hooks,
        step: key.name.clone(),
        max_epochs: tc.schedule.max_epochs,
        scorer: fit.scorer,
        error: None,
        scores: Vec::new(),
    };
    let r = train_monitored(net, tr, va, tc, &mut mon);
    if let Some(e) = mon.error {
        return Err(SystemError::Input(format!(
            "scoring {} on its validation recordings: {e}",
            key.name
        )));
    }
    let report = r.map_err(|e| match e {
        NetError::Cancelled { epoch, update } => SystemError::Cancelled {
            stage: format!("{} (epoch {epoch}, update {update})", key.name),
        },
        other => other.into(),
    })?;
    Ok((report, mon.scores))
}

/// Chooses a BLSTM speaker net's inference: each candidate runs over the validation
/// recordings once, giving its loss, and with a scorer its score, which then chooses (as it
/// chose the epoch); else the lower loss does.
fn choose_inference(
    net: &Network<f32>,
    fit: &NetFit<'_>,
    va: &[Sequence<'_, f32>],
    tc: &TrainConfig,
) -> Result<InferenceChoice> {
    let mut candidates = Vec::new();
    let mut by_score: Option<(Inference, f64)> = None;
    for &inf in &fit.choose {
        let loss = match fit.scorer {
            Some(f) => {
                let (loss, preds) = evaluate_predictions(net, va, tc.loss, inf)?;
                let preds: Vec<_> = preds.iter().map(|y| y.mapv(f64::from)).collect();
                let v = f(&preds)?;
                if v.is_finite() && by_score.is_none_or(|b| v > b.1) {
                    by_score = Some((inf, v));
                }
                loss
            }
            None => evaluate(net, va, tc.loss, inf)?,
        };
        candidates.push((inf, loss));
    }
    let by_loss = candidates
        .iter()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|c| c.0);
    let chosen = by_score
        .map(|b| b.0)
        .or(by_loss)
        .unwrap_or(Inference::Whole);
    Ok(InferenceChoice { chosen, candidates })
}
