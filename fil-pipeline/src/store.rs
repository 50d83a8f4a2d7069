//! The object store of remote runs (`fil run --executor ray --store URL`, `fil stage exec`): how a
//! stage's files travel between the runner and the workers without a shared filesystem.
//!
//! - Files are content-addressed blobs of fil-exchange's [`Exchange`] (`blobs/sha256/<hex>`:
//!   written once, checked against their name on every read, retried on transient failures), on
//!   any URL it opens: `file://` (or a plain path), `s3://`, `gs://`, `az://`.
//! - A dep or out is an [`Artifact`]: a file (one blob), or a folder (its subfolders and a blob
//!   per file), with the hash the runner's lock records for it ([`crate::lock::Hasher`]).
//! - Beside the blobs, two kinds of JSON object, each written once under a key that names its
//!   task: `fil-run/tasks/<sha256>.json`, a [`Task`] (what to run, named by the sha256 of its own
//!   bytes: the stage's cache key), and `fil-run/results/<sha256>.json`, its [`TaskResult`],
//!   written by the worker after the stage succeeded and its outs were stored. A rerun that finds
//!   a result does not run the stage again; a worker killed mid-stage leaves no result, and no
//!   half-written object (a blob is created whole under its hash, or not at all).
//!
//! The keyed objects go through `object_store` directly (the exchange's API holds only its own
//! layout), opened from the same URL after [`Exchange::open`] has checked it, on a runtime that a
//! thread of its own keeps driving, so pooled connections are never left unpolled.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::future::Future;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use crate::error::{Context, Result};
use crate::{bail, err};
use fil_exchange::{BlobRef, Exchange};
use object_store::path::Path as StorePath;
use object_store::{GetOptions, ObjectStore, PutMode, PutPayload};
use serde::{Deserialize, Serialize};

use crate::lock::Hasher;

/// The version of [`Task`] and [`TaskResult`] this fil writes and reads.
pub const SCHEMA: u32 = 1;

/// Most bytes a task or result manifest may have.
const MAX_MANIFEST: u64 = 64 << 20;

/// A dep or out as stored: a file, or a folder with everything in it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Artifact {
    /// One file: its blob.
    File {
        /// sha256 (hex) of the contents, also the lock's hash of the file.
        sha256: String,
        /// Size in bytes.
        bytes: u64,
    },
    /// A folder: its subfolders (empty ones included) and files, by path inside it.
    Dir {
        /// The lock's hash of the folder (the sha256 of its sorted listing).
        sha256: String,
        /// Every subfolder, `a`, `a/b`, in sorted order.
        dirs: Vec<String>,
        /// Every file, by its path inside the folder.
        files: BTreeMap<String, BlobRef>,
    },
}

impl Artifact {
    /// The hash the lock records for this dep or out.
    pub fn sha256(&self) -> &str {
        match self {
            Artifact::File { sha256, .. } | Artifact::Dir { sha256, .. } => sha256,
        }
    }

    /// Bytes of file contents in it.
    pub fn bytes(&self) -> u64 {
        match self {
            Artifact::File { bytes, .. } => *bytes,
            Artifact::Dir { files, .. } => files.values().map(|b| b.bytes).sum(),
        }
    }
}

/// One stage to run remotely, as the runner stores it: everything its cache key depends on, and
/// where its deps are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Task {
    /// [`SCHEMA`].
    pub schema: u32,
    /// The stage's name (for messages; part of the key, as it is of the lock).
    pub stage: String,
    /// The argv as the lock records it: `${fil}` stands for the worker's own fil binary.
    pub cmd: Vec<String>,
    /// The values of the params the stage reads.
    pub params: BTreeMap<String, String>,
    /// sha256 of the runner's fil binary, when the command runs `${fil}`: the worker refuses to
    /// run the stage with another build.
    pub tool: Option<String>,
    /// Every dep, by its path relative to the pipeline's folder.
    pub deps: BTreeMap<String, Artifact>,
    /// Every out, relative to the pipeline's folder.
    pub outs: Vec<String>,
    /// The names of the pipeline folder and of as many folders above it as the deps and outs
    /// climb out of with `..` (outermost first), so `../runs/x` lands where it does locally.
    pub dir: Vec<String>,
}

impl Task {
    /// The task's bytes (deterministic: fields in order, maps sorted) and its key, their sha256.
    pub fn encode(&self) -> Result<(Vec<u8>, String)> {
        let bytes = serde_json::to_vec(self).context("cannot encode the task")?;
        let key = fil_formats::sha256_hex(&bytes);
        Ok((bytes, key))
    }
}

/// What a worker reports of a stage it ran successfully, written after its outs are stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskResult {
    /// [`SCHEMA`].
    pub schema: u32,
    /// The task's key.
    pub task: String,
    /// The stage's name.
    pub stage: String,
    /// Every out as stored.
    pub outs: BTreeMap<String, Artifact>,
    /// The stage's standard output.
    pub stdout: BlobRef,
    /// The stage's exit code (0).
    pub exit_code: i32,
    /// Seconds the stage's command ran.
    pub wall_s: f64,
    /// Peak resident memory of the command and what it waited for, in bytes (0: unknown).
    pub peak_rss_bytes: u64,
    /// The last lines the command wrote to stderr.
    pub stderr_tail: Vec<String>,
    /// The Ray node the worker ran on, when its environment names it (`RAY_NODE_ID`).
    pub ray_node_id: Option<String>,
    /// The worker machine's host name.
    pub host: Option<String>,
    /// sha256 of the worker's fil binary.
    pub fil_sha256: Option<String>,
}

/// The key of task `key`'s manifest.
fn task_key(key: &str) -> String {
    format!("fil-run/tasks/{key}.json")
}

/// The key of task `key`'s result.
fn result_key(key: &str) -> String {
    format!("fil-run/results/{key}.json")
}

/// Checks that `key` is a task key (64 lower-case hex digits) before it names an object.
pub fn check_key(key: &str) -> Result<()> {
    let ok = key.len() == 64 && key.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'));
    if !ok {
        bail!("task key {key:?}: expected 64 lower-case hex digits (a sha256)");
    }
    Ok(())
}

/// A runtime that one thread keeps driving, for the keyed objects' store client and the Ray
/// client: a future is spawned on it and waited for, so the connections it pools are polled
/// between calls too.
pub fn block_on<F>(fut: F) -> Result<F::Output>
where
    F: Future + Send + 'static,
    F::Output: Send + 'static,
{
    static HANDLE: OnceLock<std::result::Result<tokio::runtime::Handle, String>> = OnceLock::new();
    let handle = HANDLE.get_or_init(|| {
        let (tx, rx) = std::sync::mpsc::channel();
        let spawned = std::thread::Builder::new()
            .name("fil-io".into())
            .spawn(move || {
                match tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                {
                    Ok(rt) => {
                        let _ = tx.send(Ok(rt.handle().clone()));
                        rt.block_on(std::future::pending::<()>());
                    }
                    Err(e) => {
                        let _ = tx.send(Err(e.to_string()));
                    }
                }
            });
        match spawned {
            Ok(_) => rx
                .recv()
                .unwrap_or_else(|_| Err("the I/O thread ended".into())),
            Err(e) => Err(e.to_string()),
        }
    });
    let handle = handle
        .as_ref()
        .map_err(|e| err!("cannot start the I/O runtime: {e}"))?;
    let (tx, rx) = std::sync::mpsc::sync_channel(1);
    handle.spawn(async move {
        let _ = tx.send(fut.await);
    });
    rx.recv()
        .map_err(|_| err!("the I/O runtime dropped a request"))
}

/// How a write-once put of a keyed object ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Put {
    /// This call wrote it.
    Created,
    /// It was there already with the same bytes.
    Identical,
    /// It was there already with other bytes (kept).
    Different,
}

/// What this process knows to be in the store (stored or read by it): blobs, which are not
/// uploaded again, and whole artifacts by their lock hash, which are not read and hashed again.
#[derive(Debug, Default)]
pub struct Known {
    blobs: Mutex<HashSet<String>>,
    artifacts: Mutex<HashMap<String, Artifact>>,
}

impl Known {
    fn has(&self, sha256: &str) -> bool {
        self.blobs
            .lock()
            .map(|s| s.contains(sha256))
            .unwrap_or(false)
    }

    fn add(&self, sha256: &str) {
        if let Ok(mut s) = self.blobs.lock() {
            s.insert(sha256.to_string());
        }
    }

    /// The stored artifact whose lock hash is `hash`, if this process stored or read one.
    pub fn artifact(&self, hash: &str) -> Option<Artifact> {
        self.artifacts.lock().ok()?.get(hash).cloned()
    }

    fn remember(&self, art: &Artifact) {
        if let Ok(mut a) = self.artifacts.lock() {
            a.insert(art.sha256().to_string(), art.clone());
        }
    }
}

/// One store holding blobs, tasks and results.
pub struct Store {
    url: String,
    exchange: Exchange,
    objects: Arc<dyn ObjectStore>,
    prefix: String,
}

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Store").field("url", &self.url).finish()
    }
}

impl Store {
    /// Opens the store at `url` (see [`Exchange::open`]); `memory://` is refused, since workers
    /// are other processes.
    pub fn open(url: &str) -> Result<Store> {
        if url.starts_with("memory://") {
            bail!(
                "--store {url}: a memory:// store lives in one process, and the workers are \
                 other processes (use file:///folder, s3://, gs:// or az://)"
            );
        }
        let exchange = Exchange::open(url).with_context(|| format!("opening store {url}"))?;
        let (objects, prefix): (Arc<dyn ObjectStore>, String) = match url.split_once("://") {
            None | Some(("file", _)) => {
                let folder = if url.contains("://") {
                    url::Url::parse(url)
                        .ok()
                        .and_then(|u| u.to_file_path().ok())
                        .ok_or_else(|| err!("--store {url}: not a file:///folder URL"))?
                } else {
                    PathBuf::from(url)
                };
                let local = object_store::local::LocalFileSystem::new_with_prefix(&folder)
                    .with_context(|| format!("opening store {url}"))?
                    .with_fsync(true);
                (Arc::new(local), String::new())
            }
            Some(_) => {
                let parsed = url::Url::parse(url).with_context(|| format!("--store {url}"))?;
                let (store, prefix) = object_store::parse_url_opts(&parsed, std::env::vars())
                    .with_context(|| format!("opening store {url}"))?;
                (Arc::from(store), prefix.as_ref().to_string())
            }
        };
        Ok(Store {
            url: url.to_string(),
            exchange,
            objects,
            prefix: prefix.trim_matches('/').to_string(),
        })
    }

    /// The URL the store was opened with.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// Payload bytes this handle's blob traffic moved: (up, down).
    pub fn blob_bytes(&self) -> (u64, u64) {
        let t = self.exchange.traffic();
        (t.bytes_up, t.bytes_down)
    }

    fn path(&self, key: &str) -> StorePath {
        if self.prefix.is_empty() {
            StorePath::from(key)
        } else {
            StorePath::from(format!("{}/{key}", self.prefix).as_str())
        }
    }

    /// Writes `bytes` at `key` unless something is there.
    fn put_object(&self, key: &str, bytes: Vec<u8>) -> Result<Put> {
        let (store, path) = (self.objects.clone(), self.path(key));
        let payload = PutPayload::from(bytes.clone());
        let put =
            block_on(async move { store.put_opts(&path, payload, PutMode::Create.into()).await })?;
        match put {
            Ok(_) => Ok(Put::Created),
            Err(object_store::Error::AlreadyExists { .. }) => {
                let existing = self.get_object(key)?;
                Ok(if existing.as_deref() == Some(bytes.as_slice()) {
                    Put::Identical
                } else {
                    Put::Different
                })
            }
            Err(e) => Err(e).with_context(|| format!("store {}: cannot write {key}", self.url)),
        }
    }

    /// The object at `key`, or `None` when there is none.
    fn get_object(&self, key: &str) -> Result<Option<Vec<u8>>> {
        let (store, path) = (self.objects.clone(), self.path(key));
        let got = block_on(async move {
            let got = store.get_opts(&path, GetOptions::default()).await?;
            if got.meta.size > MAX_MANIFEST {
                return Ok(Err(got.meta.size));
            }
            Ok(Ok(got.bytes().await?.to_vec()))
        })?;
        match got {
            Ok(Ok(bytes)) => Ok(Some(bytes)),
            Ok(Err(size)) => bail!(
                "store {}: {key} has {size} bytes, more than a manifest may ({MAX_MANIFEST})",
                self.url
            ),
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(e) => Err(e).with_context(|| format!("store {}: cannot read {key}", self.url)),
        }
    }

    /// Stores `task` (written once under its key) and returns the key.
    pub fn put_task(&self, task: &Task) -> Result<String> {
        let (bytes, key) = task.encode()?;
        match self.put_object(&task_key(&key), bytes)? {
            Put::Created | Put::Identical => Ok(key),
            Put::Different => bail!(
                "store {}: {} holds other bytes than its name's hash",
                self.url,
                task_key(&key)
            ),
        }
    }

    /// The task stored under `key`, checked against its key.
    pub fn task(&self, key: &str) -> Result<Task> {
        check_key(key)?;
        let name = task_key(key);
        let bytes = self
            .get_object(&name)?
            .ok_or_else(|| err!("store {}: no task {name}", self.url))?;
        let actual = fil_formats::sha256_hex(&bytes);
        if actual != key {
            bail!(
                "store {}: {name} is damaged (its bytes hash to {actual})",
                self.url
            );
        }
        let task: Task = serde_json::from_slice(&bytes)
            .with_context(|| format!("store {}: {name} is not a task", self.url))?;
        if task.schema != SCHEMA {
            bail!(
                "store {}: {name} has schema {}, this fil reads {SCHEMA} (run the same fil build \
                 on the runner and the workers)",
                self.url,
                task.schema
            );
        }
        Ok(task)
    }

    /// Writes task `key`'s result, once. A result already there (another worker finished the
    /// same task) is kept: the task's outs are the same bytes.
    pub fn put_result(&self, key: &str, result: &TaskResult) -> Result<Put> {
        check_key(key)?;
        let bytes = serde_json::to_vec_pretty(result).context("cannot encode the result")?;
        self.put_object(&result_key(key), bytes)
    }

    /// Task `key`'s result, if a worker wrote one.
    pub fn result(&self, key: &str) -> Result<Option<TaskResult>> {
        check_key(key)?;
        let name = result_key(key);
        let Some(bytes) = self.get_object(&name)? else {
            return Ok(None);
        };
        let result: TaskResult = serde_json::from_slice(&bytes)
            .with_context(|| format!("store {}: {name} is not a task result", self.url))?;
        if result.schema != SCHEMA || result.task != key {
            bail!(
                "store {}: {name} is not this fil's result of that task (schema {}, task {})",
                self.url,
                result.schema,
                result.task
            );
        }
        Ok(Some(result))
    }

    /// Stores `bytes` as a blob.
    pub fn put_bytes(&self, bytes: &[u8], known: &Known) -> Result<BlobRef> {
        let sha256 = fil_formats::sha256_hex(bytes);
        let blob = BlobRef {
            sha256,
            bytes: bytes.len() as u64,
        };
        if !known.has(&blob.sha256) {
            self.exchange
                .put_blob(bytes)
                .with_context(|| format!("storing a blob in {}", self.url))?;
            known.add(&blob.sha256);
        }
        Ok(blob)
    }

    /// Reads blob `blob`, checked against its hash.
    pub fn get_bytes(&self, blob: &BlobRef, known: &Known) -> Result<Vec<u8>> {
        let bytes = self
            .exchange
            .get_blob(blob, blob.bytes)
            .with_context(|| format!("reading a blob from {}", self.url))?;
        known.add(&blob.sha256);
        Ok(bytes)
    }

    /// Stores the file or folder `rel` under `root` and describes it, with the lock's hash of it.
    pub fn upload(&self, root: &Path, rel: &str, known: &Known) -> Result<Artifact> {
        let full = root.join(rel);
        let meta =
            std::fs::metadata(&full).with_context(|| format!("cannot stat {}", full.display()))?;
        let art = if meta.is_dir() {
            let hasher = Hasher::new(root, &root.join(".fil-no-hash-cache"));
            let hash = hasher
                .hash(rel)?
                .ok_or_else(|| err!("{} does not exist", full.display()))?;
            let mut dirs = Vec::new();
            let mut paths = Vec::new();
            walk(&full, "", &mut dirs, &mut paths)?;
            let mut files = BTreeMap::new();
            for p in paths {
                let bytes = std::fs::read(full.join(&p))
                    .with_context(|| format!("cannot read {}", full.join(&p).display()))?;
                files.insert(p, self.put_bytes(&bytes, known)?);
            }
            // A folder that changed while it was stored no longer hashes the same.
            if hasher.hash(rel)?.as_deref() != Some(hash.as_str()) {
                bail!("{} changed while it was being stored", full.display());
            }
            Artifact::Dir {
                sha256: hash,
                dirs,
                files,
            }
        } else {
            let bytes =
                std::fs::read(&full).with_context(|| format!("cannot read {}", full.display()))?;
            let blob = self.put_bytes(&bytes, known)?;
            Artifact::File {
                sha256: blob.sha256,
                bytes: blob.bytes,
            }
        };
        known.remember(&art);
        Ok(art)
    }

    /// [`Store::upload`] of a dep the runner hashed as `hash`: an artifact of that hash this
    /// process already stored or read is taken as it is; otherwise the file or folder is stored
    /// and must still hash to `hash`.
    pub fn upload_as(&self, root: &Path, rel: &str, hash: &str, known: &Known) -> Result<Artifact> {
        if let Some(art) = known.artifact(hash) {
            return Ok(art);
        }
        let art = self.upload(root, rel, known)?;
        if art.sha256() != hash {
            bail!(
                "{} changed after it was hashed (now {})",
                root.join(rel).display(),
                art.sha256()
            );
        }
        Ok(art)
    }

    /// Writes `art` at `dest`, replacing what is there: a file atomically (temporary file, then
    /// rename), a folder built beside it and renamed into place.
    pub fn download(&self, art: &Artifact, dest: &Path, known: &Known) -> Result<()> {
        if let Some(parent) = dest.parent() {
            if !parent.as_os_str().is_empty() {
                std::fs::create_dir_all(parent)
                    .with_context(|| format!("cannot create folder {}", parent.display()))?;
            }
        }
        match art {
            Artifact::File { sha256, bytes } => {
                let blob = BlobRef {
                    sha256: sha256.clone(),
                    bytes: *bytes,
                };
                let data = self.get_bytes(&blob, known)?;
                if dest.is_dir() {
                    std::fs::remove_dir_all(dest)
                        .with_context(|| format!("cannot remove folder {}", dest.display()))?;
                }
                fil_formats::atomic::write_bytes_atomic(dest, &data)
                    .with_context(|| format!("cannot write {}", dest.display()))?;
            }
            Artifact::Dir { dirs, files, .. } => {
                let parent = dest
                    .parent()
                    .filter(|p| !p.as_os_str().is_empty())
                    .unwrap_or(Path::new("."));
                let name = dest
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                let tmp = tempfile::Builder::new()
                    .prefix(&format!(".{name}.fil-tmp-"))
                    .tempdir_in(parent)
                    .with_context(|| format!("cannot create a folder in {}", parent.display()))?;
                for d in dirs {
                    let p = tmp.path().join(safe_rel(d)?);
                    std::fs::create_dir_all(&p)
                        .with_context(|| format!("cannot create folder {}", p.display()))?;
                }
                for (rel, blob) in files {
                    let p = tmp.path().join(safe_rel(rel)?);
                    if let Some(parent) = p.parent() {
                        std::fs::create_dir_all(parent).with_context(|| {
                            format!("cannot create folder {}", parent.display())
                        })?;
                    }
                    let data = self.get_bytes(blob, known)?;
                    std::fs::write(&p, data)
                        .with_context(|| format!("cannot write {}", p.display()))?;
                }
                if dest.is_dir() {
                    std::fs::remove_dir_all(dest)
                        .with_context(|| format!("cannot remove folder {}", dest.display()))?;
                } else if dest.exists() {
                    std::fs::remove_file(dest)
                        .with_context(|| format!("cannot remove {}", dest.display()))?;
                }
                let built = tmp.keep();
                std::fs::rename(&built, dest).with_context(|| {
                    format!("cannot move {} to {}", built.display(), dest.display())
                })?;
            }
        }
        known.remember(art);
        Ok(())
    }
}

/// `rel` (a path inside a stored folder) when it stays inside it: no root, no `..`.
fn safe_rel(rel: &str) -> Result<&Path> {
    let p = Path::new(rel);
    let inside = !rel.is_empty()
        && p.components()
            .all(|c| matches!(c, std::path::Component::Normal(_)));
    if !inside {
        bail!("stored folder entry {rel:?} leaves its folder");
    }
    Ok(p)
}

/// Every subfolder and file under `dir`, as paths inside it, in sorted order.
fn walk(dir: &Path, prefix: &str, dirs: &mut Vec<String>, files: &mut Vec<String>) -> Result<()> {
    let mut names = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))? {
        let entry = entry.with_context(|| format!("cannot list {}", dir.display()))?;
        names.push(entry.file_name());
    }
    names.sort();
    for name in names {
        let rel = format!("{prefix}{}", name.to_string_lossy());
        let full = dir.join(&name);
        let meta =
            std::fs::metadata(&full).with_context(|| format!("cannot stat {}", full.display()))?;
        if meta.is_dir() {
            dirs.push(rel.clone());
            walk(&full, &format!("{rel}/"), dirs, files)?;
        } else {
            files.push(rel);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn store() -> (tempfile::TempDir, Store) {
        let dir = tempfile::tempdir().unwrap();
        let url = format!("file://{}", dir.path().join("store").display());
        let store = Store::open(&url).unwrap();
        (dir, store)
    }

    #[test]
    fn files_and_folders_round_trip_with_the_locks_hashes() {
        let (dir, store) = store();
        let src = dir.path().join("src");
        std::fs::create_dir_all(src.join("out/sub/empty")).unwrap();
        std::fs::write(src.join("a.bin"), b"abc").unwrap();
        std::fs::write(src.join("out/x"), b"1").unwrap();
        std::fs::write(src.join("out/sub/y"), b"2").unwrap();
        let known = Known::default();
        let file = store.upload(&src, "a.bin", &known).unwrap();
        let folder = store.upload(&src, "out", &known).unwrap();
        let hasher = Hasher::new(&src, &src.join("h"));
        assert_eq!(
            Some(file.sha256().to_string()),
            hasher.hash("a.bin").unwrap()
        );
        assert_eq!(
            Some(folder.sha256().to_string()),
            hasher.hash("out").unwrap()
        );

        let dst = dir.path().join("dst");
        // A stale file where the folder goes, and a stale folder where the file goes.
        std::fs::create_dir_all(dst.join("a.bin")).unwrap();
        std::fs::write(dst.join("out"), b"old").unwrap();
        let fresh = Known::default();
        store.download(&file, &dst.join("a.bin"), &fresh).unwrap();
        store.download(&folder, &dst.join("out"), &fresh).unwrap();
        let h2 = Hasher::new(&dst, &dst.join("h"));
        assert_eq!(h2.hash("a.bin").unwrap(), hasher.hash("a.bin").unwrap());
        assert_eq!(h2.hash("out").unwrap(), hasher.hash("out").unwrap());
        assert!(dst.join("out/sub/empty").is_dir());
        // Nothing left beside them.
        let mut names: Vec<_> = std::fs::read_dir(&dst)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(names, ["a.bin", "out"]);
    }

    #[test]
    fn tasks_and_results_are_written_once_under_their_key() {
        let (_dir, store) = store();
        let task = Task {
            schema: SCHEMA,
            stage: "s".into(),
            cmd: vec!["true".into()],
            params: BTreeMap::new(),
            tool: None,
            deps: BTreeMap::new(),
            outs: vec!["o".into()],
            dir: vec![],
        };
        let key = store.put_task(&task).unwrap();
        assert_eq!(key, task.encode().unwrap().1);
        assert_eq!(store.put_task(&task).unwrap(), key);
        assert_eq!(store.task(&key).unwrap(), task);
        assert!(store.task(&"0".repeat(64)).is_err());
        assert!(store.task("../x").is_err());
        assert_eq!(store.result(&key).unwrap(), None);
        let known = Known::default();
        let result = TaskResult {
            schema: SCHEMA,
            task: key.clone(),
            stage: "s".into(),
            outs: BTreeMap::new(),
            stdout: store.put_bytes(b"", &known).unwrap(),
            exit_code: 0,
            wall_s: 0.5,
            peak_rss_bytes: 1,
            stderr_tail: vec![],
            ray_node_id: None,
            host: None,
            fil_sha256: None,
        };
        assert_eq!(store.put_result(&key, &result).unwrap(), Put::Created);
        assert_eq!(store.put_result(&key, &result).unwrap(), Put::Identical);
        let other = TaskResult {
            wall_s: 9.0,
            ..result.clone()
        };
        assert_eq!(store.put_result(&key, &other).unwrap(), Put::Different);
        assert_eq!(store.result(&key).unwrap(), Some(result));
        assert!(Store::open("memory://x").is_err());
    }
}
