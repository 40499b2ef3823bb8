//! The rule for ids that become file names (recording ids, speaker ids), and the one function
//! that turns an id into a path.
//!
//! An id is 1 to [`MAX_ID_LEN`] characters from ASCII letters, digits, `_`, `-` and `.`, and
//! does not start with `.` (so it is never `.`, `..` or a hidden file). Such an id holds no
//! path separator, no drive letter and nothing a shell or a file system treats specially, so
//! `dir/<prefix><id><suffix>` is always a file directly inside `dir`. Corpus manifests and
//! bundles check their ids with [`check_id`] when they are loaded; every writer derives a file
//! name from an id only through [`id_path`], which checks again.

use crate::error::{Result, TrackError};
use std::path::{Path, PathBuf};

/// The longest id, in characters.
pub const MAX_ID_LEN: usize = 128;

/// An id as it can be shown in a message: its first 40 characters, escaped.
pub fn show_id(id: &str) -> String {
    let n = id.chars().count();
    if n <= 40 {
        format!("{id:?}")
    } else {
        let head: String = id.chars().take(40).collect();
        format!("{head:?}... ({n} characters)")
    }
}

/// Checks `id` against the rule of this module; `Err` says which part of the rule it breaks.
///
/// # Errors
/// The reason, as a sentence fragment (e.g. "contains '/' at character 3; ...").
pub fn check_id(id: &str) -> std::result::Result<(), String> {
    const ALLOWED: &str =
        "ids are 1 to 128 ASCII letters, digits, '_', '-' or '.', not starting with '.'";
    if id.is_empty() {
        return Err(format!("is empty; {ALLOWED}"));
    }
    let n = id.chars().count();
    if n > MAX_ID_LEN {
        return Err(format!(
            "is {n} characters long, more than {MAX_ID_LEN}; {ALLOWED}"
        ));
    }
    if let Some((i, c)) = id
        .chars()
        .enumerate()
        .find(|(_, c)| !(c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.')))
    {
        return Err(format!("contains {c:?} at character {}; {ALLOWED}", i + 1));
    }
    if id.starts_with('.') {
        return Err(format!("starts with '.'; {ALLOWED}"));
    }
    Ok(())
}

/// The path `dir/<prefix><id><suffix>`, the only way an id becomes a file name. `prefix` and
/// `suffix` are the caller's constants (`"speaker-"`, `".npy"`).
///
/// # Errors
/// [`TrackError::Id`] for an id that breaks [`check_id`]'s rule, or a prefix or suffix holding
/// a path separator.
pub fn id_path(dir: &Path, prefix: &str, id: &str, suffix: &str) -> Result<PathBuf> {
    check_id(id).map_err(|why| TrackError::Id {
        id: show_id(id),
        detail: why,
    })?;
    if prefix.contains(['/', '\\']) || suffix.contains(['/', '\\']) || prefix.starts_with('.') {
        return Err(TrackError::Id {
            id: show_id(id),
            detail: format!(
                "the file name's prefix {prefix:?} or suffix {suffix:?} is not part of one file name"
            ),
        });
    }
    Ok(dir.join(format!("{prefix}{id}{suffix}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_ids_pass_and_become_files_in_the_folder() {
        for id in ["spk1_rec4", "a", "A-b.c_9", &"x".repeat(MAX_ID_LEN)] {
            assert_eq!(check_id(id), Ok(()), "{id}");
            let p = id_path(Path::new("out"), "", id, ".npy").expect("a plain id");
            assert_eq!(p.parent(), Some(Path::new("out")));
        }
    }

    #[test]
    fn the_probes_ids_are_refused() {
        // The probe's ids: a path out of the output folder, an absolute path, an empty id and
        // one of 10,000 characters.
        for (id, why) in [
            ("../../x/ema/spk1_rec4", "'/' at character 3"),
            ("/tmp/x", "'/' at character 1"),
            ("", "is empty"),
            (&"a".repeat(10_000), "10000 characters long"),
            ("..", "starts with '.'"),
            (".hidden", "starts with '.'"),
            ("a\\b", "'\\\\' at character 2"),
            ("caf\u{e9}", "'é' at character 4"),
            ("a b", "' ' at character 2"),
        ] {
            let e = check_id(id).expect_err(id);
            assert!(e.contains(why), "{id:?}: {e}");
            assert!(id_path(Path::new("out"), "", id, ".npy").is_err());
        }
    }

    #[test]
    fn long_ids_are_shown_cut() {
        let s = show_id(&"a".repeat(10_000));
        assert!(s.len() < 80 && s.contains("10000 characters"), "{s}");
    }

    #[test]
    fn a_prefix_with_a_separator_is_refused() {
        assert!(id_path(Path::new("out"), "../", "a", "").is_err());
        assert!(id_path(Path::new("out"), "", "a", "/b").is_err());
    }
}
