//! Training an inversion model on parallel acoustic + EMA recordings: normalisation, the
//! candidate networks, early stopping on the validation recordings, the choice between them.

use crate::config::{InversionConfig, NetKind};
use crate::error::{InversionError, Result};
use crate::eval::{evaluate, InversionScores};
use crate::model::{acoustic_names, network_inputs, InversionModel, Stored};
use hms_nets::{
    train_monitored, BatchProgress, EpochReport, ModelFile, Monitor, NetConfig, Network, Sequence,
    TrainReport,
};
use hms_speech::EMA_COLUMNS;
use hms_track::{align, Normaliser, Track};
use ndarray::{Array2, Axis};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::time::Instant;

/// One trained candidate network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CandidateReport {
    /// Which network.
    pub kind: NetKind,
    /// Its layout.
    pub net: NetConfig,
    /// Its parameters.
    pub params: usize,
    /// The training run; losses are in mm² (per frame, the squared error summed over the 12
    /// coordinates), so `sqrt(loss / 12)` is an RMSE in mm.
    pub train: TrainReport,
    /// Scores of the kept epoch on the validation recordings (on the training recordings if
    /// there are none).
    pub valid: InversionScores,
    /// Wall time of its training (s).
    pub seconds: f64,
}

/// What [`train_inversion`] did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InversionReport {
    /// Every network trained, in training order.
    pub candidates: Vec<CandidateReport>,
    /// The network kept.
    pub chosen: NetKind,
    /// The common scale of the normalised targets (mm): the root mean of the 12 per-coordinate
    /// variances of the training EMA.
    pub target_scale: f64,
    /// Training frames.
    pub train_frames: usize,
    /// Validation frames.
    pub valid_frames: usize,
}

impl InversionReport {
    /// The report of the network kept.
    pub fn chosen_candidate(&self) -> Option<&CandidateReport> {
        self.candidates.iter().find(|c| c.kind == self.chosen)
    }
}

/// A [`Monitor`] that hears nothing and never cancels.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Monitor for Silent {}

/// Passes everything on to the caller's monitor, with losses turned into mm².
struct Scaled<'a> {
    inner: &'a mut dyn Monitor,
    s2: f64,
}

impl Monitor for Scaled<'_> {
    fn on_epoch(&mut self, r: &EpochReport) {
        let mut r = r.clone();
        r.train_loss *= self.s2;
        r.valid_loss *= self.s2;
        self.inner.on_epoch(&r);
    }
    fn on_batch(&mut self, p: &BatchProgress) {
        let mut p = *p;
        p.loss *= self.s2;
        self.inner.on_batch(&p);
    }
    fn cancelled(&self) -> bool {
        self.inner.cancelled()
    }
}

/// One checked, aligned pair.
struct Pair {
    acoustic: Track,
    ema: Track,
}

fn check_pairs(pairs: &[(&Track, &Track)], names: &[String], what: &str) -> Result<Vec<Pair>> {
    pairs
        .iter()
        .enumerate()
        .map(|(i, (a, e))| {
            let bad = |detail: String| InversionError::Data {
                detail: format!("{what} recording {i}: {detail}"),
            };
            if a.names() != names {
                return Err(bad(format!(
                    "the acoustic track has columns [{}], the front-end makes [{}]",
                    a.names().join(", "),
                    names.join(", ")
                )));
            }
            if e.names() != EMA_COLUMNS {
                return Err(bad(format!(
                    "the EMA track has columns [{}], not the 12 coordinates [{}]",
                    e.names().join(", "),
                    EMA_COLUMNS.join(", ")
                )));
            }
            if (a.rate() - 100.0).abs() > 1e-9 {
                return Err(bad(format!(
                    "the acoustic track is at {} Hz, not 100 Hz",
                    a.rate()
                )));
            }
            let al = align(&[a, e]).map_err(|err| bad(err.to_string()))?;
            let mut t = al.tracks.into_iter();
            match (t.next(), t.next()) {
                (Some(acoustic), Some(ema)) => Ok(Pair { acoustic, ema }),
                _ => Err(bad("alignment lost a track".into())),
            }
        })
        .collect()
}

/// Per-coordinate means and the common scale (root mean of the per-coordinate variances) of
/// the training EMA.
fn target_stats(train: &[Pair]) -> Result<(Vec<f64>, f64)> {
    let views: Vec<_> = train.iter().map(|p| p.ema.view()).collect();
    let n: usize = views.iter().map(|v| v.nrows()).sum();
    let mut mean = vec![0.0; 12];
    for v in &views {
        for (m, s) in mean.iter_mut().zip(v.sum_axis(Axis(0))) {
            *m += s;
        }
    }
    mean.iter_mut().for_each(|m| *m /= n as f64);
    let mut var = 0.0;
    for v in &views {
        for row in v.rows() {
            for (x, m) in row.iter().zip(&mean) {
                var += (x - m) * (x - m);
            }
        }
    }
    let scale = (var / (12.0 * n as f64)).sqrt();
    if !(scale.is_finite() && scale > 1e-9) {
        return Err(InversionError::Data {
            detail: format!("the training EMA is constant (scale {scale} mm)"),
        });
    }
    Ok((mean, scale))
}

fn targets(ema: &Track, mean: &[f64], scale: f64) -> Array2<f32> {
    Array2::from_shape_fn(ema.data().dim(), |(t, c)| {
        ((ema.data()[[t, c]] - mean[c]) / scale) as f32
    })
}

/// Trains an inversion model on `train` pairs of (acoustic, EMA) tracks and early-stops on
/// `valid`; with [`crate::NetChoice::Best`] trains the DNN then the BLSTM and keeps the one with
/// the lower RMSE on `valid`.
///
/// Acoustic tracks are the front-end's columns for `cfg.frontend` (28 by default) at 100 Hz;
/// EMA tracks the 12 [`EMA_COLUMNS`] in mm. Each pair is cut to the span both cover. Inputs are
/// z-scored with the training statistics; targets are centred per coordinate and divided by one
/// common scale, so the training loss is the squared error in mm (up to that scale) and weights
/// every coordinate as the RMSE does. `monitor` hears every update and epoch of each candidate
/// in turn (epochs restart at 1 for the next candidate) with losses in mm², and can cancel.
/// Deterministic for `cfg.seed`.
///
/// # Errors
/// An invalid configuration; no training pairs; `Best` without validation pairs; tracks with
/// other columns or grids (named by position); constant training EMA; training failures
/// (divergence, cancellation).
pub fn train_inversion(
    train: &[(&Track, &Track)],
    valid: &[(&Track, &Track)],
    cfg: &InversionConfig,
    monitor: &mut dyn Monitor,
) -> Result<(InversionModel, InversionReport)> {
    cfg.check()?;
    if train.is_empty() {
        return Err(InversionError::Data {
            detail: "no training recordings".into(),
        });
    }
    if valid.is_empty() && cfg.candidates().len() > 1 {
        return Err(InversionError::Data {
            detail: "choosing between the DNN and the BLSTM needs validation recordings".into(),
        });
    }
    let names = acoustic_names(&cfg.frontend)?;
    let tr = check_pairs(train, &names, "training")?;
    let va = check_pairs(valid, &names, "validation")?;
    let acoustic: Vec<&Track> = tr.iter().map(|p| &p.acoustic).collect();
    let input_norm = Normaliser::fit(&acoustic)?;
    let (target_mean, target_scale) = target_stats(&tr)?;
    let s2 = target_scale * target_scale;
    let mut candidates = Vec::new();
    let mut models = Vec::new();
    for kind in cfg.candidates() {
        let started = Instant::now();
        let context = cfg.context(kind);
        let prep = |ps: &[Pair]| -> Result<Vec<(Array2<f32>, Array2<f32>)>> {
            ps.iter()
                .map(|p| {
                    Ok((
                        network_inputs(&p.acoustic, &input_norm, context)?,
                        targets(&p.ema, &target_mean, target_scale),
                    ))
                })
                .collect()
        };
        let (xt, xv) = (prep(&tr)?, prep(&va)?);
        let net_cfg = cfg.net(kind, names.len())?;
        let mut net = Network::<f32>::new(&net_cfg, cfg.seed_of(kind))?;
        let tc = {
            let mut t = cfg.train_config(kind);
            t.inference = cfg.inference(kind);
            t
        };
        let mut scaled = Scaled {
            inner: &mut *monitor,
            s2,
        };
        let mut report = train_monitored(&mut net, &seqs(&xt), &seqs(&xv), &tc, &mut scaled)?;
        drop((xt, xv));
        for e in &mut report.epochs {
            e.train_loss *= s2;
            e.valid_loss *= s2;
        }
        report.initial_valid_loss *= s2;
        report.best_valid_loss *= s2;
        let mut meta = BTreeMap::new();
        meta.insert("seed".to_string(), cfg.seed_of(kind).to_string());
        meta.insert("best_epoch".to_string(), report.best_epoch.to_string());
        meta.insert("epochs".to_string(), report.epochs.len().to_string());
        meta.insert("train_frames".to_string(), frames(&tr).to_string());
        meta.insert(
            "tool".to_string(),
            format!("hms-articulatory {}", env!("CARGO_PKG_VERSION")),
        );
        let stored = Stored {
            kind,
            frontend: cfg.frontend,
            context,
            input_names: names.clone(),
            input_norm: input_norm.clone(),
            target_mean: target_mean.clone(),
            target_scale,
            inference: cfg.inference(kind),
            net: ModelFile::new(&net, None, None),
            meta,
        };
        let mut model = InversionModel::from_stored(stored).map_err(|d| InversionError::Data {
            detail: format!("the trained {kind} model is inconsistent: {d}"),
        })?;
        let scored = if va.is_empty() { &tr } else { &va };
        let pairs: Vec<(&Track, &Track)> = scored.iter().map(|p| (&p.acoustic, &p.ema)).collect();
        let valid_scores = evaluate(&model, &pairs)?;
        model.set_meta("valid_rmse_mm", format!("{:.6}", valid_scores.rmse));
        candidates.push(CandidateReport {
            kind,
            params: net_cfg.n_params(),
            net: net_cfg,
            train: report,
            valid: valid_scores,
            seconds: started.elapsed().as_secs_f64(),
        });
        models.push(model);
    }
    let best = candidates
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.valid.rmse.total_cmp(&b.1.valid.rmse))
        .map(|(i, _)| i)
        .ok_or_else(|| InversionError::Data {
            detail: "no candidate network was trained".into(),
        })?;
    let chosen = candidates[best].kind;
    let model = models.swap_remove(best);
    Ok((
        model,
        InversionReport {
            candidates,
            chosen,
            target_scale,
            train_frames: frames(&tr),
            valid_frames: frames(&va),
        },
    ))
}

fn seqs(d: &[(Array2<f32>, Array2<f32>)]) -> Vec<Sequence<'_, f32>> {
    d.iter()
        .map(|(x, y)| Sequence {
            x: x.view(),
            y: y.view(),
        })
        .collect()
}

fn frames(ps: &[Pair]) -> usize {
    ps.iter().map(|p| p.acoustic.n_frames()).sum()
}
