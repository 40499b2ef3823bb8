//! Activation statistics of a trained network, for diagnosing how it learns: per layer the
//! mean absolute activation, the fraction of saturated tanh units, and for BLSTM layers the
//! mean forget-gate activation of each direction.

use crate::error::Result;
use crate::float::Float;
use crate::lstm::SeqShape;
use crate::net::{Layer, LayerSpec, Network};
use ndarray::{s, ArrayView2};

/// |a| above this counts as a saturated tanh unit (its derivative is below 0.02).
pub const SATURATED: f64 = 0.99;

/// One layer's activations on some input.
#[derive(Debug, Clone, PartialEq)]
pub struct ActivationStats {
    /// Index and kind, e.g. `0 dense-tanh 768`, `2 blstm 2x256`, `3 dense-linear 9`.
    pub layer: String,
    /// Mean absolute output.
    pub mean_abs: f64,
    /// Fraction of outputs with |a| > [`SATURATED`].
    pub saturated: f64,
    /// BLSTM layers: mean forget-gate activation of the (forward, backward) direction.
    pub forget_gate: Option<(f64, f64)>,
}

/// The statistics of every layer of `net` on one recording `x` (frames x inputs; a recurrent
/// net sees it as one sequence).
///
/// # Errors
/// Inputs of the wrong width.
pub fn layer_stats<F: Float>(
    net: &Network<F>,
    x: ArrayView2<'_, F>,
) -> Result<Vec<ActivationStats>> {
    let seq = if net.config().is_recurrent() {
        SeqShape { t: x.nrows(), b: 1 }
    } else {
        SeqShape::frames(x.nrows())
    };
    let trace = net.forward_trace(x, seq)?;
    let mut out = Vec::new();
    for (i, (spec, y)) in net.config().layers().iter().zip(&trace.outputs).enumerate() {
        let n = y.len().max(1) as f64;
        let mean_abs = y.iter().map(|v| v.f64().abs()).sum::<f64>() / n;
        let saturated = y.iter().filter(|v| v.f64().abs() > SATURATED).count() as f64 / n;
        let (layer, forget_gate) = match spec {
            LayerSpec::Dense { units, act } => {
                (format!("{i} dense-{act:?} {units}").to_lowercase(), None)
            }
            LayerSpec::Blstm { cells } => {
                let gates = match (
                    &net.layers()[i],
                    trace.caches.get(i).and_then(Option::as_ref),
                ) {
                    (Layer::Blstm(_), Some(c)) => {
                        let h = *cells;
                        let mean_f = |g: &ndarray::Array2<F>| {
                            let f = g.slice(s![.., h..2 * h]);
                            f.iter().map(|v| v.f64()).sum::<f64>() / f.len().max(1) as f64
                        };
                        Some((mean_f(&c.fwd.gates), mean_f(&c.bwd.gates)))
                    }
                    _ => None,
                };
                (format!("{i} blstm 2x{cells}"), gates)
            }
        };
        out.push(ActivationStats {
            layer,
            mean_abs,
            saturated,
            forget_gate,
        });
    }
    Ok(out)
}
