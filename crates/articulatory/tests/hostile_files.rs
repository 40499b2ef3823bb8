//! EMA and inversion-model files that are not regular files are refused at once, never read
//! until they end or block on: a FIFO (which would hang the reader forever) and `/dev/zero`
//! behind a symbolic link (which would read gigabytes).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use hms_articulatory::{read_ema, EmaConfig, InversionModel};
use hms_blas as _;
use proptest as _;
use std::path::PathBuf;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hms-artic-hostile-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn fifos_and_devices_are_refused_without_blocking() {
    let d = tmp("files");
    let fifo = d.join("ema.npy");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    if made.is_ok_and(|s| s.success()) {
        let e = read_ema(&fifo, &EmaConfig::default()).expect_err("a FIFO");
        assert!(e.to_string().contains("not a regular file"), "{e}");
        let model = d.join("inversion.hmsinv");
        std::fs::rename(&fifo, &model).unwrap();
        let e = InversionModel::load(&model).expect_err("a FIFO");
        assert!(e.to_string().contains("not a regular file"), "{e}");
    }
    #[cfg(unix)]
    {
        let zero = d.join("zero.hmsinv");
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        let e = InversionModel::load(&zero).expect_err("/dev/zero");
        assert!(e.to_string().contains("not a regular file"), "{e}");
        let e = read_ema(&zero, &EmaConfig::default()).expect_err("/dev/zero");
        assert!(e.to_string().contains("not a regular file"), "{e}");
    }
    std::fs::remove_dir_all(&d).unwrap();
}
