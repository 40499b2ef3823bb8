//! A trained inversion model: the network, its normalisation, its context and the acoustic
//! front-end settings it was trained for; applied to acoustic tracks, stored in a versioned
//! file.
//!
//! File layout: 8 bytes of magic `HMSINV\x00\x01`, a little-endian `u32` format version, then
//! the bincode (1.x) encoding of the model (kind, front-end settings, context, input column
//! names, input normaliser, target means and scale, inference mode, the hms-nets
//! [`ModelFile`], provenance). The magic and version are read before anything is decoded;
//! after decoding every part is checked against the others. Files are written atomically.

use crate::config::NetKind;
use crate::error::{InversionError, Result};
use hms_nets::{predict_from, Inference, ModelFile, Network};
use hms_speech::{Frontend, FrontendConfig, EMA_COLUMNS};
use hms_stack::stack_matrix;
use hms_track::{Normaliser, Track};
use ndarray::Array2;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The first 8 bytes of every inversion model file.
pub const MAGIC: [u8; 8] = *b"HMSINV\x00\x01";
/// The format version this build writes and the newest it reads.
pub const FORMAT_VERSION: u32 = 1;

/// Everything stored in a model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct Stored {
    pub(crate) kind: NetKind,
    pub(crate) frontend: FrontendConfig,
    pub(crate) context: usize,
    pub(crate) input_names: Vec<String>,
    pub(crate) input_norm: Normaliser,
    pub(crate) target_mean: Vec<f64>,
    pub(crate) target_scale: f64,
    pub(crate) inference: Inference,
    pub(crate) net: ModelFile,
    pub(crate) meta: BTreeMap<String, String>,
}

/// The names of the acoustic columns the front-end `cfg` produces (28 for the default), taken
/// from the front-end itself on a short probe signal so that they have one home.
///
/// # Errors
/// An invalid front-end configuration.
pub fn acoustic_names(cfg: &FrontendConfig) -> Result<Vec<String>> {
    let fe = Frontend::new(*cfg)?;
    // 50 ms of a deterministic buzz: enough for every analyser, never digital silence.
    let x: Vec<f64> = (0..800)
        .map(|i| {
            let t = i as f64 / 16_000.0;
            0.3 * (2.0 * std::f64::consts::PI * 140.0 * t).sin()
                + 0.01 * ((i * 7919 % 101) as f64 / 101.0 - 0.5)
        })
        .collect();
    Ok(fe.extract(&x, 16_000)?.names().to_vec())
}

/// A trained acoustic-to-articulatory inversion model: acoustic tracks of the front-end it
/// was trained for in, the 12 EMA coordinates ([`EMA_COLUMNS`], mm) out, on the same grid.
#[derive(Debug, Clone)]
pub struct InversionModel {
    stored: Stored,
    net: Network<f32>,
}

impl InversionModel {
    /// Builds a model from its parts, checking them against each other.
    pub(crate) fn from_stored(stored: Stored) -> std::result::Result<Self, String> {
        let net = stored.net.network().map_err(|e| e.to_string())?;
        let cfg = net.config();
        let width = stored.input_names.len();
        if width == 0 {
            return Err("no input columns".into());
        }
        let want_in = width * (2 * stored.context + 1);
        if cfg.input() != want_in {
            return Err(format!(
                "the network takes {} inputs, but {width} columns x {} context frames make {want_in}",
                cfg.input(),
                2 * stored.context + 1
            ));
        }
        if cfg.output() != EMA_COLUMNS.len() {
            return Err(format!(
                "the network has {} outputs, an inversion model has 12",
                cfg.output()
            ));
        }
        if cfg.is_recurrent() != (stored.kind == NetKind::Blstm) {
            return Err(format!(
                "the model says {} but its network is {}recurrent",
                stored.kind,
                if cfg.is_recurrent() { "" } else { "not " }
            ));
        }
        if stored.input_norm.names() != stored.input_names.as_slice() {
            return Err("the input normaliser's columns differ from the input columns".into());
        }
        if let Some(v) = stored
            .input_norm
            .mean()
            .iter()
            .chain(stored.input_norm.std())
            .find(|v| !v.is_finite())
        {
            return Err(format!("the input normaliser holds {v}"));
        }
        if stored.input_norm.std().iter().any(|&s| s <= 0.0) {
            return Err("the input normaliser has a standard deviation <= 0".into());
        }
        if stored.target_mean.len() != EMA_COLUMNS.len()
            || stored.target_mean.iter().any(|v| !v.is_finite())
        {
            return Err(format!(
                "the target means are {:?}; 12 finite values are needed",
                stored.target_mean
            ));
        }
        if !(stored.target_scale.is_finite() && stored.target_scale > 0.0) {
            return Err(format!(
                "the target scale is {}; it must be finite and > 0",
                stored.target_scale
            ));
        }
        stored.inference.check().map_err(|e| e.to_string())?;
        let names = acoustic_names(&stored.frontend).map_err(|e| e.to_string())?;
        if names != stored.input_names {
            return Err(format!(
                "the input columns [{}] are not those of its front-end settings [{}]",
                stored.input_names.join(", "),
                names.join(", ")
            ));
        }
        Ok(Self { stored, net })
    }

    /// Records a provenance entry.
    pub(crate) fn set_meta(&mut self, key: &str, value: String) {
        self.stored.meta.insert(key.to_string(), value);
    }

    /// The network kind.
    pub fn kind(&self) -> NetKind {
        self.stored.kind
    }

    /// The acoustic front-end settings the model was trained for.
    pub fn frontend(&self) -> &FrontendConfig {
        &self.stored.frontend
    }

    /// Context frames on each side stacked before the network.
    pub fn context(&self) -> usize {
        self.stored.context
    }

    /// How the network runs over a recording.
    pub fn inference(&self) -> Inference {
        self.stored.inference
    }

    /// Frames of acoustic context on each side that an output frame depends on: the stacked
    /// context, plus for a recurrent network run in windows the window length, or `None` for a
    /// recurrent network run over the whole recording (every frame depends on every other).
    pub fn reach(&self) -> Option<usize> {
        match (self.net.config().is_recurrent(), self.stored.inference) {
            (false, _) => Some(self.stored.context),
            (true, Inference::Windows { window, .. }) => {
                Some(self.stored.context.saturating_add(window))
            }
            (true, Inference::Whole) => None,
        }
    }

    /// The acoustic column names the model expects, in order.
    pub fn input_names(&self) -> &[String] {
        &self.stored.input_names
    }

    /// The network.
    pub fn network(&self) -> &Network<f32> {
        &self.net
    }

    /// Provenance recorded at training time (seed, epochs, validation RMSE, ...).
    pub fn meta(&self) -> &BTreeMap<String, String> {
        &self.stored.meta
    }

    /// Checks that features made with `frontend` suit this model.
    ///
    /// # Errors
    /// [`InversionError::Frontend`] naming both settings and the fields that differ.
    pub fn check_frontend(&self, frontend: &FrontendConfig) -> Result<()> {
        if frontend == &self.stored.frontend {
            return Ok(());
        }
        let a = serde_json::to_value(self.stored.frontend).unwrap_or_default();
        let b = serde_json::to_value(frontend).unwrap_or_default();
        let mut diffs = Vec::new();
        json_diff("", &a, &b, &mut diffs);
        Err(InversionError::Frontend {
            model: a.to_string(),
            given: b.to_string(),
            differences: diffs.join(", "),
        })
    }

    /// The 12 EMA coordinates (mm, named [`EMA_COLUMNS`]) estimated from an acoustic track
    /// (the model's [`InversionModel::input_names`], frames x columns at 100 Hz), on the same
    /// grid (rate, start, frame count).
    ///
    /// The track itself does not record its front-end settings: call
    /// [`InversionModel::apply_checked`] when they are known.
    ///
    /// # Errors
    /// Other columns, another frame rate, no frames.
    pub fn apply(&self, acoustic: &Track) -> Result<Track> {
        self.apply_from(acoustic, 0)
    }

    /// [`InversionModel::apply`] to a piece of a recording that begins at its frame
    /// `first_frame`: a network run in windows places them on the recording's grid
    /// (`hms_nets::predict_from`), so a piece with a window of context on each side gives the
    /// frames the whole recording gives (streamed synthesis).
    ///
    /// # Errors
    /// As [`InversionModel::apply`].
    pub fn apply_from(&self, acoustic: &Track, first_frame: usize) -> Result<Track> {
        if acoustic.names() != self.stored.input_names.as_slice() {
            return Err(InversionError::Data {
                detail: format!(
                    "the acoustic track has columns [{}], the model was trained on [{}]",
                    acoustic.names().join(", "),
                    self.stored.input_names.join(", ")
                ),
            });
        }
        if (acoustic.rate() - 100.0).abs() > 1e-9 {
            return Err(InversionError::Data {
                detail: format!(
                    "the acoustic track is at {} Hz; the model works on the 100 Hz grid",
                    acoustic.rate()
                ),
            });
        }
        if acoustic.n_frames() == 0 {
            return Err(InversionError::Data {
                detail: "the acoustic track has no frames".into(),
            });
        }
        let x = self.inputs(acoustic)?;
        let y = predict_from(&self.net, x.view(), self.stored.inference, first_frame)?;
        let s = self.stored.target_scale;
        let mean = &self.stored.target_mean;
        let out = Array2::from_shape_fn(y.dim(), |(t, c)| f64::from(y[[t, c]]) * s + mean[c]);
        Ok(Track::with_start(
            out,
            acoustic.rate(),
            acoustic.start(),
            EMA_COLUMNS.to_vec(),
        )?)
    }

    /// [`InversionModel::apply`] to features made with `frontend`, refused unless those are
    /// the settings the model was trained for.
    ///
    /// # Errors
    /// As [`InversionModel::check_frontend`] and [`InversionModel::apply`].
    pub fn apply_checked(&self, acoustic: &Track, frontend: &FrontendConfig) -> Result<Track> {
        self.check_frontend(frontend)?;
        self.apply(acoustic)
    }

    /// The paper's 52 columns (`hms_speech::join_ema` of the acoustic track and its
    /// estimated EMA) of features made with `frontend`.
    ///
    /// # Errors
    /// As [`InversionModel::apply_checked`].
    pub fn features(&self, acoustic: &Track, frontend: &FrontendConfig) -> Result<Track> {
        self.features_from(acoustic, frontend, 0)
    }

    /// [`InversionModel::features`] of a piece of a recording that begins at its frame
    /// `first_frame` (see [`InversionModel::apply_from`]).
    ///
    /// # Errors
    /// As [`InversionModel::apply_checked`].
    pub fn features_from(
        &self,
        acoustic: &Track,
        frontend: &FrontendConfig,
        first_frame: usize,
    ) -> Result<Track> {
        self.check_frontend(frontend)?;
        let ema = self.apply_from(acoustic, first_frame)?;
        Ok(hms_speech::join_ema(acoustic, &ema)?)
    }

    /// The network inputs of an acoustic track: normalised, stacked, f32.
    pub(crate) fn inputs(&self, acoustic: &Track) -> Result<Array2<f32>> {
        network_inputs(acoustic, &self.stored.input_norm, self.stored.context)
    }

    /// Encodes to bytes (magic, version, payload).
    ///
    /// # Errors
    /// A serialisation failure.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        let body = bincode::serialize(&self.stored).map_err(|e| InversionError::Data {
            detail: format!("encoding the model: {e}"),
        })?;
        out.extend_from_slice(&body);
        Ok(out)
    }

    /// Decodes bytes written by [`InversionModel::to_bytes`]; `path` names the file in errors.
    ///
    /// # Errors
    /// [`InversionError::Model`]: a short or foreign file, a newer or invalid version, a
    /// truncated or corrupt payload, or parts that do not fit together.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self> {
        let err = |detail: String| InversionError::Model {
            path: path.to_path_buf(),
            detail,
        };
        if bytes.len() < 12 {
            return Err(err(format!(
                "truncated: {} bytes, an inversion model file has at least 12",
                bytes.len()
            )));
        }
        if bytes[..8] != MAGIC {
            let hint = if bytes[..8] == hms_nets::MAGIC {
                " (this is a plain hms-nets network file, not an inversion model)"
            } else {
                ""
            };
            return Err(err(format!(
                "not an hmsynth inversion model (first bytes {:02X?}, expected {:02X?}){hint}",
                &bytes[..8],
                MAGIC
            )));
        }
        let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
        if version > FORMAT_VERSION {
            return Err(err(format!(
                "inversion model format version {version} was written by a newer hmsynth; this build reads versions up to {FORMAT_VERSION}"
            )));
        }
        if version == 0 {
            return Err(err("inversion model format version 0 is invalid".into()));
        }
        let stored: Stored = bincode::DefaultOptions::new()
            .with_fixint_encoding()
            .allow_trailing_bytes()
            .with_limit(bytes.len() as u64)
            .deserialize(&bytes[12..])
            .map_err(|e| err(format!("truncated or corrupt model payload: {e}")))?;
        Self::from_stored(stored).map_err(|d| err(format!("inconsistent model: {d}")))
    }

    /// Writes the model atomically.
    ///
    /// # Errors
    /// Encoding or I/O errors.
    pub fn save(&self, path: &Path) -> Result<()> {
        let bytes = self.to_bytes()?;
        hms_track::write_atomic(path, |w| std::io::Write::write_all(w, &bytes))?;
        Ok(())
    }

    /// Reads and validates a model file.
    ///
    /// # Errors
    /// As [`InversionModel::from_bytes`], and I/O errors.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = hms_track::read_bounded(path, hms_track::MAX_READ_LEN).map_err(|e| {
            InversionError::Model {
                path: path.to_path_buf(),
                detail: e.to_string(),
            }
        })?;
        Self::from_bytes(&bytes, path)
    }
}

use bincode::Options;

/// Normalises, stacks over `+-context` frames and converts to f32.
pub(crate) fn network_inputs(
    acoustic: &Track,
    norm: &Normaliser,
    context: usize,
) -> Result<Array2<f32>> {
    let z = norm.apply_matrix(acoustic.view())?;
    let s = stack_matrix(z.view(), context, context)?;
    Ok(s.mapv(|v| v as f32))
}

/// The leaf fields in which two JSON values differ, as `path (model A, given B)`.
fn json_diff(path: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
    match (a, b) {
        (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
            for (k, va) in x {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match y.get(k) {
                    Some(vb) => json_diff(&p, va, vb, out),
                    None => out.push(format!("{p} (model {va}, given none)")),
                }
            }
        }
        _ if a != b => out.push(format!("{path} (model {a}, given {b})")),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hms_nets::NetConfig;

    fn stored(context: usize, kind: NetKind, outputs: usize) -> Stored {
        let frontend = FrontendConfig::default();
        let names = acoustic_names(&frontend).unwrap();
        let x = Array2::from_shape_fn((50, names.len()), |(t, c)| ((t * (c + 1)) as f64).sin());
        let input_norm = Normaliser::fit(&[&Track::new(x, 100.0, names.clone()).unwrap()]).unwrap();
        let cfg = match kind {
            NetKind::Dnn => NetConfig::dnn(28 * (2 * context + 1), &[4], outputs).unwrap(),
            NetKind::Blstm => NetConfig::dnn_blstm(28, &[4], 3, outputs).unwrap(),
        };
        let net = Network::<f32>::new(&cfg, 1).unwrap();
        Stored {
            kind,
            frontend,
            context,
            input_names: names,
            input_norm,
            target_mean: vec![0.0; 12],
            target_scale: 2.0,
            inference: Inference::Whole,
            net: ModelFile::new(&net, None, None),
            meta: BTreeMap::new(),
        }
    }

    fn load(s: &Stored) -> String {
        let mut bytes = MAGIC.to_vec();
        bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        bytes.extend(bincode::serialize(s).unwrap());
        match InversionModel::from_bytes(&bytes, Path::new("t.hmsinv")) {
            Ok(_) => "ok".into(),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn consistent_parts_load() {
        assert_eq!(load(&stored(1, NetKind::Dnn, 12)), "ok");
        assert_eq!(load(&stored(0, NetKind::Blstm, 12)), "ok");
    }

    #[test]
    fn inconsistent_parts_are_refused() {
        let mut s = stored(1, NetKind::Dnn, 12);
        s.context = 2;
        assert!(load(&s).contains("takes 84 inputs, but 28 columns x 5 context frames make 140"));
        assert!(load(&stored(1, NetKind::Dnn, 9)).contains("9 outputs"));
        let mut s = stored(0, NetKind::Blstm, 12);
        s.kind = NetKind::Dnn;
        assert!(load(&s).contains("its network is recurrent"));
        let mut s = stored(1, NetKind::Dnn, 12);
        s.target_scale = f64::NAN;
        assert!(load(&s).contains("target scale is NaN"));
        let mut s = stored(1, NetKind::Dnn, 12);
        s.target_mean.pop();
        assert!(load(&s).contains("target means"));
        let mut s = stored(1, NetKind::Dnn, 12);
        s.frontend.mcep.order = 10;
        let e = load(&s);
        assert!(e.contains("not those of its front-end settings"), "{e}");
        let mut s = stored(1, NetKind::Dnn, 12);
        s.frontend.smooth_window = 0;
        assert!(load(&s).contains("smooth_window"));
    }

    #[test]
    fn acoustic_names_come_from_the_frontend() {
        let n = acoustic_names(&FrontendConfig::default()).unwrap();
        assert_eq!(n.len(), hms_speech::ACOUSTIC_COLUMNS);
        assert_eq!(
            (n[0].as_str(), n[13].as_str(), n[27].as_str()),
            ("mcep1", "energy", "d_energy")
        );
    }
}
