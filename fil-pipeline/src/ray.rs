//! The Ray executor of `fil run --executor ray --ray-address http://HOST:8265 --store URL`: each
//! stage the runner finds ready becomes one Ray job, submitted through Ray's Jobs REST API (plain
//! HTTP, no Python on the runner's side).
//!
//! For a stage, the runner stores its deps in the store by content hash and its [`Task`] (named
//! by the sha256 of its bytes: the stage's cache key), then:
//! - a result of that task already in the store (an earlier run, or another runner, finished it):
//!   nothing is submitted;
//! - otherwise `POST /api/jobs/` with the entrypoint `fil stage exec --store URL --task KEY`, the
//!   `submission_id` `fil-<stage>-<key>` (a resubmission of the same task is the same job: one
//!   still running is attached to; after a failed or stopped one comes `...-r2`, and so on), and
//!   `entrypoint_num_cpus` / `entrypoint_num_gpus` from the stage's `cpus` / `gpus` (1 CPU by
//!   default);
//! - `GET /api/jobs/{id}` until the job ends; its logs (`GET /api/jobs/{id}/logs`) and last job
//!   info go beside the lock, in `NAME.ray-logs/STAGE.log` and `STAGE.job.json`;
//! - on success the outs are downloaded, hashed as a local run hashes them, and must hash as the
//!   worker stored them; the lock records them exactly as a local run would. A failed or
//!   stopped job fails its stage, with its log's tail in the error.
//!
//! `RAY_AUTH_TOKEN` (or the file `RAY_AUTH_TOKEN_PATH` names) is sent as `Authorization: Bearer`.
//! When the runner is interrupted (Ctrl-C, SIGTERM), the jobs in flight are stopped
//! (`POST /api/jobs/{id}/stop`) before it exits; a second signal leaves at once.

use std::collections::BTreeMap;
use std::path::{Component, Path, PathBuf};
use std::time::{Duration, Instant};

use crate::error::{Context, Result};
use crate::{bail, err};
use serde_json::{json, Value};

use crate::exec::{shell_words, Failure, StageResult};
use crate::lock::{Hasher, StageLock};
use crate::progress::Reporter;
use crate::spec::Stage;
use crate::store::{Known, Store, Task, TaskResult, SCHEMA};

/// Lines of a failed job's log shown in the error.
const LOG_TAIL: usize = 20;
/// Most Ray jobs of one task (each failed or stopped one is followed by the next).
const MAX_ATTEMPTS: u32 = 100;
/// The end of the error of a job Ray does not know.
const NO_SUCH_JOB: &str = ": no such job";

/// What `fil run` needs to run stages on Ray.
#[derive(Debug, Clone)]
pub struct RayOptions {
    /// The dashboard's address, `http://HOST:8265`.
    pub address: String,
    /// The store URL (a plain path is made an absolute `file://` URL).
    pub store: String,
    /// The fil command the workers run (on their PATH, or a path there).
    pub worker_fil: String,
    /// A fil binary to send with every job instead (`--ray-upload-fil`): uploaded once per build
    /// as the job's `runtime_env` working_dir package, run there as `./fil`.
    pub upload_fil: Option<PathBuf>,
    /// Where the jobs' logs and info go.
    pub logs: PathBuf,
}

/// A connection to one Ray cluster and one store, shared by the runner's stage threads.
pub struct Ray {
    client: Client,
    store: Store,
    worker_fil: String,
    /// The working_dir package holding the uploaded fil (`gcs://_ray_pkg_<hash>.zip`), if any,
    /// and whether this runner uploaded it (or found it in the cluster).
    package: Option<(String, bool)>,
    logs: PathBuf,
    known: Known,
}

impl std::fmt::Debug for Ray {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ray")
            .field("address", &self.client.base)
            .field("store", &self.store.url())
            .finish()
    }
}

/// The store URL as every worker can open it: a plain path becomes an absolute `file://` URL.
fn absolute_store_url(url: &str) -> Result<String> {
    if url.contains("://") {
        return Ok(url.to_string());
    }
    std::fs::create_dir_all(url).with_context(|| format!("cannot create store folder {url}"))?;
    let abs = std::fs::canonicalize(url).with_context(|| format!("--store {url}"))?;
    url::Url::from_file_path(&abs)
        .map(|u| u.to_string())
        .map_err(|()| err!("--store {url}: cannot name {} as a URL", abs.display()))
}

impl Ray {
    /// Checks that the cluster answers (and accepts the token) and opens the store.
    pub fn connect(opts: &RayOptions) -> Result<Ray> {
        let client = Client::new(&opts.address)?;
        let reply = client.call("GET", "/api/version", None)?;
        if reply.status != 200 {
            bail!(
                "the Ray dashboard at {} answered GET /api/version with {}: {}",
                client.base,
                reply.status,
                first_line(&reply.body)
            );
        }
        let url = absolute_store_url(&opts.store)?;
        let store = Store::open(&url)?;
        let package = match &opts.upload_fil {
            Some(exe) => Some(client.upload_fil(exe)?),
            None => None,
        };
        Ok(Ray {
            client,
            store,
            worker_fil: opts.worker_fil.clone(),
            package,
            logs: opts.logs.clone(),
            known: Known::default(),
        })
    }

    /// The stage's task: its cache key's contents, with its deps stored.
    fn task(&self, stage: &Stage, entry: &StageLock, dir: &Path) -> Result<Task> {
        let mut climb = 0usize;
        for p in stage.deps.iter().chain(&stage.outs) {
            if Path::new(p).is_absolute() {
                bail!(
                    "{p}: an absolute dep or out cannot travel to a Ray worker (name it relative \
                     to the pipeline's folder)"
                );
            }
            let ups = Path::new(p)
                .components()
                .take_while(|c| matches!(c, Component::ParentDir))
                .count();
            climb = climb.max(ups);
        }
        let names: Vec<String> = if climb == 0 {
            Vec::new()
        } else {
            let abs = std::fs::canonicalize(dir)
                .with_context(|| format!("cannot resolve {}", dir.display()))?;
            let all: Vec<String> = abs
                .components()
                .filter_map(|c| match c {
                    Component::Normal(n) => Some(n.to_string_lossy().into_owned()),
                    _ => None,
                })
                .collect();
            if all.len() < climb {
                bail!("a dep or out climbs above the root folder with `..`");
            }
            all[all.len() - climb..].to_vec()
        };
        let mut deps = BTreeMap::new();
        for (rel, hash) in &entry.deps {
            let art = self
                .store
                .upload_as(dir, rel, hash, &self.known)
                .with_context(|| format!("storing dep {rel}"))?;
            deps.insert(rel.clone(), art);
        }
        Ok(Task {
            schema: SCHEMA,
            stage: stage.name.clone(),
            cmd: entry.cmd.clone(),
            params: entry.params.clone(),
            tool: entry.tool.clone(),
            deps,
            outs: stage.outs.clone(),
            dir: names,
        })
    }

    /// Submits the job (or attaches to the same task's job) and polls it until it ends; returns
    /// its last job info. An interrupted runner stops the job.
    fn submit_and_wait(
        &self,
        stage: &Stage,
        key: &str,
        base: &str,
        bar: &indicatif::ProgressBar,
        rep: &Reporter,
    ) -> Result<(String, Value)> {
        // An uploaded fil is unpacked in the job's working folder.
        let fil = match &self.package {
            Some(_) => "./fil".to_string(),
            None => self.worker_fil.clone(),
        };
        let entrypoint = shell_words(&[
            fil,
            "stage".into(),
            "exec".into(),
            "--store".into(),
            self.store.url().to_string(),
            "--task".into(),
            key.to_string(),
        ]);
        let mut body = json!({
            "entrypoint": entrypoint,
            "entrypoint_num_cpus": stage.cpus.unwrap_or(1.0),
            "metadata": { "fil_stage": stage.name, "fil_task": key },
            "runtime_env": match &self.package {
                Some((uri, _)) => json!({ "working_dir": uri }),
                None => json!({}),
            },
        });
        if let Some(g) = stage.gpus {
            body["entrypoint_num_gpus"] = json!(g);
        }
        let sid = self.start(base, key, &body, rep, &stage.name)?;
        let sid = sid.as_str();
        let t0 = Instant::now();
        let mut last = String::new();
        loop {
            if crate::exec::interrupted() {
                let _ = self
                    .client
                    .call("POST", &format!("/api/jobs/{sid}/stop"), None);
                bail!("interrupted: stopped Ray job {sid}");
            }
            let info = self.job(sid)?;
            let status = info["status"].as_str().unwrap_or("?");
            if matches!(status, "SUCCEEDED" | "FAILED" | "STOPPED") {
                return Ok((sid.to_string(), info));
            }
            if status != last {
                bar.set_message(format!("Ray job {sid}: {status}"));
                last = status.to_string();
            }
            let waited = t0.elapsed();
            std::thread::sleep(if waited < Duration::from_secs(3) {
                Duration::from_millis(50)
            } else if waited < Duration::from_secs(30) {
                Duration::from_millis(250)
            } else {
                Duration::from_secs(1)
            });
        }
    }

    /// Starts the task's job, or finds it: of the task's submission ids (`BASE`, then `BASE-r2`,
    /// `BASE-r3`, ...), the first that Ray does not know is submitted, unless an earlier one is
    /// still pending or running (attached to) or succeeded with its result stored. An id is
    /// never reused: a job that failed or was stopped keeps its id and its logs, and the
    /// supervisor of a stopped job, still ending, cannot mistake a new job for its own.
    fn start(
        &self,
        base: &str,
        key: &str,
        body: &Value,
        rep: &Reporter,
        name: &str,
    ) -> Result<String> {
        for attempt in 1..=MAX_ATTEMPTS {
            let sid = if attempt == 1 {
                base.to_string()
            } else {
                format!("{base}-r{attempt}")
            };
            match self.job_if_any(&sid)? {
                None => {
                    let mut body = body.clone();
                    body["submission_id"] = json!(sid);
                    let reply = self.client.call("POST", "/api/jobs/", Some(&body))?;
                    if reply.status == 200 {
                        return Ok(sid);
                    }
                    // Another runner submitted it between our look and our submission.
                    if reply.body.contains("already exists") {
                        return Ok(sid);
                    }
                    bail!(
                        "Ray refused job {sid} ({}): {}",
                        reply.status,
                        last_line(&reply.body)
                    );
                }
                Some(info) => match info["status"].as_str().unwrap_or("?") {
                    "PENDING" | "RUNNING" => {
                        rep.line(&format!("attached {name} to Ray job {sid}, still running"));
                        return Ok(sid);
                    }
                    "SUCCEEDED" if self.store.result(key)?.is_some() => return Ok(sid),
                    _ => {}
                },
            }
        }
        bail!("task {key} of {name} has had {MAX_ATTEMPTS} Ray jobs already (ids {base}-r*)")
    }

    /// Job `sid`'s info, or `None` where Ray knows no such job.
    fn job_if_any(&self, sid: &str) -> Result<Option<Value>> {
        match self.job(sid) {
            Ok(v) => Ok(Some(v)),
            Err(e) if e.to_string().ends_with(NO_SUCH_JOB) => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// Job `sid`'s info, retrying a few times over a dropped connection.
    fn job(&self, sid: &str) -> Result<Value> {
        let mut wait = Duration::from_millis(200);
        let mut tries = 0;
        loop {
            tries += 1;
            match self.client.call("GET", &format!("/api/jobs/{sid}"), None) {
                Ok(r) if r.status == 200 => {
                    return serde_json::from_str(&r.body)
                        .with_context(|| format!("Ray's info of job {sid} is not JSON"));
                }
                Ok(r) if r.status == 404 => bail!("Ray job {sid}{NO_SUCH_JOB}"),
                Ok(r) if tries >= 5 => bail!(
                    "cannot read Ray job {sid} ({}): {}",
                    r.status,
                    last_line(&r.body)
                ),
                Err(e) if tries >= 5 || e.to_string().contains("RAY_AUTH_TOKEN") => return Err(e),
                _ => {
                    std::thread::sleep(wait);
                    wait *= 2;
                }
            }
        }
    }

    /// Writes `STAGE.timing.json` beside the job's logs: the stage's time as the runner saw it
    /// (its deps stored, the job submitted and polled, its outs fetched and hashed) and as the
    /// worker timed its command, and the bytes its deps and outs moved through the store
    /// (`fil bench executor` reads these).
    fn save_timing(
        &self,
        stage: &Stage,
        sid: &str,
        info: &Value,
        task: &Task,
        result: &TaskResult,
        took: Duration,
    ) {
        // The node the job's entrypoint ran on, as Ray's job info names it.
        let node = result
            .ray_node_id
            .clone()
            .or_else(|| info["driver_node_id"].as_str().map(str::to_string));
        let timing = json!({
            "stage": stage.name,
            "job": sid,
            "runner_s": took.as_secs_f64(),
            "stage_s": result.wall_s,
            "ray_node_id": node,
            "dep_bytes": task.deps.values().map(|a| a.bytes()).sum::<u64>(),
            "out_bytes": result.outs.values().map(|a| a.bytes()).sum::<u64>(),
        });
        if std::fs::create_dir_all(&self.logs).is_ok() {
            let _ = fil_formats::atomic::write_bytes_atomic(
                &self
                    .logs
                    .join(format!("{}.timing.json", file_name(&stage.name))),
                format!("{timing:#}\n").as_bytes(),
            );
        }
    }

    /// Writes the job's logs and info beside the lock; returns the logs ("" when unreadable).
    fn save_logs(&self, stage: &Stage, sid: &str, info: &Value) -> String {
        let logs = self
            .client
            .call("GET", &format!("/api/jobs/{sid}/logs"), None)
            .ok()
            .filter(|r| r.status == 200)
            .and_then(|r| serde_json::from_str::<Value>(&r.body).ok())
            .and_then(|v| v["logs"].as_str().map(str::to_string))
            .unwrap_or_default();
        let name = file_name(&stage.name);
        // The logs are a record, not an artifact: a folder that cannot be written is no error.
        if std::fs::create_dir_all(&self.logs).is_ok() {
            let _ = fil_formats::atomic::write_bytes_atomic(
                &self.logs.join(format!("{name}.log")),
                logs.as_bytes(),
            );
            if let Ok(text) = serde_json::to_string_pretty(info) {
                let _ = fil_formats::atomic::write_bytes_atomic(
                    &self.logs.join(format!("{name}.job.json")),
                    format!("{text}\n").as_bytes(),
                );
            }
        }
        logs
    }

    /// Downloads the result's outs into `dir` and hashes them as a local run does; each must hash
    /// as the worker stored it. The stage's stdout is passed on.
    fn install(
        &self,
        stage: &Stage,
        result: &TaskResult,
        dir: &Path,
        hasher: &Hasher,
        rep: &Reporter,
    ) -> Result<BTreeMap<String, String>> {
        let mut outs = BTreeMap::new();
        for out in &stage.outs {
            let art = result
                .outs
                .get(out)
                .ok_or_else(|| err!("the stored result of {} lacks out {out}", stage.name))?;
            self.store
                .download(art, &dir.join(out), &self.known)
                .with_context(|| format!("fetching out {out}"))?;
            match hasher.hash(out)? {
                Some(h) if h == art.sha256() => {
                    outs.insert(out.clone(), h);
                }
                other => bail!(
                    "out {out} hashes to {} after its download, the worker stored {}",
                    other.unwrap_or_else(|| "nothing".into()),
                    art.sha256()
                ),
            }
        }
        let stdout = self.store.get_bytes(&result.stdout, &self.known)?;
        for line in stdout.split_inclusive(|&b| b == b'\n') {
            rep.stdout(line);
        }
        Ok(outs)
    }
}

/// A stage's name as the name of its files in the logs folder.
fn file_name(stage: &str) -> String {
    stage
        .chars()
        .map(|c| if c == '/' { '_' } else { c })
        .collect()
}

/// The Ray job of a task: `fil-<stage>-<key>`, the stage's name in the characters Ray's log
/// files allow, and 32 hex digits of the task's key.
pub fn submission_id(stage: &str, key: &str) -> String {
    let name: String = stage
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .take(60)
        .collect();
    format!("fil-{name}-{}", &key[..key.len().min(32)])
}

fn first_line(s: &str) -> &str {
    s.lines()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("")
        .trim()
}

fn last_line(s: &str) -> &str {
    s.lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("")
        .trim()
}

/// An answer of the dashboard.
struct Reply {
    status: u16,
    body: String,
}

impl crate::exec::Remote for Ray {
    /// The Ray version the cluster reports, for the runner's first line.
    fn describe(&self) -> String {
        let version = self
            .client
            .call("GET", "/api/version", None)
            .ok()
            .and_then(|r| serde_json::from_str::<Value>(&r.body).ok())
            .and_then(|v| v["ray_version"].as_str().map(str::to_string))
            .unwrap_or_else(|| "?".into());
        let fil = match &self.package {
            Some((uri, true)) => format!(", fil sent as {uri} (uploaded now)"),
            Some((uri, false)) => format!(", fil sent as {uri} (already in the cluster)"),
            None => String::new(),
        };
        format!(
            "Ray {version} at {}, store {}{fil}",
            self.client.base,
            self.store.url()
        )
    }

    /// Runs `stage` as a Ray job (or takes its stored result) and installs its outs under `dir`;
    /// `entry` is its lock entry so far (the deps' hashes it is about to run with).
    fn run_stage(
        &self,
        stage: &Stage,
        entry: &StageLock,
        dir: &Path,
        hasher: &Hasher,
        rep: &Reporter,
    ) -> StageResult {
        let fail = |e: crate::PipelineError| Failure {
            what: format!("{e:#}"),
            stderr_tail: Vec::new(),
        };
        let t0 = Instant::now();
        let task = self.task(stage, entry, dir).map_err(fail)?;
        let key = self.store.put_task(&task).map_err(fail)?;
        if let Some(result) = self.store.result(&key).map_err(fail)? {
            rep.line(&format!(
                "stored   {}: a result of this task is in the store (not resubmitted)",
                stage.name
            ));
            return self.install(stage, &result, dir, hasher, rep).map_err(fail);
        }
        let base = submission_id(&stage.name, &key);
        let bar = rep.spinner(&stage.name);
        let ended = self.submit_and_wait(stage, &key, &base, &bar, rep);
        bar.finish_and_clear();
        let (sid, info) = ended.map_err(fail)?;
        let logs = self.save_logs(stage, &sid, &info);
        let status = info["status"].as_str().unwrap_or("?").to_string();
        if status == "SUCCEEDED" {
            let result = self
                .store
                .result(&key)
                .map_err(fail)?
                .ok_or_else(|| {
                    err!(
                        "Ray job {sid} succeeded but stored no result of task {key} in {}",
                        self.store.url()
                    )
                })
                .map_err(fail)?;
            let outs = self
                .install(stage, &result, dir, hasher, rep)
                .map_err(fail)?;
            self.save_timing(stage, &sid, &info, &task, &result, t0.elapsed());
            return Ok(outs);
        }
        let message = info["message"].as_str().unwrap_or("").trim().to_string();
        let mut what = format!("Ray job {sid} {status}");
        if let Some(code) = info["driver_exit_code"].as_i64() {
            what.push_str(&format!(" (exit status {code})"));
        }
        if !message.is_empty() {
            what.push_str(&format!(": {}", first_line(&message)));
        }
        let tail: Vec<String> = logs
            .lines()
            .filter(|l| !l.trim().is_empty())
            .map(str::to_string)
            .collect();
        let tail = tail[tail.len().saturating_sub(LOG_TAIL)..].to_vec();
        Err(Failure {
            what,
            stderr_tail: tail,
        })
    }
}

/// The Jobs API's HTTP client: the dashboard's base URL and the token, if any.
struct Client {
    base: String,
    token: Option<String>,
    #[cfg(feature = "ray")]
    http: reqwest::Client,
}

/// The token to send: `RAY_AUTH_TOKEN`, else the contents of the file `RAY_AUTH_TOKEN_PATH`.
fn token() -> Result<Option<String>> {
    if let Ok(t) = std::env::var("RAY_AUTH_TOKEN") {
        let t = t.trim().to_string();
        if !t.is_empty() {
            return Ok(Some(t));
        }
    }
    if let Ok(path) = std::env::var("RAY_AUTH_TOKEN_PATH") {
        let t = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read RAY_AUTH_TOKEN_PATH={path}"))?;
        let t = t.trim().to_string();
        if !t.is_empty() {
            return Ok(Some(t));
        }
    }
    Ok(None)
}

const TOKEN_HINT: &str = "set RAY_AUTH_TOKEN to the cluster's token (`ray get-auth-token` on \
                          the head node prints it), or RAY_AUTH_TOKEN_PATH to a file holding it";

impl Client {
    fn new(address: &str) -> Result<Client> {
        let base = address.trim_end_matches('/').to_string();
        if !(base.starts_with("http://") || base.starts_with("https://")) {
            bail!(
                "--ray-address {address}: expected the dashboard's URL, http://HOST:8265 \
                 (`ray start --head` prints it)"
            );
        }
        // reqwest's rustls (the cloud stores') has no crypto provider of its own: ring, as
        // fil-exchange installs it.
        #[cfg(all(feature = "ray", feature = "cloud-stores"))]
        #[allow(deprecated)]
        let _ = rustls::crypto::ring::default_provider().install_default();
        Ok(Client {
            base,
            token: token()?,
            #[cfg(feature = "ray")]
            http: reqwest::Client::builder()
                .connect_timeout(Duration::from_secs(10))
                .timeout(Duration::from_secs(120))
                .build()
                .context("cannot build the HTTP client")?,
        })
    }

    /// `METHOD base+path` with a JSON body; 401 and 403 are errors that say how to set the token.
    fn call(&self, method: &str, path: &str, body: Option<&Value>) -> Result<Reply> {
        let body = match body {
            Some(b) => Some((
                "application/json",
                serde_json::to_vec(b).context("cannot encode a request")?,
            )),
            None => None,
        };
        self.call_raw(method, path, body)
    }

    /// [`Client::call`] with a body of the given content type.
    fn call_raw(
        &self,
        method: &str,
        path: &str,
        body: Option<(&'static str, Vec<u8>)>,
    ) -> Result<Reply> {
        let reply = self.send(method, path, body)?;
        match reply.status {
            401 => bail!(
                "the Ray cluster at {} requires a token (401 Unauthorized{}): {TOKEN_HINT}",
                self.base,
                if self.token.is_some() {
                    ", although one was sent"
                } else {
                    ", and none was sent"
                }
            ),
            403 => bail!(
                "the Ray cluster at {} refused the token sent (403 Forbidden): {TOKEN_HINT}",
                self.base
            ),
            _ => Ok(reply),
        }
    }

    /// Uploads the fil binary `exe` as `fil` (mode 755) in a working_dir package in the cluster's
    /// GCS (`PUT /api/packages/gcs/NAME`, as Ray's own job SDK uploads a working_dir), unless a
    /// package of the same binary is there already (`GET` answers 200). Returns its URI,
    /// `gcs://_ray_pkg_<hash>.zip` (the first 32 hex digits of the binary's sha256), and whether
    /// it was uploaded now.
    fn upload_fil(&self, exe: &Path) -> Result<(String, bool)> {
        let sha = fil_formats::file_sha256(exe)
            .with_context(|| format!("--ray-upload-fil: cannot hash {}", exe.display()))?;
        let name = format!("_ray_pkg_{}.zip", &sha[..32]);
        let path = format!("/api/packages/gcs/{name}");
        let uri = format!("gcs://{name}");
        let there = self.call("GET", &path, None)?;
        match there.status {
            200 => return Ok((uri, false)),
            404 => {}
            s => bail!(
                "the Ray dashboard at {} answered GET {path} with {s}: {}",
                self.base,
                first_line(&there.body)
            ),
        }
        let binary = std::fs::read(exe)
            .with_context(|| format!("--ray-upload-fil: cannot read {}", exe.display()))?;
        let package = fil_package(&binary)?;
        let put = self.call_raw("PUT", &path, Some(("application/zip", package)))?;
        if put.status != 200 {
            bail!(
                "the Ray dashboard at {} refused the fil package {uri} ({}): {}{}",
                self.base,
                put.status,
                first_line(&put.body),
                if put.status == 413 {
                    " (a stripped fil is smaller; or put fil on the workers and pass --ray-fil)"
                } else {
                    ""
                }
            );
        }
        Ok((uri, true))
    }

    #[cfg(feature = "ray")]
    fn send(
        &self,
        method: &str,
        path: &str,
        body: Option<(&'static str, Vec<u8>)>,
    ) -> Result<Reply> {
        let url = format!("{}{path}", self.base);
        let method = reqwest::Method::from_bytes(method.as_bytes())
            .map_err(|e| err!("HTTP method {method}: {e}"))?;
        let mut req = self.http.request(method.clone(), &url);
        if let Some(t) = &self.token {
            req = req.header("Authorization", format!("Bearer {t}"));
        }
        if let Some((kind, bytes)) = body {
            req = req.header("Content-Type", kind).body(bytes);
        }
        let got = crate::store::block_on(async move {
            let resp = req.send().await?;
            let status = resp.status().as_u16();
            let bytes = resp.bytes().await?;
            Ok::<_, reqwest::Error>((status, bytes.to_vec()))
        })?;
        let (status, bytes) = got.map_err(|e| {
            err!(
                "cannot reach the Ray dashboard at {} ({method} {path}): {e} (is the cluster up? \
                 `ray start --head` prints its address)",
                self.base
            )
        })?;
        Ok(Reply {
            status,
            body: String::from_utf8_lossy(&bytes).into_owned(),
        })
    }

    #[cfg(not(feature = "ray"))]
    fn send(
        &self,
        _method: &str,
        _path: &str,
        _body: Option<(&'static str, Vec<u8>)>,
    ) -> Result<Reply> {
        bail!("this fil was built without Ray support (rebuild with fil-cli's default features)")
    }
}

/// A zip archive of one entry, `fil`: `binary`, deflated (Ray's dashboard refuses request bodies
/// over 100 MiB; a binary with line tables deflates to about a quarter), with mode 755 (which
/// Ray's unpacking keeps) and a fixed timestamp.
#[cfg(feature = "ray")]
fn fil_package(binary: &[u8]) -> Result<Vec<u8>> {
    use std::io::Write;
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .unix_permissions(0o755)
        .last_modified_time(zip::DateTime::default())
        .large_file(binary.len() >= u32::MAX as usize);
    let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::with_capacity(binary.len() + 256)));
    w.start_file("fil", opts)
        .map_err(|e| err!("cannot package fil: {e}"))?;
    w.write_all(binary)?;
    let out = w.finish().map_err(|e| err!("cannot package fil: {e}"))?;
    Ok(out.into_inner())
}

#[cfg(not(feature = "ray"))]
fn fil_package(_binary: &[u8]) -> Result<Vec<u8>> {
    bail!("this fil was built without Ray support (rebuild with fil-cli's default features)")
}

#[cfg(test)]
mod tests {
    #[cfg(feature = "ray")]
    #[test]
    fn the_fil_package_holds_one_executable_fil() {
        let binary: Vec<u8> = (0..70_000u32).map(|i| (i * 31 % 251) as u8).collect();
        let zip = fil_package(&binary).unwrap();
        assert_eq!(
            zip,
            fil_package(&binary).unwrap(),
            "the same binary, the same package"
        );
        let mut archive = zip::ZipArchive::new(std::io::Cursor::new(zip)).unwrap();
        assert_eq!(archive.len(), 1);
        let mut f = archive.by_index(0).unwrap();
        assert_eq!(f.name().unwrap(), "fil");
        assert_eq!(f.unix_mode().map(|m| m & 0o777), Some(0o755));
        let mut back = Vec::new();
        std::io::Read::read_to_end(&mut f, &mut back).unwrap();
        assert_eq!(back, binary);
    }

    use super::*;

    #[test]
    fn submission_ids_are_the_tasks_and_safe_for_ray() {
        let key = "ab".repeat(32);
        let id = submission_id("train@sensor=rgb,ts=0", &key);
        assert_eq!(id, format!("fil-train_sensor_rgb_ts_0-{}", &key[..32]));
        assert_eq!(id, submission_id("train@sensor=rgb,ts=0", &key));
        assert_ne!(id, submission_id("train@sensor=rgb,ts=0", &"cd".repeat(32)));
    }

    #[test]
    fn a_ray_address_must_be_a_url() {
        assert!(Client::new("127.0.0.1:8265").is_err());
        assert_eq!(
            Client::new("http://127.0.0.1:8265/").unwrap().base,
            "http://127.0.0.1:8265"
        );
    }
}
