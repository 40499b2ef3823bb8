//! Network configuration (validated once), the layer stack, and its forward and backward
//! passes.

use crate::dense::{Activation, Dense};
use crate::error::{NetError, Result};
use crate::float::Float;
use crate::lstm::{Blstm, BlstmCache, SeqShape};
use ndarray::{Array2, ArrayView2, Zip};
use rand::{rngs::StdRng, Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// One layer of a network configuration.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum LayerSpec {
    /// A dense layer with `units` outputs.
    Dense {
        /// Outputs.
        units: usize,
        /// Activation.
        act: Activation,
    },
    /// A bidirectional LSTM with `cells` per direction (output `2 cells`).
    Blstm {
        /// Cells per direction.
        cells: usize,
    },
}

/// A network: input width and a stack of layers. Validate with [`NetConfig::check`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct NetConfig {
    /// Input columns.
    pub input: usize,
    /// Layers, first to last; the last is the (linear) output layer.
    pub layers: Vec<LayerSpec>,
}

impl NetConfig {
    /// The paper's `dnn`: 3 tanh layers of 768, linear output (PIPELINE.md).
    pub fn dnn(input: usize, output: usize) -> Self {
        let t = |units| LayerSpec::Dense {
            units,
            act: Activation::Tanh,
        };
        Self {
            input,
            layers: vec![
                t(768),
                t(768),
                t(768),
                LayerSpec::Dense {
                    units: output,
                    act: Activation::Linear,
                },
            ],
        }
    }

    /// The bottleneck DNN: hidden 768, 768, `bottleneck` (16), 768, linear output; the
    /// bottleneck is layer index 2.
    pub fn bottleneck(input: usize, output: usize, bottleneck: usize) -> Self {
        let t = |units| LayerSpec::Dense {
            units,
            act: Activation::Tanh,
        };
        Self {
            input,
            layers: vec![
                t(768),
                t(768),
                t(bottleneck),
                t(768),
                LayerSpec::Dense {
                    units: output,
                    act: Activation::Linear,
                },
            ],
        }
    }

    /// `dnn-blstm`: 2 tanh layers of 768, one BLSTM with `cells` per direction, linear output.
    pub fn dnn_blstm(input: usize, output: usize, cells: usize) -> Self {
        let t = |units| LayerSpec::Dense {
            units,
            act: Activation::Tanh,
        };
        Self {
            input,
            layers: vec![
                t(768),
                t(768),
                LayerSpec::Blstm { cells },
                LayerSpec::Dense {
                    units: output,
                    act: Activation::Linear,
                },
            ],
        }
    }

    /// Checks the configuration: a positive input width, at least one layer, positive sizes,
    /// and a dense last layer.
    ///
    /// # Errors
    /// [`NetError::Config`] naming the problem.
    pub fn check(&self) -> Result<()> {
        if self.input == 0 {
            return Err(NetError::Config("input width is 0".into()));
        }
        if self.layers.is_empty() {
            return Err(NetError::Config("no layers".into()));
        }
        for (i, l) in self.layers.iter().enumerate() {
            let n = match l {
                LayerSpec::Dense { units, .. } => *units,
                LayerSpec::Blstm { cells } => *cells,
            };
            if n == 0 {
                return Err(NetError::Config(format!("layer {i} has size 0")));
            }
        }
        if !matches!(self.layers.last(), Some(LayerSpec::Dense { .. })) {
            return Err(NetError::Config("the last layer must be dense".into()));
        }
        Ok(())
    }

    /// Output width.
    pub fn output(&self) -> usize {
        self.width_after(self.layers.len() - 1)
    }

    /// Width of layer `i`'s output.
    pub fn width_after(&self, i: usize) -> usize {
        match self.layers.get(i) {
            Some(LayerSpec::Dense { units, .. }) => *units,
            Some(LayerSpec::Blstm { cells }) => 2 * cells,
            None => self.input,
        }
    }

    /// Whether any layer is recurrent (training then uses windows, not shuffled frames).
    pub fn is_recurrent(&self) -> bool {
        self.layers
            .iter()
            .any(|l| matches!(l, LayerSpec::Blstm { .. }))
    }
}

/// A layer with parameters.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Layer<F: Float> {
    /// Dense.
    Dense(Dense<F>),
    /// Bidirectional LSTM.
    Blstm(Blstm<F>),
}

/// A network of dense and BLSTM layers.
#[derive(Debug, Clone, PartialEq)]
pub struct Network<F: Float> {
    config: NetConfig,
    /// The layers, first to last.
    pub layers: Vec<Layer<F>>,
}

/// Per-layer outputs (and BLSTM caches) of a training forward pass.
#[derive(Debug, Clone)]
pub struct Trace<F: Float> {
    /// `outputs[i]` is layer `i`'s output (rows x width).
    pub outputs: Vec<Array2<F>>,
    caches: Vec<Option<BlstmCache<F>>>,
}

impl<F: Float> Network<F> {
    /// A network with zero parameters (the shape of gradient and velocity buffers).
    ///
    /// # Errors
    /// An invalid configuration.
    pub fn zeros(config: &NetConfig) -> Result<Self> {
        config.check()?;
        let mut layers = Vec::with_capacity(config.layers.len());
        let mut inp = config.input;
        for l in &config.layers {
            match l {
                LayerSpec::Dense { units, act } => {
                    layers.push(Layer::Dense(Dense::zeros(inp, *units, *act)));
                    inp = *units;
                }
                LayerSpec::Blstm { cells } => {
                    layers.push(Layer::Blstm(Blstm::zeros(inp, *cells)));
                    inp = 2 * cells;
                }
            }
        }
        Ok(Self {
            config: config.clone(),
            layers,
        })
    }

    /// A network initialised as PyTorch does by default, from `seed`: dense weights and biases
    /// uniform in `+-1/sqrt(inputs)`, LSTM parameters uniform in `+-1/sqrt(cells)`.
    ///
    /// # Errors
    /// An invalid configuration.
    pub fn new(config: &NetConfig, seed: u64) -> Result<Self> {
        let mut net = Self::zeros(config)?;
        let mut rng = StdRng::seed_from_u64(seed);
        for layer in &mut net.layers {
            let k = match layer {
                Layer::Dense(d) => 1.0 / (d.w.ncols() as f64).sqrt(),
                Layer::Blstm(b) => 1.0 / (b.fwd.hidden() as f64).sqrt(),
            };
            for t in layer_tensors_mut(layer) {
                for v in t.iter_mut() {
                    *v = F::of(rng.gen_range(-k..k));
                }
            }
        }
        Ok(net)
    }

    /// The configuration.
    pub fn config(&self) -> &NetConfig {
        &self.config
    }

    /// Every parameter tensor as a flat slice, in a fixed order (layer by layer: dense `w, b`;
    /// BLSTM forward `w_ih, w_hh, b_ih, b_hh`, then backward).
    pub fn tensors(&self) -> Vec<&[F]> {
        let mut out = Vec::new();
        for l in &self.layers {
            match l {
                Layer::Dense(d) => {
                    out.push(d.w.as_slice().unwrap_or(&[]));
                    out.push(d.b.as_slice().unwrap_or(&[]));
                }
                Layer::Blstm(b) => {
                    for dir in [&b.fwd, &b.bwd] {
                        out.push(dir.w_ih.as_slice().unwrap_or(&[]));
                        out.push(dir.w_hh.as_slice().unwrap_or(&[]));
                        out.push(dir.b_ih.as_slice().unwrap_or(&[]));
                        out.push(dir.b_hh.as_slice().unwrap_or(&[]));
                    }
                }
            }
        }
        out
    }

    /// Mutable flat slices of every parameter tensor, in the order of [`Network::tensors`].
    pub fn tensors_mut(&mut self) -> Vec<&mut [F]> {
        self.layers.iter_mut().flat_map(layer_tensors_mut).collect()
    }

    /// Number of parameters.
    pub fn n_params(&self) -> usize {
        self.tensors().iter().map(|t| t.len()).sum()
    }

    fn check_input(&self, x: ArrayView2<'_, F>, seq: SeqShape) -> Result<()> {
        if x.ncols() != self.config.input || x.nrows() != seq.rows() || seq.rows() == 0 {
            return Err(NetError::Shape(format!(
                "input is {} x {}, the network expects {} x {} ({} sequences of {} frames)",
                x.nrows(),
                x.ncols(),
                seq.rows(),
                self.config.input,
                seq.b,
                seq.t
            )));
        }
        Ok(())
    }

    /// Forward pass keeping what the backward pass needs.
    ///
    /// # Errors
    /// An input whose shape does not fit.
    pub fn forward_trace(&self, x: ArrayView2<'_, F>, seq: SeqShape) -> Result<Trace<F>> {
        self.check_input(x, seq)?;
        let mut outputs: Vec<Array2<F>> = Vec::with_capacity(self.layers.len());
        let mut caches = Vec::with_capacity(self.layers.len());
        for (i, l) in self.layers.iter().enumerate() {
            let inp = if i == 0 {
                x.view()
            } else {
                outputs[i - 1].view()
            };
            let (y, c) = match l {
                Layer::Dense(d) => (d.forward(inp), None),
                Layer::Blstm(b) => b.forward(inp, seq, true),
            };
            outputs.push(y);
            caches.push(c);
        }
        Ok(Trace { outputs, caches })
    }

    /// Forward pass; returns the output of layer `upto` (the last layer if `None`).
    ///
    /// # Errors
    /// An input whose shape does not fit, or a layer index out of range.
    pub fn forward_to(
        &self,
        x: ArrayView2<'_, F>,
        seq: SeqShape,
        upto: Option<usize>,
    ) -> Result<Array2<F>> {
        self.check_input(x, seq)?;
        let last = upto.unwrap_or(self.layers.len() - 1);
        if last >= self.layers.len() {
            return Err(NetError::Shape(format!(
                "layer {last} requested, the network has {}",
                self.layers.len()
            )));
        }
        let mut cur: Option<Array2<F>> = None;
        for l in &self.layers[..=last] {
            let inp = match &cur {
                Some(c) => c.view(),
                None => x.view(),
            };
            let y = match l {
                Layer::Dense(d) => d.forward(inp),
                Layer::Blstm(b) => b.forward(inp, seq, false).0,
            };
            cur = Some(y);
        }
        cur.ok_or_else(|| NetError::Shape("no layers".into()))
    }

    /// Forward pass to the output.
    ///
    /// # Errors
    /// An input whose shape does not fit.
    pub fn forward(&self, x: ArrayView2<'_, F>, seq: SeqShape) -> Result<Array2<F>> {
        self.forward_to(x, seq, None)
    }

    /// Backward pass from `dy` (gradient of the loss with respect to the output) through the
    /// trace of a forward pass on `x`; returns the parameter gradients (a network of the same
    /// shape) and the input gradient if `need_dx`.
    ///
    /// # Errors
    /// A `dy` whose shape differs from the output.
    pub fn backward(
        &self,
        x: ArrayView2<'_, F>,
        seq: SeqShape,
        trace: &Trace<F>,
        dy: Array2<F>,
        need_dx: bool,
    ) -> Result<(Network<F>, Option<Array2<F>>)> {
        let mut grads = Network::zeros(&self.config)?;
        let dx = self.backward_into(x, seq, trace, dy, &mut grads, need_dx)?;
        Ok((grads, dx))
    }

    /// As [`Network::backward`], writing the gradients into `grads` (a network of the same
    /// configuration, e.g. reused across minibatches; every value is overwritten).
    ///
    /// # Errors
    /// A `dy` or `grads` whose shape differs from the network's.
    pub fn backward_into(
        &self,
        x: ArrayView2<'_, F>,
        seq: SeqShape,
        trace: &Trace<F>,
        dy: Array2<F>,
        grads: &mut Network<F>,
        need_dx: bool,
    ) -> Result<Option<Array2<F>>> {
        if grads.config != self.config {
            return Err(NetError::Shape(
                "gradient buffer has another configuration".into(),
            ));
        }
        let n = self.layers.len();
        if trace.outputs.len() != n || dy.dim() != trace.outputs[n - 1].dim() {
            return Err(NetError::Shape(format!(
                "output gradient is {:?}, the output is {:?}",
                dy.dim(),
                trace.outputs.last().map(|o| o.dim())
            )));
        }
        let mut d = dy;
        for i in (0..n).rev() {
            let inp = if i == 0 {
                x.view()
            } else {
                trace.outputs[i - 1].view()
            };
            let want_dx = i > 0 || need_dx;
            let out = trace.outputs[i].view();
            let dx = match (&self.layers[i], &mut grads.layers[i]) {
                (Layer::Dense(l), Layer::Dense(g)) => l.backward(inp, out, d, g, want_dx),
                (Layer::Blstm(l), Layer::Blstm(g)) => {
                    let cache = trace.caches[i]
                        .as_ref()
                        .ok_or_else(|| NetError::Shape("missing BLSTM cache".into()))?;
                    l.backward(inp, seq, out, cache, d.view(), g, want_dx)
                }
                _ => {
                    return Err(NetError::Shape(
                        "gradient buffer does not match the network".into(),
                    ))
                }
            };
            match dx {
                Some(dx) => d = dx,
                None => return Ok(None),
            }
        }
        Ok(Some(d))
    }

    /// Frame-wise MSE (mean over every element) of the output for `x` against `target`, its
    /// parameter gradients, and the input gradient if `need_dx`.
    ///
    /// # Errors
    /// Shapes that do not fit.
    pub fn loss_and_grads(
        &self,
        x: ArrayView2<'_, F>,
        target: ArrayView2<'_, F>,
        seq: SeqShape,
        need_dx: bool,
    ) -> Result<(f64, Network<F>, Option<Array2<F>>)> {
        let (loss, trace, dy) = self.loss_trace(x, target, seq)?;
        let (g, dx) = self.backward(x, seq, &trace, dy, need_dx)?;
        Ok((loss, g, dx))
    }

    /// Forward pass, MSE and its output gradient.
    fn loss_trace(
        &self,
        x: ArrayView2<'_, F>,
        target: ArrayView2<'_, F>,
        seq: SeqShape,
    ) -> Result<(f64, Trace<F>, Array2<F>)> {
        let trace = self.forward_trace(x, seq)?;
        let y = &trace.outputs[self.layers.len() - 1];
        if y.dim() != target.dim() {
            return Err(NetError::Shape(format!(
                "target is {:?}, the output is {:?}",
                target.dim(),
                y.dim()
            )));
        }
        let (loss, dy) = mse(y.view(), target);
        Ok((loss, trace, dy))
    }

    /// As [`Network::loss_and_grads`], writing the parameter gradients into `grads`.
    ///
    /// # Errors
    /// Shapes that do not fit.
    pub fn loss_and_grads_into(
        &self,
        x: ArrayView2<'_, F>,
        target: ArrayView2<'_, F>,
        seq: SeqShape,
        grads: &mut Network<F>,
    ) -> Result<f64> {
        let (loss, trace, dy) = self.loss_trace(x, target, seq)?;
        self.backward_into(x, seq, &trace, dy, grads, false)?;
        Ok(loss)
    }
}

/// Mean squared error over every element and its gradient `2 (y - t) / N`.
pub fn mse<F: Float>(y: ArrayView2<'_, F>, t: ArrayView2<'_, F>) -> (f64, Array2<F>) {
    let n = (y.len().max(1)) as f64;
    let mut d = Array2::<F>::zeros(y.dim());
    let mut sum = 0.0;
    let scale = F::of(2.0 / n);
    Zip::from(&mut d).and(&y).and(&t).for_each(|d, &a, &b| {
        let e = a - b;
        sum += (e * e).f64();
        *d = e * scale;
    });
    (sum / n, d)
}

fn layer_tensors_mut<F: Float>(l: &mut Layer<F>) -> Vec<&mut [F]> {
    let mut out: Vec<&mut [F]> = Vec::new();
    match l {
        Layer::Dense(d) => {
            out.extend(d.w.as_slice_mut());
            out.extend(d.b.as_slice_mut());
        }
        Layer::Blstm(b) => {
            for dir in [&mut b.fwd, &mut b.bwd] {
                out.extend(dir.w_ih.as_slice_mut());
                out.extend(dir.w_hh.as_slice_mut());
                out.extend(dir.b_ih.as_slice_mut());
                out.extend(dir.b_hh.as_slice_mut());
            }
        }
    }
    out
}
