//! Training with the paper's recipe: frame-wise MSE, SGD with momentum, the learning-rate and
//! momentum schedule, shuffled minibatches (frames for feed-forward nets, windows of frames for
//! BLSTM nets), validation every epoch, early stopping keeping the best epoch.

use crate::error::{NetError, Result};
use crate::float::Float;
use crate::lstm::SeqShape;
use crate::net::{mse, Network};
use ndarray::{s, Array2, ArrayView2};
use rand::{rngs::StdRng, seq::SliceRandom, SeedableRng};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// The optimiser schedule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Schedule {
    /// Initial learning rate (0.002).
    pub lr: f64,
    /// The learning rate is halved after this many epochs (10).
    pub halve_after: usize,
    /// Momentum for the first epochs (0.3).
    pub momentum_early: f64,
    /// Momentum afterwards (0.9).
    pub momentum_late: f64,
    /// Epochs with the early momentum (10).
    pub momentum_switch: usize,
    /// Maximum number of epochs (25).
    pub max_epochs: usize,
}

impl Default for Schedule {
    /// Haag & Shimodaira (2016), section 3.3.
    fn default() -> Self {
        Self {
            lr: 0.002,
            halve_after: 10,
            momentum_early: 0.3,
            momentum_late: 0.9,
            momentum_switch: 10,
            max_epochs: 25,
        }
    }
}

impl Schedule {
    /// Learning rate and momentum of epoch `e` (1-based).
    pub fn at(&self, e: usize) -> (f64, f64) {
        let lr = if e > self.halve_after {
            self.lr * 0.5
        } else {
            self.lr
        };
        let mu = if e > self.momentum_switch {
            self.momentum_late
        } else {
            self.momentum_early
        };
        (lr, mu)
    }
}

/// Training settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Learning-rate and momentum schedule.
    pub schedule: Schedule,
    /// Frames per minibatch for feed-forward nets (256).
    pub batch_frames: usize,
    /// Window length in frames for recurrent nets (300).
    pub window: usize,
    /// Windows per minibatch for recurrent nets (16).
    pub batch_windows: usize,
    /// Stop after this many epochs without a better validation loss (`None`: run all epochs).
    pub patience: Option<usize>,
    /// Seed of the shuffling.
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            schedule: Schedule::default(),
            batch_frames: 256,
            window: 300,
            batch_windows: 16,
            patience: Some(5),
            seed: 1,
        }
    }
}

impl TrainConfig {
    fn check(&self) -> Result<()> {
        let bad = |name, value: String, why| Err(NetError::Training { name, value, why });
        if self.batch_frames == 0 {
            return bad("batch_frames", "0".into(), "must be >= 1");
        }
        if self.window == 0 || self.batch_windows == 0 {
            return bad(
                "window",
                format!("{} x {}", self.batch_windows, self.window),
                "must be >= 1",
            );
        }
        if !(self.schedule.lr.is_finite() && self.schedule.lr > 0.0) {
            return bad("lr", self.schedule.lr.to_string(), "must be finite and > 0");
        }
        if self.schedule.max_epochs == 0 {
            return bad("max_epochs", "0".into(), "must be >= 1");
        }
        Ok(())
    }
}

/// One recording: inputs and targets, frames x columns, equal frame counts.
#[derive(Debug, Clone, Copy)]
pub struct Sequence<'a, F: Float> {
    /// Inputs, frames x input columns.
    pub x: ArrayView2<'a, F>,
    /// Targets, frames x output columns.
    pub y: ArrayView2<'a, F>,
}

/// What the callback hears after each epoch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochReport {
    /// 1-based epoch.
    pub epoch: usize,
    /// Mean training loss over the epoch's minibatches.
    pub train_loss: f64,
    /// Validation loss (whole sequences).
    pub valid_loss: f64,
    /// Learning rate used.
    pub lr: f64,
    /// Momentum used.
    pub momentum: f64,
    /// Wall time of the epoch in seconds.
    pub seconds: f64,
    /// Frames trained on.
    pub frames: usize,
}

/// The outcome of [`train`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    /// Every epoch run.
    pub epochs: Vec<EpochReport>,
    /// The epoch whose parameters were kept (lowest validation loss).
    pub best_epoch: usize,
    /// Its validation loss.
    pub best_valid_loss: f64,
}

/// One SGD-with-momentum step (PyTorch's form), in parallel over parameter chunks:
/// `v <- mu v + g; p <- p - lr v`.
pub fn sgd_step<F: Float>(
    net: &mut Network<F>,
    grads: &Network<F>,
    velocity: &mut Network<F>,
    lr: F,
    mu: F,
) {
    use rayon::prelude::*;
    for ((p, g), v) in net
        .tensors_mut()
        .into_iter()
        .zip(grads.tensors())
        .zip(velocity.tensors_mut())
    {
        p.par_chunks_mut(crate::float::PAR_CHUNK)
            .zip(g.par_chunks(crate::float::PAR_CHUNK))
            .zip(v.par_chunks_mut(crate::float::PAR_CHUNK))
            .for_each(|((p, g), v)| {
                for ((pi, &gi), vi) in p.iter_mut().zip(g).zip(v.iter_mut()) {
                    *vi = mu * *vi + gi;
                    *pi -= lr * *vi;
                }
            });
    }
}

fn check_seqs<F: Float>(
    seqs: &[Sequence<'_, F>],
    net: &Network<F>,
    what: &'static str,
) -> Result<()> {
    for (i, s) in seqs.iter().enumerate() {
        if s.x.nrows() != s.y.nrows() || s.x.nrows() == 0 {
            return Err(NetError::Shape(format!(
                "{what} sequence {i}: {} input frames, {} target frames",
                s.x.nrows(),
                s.y.nrows()
            )));
        }
        if s.x.ncols() != net.config().input || s.y.ncols() != net.config().output() {
            return Err(NetError::Shape(format!(
                "{what} sequence {i}: {} inputs / {} outputs, the network has {} / {}",
                s.x.ncols(),
                s.y.ncols(),
                net.config().input,
                net.config().output()
            )));
        }
        for (name, m) in [("inputs", &s.x), ("targets", &s.y)] {
            if let Some(((row, col), v)) = m.indexed_iter().find(|(_, v)| !v.is_finite()) {
                let _ = name;
                return Err(NetError::NonFinite {
                    what,
                    row,
                    col,
                    value: v.f64(),
                });
            }
        }
    }
    Ok(())
}

/// Mean squared error of `net` on whole sequences (a BLSTM sees each sequence entire).
///
/// # Errors
/// Shapes that do not fit.
pub fn evaluate<F: Float>(net: &Network<F>, seqs: &[Sequence<'_, F>]) -> Result<f64> {
    let mut sum = 0.0;
    let mut n = 0usize;
    for s in seqs {
        let y = predict(net, s.x)?;
        let (l, _) = mse(y.view(), s.y);
        sum += l * y.len() as f64;
        n += y.len();
    }
    Ok(if n == 0 { f64::NAN } else { sum / n as f64 })
}

/// Rows per chunk when a feed-forward net runs over a long recording (bounds memory).
const INFER_CHUNK: usize = 4096;

/// Runs `net` over one whole recording (frames x inputs). Feed-forward nets run in chunks of
/// 4,096 frames (bounded memory); a recurrent net sees the full recording as one sequence, so
/// its memory grows linearly with the recording (about 8 x cells bytes per frame in f32).
///
/// # Errors
/// Inputs of the wrong width.
pub fn predict<F: Float>(net: &Network<F>, x: ArrayView2<'_, F>) -> Result<Array2<F>> {
    let n = x.nrows();
    if net.config().is_recurrent() {
        return net.forward(x, SeqShape { t: n, b: 1 });
    }
    let mut out = Array2::<F>::zeros((n, net.config().output()));
    let mut r = 0;
    while r < n {
        let e = (r + INFER_CHUNK).min(n);
        let y = net.forward(x.slice(s![r..e, ..]), SeqShape::frames(e - r))?;
        out.slice_mut(s![r..e, ..]).assign(&y);
        r = e;
    }
    Ok(out)
}

/// Trains `net` in place on `train`, validating on `valid` after every epoch; keeps the
/// parameters of the epoch with the lowest validation loss. `on_epoch` is called after each
/// epoch (for progress display; nothing is printed here).
///
/// Feed-forward nets: the frames of all training sequences are shuffled every epoch and cut
/// into minibatches of `batch_frames`. Recurrent nets: each sequence is cut into windows of
/// `window` frames (the remainder becomes one more full window ending at the last frame; a
/// sequence shorter than a window is one window), windows are shuffled and grouped
/// `batch_windows` at a time (windows of equal length only). One SGD-momentum step per
/// minibatch: `v <- mu v + g; p <- p - lr v` (PyTorch's form).
///
/// # Errors
/// Invalid settings, shapes that do not fit the network, non-finite data, or divergence.
pub fn train<F: Float>(
    net: &mut Network<F>,
    train: &[Sequence<'_, F>],
    valid: &[Sequence<'_, F>],
    cfg: &TrainConfig,
    mut on_epoch: impl FnMut(&EpochReport),
) -> Result<TrainReport> {
    cfg.check()?;
    if train.is_empty() {
        return Err(NetError::Training {
            name: "train",
            value: "[]".into(),
            why: "no training sequences",
        });
    }
    check_seqs(train, net, "training")?;
    check_seqs(valid, net, "validation")?;
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let recurrent = net.config().is_recurrent();
    // Units of shuffling: (sequence, start) frames or windows.
    let mut units: Vec<(usize, usize, usize)> = Vec::new(); // (seq, start, len)
    for (i, s) in train.iter().enumerate() {
        let n = s.x.nrows();
        if recurrent {
            let w = cfg.window.min(n);
            let mut st = 0;
            while st + w <= n {
                units.push((i, st, w));
                st += w;
            }
            if st < n {
                units.push((i, n - w, w));
            }
        } else {
            units.extend((0..n).map(|t| (i, t, 1)));
        }
    }
    let mut velocity = Network::<F>::zeros(net.config())?;
    let mut grads = Network::<F>::zeros(net.config())?;
    let mut best = net.clone();
    let mut best_loss = f64::INFINITY;
    let mut best_epoch = 0;
    let mut reports = Vec::new();
    let (din, dout) = (net.config().input, net.config().output());
    for epoch in 1..=cfg.schedule.max_epochs {
        let start = Instant::now();
        let (lr, mu) = cfg.schedule.at(epoch);
        units.shuffle(&mut rng);
        // Group into minibatches (windows: equal lengths only).
        let mut batches: Vec<Vec<(usize, usize, usize)>> = Vec::new();
        if recurrent {
            let mut by_len: std::collections::BTreeMap<usize, Vec<(usize, usize, usize)>> =
                Default::default();
            for &u in &units {
                by_len.entry(u.2).or_default().push(u);
            }
            for (_, us) in by_len {
                for c in us.chunks(cfg.batch_windows) {
                    batches.push(c.to_vec());
                }
            }
            batches.shuffle(&mut rng);
        } else {
            for c in units.chunks(cfg.batch_frames) {
                batches.push(c.to_vec());
            }
        }
        let mut loss_sum = 0.0;
        let mut frames = 0;
        for batch in &batches {
            let (t, b) = (batch[0].2, batch.len());
            let seq = SeqShape { t, b };
            let mut x = Array2::<F>::zeros((t * b, din));
            let mut y = Array2::<F>::zeros((t * b, dout));
            for (bi, &(si, st, len)) in batch.iter().enumerate() {
                for k in 0..len {
                    let r = k * b + bi;
                    x.row_mut(r).assign(&train[si].x.row(st + k));
                    y.row_mut(r).assign(&train[si].y.row(st + k));
                }
            }
            let loss = net.loss_and_grads_into(x.view(), y.view(), seq, &mut grads)?;
            if !loss.is_finite() {
                return Err(NetError::Diverged { epoch, loss });
            }
            loss_sum += loss * (t * b) as f64;
            frames += t * b;
            sgd_step(net, &grads, &mut velocity, F::of(lr), F::of(mu));
        }
        let train_loss = loss_sum / frames.max(1) as f64;
        let valid_loss = if valid.is_empty() {
            train_loss
        } else {
            evaluate(net, valid)?
        };
        if !valid_loss.is_finite() {
            return Err(NetError::Diverged {
                epoch,
                loss: valid_loss,
            });
        }
        let rep = EpochReport {
            epoch,
            train_loss,
            valid_loss,
            lr,
            momentum: mu,
            seconds: start.elapsed().as_secs_f64(),
            frames,
        };
        on_epoch(&rep);
        reports.push(rep);
        if valid_loss < best_loss {
            best_loss = valid_loss;
            best_epoch = epoch;
            best = net.clone();
        } else if let Some(p) = cfg.patience {
            if epoch - best_epoch >= p {
                break;
            }
        }
    }
    *net = best;
    Ok(TrainReport {
        epochs: reports,
        best_epoch,
        best_valid_loss: best_loss,
    })
}
