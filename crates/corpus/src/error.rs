//! The error type of `hms-corpus`.

use std::path::PathBuf;

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, CorpusError>;

/// One problem found in a manifest, with its line.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Problem {
    /// 1-based line in the manifest (0 if not tied to a line).
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "line {}: {}", self.line, self.message)
    }
}

/// What can go wrong with a corpus.
#[derive(Debug, thiserror::Error)]
pub enum CorpusError {
    /// The manifest is not valid TOML or misses fields.
    #[error("{path}: {detail}")]
    Parse {
        /// The manifest.
        path: PathBuf,
        /// The parser's message (with line and column).
        detail: String,
    },
    /// The manifest parsed but describes an unusable corpus: every problem found.
    #[error("{path}: {} problem(s):\n{}", problems.len(), problems.iter().map(|p| format!("  {p}")).collect::<Vec<_>>().join("\n"))]
    Invalid {
        /// The manifest.
        path: PathBuf,
        /// Every problem, in manifest order.
        problems: Vec<Problem>,
    },
    /// Reading or writing a file failed.
    #[error("{path}: {detail}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        detail: String,
    },
    /// Loading one recording failed.
    #[error("recording {id}: {detail}")]
    Recording {
        /// The recording id.
        id: String,
        /// What failed.
        detail: String,
    },
    /// A parameter is out of range.
    #[error("invalid parameter {name} = {value}: {why}")]
    Parameter {
        /// Parameter name.
        name: &'static str,
        /// Its value.
        value: String,
        /// The allowed range.
        why: &'static str,
    },
}
