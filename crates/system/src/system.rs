//! The four systems of the paper (section 3.3) as a value.

use crate::error::SystemError;
use serde::{Deserialize, Serialize};

/// One of the paper's four systems.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum System {
    /// Speech features stacked over `t-5..t+5`, three tanh layers, linear output.
    Dnn,
    /// Speech features and bottleneck features stacked over `t-20..t+20`, as `dnn`.
    DnnBn,
    /// Speech features, two tanh layers, one BLSTM layer, linear output.
    DnnBlstm,
    /// Speech and stacked bottleneck features, as `dnn-blstm`.
    DnnBlstmBn,
}

impl System {
    /// All four, in the paper's order.
    pub const ALL: [System; 4] = [
        System::Dnn,
        System::DnnBn,
        System::DnnBlstm,
        System::DnnBlstmBn,
    ];

    /// The name used on the command line and in files (`dnn-blstm-bn`).
    pub fn name(self) -> &'static str {
        match self {
            System::Dnn => "dnn",
            System::DnnBn => "dnn-bn",
            System::DnnBlstm => "dnn-blstm",
            System::DnnBlstmBn => "dnn-blstm-bn",
        }
    }

    /// Whether its inputs include stacked bottleneck features.
    pub fn uses_bottleneck(self) -> bool {
        matches!(self, System::DnnBn | System::DnnBlstmBn)
    }

    /// Whether its second network has a BLSTM layer.
    pub fn is_recurrent(self) -> bool {
        matches!(self, System::DnnBlstm | System::DnnBlstmBn)
    }
}

impl std::fmt::Display for System {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for System {
    type Err = SystemError;
    fn from_str(s: &str) -> Result<Self, SystemError> {
        System::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                SystemError::config(
                    "system",
                    s,
                    "is not one of dnn, dnn-bn, dnn-blstm, dnn-blstm-bn",
                )
            })
    }
}
