//! Atomic file writes: write a temporary file in the destination folder, fsync, then rename.
//!
//! A reader never sees a half-written artifact, and a failed write leaves neither the target nor
//! the temporary file behind.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::error::{FormatError, Result};

/// A temporary file next to its destination, removed on drop unless [`TempFile::commit`] ran.
///
/// The temporary name is `.NAME.tmp-PID-N` in the destination's folder (N counts writes within the
/// process, so threads writing the same target never share a temporary), and the final rename never
/// crosses file systems.
#[derive(Debug)]
pub struct TempFile {
    target: PathBuf,
    temp: PathBuf,
    file: Option<File>,
}

impl TempFile {
    /// Creates (truncating) the temporary file for `target`.
    pub fn create(target: &Path) -> Result<Self> {
        let temp = temp_path(target)?;
        let file = File::create(&temp).map_err(|e| FormatError::io(target, e))?;
        Ok(TempFile {
            target: target.to_path_buf(),
            temp,
            file: Some(file),
        })
    }

    /// The destination path.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// The temporary path being written.
    pub fn temp_path(&self) -> &Path {
        &self.temp
    }

    /// A second handle on the open temporary file (for writers that take ownership of one).
    pub fn try_clone_file(&self) -> Result<File> {
        match &self.file {
            Some(f) => f.try_clone().map_err(|e| FormatError::io(&self.target, e)),
            None => Err(FormatError::invalid(
                &self.target,
                "temporary file already closed",
            )),
        }
    }

    /// Flushes the file to disk and renames it onto the destination.
    pub fn commit(mut self) -> Result<()> {
        if let Some(file) = self.file.take() {
            file.sync_all()
                .map_err(|e| FormatError::io(&self.target, e))?;
        }
        std::fs::rename(&self.temp, &self.target).map_err(|e| FormatError::io(&self.target, e))?;
        // The rename consumed the temporary; make drop a no-op.
        self.temp = PathBuf::new();
        Ok(())
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        self.file.take();
        if !self.temp.as_os_str().is_empty() {
            // Best effort: the file may not exist if creation raced with removal.
            let _ = std::fs::remove_file(&self.temp);
        }
    }
}

static TEMP_COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

fn temp_path(target: &Path) -> Result<PathBuf> {
    let name = target
        .file_name()
        .ok_or_else(|| FormatError::invalid(target, "destination has no file name"))?;
    let mut temp_name = std::ffi::OsString::from(".");
    temp_name.push(name);
    let n = TEMP_COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    temp_name.push(format!(".tmp-{}-{n}", std::process::id()));
    Ok(match target.parent() {
        Some(dir) => dir.join(temp_name),
        None => PathBuf::from(temp_name),
    })
}

/// Writes `path` atomically: `f` fills a buffered temporary file, which is then flushed, fsynced and
/// renamed onto `path`. When `f` or any later step fails, the temporary file is removed and `path`
/// is left untouched.
pub fn write_atomic<F>(path: &Path, f: F) -> Result<()>
where
    F: FnOnce(&mut BufWriter<File>) -> Result<()>,
{
    let temp = TempFile::create(path)?;
    let mut writer = BufWriter::new(temp.try_clone_file()?);
    f(&mut writer)?;
    writer.flush().map_err(|e| FormatError::io(path, e))?;
    drop(writer);
    temp.commit()
}

/// Writes `bytes` to `path` atomically (see [`write_atomic`]).
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| {
        w.write_all(bytes).map_err(|e| FormatError::io(path, e))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn leftovers(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn writes_and_replaces() {
        let dir = crate::testutil::TestDir::new("atomic-ok");
        let p = dir.path().join("a.bin");
        write_bytes_atomic(&p, b"one").unwrap();
        write_bytes_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        assert_eq!(leftovers(dir.path()), vec!["a.bin".to_string()]);
    }

    #[test]
    fn failure_leaves_nothing() {
        let dir = crate::testutil::TestDir::new("atomic-fail");
        let p = dir.path().join("a.bin");
        let r = write_atomic(&p, |w| {
            w.write_all(b"partial").unwrap();
            Err(FormatError::invalid(&p, "boom"))
        });
        assert!(r.is_err());
        assert!(leftovers(dir.path()).is_empty());
    }

    #[test]
    fn failure_keeps_previous_file() {
        let dir = crate::testutil::TestDir::new("atomic-keep");
        let p = dir.path().join("a.bin");
        write_bytes_atomic(&p, b"old").unwrap();
        let r = write_atomic(&p, |_| Err(FormatError::invalid(&p, "boom")));
        assert!(r.is_err());
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert_eq!(leftovers(dir.path()), vec!["a.bin".to_string()]);
    }

    #[test]
    fn missing_directory_is_io_error_naming_file() {
        let dir = crate::testutil::TestDir::new("atomic-nodir");
        let p = dir.path().join("no/such/dir/a.bin");
        let e = write_bytes_atomic(&p, b"x").unwrap_err();
        assert!(matches!(e, FormatError::Io { .. }));
        assert!(e.to_string().contains("a.bin"));
    }
}
