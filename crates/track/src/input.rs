//! Opening input files safely: once, without blocking, regular files only, and read with a
//! bound on the bytes.
//!
//! Every reader of hmsynth (WAV, mocap, EMA, `.npy`, manifests, bundles) opens its input
//! through [`open_regular`] or [`read_bounded`]. A path that is, or links to, something other
//! than a regular file (a FIFO, `/dev/zero`, `/dev/stdin`, a socket, a folder) is refused with
//! "not a regular file" and what it is, without waiting for a writer: on unix the file is
//! opened with `O_NONBLOCK` and the metadata is read from the opened handle (not from the
//! path, which could be swapped between the check and the open). A regular file's length is
//! checked against a cap before anything is allocated, and the read stops one byte past the
//! cap, so a file that grows while it is read cannot make it read more.
//!
//! The errors are `std::io::Error`s (kind `InvalidInput` or `InvalidData`) whose messages say
//! what is wrong, so each crate wraps them in its own error with the path.

use std::fs::{File, Metadata};
use std::io::{Error, ErrorKind, Read};
use std::path::Path;

/// The largest file any reader reads whole, in bytes (4 GiB): a cap for inputs that declare
/// no size of their own. Readers of smaller formats pass smaller caps.
pub const MAX_READ_LEN: u64 = 4 << 30;

/// What a non-regular file is, in words.
fn kind_of(meta: &Metadata) -> &'static str {
    let t = meta.file_type();
    if t.is_dir() {
        return "a folder";
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO or pipe";
        }
        if t.is_char_device() {
            return "a character device";
        }
        if t.is_block_device() {
            return "a block device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    "not a plain file"
}

/// Opens `path` for reading, following symlinks, and checks that what it opened is a regular
/// file; returns the file and its metadata (read from the handle). Never blocks: a FIFO with
/// no writer is refused at once.
///
/// # Errors
/// The open's own error (missing file, permissions), or `InvalidInput` "not a regular file
/// (a FIFO or pipe)" and the like.
pub fn open_regular(path: &Path) -> std::io::Result<(File, Metadata)> {
    let mut opts = std::fs::OpenOptions::new();
    opts.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        // O_NONBLOCK (0o4000 on Linux, 0x4 on the BSDs and macOS): opening a FIFO does not
        // wait for a writer. Reads of a regular file ignore the flag.
        #[cfg(any(target_os = "linux", target_os = "android"))]
        const O_NONBLOCK: i32 = 0o4000;
        #[cfg(not(any(target_os = "linux", target_os = "android")))]
        const O_NONBLOCK: i32 = 0x4;
        opts.custom_flags(O_NONBLOCK);
    }
    let file = opts.open(path)?;
    let meta = file.metadata()?;
    if !meta.file_type().is_file() {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!(
                "not a regular file ({}); hmsynth reads files whose size it can check: save \
                 the data to a file first",
                kind_of(&meta)
            ),
        ));
    }
    Ok((file, meta))
}

/// Reads the whole regular file `path`, refusing it if it holds more than `cap` bytes (pass
/// the size the file's owner declares, or the format's cap, at most [`MAX_READ_LEN`]). The
/// length is checked before anything is allocated; the read stops one byte past `cap`.
///
/// # Errors
/// As [`open_regular`]; `InvalidData` "N bytes, more than the M bytes allowed" for a file
/// over the cap (also one that grew past it while being read); read errors.
pub fn read_bounded(path: &Path, cap: u64) -> std::io::Result<Vec<u8>> {
    let cap = cap.min(MAX_READ_LEN);
    let (file, meta) = open_regular(path)?;
    let too_big = |len: u64| {
        Error::new(
            ErrorKind::InvalidData,
            format!("{len} bytes, more than the {cap} bytes allowed for this file"),
        )
    };
    let len = meta.len();
    if len > cap {
        return Err(too_big(len));
    }
    let mut bytes = Vec::new();
    bytes
        .try_reserve_exact(len as usize)
        .map_err(|_| Error::new(ErrorKind::OutOfMemory, format!("{len} bytes do not fit")))?;
    file.take(cap + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > cap {
        return Err(too_big(bytes.len() as u64));
    }
    Ok(bytes)
}

/// [`read_bounded`] as UTF-8 text.
///
/// # Errors
/// As [`read_bounded`], and `InvalidData` for text that is not UTF-8 (with the byte offset).
pub fn read_bounded_string(path: &Path, cap: u64) -> std::io::Result<String> {
    String::from_utf8(read_bounded(path, cap)?).map_err(|e| {
        Error::new(
            ErrorKind::InvalidData,
            format!(
                "not UTF-8 text (invalid byte at offset {})",
                e.utf8_error().valid_up_to()
            ),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("hms-track-input-{}", std::process::id()));
        std::fs::create_dir_all(&d).expect("temp dir");
        d.join(name)
    }

    #[test]
    fn reads_a_file_within_its_cap_and_refuses_one_over_it() {
        let p = tmp("ten.bin");
        std::fs::write(&p, [7u8; 10]).expect("write");
        assert_eq!(read_bounded(&p, 10).expect("read"), vec![7u8; 10]);
        let e = read_bounded(&p, 9).expect_err("over the cap");
        assert_eq!(e.kind(), ErrorKind::InvalidData);
        assert!(e.to_string().contains("10 bytes, more than the 9"), "{e}");
    }

    #[test]
    fn refuses_a_folder() {
        let d = tmp("a-folder");
        std::fs::create_dir_all(&d).expect("dir");
        let e = read_bounded(&d, 100).expect_err("a folder");
        assert!(
            e.to_string().contains("not a regular file (a folder)"),
            "{e}"
        );
    }

    #[cfg(unix)]
    #[test]
    fn refuses_a_symlink_to_dev_zero_without_reading_it() {
        // The probe's symlink to /dev/zero read gigabytes; now it is refused at the open.
        let p = tmp("zero-link");
        let _ = std::fs::remove_file(&p);
        std::os::unix::fs::symlink("/dev/zero", &p).expect("symlink");
        let e = read_bounded(&p, MAX_READ_LEN).expect_err("a device");
        assert!(
            e.to_string()
                .contains("not a regular file (a character device)"),
            "{e}"
        );
    }

    #[cfg(unix)]
    #[test]
    fn refuses_a_fifo_without_blocking() {
        // The probe's FIFO as an input hung forever; now the open returns at once.
        let p = tmp("a-fifo");
        let _ = std::fs::remove_file(&p);
        let made = std::process::Command::new("mkfifo").arg(&p).status();
        if !made.is_ok_and(|s| s.success()) {
            return; // no mkfifo on this machine
        }
        let e = read_bounded(&p, 100).expect_err("a FIFO");
        assert!(
            e.to_string()
                .contains("not a regular file (a FIFO or pipe)"),
            "{e}"
        );
        let e = open_regular(&p).expect_err("a FIFO");
        assert_eq!(e.kind(), ErrorKind::InvalidInput);
    }

    #[test]
    fn text_must_be_utf8() {
        let p = tmp("latin1.txt");
        std::fs::write(&p, b"ab\xe9").expect("write");
        let e = read_bounded_string(&p, 100).expect_err("not UTF-8");
        assert!(e.to_string().contains("offset 2"), "{e}");
    }
}
