//! Build script: fails early, with the command to run, when the system OpenBLAS is missing.
//!
//! Without this check a missing `libopenblas` shows up only at the final link, as a wall of
//! undefined `cblas_*` / `dgeqrf_` symbols in whichever test or binary happens to link first.

use std::env;
use std::path::{Path, PathBuf};
use std::process::Command;

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=OPENBLAS_LIB_DIR");
    println!("cargo:rerun-if-env-changed=LIBRARY_PATH");
    if env::var_os("CARGO_FEATURE_OPENBLAS_SYSTEM").is_none() {
        panic!(
            "hms-blas: no BLAS backend selected. Enable the feature `openblas-system` \
             (the default)."
        );
    }
    if env::var("CARGO_CFG_TARGET_OS").as_deref() != Ok("linux") {
        // Only the Linux search paths are known here; elsewhere openblas-src reports itself.
        return;
    }
    let candidates = search_dirs();
    let found = candidates.iter().any(|dir| {
        ["libopenblas.so", "libopenblas.a"]
            .iter()
            .any(|f| Path::new(dir).join(f).exists())
    });
    if !found {
        let looked: Vec<String> = candidates.iter().map(|p| p.display().to_string()).collect();
        panic!(
            "\n\nhms-blas: the system OpenBLAS was not found (looked for libopenblas.so / \
             libopenblas.a in: {}).\n\
             Install it, then build again:\n\
             \x20   Debian/Ubuntu: sudo apt-get install -y libopenblas-dev\n\
             \x20   Fedora:        sudo dnf install -y openblas-devel\n\
             \x20   Arch:          sudo pacman -S openblas\n\
             or point OPENBLAS_LIB_DIR at the folder that holds libopenblas.\n\n",
            looked.join(", ")
        );
    }
}

fn search_dirs() -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = Vec::new();
    if let Some(d) = env::var_os("OPENBLAS_LIB_DIR") {
        dirs.push(PathBuf::from(d));
    }
    if let Some(paths) = env::var_os("LIBRARY_PATH") {
        dirs.extend(env::split_paths(&paths));
    }
    if let Ok(out) = Command::new("pkg-config")
        .args(["--variable=libdir", "openblas"])
        .output()
    {
        if out.status.success() {
            let s = String::from_utf8_lossy(&out.stdout).trim().to_string();
            if !s.is_empty() {
                dirs.push(PathBuf::from(s));
            }
        }
    }
    let arch = env::var("CARGO_CFG_TARGET_ARCH").unwrap_or_default();
    for d in [
        format!("/usr/lib/{arch}-linux-gnu"),
        format!("/usr/lib/{arch}-linux-gnu/openblas-pthread"),
        "/usr/lib64".to_string(),
        "/usr/lib".to_string(),
        "/usr/local/lib".to_string(),
        "/usr/lib/openblas".to_string(),
    ] {
        dirs.push(PathBuf::from(d));
    }
    dirs
}
