//! Corpus manifests (TOML): which recordings exist, where their audio, head-motion source
//! (marker capture or BVH skeleton) and optional EMA files are, and how to read them. Paths
//! are relative to the manifest. See `docs/CORPUS.md` for the format.
//!
//! The loader walks the parsed document itself (toml_edit keeps every key's and value's byte
//! span) instead of deserialising it, so that every unknown field, missing field and wrong type
//! is reported together with the missing files and the other problems, each with its line.

use crate::error::{CorpusError, Problem, Result};
use hms_mocap::{BvhForward, BvhHeadConfig, HeadConfig, HeadSpec, SmplHeadConfig, UpAxis};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use toml_edit::{Item, TableLike, Value};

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
    /// The head-motion source: a marker file (.c3d, .csv, .trc), a BVH skeleton (.bvh) or an
    /// SMPL-X / AMASS archive (.npz).
    pub mocap: PathBuf,
    /// Head markers (at least 3; marker files only, empty for BVH).
    pub markers: Vec<String>,
    /// Front markers (marker files).
    pub front: Vec<String>,
    /// Back markers (marker files).
    pub back: Vec<String>,
    /// Lab up axis (marker files; .npz archives, Y unless the manifest says otherwise).
    pub up: UpAxis,
    /// The head joint (BVH and .npz only).
    pub joint: Option<String>,
    /// BVH: head motion relative to this joint instead of the world.
    pub relative_to: Option<String>,
    /// BVH: the head joint's local axis that points forward at the first frame.
    pub forward: BvhForward,
    /// Optional EMA track (`.npy` with sidecar, 12 columns at 100 Hz).
    pub ema: Option<PathBuf>,
    /// The noise-free head angles (pitch, yaw, roll in degrees, a `.npy` track on the mocap's
    /// clock), where a simulator knows them: motion metrics are then also taken against them.
    #[serde(default)]
    pub head_truth: Option<PathBuf>,
    /// The component of the head angles that the speech determines (a `.npy` track like
    /// `head_truth`), where a simulator knows it: the ceiling every score is read against.
    #[serde(default)]
    pub head_speech: Option<PathBuf>,
    /// Audio time (s) at which mocap frame 0 was captured; a whole number of 10 ms frames.
    pub offset: f64,
    /// Manifest line of this recording's `[[recording]]` header.
    pub line: usize,
}

impl Recording {
    /// How hms-mocap finds the head in [`Recording::mocap`].
    ///
    /// # Errors
    /// An invalid marker configuration (the manifest loader has already checked it).
    pub fn head_spec(&self) -> hms_mocap::Result<HeadSpec> {
        if let (Some(joint), true) = (&self.joint, hms_mocap::is_npz(&self.mocap)) {
            return Ok(HeadSpec::Smpl(SmplHeadConfig {
                joint: joint.clone(),
                relative_to: self.relative_to.clone(),
                up: self.up,
            }));
        }
        if let Some(joint) = &self.joint {
            return Ok(HeadSpec::Joint(BvhHeadConfig {
                joint: joint.clone(),
                relative_to: self.relative_to.clone(),
                forward: self.forward,
            }));
        }
        fn refs(v: &[String]) -> Vec<&str> {
            v.iter().map(String::as_str).collect()
        }
        Ok(HeadSpec::Markers(HeadConfig::new(
            &refs(&self.markers),
            &refs(&self.front),
            &refs(&self.back),
            self.up,
        )?))
    }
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
    /// What the readers read past in the recordings' files (C3D header/parameter
    /// disagreements, extra BVH rows, ...), with the recording's line; commands print them.
    #[serde(default)]
    pub warnings: Vec<Problem>,
}

/// The largest manifest read, in bytes (64 MiB: some 200,000 recordings).
pub const MAX_MANIFEST_LEN: u64 = 64 << 20;

fn line_of(text: &str, byte: usize) -> usize {
    text[..byte.min(text.len())]
        .bytes()
        .filter(|&b| b == b'\n')
        .count()
        + 1
}

const RECORDING_FIELDS: [&str; 17] = [
    "id",
    "speaker",
    "split",
    "audio",
    "channel",
    "mocap",
    "markers",
    "front",
    "back",
    "up",
    "joint",
    "relative_to",
    "forward",
    "ema",
    "offset",
    "head_truth",
    "head_speech",
];
const MARKER_ONLY: [&str; 4] = ["markers", "front", "back", "up"];
const BVH_ONLY: [&str; 3] = ["joint", "relative_to", "forward"];
/// Fields that do not apply to an SMPL-X / AMASS archive (its forward axis is the model's).
const NPZ_NOT: [&str; 4] = ["markers", "front", "back", "forward"];

/// Collects the problems of one table, each with its line.
struct Fields<'a> {
    text: &'a str,
    table: &'a dyn TableLike,
    /// Line of the table's header (missing fields are reported there).
    line: usize,
    /// Prefix of every message (`recording "x": `).
    who: String,
    problems: &'a mut Vec<Problem>,
}

impl Fields<'_> {
    fn item_line(&self, key: &str) -> usize {
        self.table
            .get_key_value(key)
            .and_then(|(k, _)| k.span())
            .map(|s| line_of(self.text, s.start))
            .unwrap_or(self.line)
    }

    fn problem(&mut self, line: usize, m: String) {
        self.problems.push(Problem {
            line,
            message: format!("{}{m}", self.who),
        });
    }

    fn value(&self, key: &str) -> Option<&Value> {
        self.table.get(key).and_then(Item::as_value)
    }

    fn type_error(&mut self, key: &str, want: &str) {
        let found = self
            .table
            .get(key)
            .map(|i| match i.as_value() {
                Some(v) => {
                    let src = v.span().and_then(|s| self.text.get(s)).unwrap_or("").trim();
                    let src: String = src.chars().take(60).collect();
                    format!("{} {src}", v.type_name())
                }
                None => i.type_name().to_string(),
            })
            .unwrap_or_default();
        let line = self.item_line(key);
        self.problem(line, format!("field {key:?} must be {want}, found {found}"));
    }

    fn missing(&mut self, key: &str, why: &str) {
        let line = self.line;
        self.problem(line, format!("missing field {key:?}{why}"));
    }

    fn string(&mut self, key: &str, required: Option<&str>) -> Option<String> {
        match self.table.get(key) {
            None => {
                if let Some(why) = required {
                    self.missing(key, why);
                }
                None
            }
            Some(_) => match self.value(key).and_then(Value::as_str) {
                Some(s) => Some(s.to_string()),
                None => {
                    self.type_error(key, "a string");
                    None
                }
            },
        }
    }

    fn strings(&mut self, key: &str, required: Option<&str>) -> Option<Vec<String>> {
        match self.table.get(key) {
            None => {
                if let Some(why) = required {
                    self.missing(key, why);
                }
                None
            }
            Some(_) => {
                let v = self
                    .value(key)
                    .and_then(Value::as_array)
                    .and_then(|a| a.iter().map(|x| x.as_str().map(String::from)).collect());
                if v.is_none() {
                    self.type_error(key, "an array of strings");
                }
                v
            }
        }
    }

    fn integer(&mut self, key: &str) -> Option<Option<usize>> {
        match self.table.get(key) {
            None => Some(None),
            Some(_) => match self.value(key).and_then(Value::as_integer) {
                Some(i) if i >= 0 => Some(Some(i as usize)),
                _ => {
                    self.type_error(key, "a non-negative integer");
                    None
                }
            },
        }
    }

    fn float(&mut self, key: &str) -> Option<Option<f64>> {
        match self.table.get(key) {
            None => Some(None),
            Some(_) => match self.value(key) {
                Some(Value::Float(f)) => Some(Some(*f.value())),
                Some(Value::Integer(i)) => Some(Some(*i.value() as f64)),
                _ => {
                    self.type_error(key, "a number (seconds)");
                    None
                }
            },
        }
    }
}

/// Every `[[recording]]` table with its header's byte offset, or the problem with the key.
fn recording_tables<'a>(
    text: &str,
    root: &'a toml_edit::Table,
    problems: &mut Vec<Problem>,
) -> Vec<(&'a dyn TableLike, usize)> {
    let Some((key, item)) = root.get_key_value("recording") else {
        return Vec::new();
    };
    let key_line = key.span().map(|s| line_of(text, s.start)).unwrap_or(0);
    if let Some(aot) = item.as_array_of_tables() {
        return aot
            .iter()
            .map(|t| {
                let line = t.span().map(|s| line_of(text, s.start)).unwrap_or(key_line);
                (t as &dyn TableLike, line)
            })
            .collect();
    }
    if let Some(arr) = item.as_array() {
        let mut out = Vec::new();
        for v in arr.iter() {
            let line = v.span().map(|s| line_of(text, s.start)).unwrap_or(key_line);
            match v.as_inline_table() {
                Some(t) => out.push((t as &dyn TableLike, line)),
                None => problems.push(Problem {
                    line,
                    message: format!(
                        "an entry of \"recording\" is a {}, not a table",
                        v.type_name()
                    ),
                }),
            }
        }
        return out;
    }
    problems.push(Problem {
        line: key_line,
        message: format!(
            "\"recording\" must be an array of tables ([[recording]]), found {}",
            item.type_name()
        ),
    });
    Vec::new()
}

impl Manifest {
    /// Reads and validates a manifest. Every problem is collected and reported at once, each
    /// with its manifest line: unknown fields, missing fields and values of the wrong type
    /// (every one of them), missing files, a channel the WAV does not have, unknown head
    /// markers or joints, bad splits, up axes or forward axes, fields of the other kind of head
    /// source (markers for a BVH, a joint for a marker file), duplicate ids, a speaker without
    /// a test recording (or without a training recording), offsets off the 10 ms grid. A TOML
    /// syntax error stops the reading: it is reported alone, with its line and column.
    ///
    /// # Errors
    /// [`CorpusError::Parse`] for TOML syntax errors, [`CorpusError::Invalid`] listing the
    /// problems.
    pub fn load(path: &Path) -> Result<Manifest> {
        let text = hms_track::read_bounded_string(path, MAX_MANIFEST_LEN).map_err(|e| {
            CorpusError::Io {
                path: path.to_path_buf(),
                detail: e.to_string(),
            }
        })?;
        let doc = toml_edit::ImDocument::parse(text.as_str()).map_err(|e| CorpusError::Parse {
            path: path.to_path_buf(),
            detail: e.to_string().trim_end().to_string(),
        })?;
        let root = doc.as_table();
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let mut problems = Vec::new();
        let mut warnings = Vec::new();
        // The top level: `name` and `recording`, nothing else.
        for (k, _) in root.iter() {
            if k != "name" && k != "recording" {
                let line = root
                    .get_key_value(k)
                    .and_then(|(key, _)| key.span())
                    .map(|s| line_of(&text, s.start))
                    .unwrap_or(0);
                problems.push(Problem {
                    line,
                    message: format!(
                        "unknown field {k:?} (the top level has name and [[recording]])"
                    ),
                });
            }
        }
        let name = {
            let mut f = Fields {
                text: &text,
                table: root,
                line: 1,
                who: String::new(),
                problems: &mut problems,
            };
            f.string("name", Some(" (the corpus name)"))
        };
        let tables = recording_tables(&text, root, &mut problems);
        let mut recordings = Vec::new();
        let mut seen: HashMap<String, usize> = HashMap::new();
        for (table, line) in &tables {
            if let Some(r) = read_recording(
                &text,
                *table,
                *line,
                &base,
                &mut seen,
                &mut problems,
                &mut warnings,
            ) {
                recordings.push(r);
            }
        }
        if tables.is_empty() && !problems.iter().any(|p| p.message.contains("\"recording\"")) {
            problems.push(Problem {
                line: 0,
                message: "the manifest lists no [[recording]]".into(),
            });
        }
        shared_files(&recordings, &mut problems);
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
            for (need, what) in [(Split::Train, "training"), (Split::Test, "test")] {
                if !splits.contains(&need) {
                    problems.push(Problem {
                        line: first_line,
                        message: format!("speaker {spk:?} has no {what} recording"),
                    });
                }
            }
        }
        problems.sort_by_key(|p| p.line);
        if !problems.is_empty() || name.is_none() {
            return Err(CorpusError::Invalid {
                path: path.to_path_buf(),
                problems,
            });
        }
        Ok(Manifest {
            name: name.unwrap_or_default(),
            path: path.to_path_buf(),
            recordings,
            warnings,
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

/// Which file a path names: device and inode on unix (hard links and symlinks included), else
/// the canonical path; `None` for a file that cannot be opened (reported elsewhere).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
enum FileId {
    #[cfg(unix)]
    Inode(u64, u64),
    #[cfg(not(unix))]
    Path(PathBuf),
}

fn file_id(p: &Path) -> Option<FileId> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        let m = std::fs::metadata(p).ok()?;
        Some(FileId::Inode(m.dev(), m.ino()))
    }
    #[cfg(not(unix))]
    {
        std::fs::canonicalize(p).ok().map(FileId::Path)
    }
}

/// Two recordings reading the same data: the same WAV channel, the same head in the same
/// mocap file, the same EMA file (same file = same device and inode, whatever the path). A
/// WAV with one channel per speaker, or one capture holding two speakers' markers, is shared
/// legitimately; the same recording listed twice (a test recording that is a training one
/// inflates every score) is not.
fn shared_files(recordings: &[Recording], problems: &mut Vec<Problem>) {
    let mut seen: HashMap<(FileId, &'static str, String), &Recording> = HashMap::new();
    for r in recordings {
        let head = match &r.joint {
            Some(j) => format!("joint {j:?} relative to {:?}", r.relative_to),
            None => {
                let mut m = r.markers.clone();
                m.sort();
                format!("markers {m:?}")
            }
        };
        let uses = [
            ("audio", Some(&r.audio), format!("channel {}", r.channel)),
            ("mocap", Some(&r.mocap), head),
            ("EMA", r.ema.as_ref(), String::new()),
        ];
        for (what, path, part) in uses {
            let Some(path) = path else { continue };
            let Some(key) = file_id(path) else { continue };
            let part_text = if part.is_empty() {
                String::new()
            } else {
                format!(" ({part})")
            };
            // Each later user is named against the first one.
            let first = *seen.entry((key, what, part.clone())).or_insert(r);
            if !std::ptr::eq(first, r) {
                problems.push(Problem {
                    line: r.line,
                    message: format!(
                        "recording {} ({}): its {what} {}{part_text} is the same data as recording {}'s ({}, line {}, {}); each recording needs its own",
                        hms_track::show_id(&r.id),
                        split_name(r.split),
                        path.display(),
                        hms_track::show_id(&first.id),
                        split_name(first.split),
                        first.line,
                        match what {
                            "audio" => first.audio.display(),
                            "mocap" => first.mocap.display(),
                            _ => first.ema.as_deref().unwrap_or(path).display(),
                        }
                    ),
                });
            }
        }
    }
}

fn split_name(s: Split) -> &'static str {
    match s {
        Split::Train => "train",
        Split::Valid => "valid",
        Split::Test => "test",
    }
}

/// One `[[recording]]`: its fields checked (all problems collected), its files opened.
fn read_recording(
    text: &str,
    table: &dyn TableLike,
    line: usize,
    base: &Path,
    seen: &mut HashMap<String, usize>,
    problems: &mut Vec<Problem>,
    warnings: &mut Vec<Problem>,
) -> Option<Recording> {
    let id_text = table
        .get("id")
        .and_then(Item::as_str)
        .map(|s| format!("recording {}: ", hms_track::show_id(s)))
        .unwrap_or_else(|| "recording: ".into());
    let mut f = Fields {
        text,
        table,
        line,
        who: id_text,
        problems,
    };
    check_unknown_fields(&mut f);
    let (id, speaker) = read_names(&mut f);
    let req = Some("");
    let split_s = f.string("split", req);
    let audio_s = f.string("audio", req);
    let channel = f.integer("channel");
    let mocap_s = f.string("mocap", Some(" (a .c3d, .csv, .trc, .bvh or .npz file)"));
    let ema_s = f.string("ema", None);
    let truth_s = f.string("head_truth", None);
    let speech_s = f.string("head_speech", None);
    let offset = f.float("offset");
    let kind = match mocap_s.as_deref().map(Path::new) {
        Some(m) if hms_mocap::is_bvh(m) => MocapKind::Bvh,
        Some(m) if hms_mocap::is_npz(m) => MocapKind::Npz,
        _ => MocapKind::Markers,
    };
    let head = read_head(&mut f, mocap_s.is_some(), kind);
    if let Some(id) = &id {
        if let Some(first) = seen.insert(id.clone(), line) {
            f.problem(line, format!("duplicate id (first at line {first})"));
        }
    }
    let split = parse_split(&mut f, split_s.as_deref());
    let audio = audio_s.as_ref().map(|a| base.join(a));
    let mocap = mocap_s.as_ref().map(|m| base.join(m));
    let ema = ema_s.as_ref().map(|e| base.join(e));
    let head_truth = truth_s.as_ref().map(|e| base.join(e));
    let head_speech = speech_s.as_ref().map(|e| base.join(e));
    if let Some(audio) = &audio {
        check_audio(&mut f, audio, channel);
    }
    if let Some(mocap) = &mocap {
        check_mocap(&mut f, warnings, mocap, kind, &head);
    }
    for (key, what, path) in [
        ("ema", "EMA file", &ema),
        ("head_truth", "noise-free head file", &head_truth),
        ("head_speech", "speech-determined head file", &head_speech),
    ] {
        if let Some(e) = path {
            if !e.exists() {
                let l = f.item_line(key);
                f.problem(l, format!("{what} {} does not exist", e.display()));
            }
        }
    }
    let offset_v = offset.map(|o| o.unwrap_or(0.0));
    if let Some(o) = offset_v {
        check_offset(&mut f, o);
    }
    let head_ok = head.ok;
    Some(Recording {
        id: id?,
        speaker: speaker?,
        split: split?,
        audio: audio?,
        channel: channel?.unwrap_or(0),
        mocap: mocap?,
        markers: head.markers,
        front: head.front,
        back: head.back,
        up: head.up?,
        joint: head.joint,
        relative_to: head.relative_to,
        forward: head.forward?,
        ema,
        head_truth,
        head_speech,
        offset: offset_v?,
        line,
    })
    .filter(|_| head_ok)
}

/// The head of one recording as read from its table: markers for marker files, a joint for
/// BVH skeletons. `None` marks a value that was given but is invalid.
struct HeadFields {
    markers: Vec<String>,
    front: Vec<String>,
    back: Vec<String>,
    up: Option<UpAxis>,
    joint: Option<String>,
    relative_to: Option<String>,
    forward: Option<BvhForward>,
    /// False when a head field is missing, invalid or belongs to the other kind of file.
    ok: bool,
}

/// Reports every field of a recording table that is not a known recording field.
fn check_unknown_fields(f: &mut Fields<'_>) {
    let table = f.table;
    for (k, _) in table.iter() {
        if !RECORDING_FIELDS.contains(&k) {
            let l = f.item_line(k);
            f.problem(
                l,
                format!(
                    "unknown field {k:?} (known: {})",
                    RECORDING_FIELDS.join(", ")
                ),
            );
        }
    }
}

/// Reads the required `id` and `speaker`, dropping (and reporting) any that is not a valid id.
fn read_names(f: &mut Fields<'_>) -> (Option<String>, Option<String>) {
    let req = Some("");
    let mut id = f.string("id", req);
    let mut speaker = f.string("speaker", req);
    // Ids and speakers become file names (motion per recording, networks per speaker): one
    // rule, hms_track::check_id, checked here once.
    for (key, value) in [("id", &mut id), ("speaker", &mut speaker)] {
        if let Some(v) = value.as_deref() {
            if let Err(why) = hms_track::check_id(v) {
                let l = f.item_line(key);
                f.problem(l, format!("{key} {} {why}", hms_track::show_id(v)));
                *value = None;
            }
        }
    }
    (id, speaker)
}

/// The kind of head-motion file a recording names, by its extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum MocapKind {
    /// A marker file (.c3d, .csv, .trc).
    Markers,
    /// A BVH skeleton.
    Bvh,
    /// An SMPL-X / AMASS archive.
    Npz,
}

/// Reads the head fields that fit the motion file's kind, reporting those of the other kind.
fn read_head(f: &mut Fields<'_>, has_mocap: bool, kind: MocapKind) -> HeadFields {
    let mut head = HeadFields {
        markers: Vec::new(),
        front: Vec::new(),
        back: Vec::new(),
        up: Some(UpAxis::Z),
        joint: None,
        relative_to: None,
        forward: Some(BvhForward::PlusZ),
        ok: true,
    };
    if has_mocap {
        let (wrong, what, fix) = match kind {
            MocapKind::Bvh => (
                &MARKER_ONLY[..],
                "a .bvh skeleton",
                "name its head joint with joint = \"...\"",
            ),
            MocapKind::Npz => (
                &NPZ_NOT[..],
                "an SMPL-X / AMASS .npz archive",
                "name its head joint with joint = \"head\" (and up = \"z\" for AMASS)",
            ),
            MocapKind::Markers => (
                &BVH_ONLY[..],
                "a marker file",
                "joint, relative_to and forward are for .bvh files",
            ),
        };
        for k in wrong {
            if f.table.contains_key(k) {
                let l = f.item_line(k);
                f.problem(l, format!("field {k:?} does not apply to {what}; {fix}"));
                head.ok = false;
            }
        }
    }
    match kind {
        MocapKind::Bvh => read_bvh_head(f, &mut head),
        MocapKind::Npz => read_npz_head(f, &mut head),
        MocapKind::Markers if has_mocap => read_marker_head(f, &mut head),
        MocapKind::Markers => {}
    }
    head
}

/// Reads `joint`, `relative_to` and `up` (default y), the head of an SMPL-X / AMASS archive.
fn read_npz_head(f: &mut Fields<'_>, head: &mut HeadFields) {
    let why = " (the head joint of the SMPL-X / SMPL-H layout, e.g. \"head\")";
    head.joint = f.string("joint", Some(why));
    head.ok &= head.joint.is_some();
    head.relative_to = f.string("relative_to", None);
    head.up = Some(UpAxis::Y);
    if let Some(s) = f.string("up", None) {
        head.up = match s.to_ascii_lowercase().as_str() {
            "y" => Some(UpAxis::Y),
            "z" => Some(UpAxis::Z),
            other => {
                let l = f.item_line("up");
                f.problem(
                    l,
                    format!("up {other:?} is not y (BEAT2) or z (AMASS) for an .npz archive"),
                );
                None
            }
        };
    }
}

/// Reads `joint`, `relative_to` and `forward`, the head of a BVH skeleton.
fn read_bvh_head(f: &mut Fields<'_>, head: &mut HeadFields) {
    let why = " (the head joint of the BVH skeleton, e.g. \"Head\")";
    head.joint = f.string("joint", Some(why));
    head.ok &= head.joint.is_some();
    head.relative_to = f.string("relative_to", None);
    if let Some(s) = f.string("forward", None) {
        match BvhForward::parse(&s) {
            Ok(v) => head.forward = Some(v),
            Err(_) => {
                let l = f.item_line("forward");
                f.problem(l, format!("forward {s:?} is not one of +z, -z, +x, -x"));
                head.forward = None;
            }
        }
    }
}

/// Reads `markers`, `front`, `back` and `up`, the head of a marker file, and checks that the
/// lists fit together.
fn read_marker_head(f: &mut Fields<'_>, head: &mut HeadFields) {
    let why = " (the head markers of the marker file)";
    let m = f.strings("markers", Some(why));
    let fr = f.strings("front", Some(why));
    let b = f.strings("back", Some(why));
    head.ok &= m.is_some() && fr.is_some() && b.is_some();
    head.markers = m.unwrap_or_default();
    head.front = fr.unwrap_or_default();
    head.back = b.unwrap_or_default();
    if let Some(s) = f.string("up", None) {
        head.up = match s.to_ascii_lowercase().as_str() {
            "x" => Some(UpAxis::X),
            "y" => Some(UpAxis::Y),
            "z" => Some(UpAxis::Z),
            other => {
                let l = f.item_line("up");
                f.problem(l, format!("up {other:?} is not one of x, y, z"));
                None
            }
        };
    }
    if head.ok {
        check_marker_lists(f, head);
    }
}

/// Checks that at least 3 head markers are listed and that front and back are non-empty
/// subsets of them.
fn check_marker_lists(f: &mut Fields<'_>, head: &HeadFields) {
    if head.markers.len() < 3 {
        let l = f.item_line("markers");
        f.problem(
            l,
            format!(
                "{} head marker(s) listed, at least 3 are needed",
                head.markers.len()
            ),
        );
    }
    for m in head.front.iter().chain(&head.back) {
        if !head.markers.contains(m) {
            let l = f.item_line("front");
            f.problem(
                l,
                format!("front/back marker {m:?} is not among the head markers"),
            );
        }
    }
    if head.front.is_empty() || head.back.is_empty() {
        let l = f.item_line("front");
        f.problem(l, "front and back marker lists must not be empty".into());
    }
}

/// Parses the `split` value, reporting one that is not train, valid or test.
fn parse_split(f: &mut Fields<'_>, split: Option<&str>) -> Option<Split> {
    split.and_then(|s| match s {
        "train" => Some(Split::Train),
        "valid" => Some(Split::Valid),
        "test" => Some(Split::Test),
        other => {
            let l = f.item_line("split");
            f.problem(
                l,
                format!("split {other:?} is not one of train, valid, test"),
            );
            None
        }
    })
}

/// Opens the audio file and checks that it has the requested channel.
fn check_audio(f: &mut Fields<'_>, audio: &Path, channel: Option<Option<usize>>) {
    let l = f.item_line("audio");
    // The reader synthesis and loading use (RIFF walk, piped files), not hound's own.
    match hms_speech::WavStream::open(audio, 0) {
        Ok(w) => {
            let ch = w.channels();
            let want = channel.flatten().unwrap_or(0);
            if want >= ch {
                let l = f.item_line("channel");
                f.problem(
                    l,
                    format!(
                        "channel {want} requested, {} has {ch} channel(s)",
                        audio.display()
                    ),
                );
            }
        }
        Err(e) => f.problem(l, format!("audio: {e}")),
    }
}

/// Reads the motion file and checks that the head it names can be found in it, collecting
/// the reader's warnings.
fn check_mocap(
    f: &mut Fields<'_>,
    warnings: &mut Vec<Problem>,
    mocap: &Path,
    kind: MocapKind,
    head: &HeadFields,
) {
    let l = f.item_line("mocap");
    if !mocap.exists() {
        f.problem(l, format!("mocap file {} does not exist", mocap.display()));
    } else if kind == MocapKind::Npz {
        match hms_mocap::read_smplx(mocap) {
            Ok(m) => {
                check_npz_head(f, mocap, &m, head);
                warn(f, warnings, l, mocap, &m.warnings);
            }
            Err(e) => f.problem(l, e.to_string()),
        }
    } else if kind == MocapKind::Bvh {
        match hms_mocap::read_bvh(mocap) {
            Ok(bvh) => {
                check_bvh_head(f, mocap, &bvh, head);
                warn(f, warnings, l, mocap, &bvh.warnings);
            }
            Err(e) => f.problem(l, e.to_string()),
        }
    } else {
        match hms_mocap::read_markers(mocap) {
            Ok(set) => {
                for m in &head.markers {
                    if let Err(e) = set.index_of(m) {
                        let lm = f.item_line("markers");
                        f.problem(lm, format!("{}: {e}", mocap.display()));
                    }
                }
                warn(f, warnings, l, mocap, &set.warnings);
            }
            Err(e) => f.problem(l, e.to_string()),
        }
    }
}

/// Checks that the BVH skeleton has the named joints and that the head rotation can be
/// computed from them.
fn check_bvh_head(f: &mut Fields<'_>, mocap: &Path, bvh: &hms_mocap::Bvh, head: &HeadFields) {
    let l = f.item_line("mocap");
    let mut joints_ok = true;
    for (key, name) in [("joint", &head.joint), ("relative_to", &head.relative_to)] {
        if let Some(n) = name {
            if let Err(e) = bvh.joint_index(n) {
                let lj = f.item_line(key);
                f.problem(lj, e.to_string());
                joints_ok = false;
            }
        }
    }
    if let (true, Some(j), Some(fw)) = (joints_ok, &head.joint, head.forward) {
        let cfg = BvhHeadConfig {
            joint: j.clone(),
            relative_to: head.relative_to.clone(),
            forward: fw,
        };
        if let Err(e) = bvh.head_rotation(&cfg) {
            f.problem(l, format!("{}: {e}", mocap.display()));
        }
    }
}

/// Checks that the SMPL-X / SMPL-H layout has the named joints and that the head rotation can
/// be computed from them.
fn check_npz_head(f: &mut Fields<'_>, mocap: &Path, m: &hms_mocap::SmplMotion, head: &HeadFields) {
    let l = f.item_line("mocap");
    let mut joints_ok = true;
    for (key, name) in [("joint", &head.joint), ("relative_to", &head.relative_to)] {
        if let Some(n) = name {
            if let Err(e) = m.joint_index(n) {
                let lj = f.item_line(key);
                f.problem(lj, e.to_string());
                joints_ok = false;
            }
        }
    }
    if let (true, Some(j), Some(up)) = (joints_ok, &head.joint, head.up) {
        let cfg = SmplHeadConfig {
            joint: j.clone(),
            relative_to: head.relative_to.clone(),
            up,
        };
        if let Err(e) = m.head_rotation(&cfg) {
            f.problem(l, format!("{}: {e}", mocap.display()));
        }
    }
}

/// Checks that the offset is a finite whole number of 10 ms frames.
fn check_offset(f: &mut Fields<'_>, o: f64) {
    let frames = o * 100.0;
    if !o.is_finite() || (frames - frames.round()).abs() > 1e-6 {
        let l = f.item_line("offset");
        f.problem(
            l,
            format!("offset {o} s is not a whole number of 10 ms frames"),
        );
    }
}

fn warn(f: &mut Fields<'_>, warnings: &mut Vec<Problem>, line: usize, file: &Path, ws: &[String]) {
    for w in ws {
        warnings.push(Problem {
            line,
            message: format!("{}{}: {w}", f.who, file.display()),
        });
    }
}
