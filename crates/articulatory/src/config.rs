//! The inversion recipe as data: which networks, their sizes and contexts, how they are
//! trained; validated once, also when deserialised.

use crate::error::{InversionError, Result};
use hms_nets::{Inference, LrHalving, NetConfig, Optimizer, Schedule, TrainConfig};
use hms_speech::{FrontendConfig, EMA_COLUMNS};
use serde::{Deserialize, Serialize};

/// The two kinds of inversion network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NetKind {
    /// A feed-forward net on the acoustic frames stacked over `t - c ..= t + c`.
    Dnn,
    /// Tanh layers, a bidirectional LSTM layer and a linear output, over the whole recording.
    Blstm,
}

impl std::fmt::Display for NetKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Dnn => "dnn",
            Self::Blstm => "blstm",
        })
    }
}

/// Which network the trained model uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NetChoice {
    /// Only the DNN is trained.
    Dnn,
    /// Only the BLSTM is trained.
    Blstm,
    /// Both are trained; the one with the lower RMSE on the validation recordings is kept.
    Best,
}

/// The feed-forward inversion network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DnnSpec {
    /// Context frames on each side: the input is `(2 context + 1) x 28` columns.
    pub context: usize,
    /// Tanh hidden layer sizes.
    pub hidden: Vec<usize>,
    /// Training (its `seed` is replaced by the configuration's).
    pub train: TrainConfig,
}

/// The recurrent inversion network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BlstmSpec {
    /// Context frames on each side stacked before the network (0: the 28 columns alone).
    pub context: usize,
    /// Tanh layers before the BLSTM.
    pub hidden: Vec<usize>,
    /// BLSTM cells per direction.
    pub cells: usize,
    /// Training (its `seed` is replaced by the configuration's; its `inference` runs the
    /// validation recordings).
    pub train: TrainConfig,
    /// How a trained model runs over a recording (bounded-memory windows by default).
    pub inference: Inference,
}

/// A complete inversion recipe. Build one from a preset ([`InversionConfig::paper`],
/// [`InversionConfig::quick`], [`InversionConfig::tiny`]), change fields, and let
/// [`InversionConfig::check`] (called by training and on deserialisation) validate it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Unchecked")]
pub struct InversionConfig {
    /// The acoustic front-end the training features were made with (recorded in the model;
    /// features made otherwise are refused).
    pub frontend: FrontendConfig,
    /// Which network to keep.
    pub choice: NetChoice,
    /// The feed-forward network.
    pub dnn: DnnSpec,
    /// The recurrent network.
    pub blstm: BlstmSpec,
    /// Seed of every random choice (initialisation and shuffling of both networks).
    pub seed: u64,
}

/// The serialised form, validated into an [`InversionConfig`].
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Unchecked {
    frontend: FrontendConfig,
    choice: NetChoice,
    dnn: DnnSpec,
    blstm: BlstmSpec,
    seed: u64,
}

impl TryFrom<Unchecked> for InversionConfig {
    type Error = InversionError;
    fn try_from(u: Unchecked) -> Result<Self> {
        let c = Self {
            frontend: u.frontend,
            choice: u.choice,
            dnn: u.dnn,
            blstm: u.blstm,
            seed: u.seed,
        };
        c.check()?;
        Ok(c)
    }
}

/// Adam at `lr`, halved once after `halve_after` epochs, at most `epochs` epochs, early
/// stopping after `patience` epochs without a better validation loss.
fn adam(lr: f64, halve_after: usize, epochs: usize, patience: usize) -> TrainConfig {
    TrainConfig {
        schedule: Schedule {
            lr,
            halve_after,
            halving: LrHalving::Once,
            momentum_early: 0.0,
            momentum_late: 0.0,
            momentum_switch: 0,
            max_epochs: epochs,
        },
        optimizer: Optimizer::adam(),
        patience: Some(patience),
        ..TrainConfig::default()
    }
}

impl InversionConfig {
    /// The full-size recipe, used for the 52-column input of the paper's systems (Haag &
    /// Shimodaira do not describe their inversion; the sizes are of the order of the deep
    /// inversion networks of Uria, Renals & Richmond 2011-2012): a DNN of 3 tanh layers of 512
    /// on +-10 frames (21 x 28 = 588 inputs) and a BLSTM (one tanh layer of 256, 128 cells per
    /// direction, windows of 300 frames, 8 per update) on the 28 columns, each trained with
    /// Adam (lr 0.001, halved after 10 epochs) for at most 30 epochs with early stopping
    /// (patience 4); both are trained and the better on the validation recordings is kept.
    pub fn paper() -> Self {
        let mut blstm_train = adam(1e-3, 10, 30, 4);
        blstm_train.window = 300;
        blstm_train.batch_windows = 8;
        let inference = Inference::Windows {
            window: 1200,
            overlap: 200,
        };
        blstm_train.inference = inference;
        Self {
            frontend: FrontendConfig::default(),
            choice: NetChoice::Best,
            dnn: DnnSpec {
                context: 10,
                hidden: vec![512, 512, 512],
                train: TrainConfig {
                    batch_frames: 256,
                    ..adam(1e-3, 10, 30, 4)
                },
            },
            blstm: BlstmSpec {
                context: 0,
                hidden: vec![256],
                cells: 128,
                train: blstm_train,
                inference,
            },
            seed: 2016,
        }
    }

    /// A smaller recipe for smoke runs: DNN 2 x 128 on +-5 frames, BLSTM 64 + 32 cells (2
    /// windows per update), at most 6 epochs each (patience 2).
    pub fn quick() -> Self {
        let mut c = Self::paper();
        c.dnn.context = 5;
        c.dnn.hidden = vec![128, 128];
        c.dnn.train.schedule.max_epochs = 6;
        c.dnn.train.schedule.halve_after = 4;
        c.dnn.train.patience = Some(2);
        c.blstm.hidden = vec![64];
        c.blstm.cells = 32;
        c.blstm.train.batch_windows = 2;
        c.blstm.train.schedule.max_epochs = 6;
        c.blstm.train.schedule.halve_after = 4;
        c.blstm.train.patience = Some(2);
        c
    }

    /// A very small recipe for tests: DNN 16 on +-2 frames (3 epochs), BLSTM 8 + 8 cells (4
    /// epochs, windows of 50 frames, 2 per update, lr 0.01).
    pub fn tiny() -> Self {
        let mut c = Self::quick();
        c.dnn.context = 2;
        c.dnn.hidden = vec![16];
        c.dnn.train.schedule.max_epochs = 3;
        c.dnn.train.schedule.lr = 3e-3;
        c.blstm.hidden = vec![8];
        c.blstm.cells = 8;
        c.blstm.train.schedule.max_epochs = 4;
        c.blstm.train.schedule.lr = 1e-2;
        c.blstm.train.window = 50;
        c.blstm.train.batch_windows = 2;
        c
    }

    /// The networks trained, in training order.
    pub fn candidates(&self) -> Vec<NetKind> {
        match self.choice {
            NetChoice::Dnn => vec![NetKind::Dnn],
            NetChoice::Blstm => vec![NetKind::Blstm],
            NetChoice::Best => vec![NetKind::Dnn, NetKind::Blstm],
        }
    }

    /// Context frames on each side for `kind`.
    pub fn context(&self, kind: NetKind) -> usize {
        match kind {
            NetKind::Dnn => self.dnn.context,
            NetKind::Blstm => self.blstm.context,
        }
    }

    /// The network layout of `kind` for `acoustic` input columns (28 for the default
    /// front-end) and the 12 EMA outputs.
    ///
    /// # Errors
    /// An invalid layout (a zero size).
    pub fn net(&self, kind: NetKind, acoustic: usize) -> Result<NetConfig> {
        let input = acoustic * (2 * self.context(kind) + 1);
        Ok(match kind {
            NetKind::Dnn => NetConfig::dnn(input, &self.dnn.hidden, EMA_COLUMNS.len())?,
            NetKind::Blstm => NetConfig::dnn_blstm(
                input,
                &self.blstm.hidden,
                self.blstm.cells,
                EMA_COLUMNS.len(),
            )?,
        })
    }

    /// The training settings of `kind`, seeded from [`InversionConfig::seed`].
    pub fn train_config(&self, kind: NetKind) -> TrainConfig {
        let mut t = match kind {
            NetKind::Dnn => self.dnn.train,
            NetKind::Blstm => self.blstm.train,
        };
        t.seed = self.seed_of(kind);
        t
    }

    /// The seed of `kind`'s initialisation and shuffling.
    pub fn seed_of(&self, kind: NetKind) -> u64 {
        match kind {
            NetKind::Dnn => self.seed,
            NetKind::Blstm => self.seed.wrapping_add(1),
        }
    }

    /// How a trained network of `kind` runs over a recording.
    pub fn inference(&self, kind: NetKind) -> Inference {
        match kind {
            NetKind::Dnn => Inference::Whole,
            NetKind::Blstm => self.blstm.inference,
        }
    }

    /// Checks every setting once.
    ///
    /// # Errors
    /// [`InversionError::Config`] naming the setting: a context over 100 frames, an empty or
    /// zero layer, zero cells, an invalid training setting or front-end.
    pub fn check(&self) -> Result<()> {
        let bad = |name, value: String, why| Err(InversionError::Config { name, value, why });
        hms_speech::Frontend::new(self.frontend)?;
        for (name, c) in [
            ("dnn.context", self.dnn.context),
            ("blstm.context", self.blstm.context),
        ] {
            if c > 100 {
                return bad(
                    name,
                    c.to_string(),
                    "must be at most 100 frames on each side",
                );
            }
        }
        if self.dnn.hidden.is_empty() || self.dnn.hidden.contains(&0) {
            return bad(
                "dnn.hidden",
                format!("{:?}", self.dnn.hidden),
                "needs at least one layer, every size >= 1",
            );
        }
        if self.blstm.hidden.contains(&0) {
            return bad(
                "blstm.hidden",
                format!("{:?}", self.blstm.hidden),
                "every size must be >= 1",
            );
        }
        if self.blstm.cells == 0 {
            return bad("blstm.cells", "0".into(), "must be >= 1");
        }
        self.dnn.train.check()?;
        self.blstm.train.check()?;
        self.blstm.inference.check()?;
        for k in [NetKind::Dnn, NetKind::Blstm] {
            self.net(k, hms_speech::ACOUSTIC_COLUMNS)?;
        }
        Ok(())
    }
}

impl Default for InversionConfig {
    /// [`InversionConfig::paper`].
    fn default() -> Self {
        Self::paper()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid_and_round_trip() {
        for c in [
            InversionConfig::paper(),
            InversionConfig::quick(),
            InversionConfig::tiny(),
        ] {
            c.check().unwrap();
            let j = serde_json::to_string(&c).unwrap();
            let back: InversionConfig = serde_json::from_str(&j).unwrap();
            assert_eq!(back, c);
        }
        let p = InversionConfig::paper();
        assert_eq!(p.net(NetKind::Dnn, 28).unwrap().input(), 588);
        assert_eq!(p.net(NetKind::Blstm, 28).unwrap().output(), 12);
        assert_eq!(p.candidates(), [NetKind::Dnn, NetKind::Blstm]);
        assert_ne!(p.seed_of(NetKind::Dnn), p.seed_of(NetKind::Blstm));
    }

    #[test]
    fn invalid_settings_are_named_also_when_deserialised() {
        let mut c = InversionConfig::tiny();
        c.dnn.hidden = vec![];
        let e = c.check().unwrap_err().to_string();
        assert!(e.contains("dnn.hidden"), "{e}");
        let mut c = InversionConfig::tiny();
        c.blstm.cells = 0;
        let j = serde_json::to_string(&c).unwrap();
        let e = serde_json::from_str::<InversionConfig>(&j)
            .unwrap_err()
            .to_string();
        assert!(e.contains("blstm.cells"), "{e}");
        let mut c = InversionConfig::tiny();
        c.dnn.context = 1000;
        assert!(c.check().unwrap_err().to_string().contains("dnn.context"));
        let mut c = InversionConfig::tiny();
        c.frontend.smooth_window = 0;
        assert!(c.check().unwrap_err().to_string().contains("smooth_window"));
    }
}
