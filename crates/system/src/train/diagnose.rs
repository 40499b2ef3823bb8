//! The diagnostics of a trained speaker network ([`NetDiagnostics`]): its losses beside
//! linear maps', its layers' saturation and forget gates, how far its response reaches.

use super::fit::{seqs, NetData};
use super::Rec;
use crate::config::{SystemConfig, LINEAR_BASE_REACH, LINEAR_BASE_STEP};
use crate::error::Result;
use crate::eval::LinearMap;
use crate::pipeline::SpeakerModel;
use crate::results::{LayerStats, LinearLoss, NetDiagnostics, ReachStats};
use hms_nets::{evaluate, evaluate_predictions, Loss};
use hms_track::Track;
use ndarray::Array2;

/// The summed squared error of one recording's predictions and its frames.
type FrameLoss<'f> = &'f dyn Fn(&Array2<f64>, &Array2<f64>) -> (f64, usize);

/// Frames perturbed by the reach diagnostic ([`NetDiagnostics::reach`]).
const REACH_PROBES: usize = 16;
/// The farthest offset the reach diagnostic measures (frames; less on a validation recording
/// shorter than `2 x 300 + 1` frames).
pub const REACH_MAX_OFFSET: usize = 300;
/// The reach diagnostic's perturbation (inputs are z-scored: 1% of a standard deviation).
const REACH_EPS: f64 = 1e-2;

/// The diagnostics of a trained speaker model (see [`NetDiagnostics`]).
pub(super) fn diagnose(
    model: &SpeakerModel,
    recurrent: bool,
    cfg: &SystemConfig,
    (tr, va): (&NetData, &NetData),
    (tri, vai): (&[&Rec<'_>], &[&Rec<'_>]),
    (yt, yv): (&[Array2<f64>], &[Array2<f64>]),
) -> Result<NetDiagnostics> {
    let loss = cfg.train.loss;
    let train_loss = evaluate(&model.net, &seqs(tr), loss, model.inference)?;
    // One pass over the validation recordings gives their loss and the predictions the
    // per-column losses are taken of.
    let (valid_loss, valid_preds) =
        evaluate_predictions(&model.net, &seqs(va), loss, model.inference)?;
    let frame_loss = |pred: &Array2<f64>, y: &Array2<f64>| -> (f64, usize) {
        let sum: f64 = (pred - y).iter().map(|e| e * e).sum();
        let per_frame = match loss {
            Loss::FrameSum => sum,
            Loss::ElementMean => sum / y.ncols().max(1) as f64,
        };
        (per_frame, y.nrows())
    };
    // Squared error per frame, per target column, pooled over the validation recordings.
    let column_loss = |preds: &[Array2<f64>]| -> Vec<f64> {
        let d = yv.first().map_or(0, Array2::ncols);
        let mut acc = vec![0.0; d];
        let mut frames = 0usize;
        for (p, y) in preds.iter().zip(yv) {
            for (pr, yr) in p.rows().into_iter().zip(y.rows()) {
                for ((a, pv), yv) in acc.iter_mut().zip(pr).zip(yr) {
                    *a += (pv - yv).powi(2);
                }
            }
            frames += y.nrows();
        }
        acc.iter().map(|a| a / frames.max(1) as f64).collect()
    };
    let net_preds = valid_preds
        .into_iter()
        .zip(vai)
        .map(|(p, r)| {
            let mut p = p.mapv(f64::from);
            if let Some(l) = &model.linear {
                p += &l.predict(&r.speech)?;
            }
            Ok(p)
        })
        .collect::<Result<Vec<_>>>()?;
    let valid_column_loss = column_loss(&net_preds);
    drop(net_preds);
    let linear = linear_losses(model, cfg, (tri, vai), (yt, yv), &frame_loss, &column_loss)?;
    let layers = match va.first() {
        Some((x, _)) => hms_nets::layer_stats(&model.net, x.view())?
            .into_iter()
            .map(|l| LayerStats {
                layer: l.layer,
                mean_abs: l.mean_abs,
                saturated: l.saturated,
                forget_gate: l.forget_gate,
            })
            .collect(),
        None => Vec::new(),
    };
    let reach = match va.first() {
        Some((x, _)) if recurrent && x.nrows() > 0 => {
            // +-3 s, or as much as the recording allows.
            let max_offset = REACH_MAX_OFFSET.min(x.nrows().saturating_sub(1) / 2);
            let r = hms_nets::input_reach(
                &model.net,
                x.view(),
                (REACH_PROBES, max_offset),
                REACH_EPS,
                cfg.train.seed,
            )?;
            Some(ReachStats {
                half: r.half,
                most: r.most,
                max_offset,
                probes: r.probes,
            })
        }
        _ => None,
    };
    Ok(NetDiagnostics {
        train_loss,
        valid_loss,
        linear,
        layers,
        reach,
        valid_column_loss,
    })
}

/// The losses of the frame-wise and the +-1 s linear maps fitted to the speaker net's
/// training targets (the map under the network, if any, is the +-1 s one).
fn linear_losses(
    model: &SpeakerModel,
    cfg: &SystemConfig,
    (tri, vai): (&[&Rec<'_>], &[&Rec<'_>]),
    (yt, yv): (&[Array2<f64>], &[Array2<f64>]),
    frame_loss: FrameLoss<'_>,
    column_loss: &dyn Fn(&[Array2<f64>]) -> Vec<f64>,
) -> Result<Vec<LinearLoss>> {
    let mut linear = Vec::new();
    for reach in [0usize, 100] {
        let pairs: Vec<(&Track, ndarray::ArrayView2<'_, f64>)> = tri
            .iter()
            .zip(yt)
            .map(|(r, y)| (&r.speech, y.view()))
            .collect();
        // The map under the network, if any, is this +-1 s map fitted to these targets.
        let fitted;
        let map = match &model.linear {
            Some(l) if reach == LINEAR_BASE_REACH && LINEAR_BASE_STEP == 10 => l,
            _ => {
                fitted = LinearMap::fit_targets(&pairs, reach, 10)?;
                &fitted
            }
        };
        let pooled = |rs: &[&Rec<'_>], ys: &[Array2<f64>]| -> Result<f64> {
            let (mut s, mut n) = (0.0, 0usize);
            for (r, y) in rs.iter().zip(ys) {
                let (a, b) = frame_loss(&map.predict(&r.speech)?, y);
                s += a;
                n += b;
            }
            Ok(s / n.max(1) as f64)
        };
        let r = map.reach(REACH_PROBES, cfg.train.seed);
        let preds = vai
            .iter()
            .map(|rec| map.predict(&rec.speech))
            .collect::<Result<Vec<_>>>()?;
        linear.push(LinearLoss {
            valid_column_loss: column_loss(&preds),
            reach,
            train_loss: pooled(tri, yt)?,
            valid_loss: pooled(vai, yv)?,
            response_reach: Some(ReachStats {
                half: r.half,
                most: r.most,
                max_offset: reach,
                probes: r.probes,
            }),
        });
    }
    Ok(linear)
}
