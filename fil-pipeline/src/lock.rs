//! The lock file (what each stage last ran with, by content hash) and the hash cache sidecar.
//!
//! `X.lock` is deterministic JSON with sorted keys: per stage the recorded argv, the sha256 of every
//! dep and out, the values of the params it reads and, for stages that run `${fil}`, the sha256 of
//! the `fil` binary (a new build reruns them, as make would for a changed compiler). `X.hashes` caches file hashes keyed by
//! (size, mtime, inode) so unchanged big files are not rehashed. Both are written atomically
//! (temporary file in the same folder, fsync, rename), so an interrupted run leaves either the old
//! or the new version, never a torn one.

use std::collections::BTreeMap;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::UNIX_EPOCH;

use crate::bail;
use crate::error::{Context, Result};
use fil_formats::{file_sha256, sha256_hex, FormatError};
use serde::{Deserialize, Serialize};

/// The lock format version this runner reads and writes.
pub const LOCK_VERSION: u32 = 1;

/// The whole lock file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lock {
    /// Format version ([`LOCK_VERSION`]).
    pub version: u32,
    /// Stage name -> what it last ran with successfully.
    pub stages: BTreeMap<String, StageLock>,
}

impl Default for Lock {
    fn default() -> Self {
        Lock {
            version: LOCK_VERSION,
            stages: BTreeMap::new(),
        }
    }
}

/// What one stage last ran with successfully.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageLock {
    /// The argv, interpolated, with `${fil}` kept literally.
    pub cmd: Vec<String>,
    /// Dep path -> sha256 (hex) before the stage ran.
    pub deps: BTreeMap<String, String>,
    /// Out path -> sha256 (hex) after the stage ran.
    pub outs: BTreeMap<String, String>,
    /// Param name -> rendered value.
    pub params: BTreeMap<String, String>,
    /// sha256 of the `fil` binary the stage ran with, when its command runs `${fil}`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool: Option<String>,
}

impl Lock {
    /// Reads a lock file; a missing file is an empty lock.
    pub fn load(path: &Path) -> Result<Lock> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Lock::default()),
            Err(e) => {
                return Err(e).with_context(|| format!("cannot read lock file {}", path.display()))
            }
        };
        let lock: Lock = serde_json::from_str(&text).with_context(|| {
            format!(
                "corrupt lock file {} (delete it to rerun every stage)",
                path.display()
            )
        })?;
        if lock.version != LOCK_VERSION {
            bail!(
                "lock file {} has version {}, this fil reads version {LOCK_VERSION} \
                 (delete it to rerun every stage)",
                path.display(),
                lock.version
            );
        }
        Ok(lock)
    }

    /// Writes the lock atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut text = serde_json::to_string_pretty(self).context("cannot encode the lock")?;
        text.push('\n');
        write_atomic(path, text.as_bytes())
            .with_context(|| format!("cannot write lock file {}", path.display()))
    }
}

/// Writes `bytes` to `path` atomically (temporary file in the same folder, fsync, rename); on
/// failure `path` is untouched and no temporary file is left.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    fil_formats::atomic::write_bytes_atomic(path, bytes).map_err(crate::PipelineError::from)
}

/// One cached file hash and the file identity it belongs to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CacheEntry {
    size: u64,
    mtime_s: i64,
    mtime_ns: u32,
    inode: u64,
    sha256: String,
}

#[derive(Debug, Default, Serialize, Deserialize)]
struct CacheFile {
    files: BTreeMap<String, CacheEntry>,
}

/// Content hashes of files and folders under the pipeline folder, cached by (size, mtime, inode).
#[derive(Debug)]
pub struct Hasher {
    dir: PathBuf,
    cache: Mutex<CacheFile>,
    dirty: Mutex<bool>,
}

/// The identity of a file as the cache sees it.
fn identity(meta: &std::fs::Metadata) -> (u64, i64, u32, u64) {
    let (mtime_s, mtime_ns) = match meta.modified().map(|t| t.duration_since(UNIX_EPOCH)) {
        Ok(Ok(d)) => (
            i64::try_from(d.as_secs()).unwrap_or(i64::MAX),
            d.subsec_nanos(),
        ),
        _ => (0, 0),
    };
    #[cfg(unix)]
    let inode = std::os::unix::fs::MetadataExt::ino(meta);
    #[cfg(not(unix))]
    let inode = 0;
    (meta.len(), mtime_s, mtime_ns, inode)
}

impl Hasher {
    /// A hasher for paths relative to `dir`, with the cache read from `cache_path` (a missing or
    /// unreadable cache is an empty one: it only saves time).
    pub fn new(dir: &Path, cache_path: &Path) -> Hasher {
        let cache = std::fs::read_to_string(cache_path)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default();
        Hasher {
            dir: dir.to_path_buf(),
            cache: Mutex::new(cache),
            dirty: Mutex::new(false),
        }
    }

    /// The sha256 (hex) of `path` (relative to the pipeline folder, or absolute), or `None` when it
    /// does not exist. A folder hashes to the sha256 of its listing: every entry, recursively, in
    /// sorted order, with each file's own hash.
    pub fn hash(&self, path: &str) -> Result<Option<String>> {
        let full = self.dir.join(path);
        let meta = match std::fs::metadata(&full) {
            Ok(m) => m,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(e).with_context(|| format!("cannot stat {}", full.display())),
        };
        let hash = if meta.is_dir() {
            self.hash_dir(path, &full)?
        } else {
            self.hash_file(path, &full, &meta)?
        };
        Ok(Some(hash))
    }

    fn hash_dir(&self, rel: &str, full: &Path) -> Result<String> {
        let mut listing = Vec::new();
        self.list_dir(rel, full, "", &mut listing)?;
        let mut text = String::from("fil-dir-v1\n");
        for line in listing {
            text.push_str(&line);
        }
        Ok(sha256_hex(text.as_bytes()))
    }

    fn list_dir(&self, rel: &str, full: &Path, prefix: &str, out: &mut Vec<String>) -> Result<()> {
        let read =
            std::fs::read_dir(full).with_context(|| format!("cannot list {}", full.display()))?;
        let mut names = Vec::new();
        for entry in read {
            let entry = entry.with_context(|| format!("cannot list {}", full.display()))?;
            names.push(entry.file_name());
        }
        names.sort();
        for name in names {
            let name_str = name.to_string_lossy();
            let entry_rel = format!("{prefix}{name_str}");
            let entry_full = full.join(&name);
            let meta = std::fs::metadata(&entry_full)
                .with_context(|| format!("cannot stat {}", entry_full.display()))?;
            if meta.is_dir() {
                out.push(format!("d {entry_rel}\n"));
                self.list_dir(rel, &entry_full, &format!("{entry_rel}/"), out)?;
            } else {
                let key = format!("{rel}/{entry_rel}");
                let hash = self.hash_file(&key, &entry_full, &meta)?;
                out.push(format!("f {entry_rel} {hash}\n"));
            }
        }
        Ok(())
    }

    fn hash_file(&self, key: &str, full: &Path, meta: &std::fs::Metadata) -> Result<String> {
        let (size, mtime_s, mtime_ns, inode) = identity(meta);
        if let Ok(cache) = self.cache.lock() {
            if let Some(e) = cache.files.get(key) {
                if (e.size, e.mtime_s, e.mtime_ns, e.inode) == (size, mtime_s, mtime_ns, inode) {
                    return Ok(e.sha256.clone());
                }
            }
        }
        let sha256 = file_sha256(full)
            .map_err(bare_io)
            .with_context(|| format!("cannot read {}", full.display()))?;
        let entry = CacheEntry {
            size,
            mtime_s,
            mtime_ns,
            inode,
            sha256: sha256.clone(),
        };
        if let (Ok(mut cache), Ok(mut dirty)) = (self.cache.lock(), self.dirty.lock()) {
            cache.files.insert(key.to_string(), entry);
            *dirty = true;
        }
        Ok(sha256)
    }

    /// Writes the cache atomically to `path` if it gained entries, dropping entries of files that
    /// no longer exist.
    pub fn save(&self, path: &Path) -> Result<()> {
        let (Ok(mut cache), Ok(mut dirty)) = (self.cache.lock(), self.dirty.lock()) else {
            bail!("hash cache lock poisoned");
        };
        if !*dirty {
            return Ok(());
        }
        cache.files.retain(|k, _| self.dir.join(k).is_file());
        let text = serde_json::to_string(&*cache).context("cannot encode the hash cache")?;
        write_atomic(path, text.as_bytes())
            .with_context(|| format!("cannot write hash cache {}", path.display()))?;
        *dirty = false;
        Ok(())
    }
}

/// The operating system's error under a fil-formats I/O error: the caller names the file itself,
/// so the message reads `cannot read PATH: REASON` without the path twice.
fn bare_io(e: FormatError) -> crate::PipelineError {
    match e {
        FormatError::Io { source, .. } => source.into(),
        other => other.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_and_folder_hashes() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(d.join("a.txt"), "abc").unwrap();
        std::fs::create_dir_all(d.join("out/sub")).unwrap();
        std::fs::write(d.join("out/sub/x"), "1").unwrap();
        std::fs::write(d.join("out/y"), "2").unwrap();
        let h = Hasher::new(d, &d.join("p.hashes"));
        assert_eq!(
            h.hash("a.txt").unwrap().unwrap(),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_eq!(h.hash("nope").unwrap(), None);
        let before = h.hash("out").unwrap().unwrap();
        std::fs::write(d.join("out/sub/x"), "3").unwrap();
        let after = h.hash("out").unwrap().unwrap();
        assert_ne!(before, after);
        std::fs::write(d.join("out/sub/x"), "1").unwrap();
        assert_eq!(h.hash("out").unwrap().unwrap(), before);
    }

    #[test]
    fn cache_is_keyed_by_size_mtime_inode() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let cache = d.join("p.hashes");
        std::fs::write(d.join("big"), "content").unwrap();
        let h = Hasher::new(d, &cache);
        let real = h.hash("big").unwrap().unwrap();
        h.save(&cache).unwrap();
        // Plant a fake hash for the same identity: a cache hit returns it without reading.
        let mut file: CacheFile =
            serde_json::from_str(&std::fs::read_to_string(&cache).unwrap()).unwrap();
        file.files.get_mut("big").unwrap().sha256 = "fake".into();
        std::fs::write(&cache, serde_json::to_string(&file).unwrap()).unwrap();
        assert_eq!(Hasher::new(d, &cache).hash("big").unwrap().unwrap(), "fake");
        // A changed size (new identity) misses the cache.
        std::fs::write(d.join("big"), "content2").unwrap();
        let fresh = Hasher::new(d, &cache).hash("big").unwrap().unwrap();
        assert_ne!(fresh, "fake");
        assert_ne!(fresh, real);
    }

    #[test]
    fn lock_round_trips_deterministically() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.lock");
        assert_eq!(Lock::load(&path).unwrap(), Lock::default());
        let mut lock = Lock::default();
        for name in ["b", "a"] {
            lock.stages.insert(
                name.into(),
                StageLock {
                    cmd: vec!["true".into()],
                    deps: BTreeMap::from([("z".into(), "1".into()), ("y".into(), "2".into())]),
                    outs: BTreeMap::new(),
                    params: BTreeMap::new(),
                    tool: None,
                },
            );
        }
        lock.save(&path).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.find("\"a\"").unwrap() < text.find("\"b\"").unwrap());
        assert!(text.find("\"y\"").unwrap() < text.find("\"z\"").unwrap());
        assert_eq!(Lock::load(&path).unwrap(), lock);
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["p.lock"]);
        std::fs::write(&path, "{ not json").unwrap();
        assert!(format!("{:#}", Lock::load(&path).unwrap_err()).contains("corrupt lock file"));
    }
}
