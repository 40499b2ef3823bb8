//! Scores of estimated against measured EMA: RMSE in mm, overall and per coordinate, and
//! per-coordinate Pearson correlation, pooled over the frames of all recordings.

use crate::error::{InversionError, Result};
use crate::model::InversionModel;
use hms_speech::EMA_COLUMNS;
use hms_track::{align, Track};
use serde::{Deserialize, Serialize};

/// The scores of one coordinate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelScore {
    /// The coordinate ([`EMA_COLUMNS`]).
    pub name: String,
    /// Root mean squared error (mm).
    pub rmse: f64,
    /// Pearson correlation of estimate and truth; `None` where either is constant.
    pub correlation: Option<f64>,
}

/// Scores over a set of recordings, pooled over all their frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InversionScores {
    /// RMSE over every frame and coordinate (mm): `sqrt(mean over frames and the 12
    /// coordinates of the squared error)`.
    pub rmse: f64,
    /// Mean of the per-coordinate correlations that exist.
    pub mean_correlation: Option<f64>,
    /// Per coordinate, in [`EMA_COLUMNS`] order.
    pub channels: Vec<ChannelScore>,
    /// Frames scored.
    pub frames: usize,
    /// Recordings scored.
    pub recordings: usize,
}

/// Running sums for one coordinate.
#[derive(Default, Clone, Copy)]
struct Sums {
    n: f64,
    e2: f64,
    a: f64,
    b: f64,
    aa: f64,
    bb: f64,
    ab: f64,
}

/// Scores estimated EMA against the truth: `pairs` of (estimate, truth) tracks with the 12
/// [`EMA_COLUMNS`] on one rate, each pair cut to the span both cover.
///
/// # Errors
/// No pairs, tracks without the 12 coordinates, pairs on different rates or that do not
/// overlap (named by position).
pub fn score_tracks(pairs: &[(&Track, &Track)]) -> Result<InversionScores> {
    if pairs.is_empty() {
        return Err(InversionError::Data {
            detail: "no recordings to score".into(),
        });
    }
    let mut sums = [Sums::default(); 12];
    let mut frames = 0;
    for (i, (est, truth)) in pairs.iter().enumerate() {
        for (what, t) in [("estimate", est), ("truth", truth)] {
            if t.names() != EMA_COLUMNS {
                return Err(InversionError::Data {
                    detail: format!(
                        "recording {i}: the {what} has columns [{}], not the 12 EMA coordinates [{}]",
                        t.names().join(", "),
                        EMA_COLUMNS.join(", ")
                    ),
                });
            }
        }
        let al = align(&[est, truth]).map_err(|e| InversionError::Data {
            detail: format!("recording {i}: {e}"),
        })?;
        let (e, t) = (&al.tracks[0], &al.tracks[1]);
        frames += e.n_frames();
        for (row_e, row_t) in e.data().rows().into_iter().zip(t.data().rows()) {
            for c in 0..12 {
                let (a, b) = (row_e[c], row_t[c]);
                let s = &mut sums[c];
                s.n += 1.0;
                s.e2 += (a - b) * (a - b);
                s.a += a;
                s.b += b;
                s.aa += a * a;
                s.bb += b * b;
                s.ab += a * b;
            }
        }
    }
    let channels: Vec<ChannelScore> = sums
        .iter()
        .zip(EMA_COLUMNS)
        .map(|(s, name)| {
            let cov = s.ab - s.a * s.b / s.n;
            let va = s.aa - s.a * s.a / s.n;
            let vb = s.bb - s.b * s.b / s.n;
            let tiny = 1e-12 * (s.aa + s.bb).max(1e-300);
            let correlation =
                (va > tiny && vb > tiny).then(|| (cov / (va.sqrt() * vb.sqrt())).clamp(-1.0, 1.0));
            ChannelScore {
                name: name.to_string(),
                rmse: (s.e2 / s.n).sqrt(),
                correlation,
            }
        })
        .collect();
    let total: f64 = sums.iter().map(|s| s.e2).sum();
    let rs: Vec<f64> = channels.iter().filter_map(|c| c.correlation).collect();
    Ok(InversionScores {
        rmse: (total / (12.0 * frames as f64)).sqrt(),
        mean_correlation: (!rs.is_empty()).then(|| rs.iter().sum::<f64>() / rs.len() as f64),
        channels,
        frames,
        recordings: pairs.len(),
    })
}

/// Applies `model` to each acoustic track of `pairs` (acoustic, measured EMA) and scores the
/// estimates against the measurements ([`score_tracks`]).
///
/// # Errors
/// As [`InversionModel::apply`] and [`score_tracks`].
pub fn evaluate(model: &InversionModel, pairs: &[(&Track, &Track)]) -> Result<InversionScores> {
    let est: Vec<Track> = pairs
        .iter()
        .map(|(a, _)| model.apply(a))
        .collect::<Result<_>>()?;
    let p: Vec<(&Track, &Track)> = est.iter().zip(pairs).map(|(e, (_, t))| (e, *t)).collect();
    score_tracks(&p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array2;

    fn ema(f: impl Fn(usize, usize) -> f64, n: usize) -> Track {
        Track::new(
            Array2::from_shape_fn((n, 12), |(t, c)| f(t, c)),
            100.0,
            EMA_COLUMNS.to_vec(),
        )
        .unwrap()
    }

    #[test]
    fn rmse_and_correlation_against_a_direct_computation() {
        let truth = ema(
            |t, c| ((t * (c + 1)) as f64 * 0.013).sin() * 4.0 + c as f64,
            500,
        );
        let est = ema(
            |t, c| {
                ((t * (c + 1)) as f64 * 0.013).sin() * 3.0
                    + c as f64
                    + 0.5 * ((t * 7 % 13) as f64 / 13.0 - 0.5)
            },
            500,
        );
        let s = score_tracks(&[(&est, &truth)]).unwrap();
        // Direct two-pass computation of the same numbers.
        let (a, b) = (est.data(), truth.data());
        let mse: f64 = (a - b).mapv(|v| v * v).mean().unwrap();
        assert!((s.rmse - mse.sqrt()).abs() < 1e-12);
        for c in 0..12 {
            let (x, y) = (a.column(c), b.column(c));
            let (mx, my) = (x.mean().unwrap(), y.mean().unwrap());
            let cov: f64 = x.iter().zip(y).map(|(p, q)| (p - mx) * (q - my)).sum();
            let vx: f64 = x.iter().map(|p| (p - mx).powi(2)).sum();
            let vy: f64 = y.iter().map(|q| (q - my).powi(2)).sum();
            let r = cov / (vx * vy).sqrt();
            assert!((s.channels[c].correlation.unwrap() - r).abs() < 1e-9);
            let rm = ((&x - &y).mapv(|v| v * v).mean().unwrap()).sqrt();
            assert!((s.channels[c].rmse - rm).abs() < 1e-12);
        }
        assert_eq!((s.frames, s.recordings), (500, 1));
    }

    #[test]
    fn constant_channels_have_no_correlation_and_bad_pairs_are_named() {
        let truth = ema(|t, c| if c == 3 { 1.0 } else { t as f64 }, 50);
        let s = score_tracks(&[(&truth, &truth)]).unwrap();
        assert_eq!(s.rmse, 0.0);
        assert_eq!(s.channels[3].correlation, None);
        assert!((s.channels[0].correlation.unwrap() - 1.0).abs() < 1e-12);
        let other = Track::new(
            Array2::zeros((50, 12)),
            100.0,
            (0..12).map(|i| format!("c{i}")).collect(),
        )
        .unwrap();
        let e = score_tracks(&[(&truth, &truth), (&other, &truth)])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("recording 1: the estimate has columns [c0"),
            "{e}"
        );
        assert!(score_tracks(&[]).is_err());
    }
}
