//! Model files: configuration, weights and normalisation statistics in one file.
//!
//! Layout: 8 bytes of magic `HMSNET\x00\x01`, a little-endian `u32` format version, then the
//! bincode (1.x) encoding of [`ModelFile`]. The magic and version are read before anything
//! is decoded, so a foreign file or one from a newer hmsynth gets a clear message, and every
//! tensor is checked against the configuration after decoding. Files are written atomically.

use crate::error::{NetError, Result};
use crate::net::{NetConfig, Network};
use bincode::Options;
use hms_track::Normaliser;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The first 8 bytes of every model file.
pub const MAGIC: [u8; 8] = *b"HMSNET\x00\x01";
/// The format version this build writes and the newest it reads.
pub const FORMAT_VERSION: u32 = 1;

/// Everything a trained model needs at synthesis time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelFile {
    /// The network layout.
    pub config: NetConfig,
    /// Parameter tensors in the order of [`Network::tensors`], as f32.
    pub tensors: Vec<Vec<f32>>,
    /// Input normalisation (z-scores of the training inputs).
    pub input_norm: Option<Normaliser>,
    /// Output normalisation (predictions are de-normalised with it).
    pub output_norm: Option<Normaliser>,
    /// Free-form provenance (system name, seed, epochs, ...).
    pub meta: BTreeMap<String, String>,
}

impl ModelFile {
    /// Packs a network and its normalisers.
    pub fn new(
        net: &Network<f32>,
        input_norm: Option<Normaliser>,
        output_norm: Option<Normaliser>,
    ) -> Self {
        Self {
            config: net.config().clone(),
            tensors: net.tensors().iter().map(|t| t.to_vec()).collect(),
            input_norm,
            output_norm,
            meta: BTreeMap::new(),
        }
    }

    /// Rebuilds the network, checking every tensor's size against the configuration.
    ///
    /// # Errors
    /// An invalid configuration or a tensor of the wrong size.
    pub fn network(&self) -> Result<Network<f32>> {
        let views: Vec<&[f32]> = self.tensors.iter().map(Vec::as_slice).collect();
        Network::from_tensors(&self.config, &views)
    }

    /// Checks that the model is consistent: every tensor fits the configuration and is
    /// finite; each normaliser has as many column names as means and standard deviations,
    /// finite means and positive finite standard deviations; the output normaliser has one
    /// column per network output, and the network's inputs are one or more whole frames of
    /// the input normaliser's columns (normalised, then stacked over context).
    ///
    /// # Errors
    /// [`NetError::Shape`] naming the field (e.g. `input_norm`), what it holds and what the
    /// network needs.
    pub fn check(&self) -> Result<()> {
        self.network()?;
        for (i, t) in self.tensors.iter().enumerate() {
            if let Some((k, v)) = t.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(NetError::Shape(format!(
                    "tensors[{i}][{k}] is {v}: parameters must be finite"
                )));
            }
        }
        for (field, norm, width, what) in [
            (
                "input_norm",
                &self.input_norm,
                self.config.input(),
                "inputs",
            ),
            (
                "output_norm",
                &self.output_norm,
                self.config.output(),
                "outputs",
            ),
        ] {
            let Some(n) = norm else { continue };
            let (names, mean, std) = (n.names().len(), n.mean().len(), n.std().len());
            if names != mean || names != std || names == 0 {
                return Err(NetError::Shape(format!(
                    "{field} has {names} column names, {mean} means and {std} standard \
                     deviations (they must be equal and non-zero)"
                )));
            }
            // The input may be several frames of the normalised columns stacked (normalise,
            // then stack context: the bottleneck net's 572 inputs are 11 frames of 52); the
            // output is de-normalised column by column.
            let fits = if field == "input_norm" {
                width % names == 0
            } else {
                width == names
            };
            if !fits {
                return Err(NetError::Shape(format!(
                    "{field} has {names} columns; the network has {width} {what}{}",
                    if field == "input_norm" {
                        ", which is not a whole number of frames of them"
                    } else {
                        ""
                    }
                )));
            }
            if let Some((j, v)) = n.mean().iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(NetError::Shape(format!(
                    "{field}: mean of column {j} ({}) is {v}",
                    n.names()[j]
                )));
            }
            if let Some((j, v)) = n
                .std()
                .iter()
                .enumerate()
                .find(|(_, v)| !(v.is_finite() && **v > 0.0))
            {
                return Err(NetError::Shape(format!(
                    "{field}: standard deviation of column {j} ({}) is {v}, must be finite and > 0",
                    n.names()[j]
                )));
            }
        }
        Ok(())
    }

    /// Encodes to bytes (magic, version, payload).
    ///
    /// # Errors
    /// An inconsistent model (see [`ModelFile::check`]) or a serialisation failure.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        self.check()?;
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        let body = bincode::serialize(self)
            .map_err(|e| NetError::Shape(format!("encoding the model: {e}")))?;
        out.extend_from_slice(&body);
        Ok(out)
    }

    /// Decodes bytes written by [`ModelFile::to_bytes`]; `path` names the file in errors.
    ///
    /// # Errors
    /// A short, foreign, newer-version, truncated or inconsistent file.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self> {
        let err = |detail: String| NetError::Model {
            path: path.to_path_buf(),
            detail,
        };
        if bytes.len() < 12 {
            return Err(err(format!(
                "truncated: {} bytes, a model file has at least 12",
                bytes.len()
            )));
        }
        if bytes[..8] != MAGIC {
            return Err(err(format!(
                "not an hmsynth model file (first bytes {:02X?}, expected {:02X?})",
                &bytes[..8],
                MAGIC
            )));
        }
        let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
        if version > FORMAT_VERSION {
            return Err(err(format!(
                "model format version {version} was written by a newer hmsynth; this build reads versions up to {FORMAT_VERSION}"
            )));
        }
        if version == 0 {
            return Err(err("model format version 0 is invalid".into()));
        }
        // bincode 1's own encoding (what `to_bytes` writes), with nothing allowed after the
        // payload. Lengths in the payload are never trusted for allocation: serde grows
        // vectors as their elements arrive (at most 1 MiB ahead), so a claimed length beyond
        // the file ends in an "unexpected end" error, and memory stays bounded by the file.
        let m: ModelFile = bincode::DefaultOptions::new()
            .with_fixint_encoding()
            .reject_trailing_bytes()
            .with_limit(bytes.len() as u64)
            .deserialize(&bytes[12..])
            .map_err(|e| err(format!("truncated or corrupt model payload: {e}")))?;
        m.check().map_err(|e| err(e.to_string()))?;
        Ok(m)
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

    /// Reads a model file.
    ///
    /// # Errors
    /// As [`ModelFile::from_bytes`], and I/O errors.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = hms_track::read_bounded(path, hms_track::MAX_READ_LEN).map_err(|e| {
            NetError::Model {
                path: path.to_path_buf(),
                detail: e.to_string(),
            }
        })?;
        Self::from_bytes(&bytes, path)
    }
}
