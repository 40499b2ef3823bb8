//! Corpus manifests (TOML): which recordings exist, where their audio, mocap and optional EMA
//! files are, and how to read them. Paths are relative to the manifest. See
//! `docs/CORPUS.md` for the format.

use crate::error::{CorpusError, Problem, Result};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// Training, validation or test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Trains the networks.
    Train,
    /// Early stopping.
    Valid,
    /// Evaluation only.
    Test,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawManifest {
    name: String,
    #[serde(default, rename = "recording")]
    recordings: Vec<toml::Spanned<RawRecording>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRecording {
    id: String,
    speaker: String,
    split: String,
    audio: String,
    #[serde(default)]
    channel: usize,
    mocap: String,
    markers: Vec<String>,
    front: Vec<String>,
    back: Vec<String>,
    #[serde(default = "default_up")]
    up: String,
    #[serde(default)]
    ema: Option<String>,
    #[serde(default)]
    offset: f64,
}

fn default_up() -> String {
    "z".into()
}

/// One recording of a corpus, paths resolved against the manifest's folder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Recording {
    /// Unique id.
    pub id: String,
    /// Speaker id.
    pub speaker: String,
    /// Split.
    pub split: Split,
    /// The WAV file.
    pub audio: PathBuf,
    /// Channel of the speaker in the WAV (0-based).
    pub channel: usize,
    /// The marker file (.c3d, .csv, .trc).
    pub mocap: PathBuf,
    /// Head markers (at least 3).
    pub markers: Vec<String>,
    /// Front markers.
    pub front: Vec<String>,
    /// Back markers.
    pub back: Vec<String>,
    /// Lab up axis.
    pub up: hms_mocap::UpAxis,
    /// Optional EMA track (`.npy` with sidecar, 12 columns at 100 Hz).
    pub ema: Option<PathBuf>,
    /// Audio time (s) at which mocap frame 0 was captured; a whole number of 10 ms frames.
    pub offset: f64,
    /// Manifest line of this recording's `id`.
    pub line: usize,
}

/// A parsed and validated corpus manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Corpus name.
    pub name: String,
    /// The manifest file.
    pub path: PathBuf,
    /// Recordings in manifest order.
    pub recordings: Vec<Recording>,
}

fn line_of(text: &str, byte: usize) -> usize {
    text[..byte.min(text.len())]
        .bytes()
        .filter(|&b| b == b'\n')
        .count()
        + 1
}

impl Manifest {
    /// Reads and validates a manifest. Every problem is collected and reported at once, each
    /// with its manifest line: missing files, a channel the WAV does not have, unknown head
    /// markers, bad splits or up axes, duplicate ids, a speaker without a test recording (or
    /// without a training recording), offsets off the 10 ms grid.
    ///
    /// # Errors
    /// [`CorpusError::Parse`] for TOML errors, [`CorpusError::Invalid`] listing the problems.
    pub fn load(path: &Path) -> Result<Manifest> {
        let text = std::fs::read_to_string(path).map_err(|e| CorpusError::Io {
            path: path.to_path_buf(),
            detail: e.to_string(),
        })?;
        let raw: RawManifest = toml::from_str(&text).map_err(|e| CorpusError::Parse {
            path: path.to_path_buf(),
            detail: e.to_string(),
        })?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let mut problems = Vec::new();
        let mut recordings = Vec::new();
        let mut seen: HashMap<String, usize> = HashMap::new();
        for sp in &raw.recordings {
            let line = line_of(&text, sp.span().start);
            let r = sp.get_ref();
            let mut bad = |m: String| {
                problems.push(Problem {
                    line,
                    message: format!("recording {:?}: {m}", r.id),
                })
            };
            if let Some(first) = seen.insert(r.id.clone(), line) {
                bad(format!("duplicate id (first at line {first})"));
            }
            let split = match r.split.as_str() {
                "train" => Some(Split::Train),
                "valid" => Some(Split::Valid),
                "test" => Some(Split::Test),
                other => {
                    bad(format!("split {other:?} is not one of train, valid, test"));
                    None
                }
            };
            let up = match r.up.to_ascii_lowercase().as_str() {
                "x" => Some(hms_mocap::UpAxis::X),
                "y" => Some(hms_mocap::UpAxis::Y),
                "z" => Some(hms_mocap::UpAxis::Z),
                other => {
                    bad(format!("up {other:?} is not one of x, y, z"));
                    None
                }
            };
            let audio = base.join(&r.audio);
            let mocap = base.join(&r.mocap);
            let ema = r.ema.as_ref().map(|e| base.join(e));
            match hound::WavReader::open(&audio) {
                Ok(w) => {
                    let ch = w.spec().channels as usize;
                    if r.channel >= ch {
                        bad(format!(
                            "channel {} requested, {} has {ch} channel(s)",
                            r.channel,
                            audio.display()
                        ));
                    }
                }
                Err(e) => bad(format!("audio {}: {e}", audio.display())),
            }
            if r.markers.len() < 3 {
                bad(format!(
                    "{} head marker(s) listed, at least 3 are needed",
                    r.markers.len()
                ));
            }
            for m in r.front.iter().chain(&r.back) {
                if !r.markers.contains(m) {
                    bad(format!(
                        "front/back marker {m:?} is not among the head markers"
                    ));
                }
            }
            if r.front.is_empty() || r.back.is_empty() {
                bad("front and back marker lists must not be empty".into());
            }
            if mocap.exists() {
                match hms_mocap::read_markers(&mocap) {
                    Ok(set) => {
                        for m in &r.markers {
                            if let Err(e) = set.index_of(m) {
                                bad(format!("{}: {e}", mocap.display()));
                            }
                        }
                    }
                    Err(e) => bad(e.to_string()),
                }
            } else {
                bad(format!("mocap file {} does not exist", mocap.display()));
            }
            if let Some(e) = &ema {
                if !e.exists() {
                    bad(format!("EMA file {} does not exist", e.display()));
                }
            }
            let frames = r.offset * 100.0;
            if !r.offset.is_finite() || (frames - frames.round()).abs() > 1e-6 {
                bad(format!(
                    "offset {} s is not a whole number of 10 ms frames",
                    r.offset
                ));
            }
            if let (Some(split), Some(up)) = (split, up) {
                recordings.push(Recording {
                    id: r.id.clone(),
                    speaker: r.speaker.clone(),
                    split,
                    audio,
                    channel: r.channel,
                    mocap,
                    markers: r.markers.clone(),
                    front: r.front.clone(),
                    back: r.back.clone(),
                    up,
                    ema,
                    offset: r.offset,
                    line,
                });
            }
        }
        if raw.recordings.is_empty() {
            problems.push(Problem {
                line: 0,
                message: "the manifest lists no [[recording]]".into(),
            });
        }
        let mut by_speaker: BTreeMap<&str, Vec<Split>> = BTreeMap::new();
        for r in &recordings {
            by_speaker.entry(&r.speaker).or_default().push(r.split);
        }
        for (spk, splits) in &by_speaker {
            let first_line = recordings
                .iter()
                .find(|r| r.speaker == *spk)
                .map(|r| r.line)
                .unwrap_or(0);
            for (need, name) in [(Split::Train, "training"), (Split::Test, "test")] {
                if !splits.contains(&need) {
                    problems.push(Problem {
                        line: first_line,
                        message: format!("speaker {spk:?} has no {name} recording"),
                    });
                }
            }
        }
        problems.sort_by_key(|p| p.line);
        if !problems.is_empty() {
            return Err(CorpusError::Invalid {
                path: path.to_path_buf(),
                problems,
            });
        }
        Ok(Manifest {
            name: raw.name,
            path: path.to_path_buf(),
            recordings,
        })
    }

    /// Speakers in sorted order.
    pub fn speakers(&self) -> Vec<String> {
        let mut s: Vec<String> = self.recordings.iter().map(|r| r.speaker.clone()).collect();
        s.sort();
        s.dedup();
        s
    }
}
