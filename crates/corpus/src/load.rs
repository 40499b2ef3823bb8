//! Loading a corpus: per recording, the speech track (hms-speech) and the head track
//! (hms-mocap) on the common 100 Hz grid, aligned by time and trimmed, in parallel, with an
//! on-disk cache of the extracted features.

use crate::error::{CorpusError, Result};
use crate::manifest::{Manifest, Recording, Split};
use hms_speech::{read_wav, Frontend, FrontendConfig};
use hms_track::Track;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// Bumped whenever the cached representation or the extraction changes meaning.
const CACHE_VERSION: &str = "hmsynth-corpus-cache-3";

/// How to load a corpus.
#[derive(Debug, Clone)]
pub struct LoadConfig {
    /// The speech front-end.
    pub frontend: FrontendConfig,
    /// Head-motion frame rate (100).
    pub rate: f64,
    /// Where extracted tracks are cached (`None`: no cache).
    pub cache_dir: Option<PathBuf>,
}

impl Default for LoadConfig {
    fn default() -> Self {
        Self {
            frontend: FrontendConfig::default(),
            rate: 100.0,
            cache_dir: None,
        }
    }
}

/// Where a track came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Source {
    /// Computed now (and stored, if there is a cache).
    Computed,
    /// Read from the cache.
    Cached,
    /// The cache entry was unreadable or stale and was rebuilt.
    Rebuilt,
}

/// One loaded recording: both tracks on one grid.
#[derive(Debug, Clone)]
pub struct LoadedRecording {
    /// Recording id.
    pub id: String,
    /// Speaker.
    pub speaker: String,
    /// Split.
    pub split: Split,
    /// Acoustic speech features (the 28 columns of hms-speech), aligned.
    pub speech: Track,
    /// The measured articulator track (the 12 EMA coordinates, mm, 100 Hz) if the manifest
    /// gives one, aligned; join it with `hms_speech::join_ema` for the paper's 52 columns.
    pub ema: Option<Track>,
    /// What reading the measured EMA did (source rate, channels, the gaps it filled), if the
    /// manifest gives an EMA file.
    pub ema_report: Option<hms_articulatory::EmaReport>,
    /// Head motion (9 columns), aligned.
    pub head: Track,
    /// The noise-free head angles (3 columns) on the head track's frames, if the manifest
    /// gives them (`head_truth`: a simulated corpus).
    pub head_truth: Option<Track>,
    /// The speech-determined component of the head angles (3 columns) on the head track's
    /// frames, if the manifest gives it (`head_speech`: a simulated corpus).
    pub head_speech: Option<Track>,
    /// Frames cut from the (start, end) of the speech track by the alignment.
    pub trimmed_speech: (usize, usize),
    /// Frames cut from the (start, end) of the head track by the alignment.
    pub trimmed_head: (usize, usize),
    /// Where the speech track came from.
    pub speech_source: Source,
    /// Where the head track came from.
    pub head_source: Source,
}

/// Hashes the file's length and content into `h`, streamed in blocks (a recording's WAV can
/// be gigabytes; it is not held in memory for its hash). The file is opened once, as a
/// regular file.
fn hash_file(h: &mut Sha256, path: &Path) -> Result<()> {
    let io = |e: std::io::Error| CorpusError::Io {
        path: path.to_path_buf(),
        detail: e.to_string(),
    };
    let (file, meta) = hms_track::open_regular(path).map_err(io)?;
    let len = meta.len();
    h.update(len.to_le_bytes());
    // `take(len)`: a file that grows while it is hashed hashes as the length says.
    let hashed = std::io::copy(&mut std::io::Read::take(file, len), h).map_err(io)?;
    if hashed != len {
        return Err(io(std::io::Error::other(format!(
            "changed while it was read: {len} bytes at the open, {hashed} read"
        ))));
    }
    Ok(())
}

fn hex(d: &[u8]) -> String {
    d.iter().map(|b| format!("{b:02x}")).collect()
}

/// Reads a cached track if its sidecar carries `key`; any problem means "not cached".
fn read_cache(path: &Path, key: &str) -> Option<Track> {
    let (t, meta) = Track::read_npy(path).ok()?;
    (meta.extra.get("cache_key").and_then(|v| v.as_str()) == Some(key)).then_some(t)
}

fn cached(
    dir: Option<&Path>,
    kind: &str,
    key: &str,
    compute: impl FnOnce() -> Result<Track>,
) -> Result<(Track, Source)> {
    let Some(dir) = dir else {
        return Ok((compute()?, Source::Computed));
    };
    let path = dir.join(format!("{kind}-{key}.npy"));
    let existed = path.exists();
    if let Some(t) = read_cache(&path, key) {
        return Ok((t, Source::Cached));
    }
    let t = compute()?;
    std::fs::create_dir_all(dir).map_err(|e| CorpusError::Io {
        path: dir.to_path_buf(),
        detail: e.to_string(),
    })?;
    let mut extra = serde_json::Map::new();
    extra.insert(
        "cache_key".into(),
        serde_json::Value::String(key.to_string()),
    );
    t.write_npy(&path, extra).map_err(|e| CorpusError::Io {
        path: path.clone(),
        detail: e.to_string(),
    })?;
    Ok((
        t,
        if existed {
            Source::Rebuilt
        } else {
            Source::Computed
        },
    ))
}

fn speech_track(r: &Recording, fe: &Frontend) -> Result<Track> {
    let audio = read_wav(&r.audio, r.channel).map_err(|e| CorpusError::Recording {
        id: r.id.clone(),
        detail: e.to_string(),
    })?;
    fe.extract(&audio.samples, audio.rate)
        .map_err(|e| CorpusError::Recording {
            id: r.id.clone(),
            detail: e.to_string(),
        })
}

/// The recording's EMA track (12 columns at 100 Hz on the audio's clock), if it has one: an
/// EST track (ASCII or binary, MNGU0's format) or a `.npy` matrix with its sidecar, channels
/// found by name, short gaps filled, resampled to 100 Hz (`hms_articulatory::read_ema`). It must
/// cover the audio to within `hms_articulatory::EMA_COVERAGE_TOLERANCE_S` (0.05 s) at each end.
fn ema_track(r: &Recording) -> Result<Option<(Track, hms_articulatory::EmaReport)>> {
    let Some(p) = &r.ema else {
        return Ok(None);
    };
    let err = |d: String| CorpusError::Recording {
        id: r.id.clone(),
        detail: format!("EMA {}: {d}", p.display()),
    };
    let (t, report) = hms_articulatory::read_ema(p, &hms_articulatory::EmaConfig::default())
        .map_err(|e| err(e.to_string()))?;
    let wav =
        hms_speech::WavStream::open(&r.audio, r.channel).map_err(|e| CorpusError::Recording {
            id: r.id.clone(),
            detail: format!("audio: {e}"),
        })?;
    let audio_seconds = wav.frames() as f64 / f64::from(wav.rate());
    hms_articulatory::check_ema_covers(&t, audio_seconds)
        .map_err(|e| err(format!("{e} (audio {})", r.audio.display())))?;
    Ok(Some((t, report)))
}

fn head_track(r: &Recording, rate: f64) -> Result<Track> {
    let err = |d: String| CorpusError::Recording {
        id: r.id.clone(),
        detail: d,
    };
    // Marker files (C3D, Motive CSV, TRC) or a joint of a BVH skeleton: one path.
    let spec = r.head_spec().map_err(|e| err(e.to_string()))?;
    let src = hms_mocap::read_head(&r.mocap, &spec).map_err(|e| err(e.to_string()))?;
    src.head.head_track(rate).map_err(|e| err(e.to_string()))
}

/// A reference head track of the recording (`head_truth`, `head_speech`): pitch, yaw and roll
/// read from `.npy` on the mocap clock (shifted by the recording's offset), cut to the frames
/// of the aligned head track `head`.
fn reference_track(
    r: &Recording,
    key: &str,
    path: Option<&PathBuf>,
    head: &Track,
) -> Result<Option<Track>> {
    let Some(p) = path else {
        return Ok(None);
    };
    let err = |d: String| CorpusError::Recording {
        id: r.id.clone(),
        detail: format!("{key} {}: {d}", p.display()),
    };
    let (t, _) = Track::read_npy(p).map_err(|e| err(e.to_string()))?;
    if t.n_dims() < 3 {
        return Err(err(format!(
            "{} columns; it needs pitch, yaw and roll",
            t.n_dims()
        )));
    }
    if (t.rate() - head.rate()).abs() > 1e-9 * head.rate() {
        return Err(err(format!(
            "rate {} Hz, the head track's is {} Hz",
            t.rate(),
            head.rate()
        )));
    }
    let shift = (head.start() - (t.start() + r.offset)) * head.rate();
    let first = shift.round();
    let n = head.n_frames();
    if (shift - first).abs() > 1e-6 || first < 0.0 || first as usize + n > t.n_frames() {
        return Err(err(format!(
            "{} frames from {:.3} s do not cover the head track's {n} frames from {:.3} s",
            t.n_frames(),
            t.start() + r.offset,
            head.start()
        )));
    }
    let first = first as usize;
    let cut = t
        .slice_frames(first..first + n)
        .and_then(|c| c.select_indices(&[0, 1, 2]))
        .map_err(|e| err(e.to_string()))?;
    Track::with_start(
        cut.data().clone(),
        head.rate(),
        head.start(),
        vec!["pitch", "yaw", "roll"],
    )
    .map(Some)
    .map_err(|e| err(e.to_string()))
}

/// Loads one recording (see [`load_corpus`]): the acoustic and head tracks (cached) and the
/// EMA track if any, aligned to their common span.
///
/// # Errors
/// Unreadable files, extraction failures, or tracks that do not overlap in time.
pub fn load_recording(r: &Recording, cfg: &LoadConfig) -> Result<LoadedRecording> {
    let fe = Frontend::new(cfg.frontend).map_err(|e| CorpusError::Recording {
        id: r.id.clone(),
        detail: e.to_string(),
    })?;
    let dir = cfg.cache_dir.as_deref();
    let mut hs = Sha256::new();
    hs.update(CACHE_VERSION);
    hs.update(format!("speech {:?} channel {}", cfg.frontend, r.channel));
    hash_file(&mut hs, &r.audio)?;
    let skey = hex(&hs.finalize());
    let mut hh = Sha256::new();
    hh.update(CACHE_VERSION);
    hh.update(format!(
        "head {:?} {:?} {:?} {:?} {:?} {:?} {:?} {}",
        r.markers, r.front, r.back, r.up, r.joint, r.relative_to, r.forward, cfg.rate
    ));
    hash_file(&mut hh, &r.mocap)?;
    let hkey = hex(&hh.finalize());
    let (s_res, h_res) = rayon::join(
        || cached(dir, "speech", &skey, || speech_track(r, &fe)),
        || cached(dir, "head", &hkey, || head_track(r, cfg.rate)),
    );
    let (speech, ss) = s_res?;
    let (head, hsrc) = h_res?;
    let (ema, ema_report) = match ema_track(r)? {
        Some((t, rep)) => (Some(t), Some(rep)),
        None => (None, None),
    };
    // The mocap clock starts `offset` seconds into the audio.
    let head = Track::with_start(
        head.data().clone(),
        head.rate(),
        head.start() + r.offset,
        head.names().to_vec(),
    )
    .map_err(|e| CorpusError::Recording {
        id: r.id.clone(),
        detail: e.to_string(),
    })?;
    let mut streams = vec![&speech, &head];
    streams.extend(ema.as_ref());
    let al = hms_track::align(&streams).map_err(|e| CorpusError::Recording {
        id: r.id.clone(),
        detail: e.to_string(),
    })?;
    let mut tracks = al.tracks.into_iter();
    let (Some(speech_a), Some(head_a)) = (tracks.next(), tracks.next()) else {
        return Err(CorpusError::Recording {
            id: r.id.clone(),
            detail: "alignment lost a track".into(),
        });
    };
    let ema_a = tracks.next();
    let head_truth = reference_track(r, "head_truth", r.head_truth.as_ref(), &head_a)?;
    let head_speech = reference_track(r, "head_speech", r.head_speech.as_ref(), &head_a)?;
    Ok(LoadedRecording {
        id: r.id.clone(),
        speaker: r.speaker.clone(),
        split: r.split,
        speech: speech_a,
        ema: ema_a,
        ema_report,
        head: head_a,
        head_truth,
        head_speech,
        trimmed_speech: al.trimmed[0],
        trimmed_head: al.trimmed[1],
        speech_source: ss,
        head_source: hsrc,
    })
}

/// Loads every recording of `manifest` in parallel.
///
/// # Errors
/// The first recording that fails, named by id.
pub fn load_corpus(manifest: &Manifest, cfg: &LoadConfig) -> Result<Vec<LoadedRecording>> {
    manifest
        .recordings
        .par_iter()
        .map(|r| load_recording(r, cfg))
        .collect()
}
