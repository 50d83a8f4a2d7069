//! [`Exchange`]: a synchronous handle on one object store, holding the FIL layout.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use bytes::Bytes;
use futures_util::TryStreamExt;
use object_store::memory::InMemory;
use object_store::path::Path as StorePath;
use object_store::{GetOptions, ObjectStore, ObjectStoreExt, PutMode, PutPayload};

use crate::error::{ExchangeError, Result};
use crate::layout::{
    ack_key, blob_key, check_name, check_sha256, decode, encode, generation_key, parse_number,
    parse_upload_tail, upload_key, Ack, BlobRef, GenerationManifest, UploadId, UploadManifest,
    Verdict, MAX_MANIFEST_BYTES,
};

/// How a write-once put ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Put {
    /// This call created the object.
    Created,
    /// The object already held exactly these bytes (a retry, a resumed run, or a
    /// content-addressed blob somebody else stored): nothing was written.
    Identical,
}

/// Requests and bytes this handle has moved (both directions), for communication accounting.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Traffic {
    /// Requests sent to the store (puts, gets, heads, list pages counted once per listing).
    pub requests: u64,
    /// Payload bytes written.
    pub bytes_up: u64,
    /// Payload bytes read.
    pub bytes_down: u64,
}

/// Retries of transient store failures: `attempts` tries in all, waiting `first_backoff`, then
/// four times longer after each failure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Retry {
    /// Tries in all (at least 1).
    pub attempts: u32,
    /// Wait after the first failure.
    pub first_backoff: Duration,
}

impl Default for Retry {
    fn default() -> Self {
        Retry {
            attempts: 4,
            first_backoff: Duration::from_millis(100),
        }
    }
}

/// What the exchange holds about uploads, read from the keys and acks alone.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Snapshot {
    /// Every upload manifest's id.
    pub uploads: BTreeSet<UploadId>,
    /// Every ack, by the upload it answers.
    pub acks: BTreeMap<UploadId, Ack>,
    /// Objects under `uploads/` or `acks/` outside the layout, or acks that cannot be read, each
    /// with the reason; they take no part in anything.
    pub problems: Vec<String>,
}

impl Snapshot {
    /// Uploads without an ack, in order (robot, then sequence number).
    pub fn pending(&self) -> Vec<UploadId> {
        self.uploads
            .iter()
            .filter(|u| !self.acks.contains_key(*u))
            .cloned()
            .collect()
    }

    /// The latest accepted upload of every robot (highest sequence number among its accepted ones).
    pub fn latest_accepted(&self) -> BTreeMap<String, &Ack> {
        let mut out: BTreeMap<String, &Ack> = BTreeMap::new();
        for (id, ack) in &self.acks {
            if ack.verdict == Verdict::Accepted {
                // BTreeMap order: a robot's later sequence numbers come later.
                out.insert(id.robot.clone(), ack);
            }
        }
        out
    }
}

/// One object store holding a FIL exchange, behind a synchronous API.
///
/// The store is chosen by URL ([`Exchange::open`]); the calls block on a small current-thread
/// runtime owned by the handle, so callers need no async code. Manifests and acks read once are
/// cached: nothing in the exchange is ever rewritten.
pub struct Exchange {
    url: String,
    store: Arc<dyn ObjectStore>,
    prefix: String,
    rt: tokio::runtime::Runtime,
    retry: Retry,
    cache: Mutex<HashMap<String, Bytes>>,
    traffic: Mutex<Traffic>,
}

impl std::fmt::Debug for Exchange {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Exchange")
            .field("url", &self.url)
            .field("store", &self.store.to_string())
            .finish()
    }
}

/// `memory://NAME` stores of this process: every handle opened on the same name shares one.
fn memory_store(name: &str) -> Arc<dyn ObjectStore> {
    static STORES: OnceLock<Mutex<HashMap<String, Arc<InMemory>>>> = OnceLock::new();
    let stores = STORES.get_or_init(|| Mutex::new(HashMap::new()));
    let mut map = stores.lock().unwrap_or_else(|p| p.into_inner());
    let store = map
        .entry(name.to_string())
        .or_insert_with(|| Arc::new(InMemory::new()));
    Arc::clone(store) as Arc<dyn ObjectStore>
}

fn cloud_feature(scheme: &str) -> Option<(&'static str, bool)> {
    match scheme {
        "s3" | "s3a" => Some(("s3", cfg!(feature = "s3"))),
        "gs" => Some(("gcs", cfg!(feature = "gcs"))),
        "az" | "adl" | "azure" | "abfs" | "abfss" => Some(("azure", cfg!(feature = "azure"))),
        _ => None,
    }
}

impl Exchange {
    /// Opens the exchange at `url`:
    ///
    /// - `file:///abs/folder`, or a plain path (relative to the working folder): a folder on this
    ///   machine, created if missing; no server needed;
    /// - `memory://NAME`: in this process's memory; every handle on the same NAME shares it;
    /// - `s3://bucket/prefix`, `gs://bucket/prefix`, `az://container/prefix`: cloud stores, in
    ///   builds with this crate's `s3`, `gcs` or `azure` feature, configured from the usual
    ///   environment variables (`AWS_ACCESS_KEY_ID`, `AWS_ENDPOINT`, `AWS_ALLOW_HTTP`,
    ///   `GOOGLE_SERVICE_ACCOUNT`, `AZURE_STORAGE_ACCOUNT_NAME`, ...).
    pub fn open(url: &str) -> Result<Exchange> {
        let bad = |reason: String| ExchangeError::BadUrl {
            url: url.to_string(),
            reason,
        };
        if let Some(name) = url.strip_prefix("memory://") {
            let name = name.trim_end_matches('/');
            return Exchange::with_store(url, memory_store(name), "");
        }
        let folder = match url.split_once("://") {
            None => {
                if url.is_empty() {
                    return Err(bad("an empty URL names no store".into()));
                }
                Some(std::path::PathBuf::from(url))
            }
            Some(("file", _)) => {
                let parsed = url::Url::parse(url).map_err(|e| bad(e.to_string()))?;
                let path = parsed.to_file_path().map_err(|()| {
                    bad("a file:// URL needs an absolute path (file:///folder)".into())
                })?;
                Some(path)
            }
            Some((scheme, _)) => {
                match cloud_feature(scheme) {
                    Some((feature, false)) => {
                        return Err(bad(format!(
                            "this fil was built without {scheme}:// support (rebuild with \
                             fil-cli's default features, or `--features fil-exchange/{feature}`)"
                        )))
                    }
                    Some((_, true)) => {}
                    None => {
                        return Err(bad(format!(
                            "unknown scheme `{scheme}://` (expected file://, memory://, s3://, \
                             gs:// or az://)"
                        )))
                    }
                }
                None
            }
        };
        if let Some(folder) = folder {
            let fail = |source| ExchangeError::Folder {
                url: url.to_string(),
                path: folder.display().to_string(),
                source,
            };
            std::fs::create_dir_all(&folder).map_err(fail)?;
            let store = object_store::local::LocalFileSystem::new_with_prefix(&folder)
                .map_err(|e| bad(e.to_string()))?
                .with_fsync(true);
            return Exchange::with_store(url, Arc::new(store), "");
        }
        let parsed = url::Url::parse(url).map_err(|e| bad(e.to_string()))?;
        #[cfg(feature = "cloud-tls")]
        install_tls_provider();
        let (store, prefix) = object_store::parse_url_opts(&parsed, std::env::vars())
            .map_err(|e| bad(e.to_string()))?;
        Exchange::with_store(url, Arc::from(store), prefix.as_ref())
    }

    /// An exchange on a store built by the caller (a configured cloud client, a throttled or
    /// fault-injecting wrapper in tests), under the key prefix `prefix` (`""` for none).
    pub fn with_store(url: &str, store: Arc<dyn ObjectStore>, prefix: &str) -> Result<Exchange> {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(ExchangeError::Runtime)?;
        Ok(Exchange {
            url: url.to_string(),
            store,
            prefix: prefix.trim_matches('/').to_string(),
            rt,
            retry: Retry::default(),
            cache: Mutex::new(HashMap::new()),
            traffic: Mutex::new(Traffic::default()),
        })
    }

    /// The same exchange with another retry policy.
    pub fn with_retry(mut self, retry: Retry) -> Exchange {
        self.retry = retry;
        self
    }

    /// The URL the exchange was opened with.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// Requests and bytes moved by this handle so far.
    pub fn traffic(&self) -> Traffic {
        *self.traffic.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn count(&self, up: u64, down: u64) {
        let mut t = self.traffic.lock().unwrap_or_else(|p| p.into_inner());
        t.requests += 1;
        t.bytes_up += up;
        t.bytes_down += down;
    }

    fn path(&self, key: &str) -> StorePath {
        if self.prefix.is_empty() {
            StorePath::from(key)
        } else {
            StorePath::from(format!("{}/{key}", self.prefix).as_str())
        }
    }

    /// The key of a listed location, relative to the exchange's prefix.
    fn relative(&self, location: &StorePath) -> Option<String> {
        let raw: &str = location.as_ref();
        if self.prefix.is_empty() {
            return Some(raw.to_string());
        }
        raw.strip_prefix(self.prefix.as_str())?
            .strip_prefix('/')
            .map(str::to_string)
    }

    fn store_err(&self, op: &'static str, key: &str, source: object_store::Error) -> ExchangeError {
        match source {
            object_store::Error::NotFound { .. } => ExchangeError::NotFound {
                url: self.url.clone(),
                key: key.to_string(),
            },
            source => ExchangeError::Store {
                url: self.url.clone(),
                op,
                key: key.to_string(),
                source: Box::new(source),
            },
        }
    }

    /// Runs `op` with retries of failures that may pass (network, throttling): everything but
    /// "not found", "already exists", preconditions, bad paths and missing features.
    fn retrying<T, F, Fut>(&self, op: F) -> std::result::Result<T, object_store::Error>
    where
        F: Fn() -> Fut,
        Fut: std::future::Future<Output = std::result::Result<T, object_store::Error>>,
    {
        self.rt.block_on(async {
            let mut wait = self.retry.first_backoff;
            let mut tries = 1;
            loop {
                match op().await {
                    Ok(v) => return Ok(v),
                    Err(e) if tries < self.retry.attempts.max(1) && transient(&e) => {
                        tokio::time::sleep(wait).await;
                        wait = wait.saturating_mul(4);
                        tries += 1;
                    }
                    Err(e) => return Err(e),
                }
            }
        })
    }

    /// Writes `bytes` at `key` unless something is there. When something is, it is read back:
    /// the same bytes give [`Put::Identical`], other bytes [`ExchangeError::AlreadyExists`].
    fn put_once(&self, key: &str, bytes: Bytes) -> Result<Put> {
        let path = self.path(key);
        let len = bytes.len() as u64;
        let result = self.retrying(|| {
            let payload = PutPayload::from(bytes.clone());
            let path = &path;
            async move {
                self.store
                    .put_opts(path, payload, PutMode::Create.into())
                    .await
            }
        });
        self.count(len, 0);
        match result {
            Ok(_) => {
                self.remember(key, &bytes);
                Ok(Put::Created)
            }
            Err(object_store::Error::AlreadyExists { .. }) => {
                let existing = self.get_raw(key, len.max(MAX_MANIFEST_BYTES))?;
                if existing == bytes {
                    Ok(Put::Identical)
                } else {
                    Err(ExchangeError::AlreadyExists {
                        url: self.url.clone(),
                        key: key.to_string(),
                    })
                }
            }
            Err(e) => Err(self.store_err("put", key, e)),
        }
    }

    fn remember(&self, key: &str, bytes: &Bytes) {
        if !key.starts_with("blobs/") {
            let mut c = self.cache.lock().unwrap_or_else(|p| p.into_inner());
            c.insert(key.to_string(), bytes.clone());
        }
    }

    /// Reads the object at `key`, refusing one over `limit` bytes before reading its body.
    fn get_raw(&self, key: &str, limit: u64) -> Result<Bytes> {
        if let Some(b) = self
            .cache
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(key)
        {
            return Ok(b.clone());
        }
        let path = self.path(key);
        let result = self.retrying(|| {
            let path = &path;
            async move {
                let got = self.store.get_opts(path, GetOptions::default()).await?;
                if got.meta.size > limit {
                    return Ok(Err(got.meta.size));
                }
                Ok(Ok(got.bytes().await?))
            }
        });
        match result {
            Ok(Ok(bytes)) => {
                self.count(0, bytes.len() as u64);
                self.remember(key, &bytes);
                Ok(bytes)
            }
            Ok(Err(size)) => {
                self.count(0, 0);
                Err(ExchangeError::TooLarge {
                    url: self.url.clone(),
                    key: key.to_string(),
                    size,
                    limit,
                })
            }
            Err(e) => {
                self.count(0, 0);
                Err(self.store_err("get", key, e))
            }
        }
    }

    /// Every key under the folder `folder` (recursively), relative to the exchange.
    fn list(&self, folder: &str) -> Result<Vec<String>> {
        let path = self.path(folder);
        let result = self.retrying(|| {
            let path = &path;
            async move { self.store.list(Some(path)).try_collect::<Vec<_>>().await }
        });
        self.count(0, 0);
        let metas = match result {
            Ok(m) => m,
            Err(object_store::Error::NotFound { .. }) => Vec::new(),
            Err(e) => return Err(self.store_err("list", folder, e)),
        };
        let mut keys: Vec<String> = metas
            .iter()
            .filter_map(|m| self.relative(&m.location))
            .collect();
        keys.sort();
        Ok(keys)
    }

    /// Stores `bytes` as a content-addressed blob (`blobs/sha256/<hex>`) and returns its reference.
    /// Storing a blob that is already there writes nothing.
    pub fn put_blob(&self, bytes: &[u8]) -> Result<BlobRef> {
        let sha256 = fil_formats::sha256_hex(bytes);
        let key = blob_key(&sha256);
        self.put_once(&key, Bytes::copy_from_slice(bytes))?;
        Ok(BlobRef {
            sha256,
            bytes: bytes.len() as u64,
        })
    }

    /// Reads the blob `blob` and checks it: its size against the reference (before reading, and
    /// at most `limit` bytes), its SHA-256 against its name.
    pub fn get_blob(&self, blob: &BlobRef, limit: u64) -> Result<Vec<u8>> {
        check_sha256(&blob.sha256)?;
        let key = blob_key(&blob.sha256);
        if blob.bytes > limit {
            return Err(ExchangeError::TooLarge {
                url: self.url.clone(),
                key,
                size: blob.bytes,
                limit,
            });
        }
        // Read one byte past the promise, so a longer object is seen as such.
        let bytes = match self.get_raw(&key, blob.bytes + 1) {
            Err(ExchangeError::TooLarge { size, .. }) => {
                return Err(ExchangeError::SizeMismatch {
                    url: self.url.clone(),
                    key,
                    expected: blob.bytes,
                    actual: size,
                })
            }
            other => other?,
        };
        if bytes.len() as u64 != blob.bytes {
            return Err(ExchangeError::SizeMismatch {
                url: self.url.clone(),
                key,
                expected: blob.bytes,
                actual: bytes.len() as u64,
            });
        }
        let actual = fil_formats::sha256_hex(&bytes);
        if actual != blob.sha256 {
            return Err(ExchangeError::HashMismatch {
                url: self.url.clone(),
                key,
                expected: blob.sha256.clone(),
                actual,
            });
        }
        Ok(bytes.to_vec())
    }

    fn manifest<T: for<'de> serde::Deserialize<'de>>(
        &self,
        key: &str,
        schema_of: impl Fn(&T) -> u32,
    ) -> Result<(T, String)> {
        let bytes = self.get_raw(key, MAX_MANIFEST_BYTES)?;
        let value = decode(&bytes, schema_of).map_err(|reason| ExchangeError::BadManifest {
            url: self.url.clone(),
            key: key.to_string(),
            reason,
        })?;
        Ok((value, fil_formats::sha256_hex(&bytes)))
    }

    fn bad_manifest(&self, key: &str, reason: String) -> ExchangeError {
        ExchangeError::BadManifest {
            url: self.url.clone(),
            key: key.to_string(),
            reason,
        }
    }

    /// The sequence number `robot`'s next upload gets: one past its highest so far.
    pub fn next_seq(&self, robot: &str) -> Result<u64> {
        check_name("robot id", robot)?;
        let folder = format!("uploads/{robot}");
        let last = self
            .list(&folder)?
            .iter()
            .filter_map(|k| parse_upload_tail(k.strip_prefix("uploads/")?))
            .filter(|id| id.robot == robot)
            .map(|id| id.seq)
            .max()
            .unwrap_or(0);
        Ok(last + 1)
    }

    /// Publishes an upload: the model's bytes as a blob, then its manifest (write-once). The
    /// manifest's blob reference is filled in from `model`. A robot that publishes the same
    /// sequence number twice with other content gets [`ExchangeError::AlreadyExists`].
    pub fn publish_upload(&self, manifest: &UploadManifest, model: &[u8]) -> Result<Put> {
        let mut m = manifest.clone();
        // The names become keys: check them before anything is written.
        m.blob.sha256 = "0".repeat(64);
        m.check()?;
        m.blob = self.put_blob(model)?;
        let bytes =
            encode(&m).map_err(|e| self.bad_manifest(&upload_key(&m.id()), e.to_string()))?;
        self.put_once(&upload_key(&m.id()), Bytes::from(bytes))
    }

    /// Reads upload `id`'s manifest and checks it against its key; returns it with the SHA-256 of
    /// its bytes (which the ack records).
    pub fn upload(&self, id: &UploadId) -> Result<(UploadManifest, String)> {
        let key = upload_key(id);
        let (m, sha): (UploadManifest, String) =
            self.manifest(&key, |m: &UploadManifest| m.schema)?;
        if m.id() != *id {
            return Err(self.bad_manifest(
                &key,
                format!("the manifest says upload {}, but is stored as {id}", m.id()),
            ));
        }
        m.check()
            .map_err(|e| self.bad_manifest(&key, e.to_string()))?;
        Ok((m, sha))
    }

    /// Writes the ack of an upload (write-once). A second ack with the same content is
    /// [`Put::Identical`]; one with other content (another worker decided first) is
    /// [`ExchangeError::AlreadyExists`].
    pub fn ack(&self, ack: &Ack) -> Result<Put> {
        check_name("robot id", &ack.upload.robot)?;
        let key = ack_key(&ack.upload);
        let bytes = encode(ack).map_err(|e| self.bad_manifest(&key, e.to_string()))?;
        self.put_once(&key, Bytes::from(bytes))
    }

    /// The ack of upload `id`, if it has one.
    pub fn ack_of(&self, id: &UploadId) -> Result<Option<Ack>> {
        let key = ack_key(id);
        match self.manifest(&key, |a: &Ack| a.schema) {
            Ok((a, _)) => Ok(Some(a)),
            Err(ExchangeError::NotFound { .. }) => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// Lists uploads and reads every ack: the whole state a cloud worker needs to resume.
    pub fn snapshot(&self) -> Result<Snapshot> {
        let mut snap = Snapshot::default();
        for key in self.list("uploads")? {
            match key.strip_prefix("uploads/").and_then(parse_upload_tail) {
                Some(id) => {
                    snap.uploads.insert(id);
                }
                None => snap.problems.push(format!(
                    "{key}: not an upload key (uploads/<robot>/<seq>.json)"
                )),
            }
        }
        for key in self.list("acks")? {
            let Some(id) = key.strip_prefix("acks/").and_then(parse_upload_tail) else {
                snap.problems
                    .push(format!("{key}: not an ack key (acks/<robot>/<seq>.json)"));
                continue;
            };
            match self.manifest(&key, |a: &Ack| a.schema) {
                Ok((a, _)) if a.upload == id => {
                    snap.acks.insert(id, a);
                }
                Ok((a, _)) => snap.problems.push(format!(
                    "{key}: the ack answers upload {}, not {id}",
                    a.upload
                )),
                Err(e) => snap.problems.push(e.to_string()),
            }
        }
        Ok(snap)
    }

    /// Generation numbers published for `sensor`, ascending.
    pub fn generations(&self, sensor: &str) -> Result<Vec<u64>> {
        check_name("sensor", sensor)?;
        let folder = format!("generations/{sensor}");
        let mut out: Vec<u64> = self
            .list(&folder)?
            .iter()
            .filter_map(|k| {
                let file = k.strip_prefix(&folder)?.strip_prefix('/')?;
                parse_number(file.strip_suffix(".json")?)
            })
            .collect();
        out.sort_unstable();
        Ok(out)
    }

    /// Reads generation `n` of `sensor` and checks it against its key.
    pub fn generation(&self, sensor: &str, n: u64) -> Result<GenerationManifest> {
        check_name("sensor", sensor)?;
        let key = generation_key(sensor, n);
        let (g, _): (GenerationManifest, String) =
            self.manifest(&key, |g: &GenerationManifest| g.schema)?;
        if g.sensor != sensor || g.generation != n {
            return Err(self.bad_manifest(
                &key,
                format!(
                    "the manifest says generation {} of {}, but is stored as {n} of {sensor}",
                    g.generation, g.sensor
                ),
            ));
        }
        g.check()
            .map_err(|e| self.bad_manifest(&key, e.to_string()))?;
        Ok(g)
    }

    /// The newest generation of `sensor`, if any.
    pub fn latest_generation(&self, sensor: &str) -> Result<Option<GenerationManifest>> {
        match self.generations(sensor)?.last() {
            Some(&n) => self.generation(sensor, n).map(Some),
            None => Ok(None),
        }
    }

    /// Publishes a generation (write-once): a second writer of the same sensor and number with
    /// other content gets [`ExchangeError::AlreadyExists`]. The guide and fused-label blobs must
    /// already be stored ([`Exchange::put_blob`]); their presence and size are checked first.
    pub fn publish_generation(&self, g: &GenerationManifest) -> Result<Put> {
        g.check()?;
        let key = generation_key(&g.sensor, g.generation);
        for blob in [&g.guide, &g.fused_labels] {
            self.check_blob_present(blob)?;
        }
        let bytes = encode(g).map_err(|e| self.bad_manifest(&key, e.to_string()))?;
        self.put_once(&key, Bytes::from(bytes))
    }

    fn check_blob_present(&self, blob: &BlobRef) -> Result<()> {
        let key = blob_key(&blob.sha256);
        let path = self.path(&key);
        let result = self.retrying(|| {
            let path = &path;
            async move { self.store.head(path).await }
        });
        self.count(0, 0);
        let meta = result.map_err(|e| self.store_err("head", &key, e))?;
        if meta.size != blob.bytes {
            return Err(ExchangeError::SizeMismatch {
                url: self.url.clone(),
                key,
                expected: blob.bytes,
                actual: meta.size,
            });
        }
        Ok(())
    }

    /// The guide of generation `g`, checked against the manifest (size) and its name (SHA-256).
    pub fn guide(&self, g: &GenerationManifest, limit: u64) -> Result<Vec<u8>> {
        self.get_blob(&g.guide, limit)
    }
}

/// Whether a store failure may pass on a retry.
fn transient(e: &object_store::Error) -> bool {
    !matches!(
        e,
        object_store::Error::NotFound { .. }
            | object_store::Error::AlreadyExists { .. }
            | object_store::Error::Precondition { .. }
            | object_store::Error::NotModified { .. }
            | object_store::Error::InvalidPath { .. }
            | object_store::Error::NotSupported { .. }
            | object_store::Error::NotImplemented { .. }
            | object_store::Error::UnknownConfigurationKey { .. }
            | object_store::Error::PermissionDenied { .. }
            | object_store::Error::Unauthenticated { .. }
    )
}

/// Makes rustls's ring provider the process default (once; later calls find it installed), as the
/// cloud stores' HTTP client expects (see the `cloud-tls` feature). rustls marks it deprecated
/// because ring has no post-quantum key exchange: the TLS 1.2/1.3 suites it offers are the
/// classical ones every object store serves.
#[cfg(feature = "cloud-tls")]
#[allow(deprecated)]
fn install_tls_provider() {
    let _ = rustls::crypto::ring::default_provider().install_default();
}
