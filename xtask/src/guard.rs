//! The output guard: before a command writes anything, every path it will write is compared
//! with every path it reads and with each other, so that no output lands on an input.
//!
//! A command names what it reads ([`Guard::reads`], [`Guard::reads_folder`]) and what it
//! writes ([`Guard::writes`], [`Guard::writes_track`] for a `.npy` with its `.json` sidecar,
//! [`Guard::writes_folder`] for a folder whose contents it writes), each with the flag that
//! gave it, and calls [`Guard::check`] before its first write. Two paths are the same place
//! when they resolve to the same location (relative spellings, `./`, `..` and symbolic links
//! resolved) or, for existing files, are the same file (device and inode, so hard links are
//! caught too). A clash is
//! - an output that is an input, or that lies inside a folder the command reads;
//! - an input inside a folder the command writes;
//! - an input that is one of an output's working files: the hidden files beside it that the
//!   atomic writes use and that the next run sweeps away (`.NAME.*`, such as the temporaries
//!   `.NAME.PID-N.hms-tmp`, the journals `.NAME.hms-commit-PID`, the moved-aside earlier
//!   results `.NAME.hms-old-PID`, and head-motion's temporaries `.STEM.hms-tmp-PID.EXT`);
//! - two outputs that are the same place (or one inside the other's folder);
//! - an output file that is an existing folder, or an output folder that is an existing file.
//!
//! The error names both paths and both flags; nothing has been written when it is raised.

use anyhow::{bail, Context, Result};
use std::path::{Component, Path, PathBuf};

/// One path a command reads or writes.
#[derive(Debug, Clone)]
struct Place {
    /// The flag (or description) the path came from, e.g. `--out` or `the sidecar of --out`.
    flag: String,
    /// The path as given.
    path: PathBuf,
    /// Absolute, with every folder on the way resolved but the last component kept as named
    /// (a symbolic link itself, not its target).
    named: PathBuf,
    /// Absolute, with every symbolic link followed (as `named` where the path does not exist).
    resolved: PathBuf,
    /// Device and inode of an existing file (Unix).
    file: Option<(u64, u64)>,
    /// A folder whose whole contents are read or written.
    folder: bool,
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

/// `path` made absolute with every folder on the way resolved (symbolic links followed,
/// `.` and `..` applied where they are met, missing folders kept as spelled); returns the
/// path with its last component kept as named, and the fully resolved path.
fn locate(path: &Path) -> Result<(PathBuf, PathBuf)> {
    let abs = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir()
            .context("the current folder")?
            .join(path)
    };
    let comps: Vec<Component> = abs.components().collect();
    let mut cur = PathBuf::new();
    let mut named = None;
    for (i, c) in comps.iter().enumerate() {
        let last = i + 1 == comps.len();
        match c {
            Component::Prefix(_) | Component::RootDir => cur.push(c.as_os_str()),
            Component::CurDir => {}
            Component::ParentDir => {
                cur.pop();
            }
            Component::Normal(n) => {
                let next = cur.join(n);
                if last {
                    named = Some(next.clone());
                }
                cur = std::fs::canonicalize(&next).unwrap_or(next);
            }
        }
    }
    let named = named.unwrap_or_else(|| cur.clone());
    Ok((named, cur))
}

impl Place {
    fn new(flag: &str, path: &Path, folder: bool) -> Result<Self> {
        let (named, resolved) =
            locate(path).with_context(|| format!("{flag} {}", path.display()))?;
        Ok(Self {
            flag: flag.to_string(),
            path: path.to_path_buf(),
            named,
            resolved,
            file: file_id(path),
            folder,
        })
    }

    /// `flag path`, for messages.
    fn show(&self) -> String {
        format!("{} {}", self.flag, self.path.display())
    }

    /// The two spellings of the location compared: as named and fully resolved.
    fn spellings(&self) -> [&Path; 2] {
        [&self.named, &self.resolved]
    }

    fn same(&self, other: &Place) -> bool {
        (self.file.is_some() && self.file == other.file)
            || self
                .spellings()
                .iter()
                .any(|a| other.spellings().contains(a))
    }

    /// Whether `inner` lies inside this place (a folder).
    fn contains(&self, inner: &Place) -> bool {
        self.folder
            && self
                .spellings()
                .iter()
                .any(|f| inner.spellings().iter().any(|p| p.starts_with(f) && p != f))
    }

    /// Whether `other` is one of this output file's working files (see the module docs).
    fn has_working_file(&self, other: &Place) -> bool {
        if self.folder {
            return false;
        }
        self.spellings().iter().any(|w| {
            let (Some(dir), Some(name)) = (w.parent(), w.file_name()) else {
                return false;
            };
            let name = name.to_string_lossy();
            let stem = w
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let prefixes = [format!(".{name}."), format!(".{stem}.hms-tmp-")];
            other.spellings().iter().any(|p| {
                p.parent() == Some(dir)
                    && p.file_name().is_some_and(|f| {
                        let f = f.to_string_lossy();
                        prefixes.iter().any(|pre| f.starts_with(pre.as_str()))
                    })
            })
        })
    }
}

/// The paths one command reads and writes; see the module docs.
#[derive(Debug, Default)]
pub(crate) struct Guard {
    reads: Vec<Place>,
    writes: Vec<Place>,
}

impl Guard {
    pub(crate) fn new() -> Self {
        Self::default()
    }

    /// A file the command reads.
    pub(crate) fn reads(&mut self, flag: &str, path: &Path) -> Result<&mut Self> {
        self.reads.push(Place::new(flag, path, false)?);
        Ok(self)
    }

    /// A folder whose files the command reads (a trained bundle, say): no output may lie in it.
    pub(crate) fn reads_folder(&mut self, flag: &str, path: &Path) -> Result<&mut Self> {
        self.reads.push(Place::new(flag, path, true)?);
        Ok(self)
    }

    /// A file the command writes (with its working files beside it).
    pub(crate) fn writes(&mut self, flag: &str, path: &Path) -> Result<&mut Self> {
        self.writes.push(Place::new(flag, path, false)?);
        Ok(self)
    }

    /// A track the command writes: the `.npy` and its sidecar `.json`.
    pub(crate) fn writes_track(&mut self, flag: &str, path: &Path) -> Result<&mut Self> {
        self.writes(flag, path)?;
        self.writes(
            &format!("the sidecar of {flag}"),
            &hms_track::sidecar_path(path),
        )
    }

    /// A folder whose contents the command writes: no input may lie in it.
    pub(crate) fn writes_folder(&mut self, flag: &str, path: &Path) -> Result<&mut Self> {
        self.writes.push(Place::new(flag, path, true)?);
        Ok(self)
    }

    /// A corpus: its manifest, every recording's audio, head-motion and EMA file (with the
    /// sidecar of an EMA `.npy`), and its feature cache folder (`cache`).
    pub(crate) fn reads_corpus(
        &mut self,
        flag: &str,
        manifest_path: &Path,
        manifest: &hms_corpus::Manifest,
        cache: &Path,
    ) -> Result<&mut Self> {
        self.reads(flag, manifest_path)?;
        for r in &manifest.recordings {
            let what = |field: &str| format!("{field} of recording {} in {flag}", r.id);
            self.reads(&what("the audio"), &r.audio)?
                .reads(&what("the head motion"), &r.mocap)?;
            for (field, path) in [
                ("the noise-free head motion", &r.head_truth),
                ("the speech-determined head motion", &r.head_speech),
            ] {
                if let Some(path) = path {
                    self.reads(&what(field), path)?
                        .reads(&what(field), &hms_track::sidecar_path(path))?;
                }
            }
            if let Some(ema) = &r.ema {
                self.reads(&what("the EMA"), ema)?;
                if ema
                    .extension()
                    .is_some_and(|e| e.eq_ignore_ascii_case("npy"))
                {
                    self.reads(&what("the EMA sidecar"), &hms_track::sidecar_path(ema))?;
                }
            }
        }
        self.reads_folder(&format!("the feature cache of {flag}"), cache)
    }

    /// Refuses every clash (see the module docs), naming both paths and their flags.
    ///
    /// # Errors
    /// The first clash found.
    pub(crate) fn check(&self) -> Result<()> {
        for w in &self.writes {
            match std::fs::metadata(&w.path) {
                Ok(m) if m.is_dir() && !w.folder => bail!(
                    "{} is an existing folder; give a file name (nothing was written)",
                    w.show()
                ),
                Ok(m) if !m.is_dir() && w.folder => bail!(
                    "{} is an existing file, not a folder; give a folder (nothing was written)",
                    w.show()
                ),
                _ => {}
            }
        }
        for w in &self.writes {
            for r in &self.reads {
                let how = if w.same(r) {
                    "is the same file as"
                } else if r.contains(w) {
                    "lies inside the folder read as"
                } else if w.contains(r) {
                    "is a folder written over"
                } else if w.has_working_file(r) {
                    "has a working file (temporary, journal or backup) at"
                } else {
                    continue;
                };
                bail!(
                    "{} {how} {}: refusing to overwrite an input (nothing was written)",
                    w.show(),
                    r.show()
                );
            }
        }
        for (i, a) in self.writes.iter().enumerate() {
            for b in &self.writes[i + 1..] {
                let how = if a.same(b) {
                    "is the same file as"
                } else if a.contains(b) || b.contains(a) {
                    "overlaps the folder of"
                } else if a.has_working_file(b) || b.has_working_file(a) {
                    "has its working files at"
                } else {
                    continue;
                };
                bail!(
                    "{} {how} {}: two outputs of this command would land on one place (nothing was written)",
                    a.show(),
                    b.show()
                );
            }
        }
        Ok(())
    }
}

/// The guard of `experiment`: the corpus and the baseline are read; the results, models,
/// motion, plots, steps (`steps`, default `out/steps`) and a new baseline are written.
pub(crate) fn experiment(
    (manifest_path, manifest): (&Path, &hms_corpus::Manifest),
    out: &Path,
    baseline: Option<&Path>,
    steps: Option<&Path>,
    write_baseline: Option<&Path>,
) -> Result<()> {
    let cache = manifest_path
        .parent()
        .map(|p| p.join(".cache"))
        .unwrap_or_else(|| crate::validate::project_root().join("target/hmsynth-cache"));
    let mut g = Guard::new();
    g.reads_corpus("--corpus", manifest_path, manifest, &cache)?;
    if let Some(b) = baseline {
        g.reads("--baseline", b)?;
    }
    for d in ["models", "motion", "plots"] {
        g.writes_folder(&format!("--out's {d}/"), &out.join(d))?;
    }
    g.writes("--out's results.json", &out.join("results.json"))?
        .writes("--out's results.md", &out.join("results.md"))?;
    match steps {
        Some(s) => g.writes_folder("--steps", s)?,
        None => g.writes_folder("--out's steps/", &crate::progress::steps_dir(out))?,
    };
    if let Some(p) = write_baseline {
        g.writes("--write-baseline", p)?;
    }
    g.check()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use proptest::prelude::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("hms-guard-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(d.join("sub")).unwrap();
        d
    }

    fn clash(input: &Path, output: &Path, track: bool) -> Option<String> {
        let mut g = Guard::new();
        g.reads("--input", input).unwrap();
        if track {
            g.writes_track("--out", output).unwrap();
        } else {
            g.writes("--out", output).unwrap();
        }
        g.check().err().map(|e| e.to_string())
    }

    /// How an output is spelled relative to an input `dir/sub/in.dat`.
    #[derive(Debug, Clone, Copy)]
    enum Spelling {
        Same,
        DotSlash,
        DotDot,
        Symlink,
        HardLink,
        Sidecar,
        Journal,
        Distinct,
    }

    fn spelling() -> impl Strategy<Value = Spelling> {
        prop_oneof![
            Just(Spelling::Same),
            Just(Spelling::DotSlash),
            Just(Spelling::DotDot),
            Just(Spelling::Symlink),
            Just(Spelling::HardLink),
            Just(Spelling::Sidecar),
            Just(Spelling::Journal),
            Just(Spelling::Distinct),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        #[test]
        fn every_spelling_of_an_input_is_a_clash(
            s in spelling(),
            stem in "[a-z]{1,8}",
            depth in 0usize..3,
        ) {
            let d = scratch(&format!("p{stem}{depth}"));
            let name = |ext: &str| format!("{stem}.{ext}");
            let input = d.join("sub").join(if matches!(s, Spelling::Sidecar) { name("json") } else { name("dat") });
            std::fs::write(&input, b"input").unwrap();
            let mut up = d.join("sub");
            for k in 0..depth {
                up = up.join(format!("x{k}"));
                std::fs::create_dir_all(&up).unwrap();
            }
            let dots = "../".repeat(depth);
            let (output, track) = match s {
                Spelling::Same => (input.clone(), false),
                Spelling::DotSlash => (d.join("sub/./.").join(name("dat")), false),
                Spelling::DotDot => (up.join(format!("{dots}../sub/{}", name("dat"))), false),
                Spelling::Symlink => {
                    let l = d.join("link.dat");
                    std::os::unix::fs::symlink(&input, &l).unwrap();
                    (l, false)
                }
                Spelling::HardLink => {
                    let l = d.join("hard.dat");
                    std::fs::hard_link(&input, &l).unwrap();
                    (l, false)
                }
                // An output X.npy whose sidecar X.json is the input.
                Spelling::Sidecar => (d.join("sub").join(name("npy")), true),
                // The input is named like a journal of the output: the next run's sweep
                // would finish or remove it.
                Spelling::Journal => {
                    let j = d.join("sub").join(format!(".{}.hms-commit-99", name("npy")));
                    std::fs::rename(&input, &j).unwrap();
                    let e = clash(&j, &d.join("sub").join(name("npy")), false);
                    prop_assert!(e.is_some_and(|e| e.contains("working file")));
                    std::fs::remove_dir_all(&d).unwrap();
                    return Ok(());
                }
                Spelling::Distinct => (d.join("sub").join(name("out")), true),
            };
            let e = clash(&input, &output, track);
            match s {
                Spelling::Distinct => prop_assert!(e.is_none(), "{e:?}"),
                _ => {
                    let e = e.unwrap_or_default();
                    prop_assert!(
                        e.contains("--input") && e.contains("--out")
                            && e.contains(&input.display().to_string()),
                        "{s:?}: {e}"
                    );
                }
            }
            std::fs::remove_dir_all(&d).unwrap();
        }
    }

    #[test]
    fn folders_outputs_and_each_other() {
        let d = scratch("folders");
        let input = d.join("sub/in.dat");
        std::fs::write(&input, b"x").unwrap();
        // An input inside an output folder, and an output inside an input folder.
        let mut g = Guard::new();
        g.reads("--corpus", &input).unwrap();
        g.writes_folder("--out", &d.join("sub")).unwrap();
        let e = g.check().unwrap_err().to_string();
        assert!(
            e.contains("folder written over") && e.contains("--corpus"),
            "{e}"
        );
        let mut g = Guard::new();
        g.reads_folder("--model", &d.join("sub")).unwrap();
        g.writes("--out", &d.join("sub/new.npy")).unwrap();
        let e = g.check().unwrap_err().to_string();
        assert!(e.contains("inside the folder read as --model"), "{e}");
        // An output file that is an existing folder; an output folder that is a file.
        let mut g = Guard::new();
        g.writes("--bvh", &d.join("sub")).unwrap();
        let e = g.check().unwrap_err().to_string();
        assert!(e.contains("--bvh") && e.contains("existing folder"), "{e}");
        let mut g = Guard::new();
        g.writes_folder("--out", &input).unwrap();
        assert!(g.check().unwrap_err().to_string().contains("existing file"));
        // Two outputs on one place.
        let mut g = Guard::new();
        g.writes_track("--out", &d.join("a.npy")).unwrap();
        g.writes("--bvh", &d.join("./a.json")).unwrap();
        let e = g.check().unwrap_err().to_string();
        assert!(
            e.contains("the sidecar of --out") && e.contains("--bvh"),
            "{e}"
        );
        // Missing folders are compared as spelled, `..` applied.
        let mut g = Guard::new();
        g.writes("--out", &d.join("new/x/../y.dat")).unwrap();
        g.writes("--bvh", &d.join("new/y.dat")).unwrap();
        assert!(g.check().is_err());
        std::fs::remove_dir_all(&d).unwrap();
    }
}
