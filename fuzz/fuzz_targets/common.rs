//! Shared by the fuzz targets: each input is written to a per-process scratch file, since the
//! readers, like their users, read paths.

use std::path::PathBuf;

/// Writes `data` to this process's scratch file with extension `ext` and returns its path.
pub fn scratch(data: &[u8], ext: &str) -> PathBuf {
    let path = std::env::temp_dir().join(format!("fil-fuzz-{}.{ext}", std::process::id()));
    std::fs::write(&path, data).expect("writing the fuzz input");
    path
}
