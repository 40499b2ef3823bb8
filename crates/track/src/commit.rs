//! [`OutputSet`]: all output files of one command written as one unit.

use crate::error::{Result, TrackError};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Suffix of every temporary name.
const TMP_SUFFIX: &str = ".hms-tmp";

/// Counter that makes temporary names unique within a process.
static NEXT: AtomicU64 = AtomicU64::new(0);

/// Where a path really points: its resolved form and, on Unix, its file identity.
#[derive(Debug, Clone)]
struct Identity {
    resolved: PathBuf,
    file: Option<(u64, u64)>,
}

impl Identity {
    fn same(&self, other: &Identity) -> bool {
        self.resolved == other.resolved || (self.file.is_some() && self.file == other.file)
    }
}

fn out_err(path: &Path, detail: impl Into<String>) -> TrackError {
    TrackError::Output {
        path: path.to_path_buf(),
        detail: detail.into(),
    }
}

fn parent_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

#[cfg(unix)]
fn file_id(path: &Path) -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata(path).ok().map(|m| (m.dev(), m.ino()))
}

#[cfg(not(unix))]
fn file_id(_path: &Path) -> Option<(u64, u64)> {
    None
}

/// The identity of `path`; `must_have_folder` makes a missing folder an error.
fn identity(path: &Path, must_have_folder: bool) -> Result<Identity> {
    if let Ok(resolved) = std::fs::canonicalize(path) {
        return Ok(Identity {
            resolved,
            file: file_id(path),
        });
    }
    let name = path
        .file_name()
        .ok_or_else(|| out_err(path, "has no file name"))?;
    let folder = parent_of(path);
    let resolved = match std::fs::canonicalize(&folder) {
        Ok(f) => f.join(name),
        Err(e) if must_have_folder => {
            return Err(out_err(
                path,
                format!("its folder {} cannot be used: {e}", folder.display()),
            ))
        }
        Err(_) => folder.join(name),
    };
    Ok(Identity {
        resolved,
        file: None,
    })
}

#[derive(Debug)]
struct Target {
    dest: PathBuf,
    id: Identity,
    /// The temporary holding the staged content, once staged.
    tmp: Option<PathBuf>,
}

/// Output files staged under temporary names and renamed into place together.
///
/// Every file is first written in full to a temporary name in its target folder
/// (`.{name}.{pid}-{n}.hms-tmp`), flushed and synced. Only when every file has been written
/// does [`OutputSet::commit`] rename them over their targets, in the order they were staged,
/// and sync the folders. A failure while staging, or dropping the set without committing,
/// removes the temporaries and leaves every earlier file untouched.
///
/// # What an interruption can leave
/// - Killed while staging (the usual case: staging is where the time goes): the targets hold
///   the earlier results, untouched; the dead process's temporaries stay behind until the next
///   [`OutputSet`] that writes the same target removes them (on Linux, where `/proc` tells
///   whether their process is still alive).
/// - Killed between two renames of [`OutputSet::commit`] (a window of microseconds): the
///   targets renamed so far hold the new results, the others the earlier ones, and the
///   remaining temporaries stay behind as above. POSIX has no rename of several files at once,
///   so this window cannot be closed; it is made detectable instead. A track is staged matrix
///   first and sidecar last, and the sidecar records the SHA-256 of its matrix, which
///   [`crate::Track::read_npy`] checks: a new matrix beside an old sidecar is an error there,
///   never a silent mix.
/// - Killed after the last rename: the new results, complete.
///
/// Targets must be distinct, must not be one of the inputs named with
/// [`OutputSet::protect`] (compared after resolving symbolic links, and by file identity for
/// hard links on Unix), and their folders must exist.
///
/// # Example
/// ```
/// use hms_track::OutputSet;
/// # let dir = std::env::temp_dir().join(format!("hms-outputset-doc-{}", std::process::id()));
/// # std::fs::create_dir_all(&dir).unwrap();
/// let mut set = OutputSet::new();
/// set.stage_bytes(&dir.join("a.txt"), b"first")?;
/// set.stage_bytes(&dir.join("b.txt"), b"second")?;
/// assert!(!dir.join("a.txt").exists()); // nothing is in place before the commit
/// set.commit()?;
/// assert_eq!(std::fs::read(dir.join("b.txt")).unwrap(), b"second");
/// # std::fs::remove_dir_all(&dir).unwrap();
/// # Ok::<(), hms_track::TrackError>(())
/// ```
#[derive(Debug, Default)]
pub struct OutputSet {
    targets: Vec<Target>,
    inputs: Vec<(PathBuf, Identity)>,
}

impl OutputSet {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// Names a file the command reads: no target of this set may be it.
    ///
    /// # Errors
    /// The file is already a target of this set.
    pub fn protect(&mut self, input: &Path) -> Result<()> {
        let id = identity(input, false)?;
        if let Some(t) = self.targets.iter().find(|t| t.id.same(&id)) {
            return Err(out_err(
                &t.dest,
                format!(
                    "is also the input {}; refusing to overwrite it",
                    input.display()
                ),
            ));
        }
        self.inputs.push((input.to_path_buf(), id));
        Ok(())
    }

    /// Claims `dest` as a target without writing it yet, so that a command can refuse bad or
    /// colliding output paths before its work starts. Staging a reserved target later is
    /// allowed once.
    ///
    /// # Errors
    /// As for [`OutputSet::stage`]: a missing folder, a folder as target, an input, or a
    /// target already in the set.
    pub fn reserve(&mut self, dest: &Path) -> Result<()> {
        let id = identity(dest, true)?;
        if dest.is_dir() {
            return Err(out_err(dest, "is a folder; give a file name"));
        }
        if std::fs::metadata(dest).is_ok_and(|m| !m.is_file()) {
            return Err(out_err(
                dest,
                "exists and is not a regular file (a device, pipe or socket); refusing to replace it",
            ));
        }
        if let Some((input, _)) = self.inputs.iter().find(|(_, i)| i.same(&id)) {
            return Err(out_err(
                dest,
                format!(
                    "is also the input {}; refusing to overwrite it",
                    input.display()
                ),
            ));
        }
        if let Some(t) = self.targets.iter().find(|t| t.id.same(&id)) {
            return Err(out_err(
                dest,
                format!(
                    "is written twice by this command (also as {})",
                    t.dest.display()
                ),
            ));
        }
        self.targets.push(Target {
            dest: dest.to_path_buf(),
            id,
            tmp: None,
        });
        Ok(())
    }

    /// Writes the content `fill` produces to a temporary next to `dest`, flushed and synced;
    /// `dest` itself changes only at [`OutputSet::commit`].
    ///
    /// # Errors
    /// A missing folder, `dest` being a folder, one of the protected inputs or already staged;
    /// any I/O error or one `fill` returns (the temporary is then removed).
    pub fn stage<F>(&mut self, dest: &Path, fill: F) -> Result<()>
    where
        F: FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
    {
        let id = identity(dest, true)?;
        let index = match self.targets.iter().position(|t| t.id.same(&id)) {
            Some(i) if self.targets[i].tmp.is_none() => i,
            Some(i) => {
                return Err(out_err(
                    dest,
                    format!(
                        "is written twice by this command (also as {})",
                        self.targets[i].dest.display()
                    ),
                ))
            }
            None => {
                self.reserve(dest)?;
                self.targets.len() - 1
            }
        };
        sweep_stale(dest);
        let tmp = temporary_for(dest)?;
        let written = (|| {
            let file = File::create(&tmp)?;
            let mut w = BufWriter::new(file);
            fill(&mut w)?;
            w.flush()?;
            let file = w.into_inner().map_err(|e| e.into_error())?;
            file.sync_all()
        })();
        if let Err(source) = written {
            let _ = std::fs::remove_file(&tmp);
            return Err(TrackError::Io {
                path: dest.to_path_buf(),
                source,
            });
        }
        self.targets[index].tmp = Some(tmp);
        Ok(())
    }

    /// [`OutputSet::stage`] with the content given as bytes.
    ///
    /// # Errors
    /// As [`OutputSet::stage`].
    pub fn stage_bytes(&mut self, dest: &Path, bytes: &[u8]) -> Result<()> {
        self.stage(dest, |w| w.write_all(bytes))
    }

    /// Number of targets (reserved or staged).
    pub fn len(&self) -> usize {
        self.targets.len()
    }

    /// True when nothing has been reserved or staged.
    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }

    /// Renames every staged file over its target, in staging order, then syncs the folders.
    ///
    /// # Errors
    /// A reserved target that was never staged (nothing is renamed then), or a failed rename
    /// (targets renamed before it keep their new content; the rest keep their old one).
    pub fn commit(mut self) -> Result<()> {
        if let Some(t) = self.targets.iter().find(|t| t.tmp.is_none()) {
            return Err(out_err(
                &t.dest,
                "was reserved but never written; nothing was replaced",
            ));
        }
        // The files being replaced stay open until every rename is done: the renames then only
        // swap names, and freeing the old files' blocks (slow on some file systems: about 4 ms
        // per file on ext4 mounted with `discard`) happens afterwards, outside the window in
        // which an interruption would leave some targets new and others old.
        let replaced: Vec<File> = self
            .targets
            .iter()
            .filter(|t| std::fs::metadata(&t.dest).is_ok_and(|m| m.is_file()))
            .filter_map(|t| File::open(&t.dest).ok())
            .collect();
        let mut folders: Vec<PathBuf> = Vec::new();
        for t in &mut self.targets {
            let Some(tmp) = t.tmp.as_ref() else { continue };
            std::fs::rename(tmp, &t.dest).map_err(|source| TrackError::Io {
                path: t.dest.clone(),
                source,
            })?;
            t.tmp = None;
            let folder = parent_of(&t.dest);
            if !folders.contains(&folder) {
                folders.push(folder);
            }
        }
        drop(replaced);
        for folder in folders {
            // Makes the renames durable. Some file systems cannot sync a folder; the renames
            // have happened either way, so that is not reported as a failure.
            if let Ok(f) = File::open(&folder) {
                let _ = f.sync_all();
            }
        }
        Ok(())
    }
}

impl Drop for OutputSet {
    fn drop(&mut self) {
        for t in &self.targets {
            if let Some(tmp) = &t.tmp {
                let _ = std::fs::remove_file(tmp);
            }
        }
    }
}

/// A new temporary's path for `dest`: `.{name}.{pid}-{n}.hms-tmp` beside it, the form
/// [`sweep_stale`] recognises.
fn temporary_for(dest: &Path) -> Result<PathBuf> {
    let name = dest
        .file_name()
        .ok_or_else(|| out_err(dest, "has no file name"))?
        .to_string_lossy()
        .into_owned();
    Ok(parent_of(dest).join(format!(
        ".{name}.{}-{}{TMP_SUFFIX}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    )))
}

/// Checks that a file can be created beside `dest` (so that staging it can work) by creating
/// and removing an empty temporary of `dest`, named as [`OutputSet::stage`] names its own:
/// if the process is killed in between, the next [`OutputSet`] that writes `dest` removes it
/// like any other temporary left behind. `dest` itself is not touched.
///
/// # Errors
/// `dest` without a file name, or the temporary cannot be created.
pub fn check_writable(dest: &Path) -> Result<()> {
    let tmp = temporary_for(dest)?;
    File::create(&tmp).map_err(|source| TrackError::Io {
        path: dest.to_path_buf(),
        source,
    })?;
    let _ = std::fs::remove_file(&tmp);
    Ok(())
}

/// Removes temporaries of `dest` left by processes that no longer run (Linux only: elsewhere
/// there is no portable way to tell, and they are left alone).
fn sweep_stale(dest: &Path) {
    if !cfg!(target_os = "linux") || !Path::new("/proc/self").exists() {
        return;
    }
    let Some(name) = dest.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        return;
    };
    let prefix = format!(".{name}.");
    let Ok(entries) = std::fs::read_dir(parent_of(dest)) else {
        return;
    };
    for e in entries.flatten() {
        let file = e.file_name().to_string_lossy().into_owned();
        let Some(rest) = file
            .strip_prefix(&prefix)
            .and_then(|r| r.strip_suffix(TMP_SUFFIX))
        else {
            continue;
        };
        let Some(pid) = rest.split('-').next().and_then(|p| p.parse::<u32>().ok()) else {
            continue;
        };
        if pid != std::process::id() && !Path::new("/proc").join(pid.to_string()).exists() {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// Temporary files of `dest` that exist now (any process), for tests and diagnostics.
pub fn temporaries_of(dest: &Path) -> Vec<PathBuf> {
    let Some(name) = dest.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        return Vec::new();
    };
    let prefix = format!(".{name}.");
    let Ok(entries) = std::fs::read_dir(parent_of(dest)) else {
        return Vec::new();
    };
    let mut out: Vec<PathBuf> = entries
        .flatten()
        .filter(|e| {
            let f = e.file_name().to_string_lossy().into_owned();
            f.starts_with(&prefix) && f.ends_with(TMP_SUFFIX)
        })
        .map(|e| e.path())
        .collect();
    out.sort();
    out
}
