//! `fil run --executor ray` (issue 32): a small pipeline of real fil stages (record, render,
//! train-local, export-weights), a folder out and two stages that overlap, run through a local
//! two-node Ray cluster on a `file://` store (and on S3 where `scripts/with_s3.sh` runs too):
//! the same artifacts and lock as a local run, byte for byte, the jobs spread over both nodes, a
//! rerun served from the store's results without a job, a failing stage failing with its job's
//! log, a job stopped from outside, an interrupted runner stopping its job, and a runner killed
//! with SIGKILL whose rerun attaches to the job still running, the runner's own fil sent with the
//! jobs (`--ray-upload-fil`), and `fil bench executor`'s per-stage overhead. Also, without a cluster: the
//! token sent as `Authorization: Bearer`, and 401/403 answered with how to set it.
//!
//! The cluster comes from `scripts/with_ray.sh` (`FIL_RAY_ADDRESS`); without one these tests
//! pass with a note, unless `FIL_REQUIRE_RAY` is set (CI), where that is a failure.

use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use crate::common::{scratch, Scratch};
use serde_json::Value;

/// The Ray tests share a two-CPU cluster: one at a time, so each sees both nodes free.
static CLUSTER: Mutex<()> = Mutex::new(());

/// The dashboard's URL, or `None` (with a note) where no cluster runs; panics where one is
/// required.
fn ray_address() -> Option<String> {
    match std::env::var("FIL_RAY_ADDRESS") {
        Ok(a) if !a.is_empty() => Some(a),
        _ if std::env::var_os("FIL_REQUIRE_RAY").is_some() => {
            panic!(
                "FIL_REQUIRE_RAY is set but FIL_RAY_ADDRESS is not (run under scripts/with_ray.sh)"
            )
        }
        _ => {
            eprintln!(
                "Ray test not run: FIL_RAY_ADDRESS is not set (run it under scripts/with_ray.sh)"
            );
            None
        }
    }
}

const FIL: &str = env!("CARGO_BIN_EXE_fil");

/// The pipeline: paths climb out of its folder (`../out`), as the repository's pipelines do.
const PIPELINE: &str = r#"
[params]
out = "../out"
worlds = ["1", "2"]

[stages.record]
matrix = { w = "${worlds}" }
cmd = ["${fil}", "record", "--style", "town", "--seed", "${w}", "--duration", "6", "-o", "${out}/w${w}.mcap"]
deps = ["nap1.txt", "nap2.txt"]
outs = ["${out}/w${w}.mcap"]

[stages.render]
cmd = ["${fil}", "render", "${out}/w${worlds}.mcap", "--sensors", "rgb", "--size", "32x64", "--seed", "0", "-o", "${out}/rgb.parquet"]
deps = ["${out}/w${worlds}.mcap"]
outs = ["${out}/rgb.parquet"]

[stages.train]
cmd = ["${fil}", "train-local", "--data", "${out}/rgb.parquet", "--sensor", "rgb", "--epochs", "1", "--batch-size", "16", "--seed", "0", "--threads", "1", "-o", "${out}/private.safetensors"]
deps = ["${out}/rgb.parquet"]
outs = ["${out}/private.safetensors", "${out}/private.log.parquet"]

[stages.export]
cmd = ["${fil}", "export-weights", "${out}/private.safetensors", "-o", "${out}/upload.safetensors"]
deps = ["${out}/private.safetensors"]
outs = ["${out}/upload.safetensors"]

[stages.bundle]
cmd = ["sh", "-c", "mkdir -p ${out}/bundle/models/empty && cp ${out}/upload.safetensors ${out}/bundle/models/ && echo done > ${out}/bundle/NOTE"]
deps = ["${out}/upload.safetensors"]
outs = ["${out}/bundle"]

# First of all (the records wait for them), side by side: one job on each node.
[stages.nap]
matrix = { i = ["1", "2"] }
cmd = ["sh", "-c", "sleep 3; echo nap ${i} > nap${i}.txt"]
outs = ["nap${i}.txt"]
cpus = 1
"#;

/// `fil ARGS` in `dir`, its output.
fn fil(dir: &Path, args: &[&str]) -> Output {
    Command::new(FIL)
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap_or_else(|e| panic!("cannot spawn fil: {e}"))
}

fn text(out: &Output) -> String {
    format!(
        "status {}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// A folder holding `p/pipe.toml` with `pipeline`.
fn project(name: &str, pipeline: &str) -> Scratch {
    let d = scratch(name);
    std::fs::create_dir_all(d.join("p")).unwrap();
    std::fs::write(d.join("p/pipe.toml"), pipeline).unwrap();
    d
}

/// `fil run p/pipe.toml -j 2 --executor ray ...` in `dir`.
fn ray_args<'a>(address: &'a str, store: &'a str) -> Vec<&'a str> {
    vec![
        "run",
        "p/pipe.toml",
        "-j",
        "2",
        "--executor",
        "ray",
        "--ray-address",
        address,
        "--store",
        store,
        "--ray-fil",
        FIL,
    ]
}

/// Every file under `dir`, by relative path, with its bytes (training logs left out: their
/// `wall_s` column is a measurement, the one documented exception).
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, acc: &mut BTreeMap<String, Vec<u8>>) {
        let mut entries: Vec<_> = std::fs::read_dir(dir)
            .unwrap_or_else(|e| panic!("listing {}: {e}", dir.display()))
            .map(|e| e.unwrap().path())
            .collect();
        entries.sort();
        for p in entries {
            let rel = p.strip_prefix(root).unwrap().display().to_string();
            if p.is_dir() {
                acc.insert(format!("{rel}/"), Vec::new());
                walk(root, &p, acc);
            } else if !rel.ends_with(".log.parquet") {
                acc.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    let mut acc = BTreeMap::new();
    walk(dir, dir, &mut acc);
    acc
}

/// The lock, with the hashes of training logs blanked (see [`files`]).
fn lock(dir: &Path) -> Value {
    let path = dir.join("p/pipe.lock");
    let mut v: Value = serde_json::from_str(
        &std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
    )
    .unwrap();
    for stage in v["stages"].as_object_mut().unwrap().values_mut() {
        for (out, hash) in stage["outs"].as_object_mut().unwrap() {
            if out.ends_with(".log.parquet") {
                *hash = Value::String("(a measurement)".into());
            }
        }
    }
    v
}

/// The artifacts a run leaves: the outs' folder, the stages' own files, and the lock.
fn artifacts(dir: &Path) -> (BTreeMap<String, Vec<u8>>, Vec<Vec<u8>>, Value) {
    let naps = ["p/nap1.txt", "p/nap2.txt"]
        .iter()
        .map(|f| std::fs::read(dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}")))
        .collect();
    (files(&dir.join("out")), naps, lock(dir))
}

/// A minimal HTTP/1.1 request (`Connection: close`): (status, body).
fn http(method: &str, url: &str, body: Option<&str>) -> (u16, String) {
    let rest = url.strip_prefix("http://").expect("an http:// URL");
    let (host, path) = rest
        .split_once('/')
        .map_or((rest, "/".to_string()), |(h, p)| (h, format!("/{p}")));
    let mut s = TcpStream::connect(host).unwrap_or_else(|e| panic!("connecting {host}: {e}"));
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let body = body.unwrap_or("");
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let raw = String::from_utf8_lossy(&raw).into_owned();
    let (head, body) = raw.split_once("\r\n\r\n").unwrap_or((&raw, ""));
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    // aiohttp answers with a Content-Length; a chunked body is not expected here.
    (status, body.to_string())
}

/// The cluster's jobs of stage `stage` (by the runner's metadata) on store `store`.
fn jobs_of(address: &str, stage: &str, store: &str) -> Vec<Value> {
    let (status, body) = http("GET", &format!("{address}/api/jobs/"), None);
    assert_eq!(status, 200, "{body}");
    let all: Vec<Value> = serde_json::from_str(&body).unwrap();
    let arg = format!("--store {store} ");
    all.into_iter()
        .filter(|j| {
            j["metadata"]["fil_stage"] == stage
                && j["entrypoint"].as_str().is_some_and(|e| e.contains(&arg))
        })
        .collect()
}

/// Waits until a job of `stage` on `store` runs; returns its submission id.
fn running_job(address: &str, stage: &str, store: &str) -> String {
    let t0 = Instant::now();
    loop {
        if let Some(j) = jobs_of(address, stage, store)
            .iter()
            .find(|j| j["status"] == "RUNNING")
        {
            return j["submission_id"].as_str().unwrap().to_string();
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no job of {stage} started running"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn job_status(address: &str, sid: &str) -> String {
    let (status, body) = http("GET", &format!("{address}/api/jobs/{sid}"), None);
    assert_eq!(status, 200, "{body}");
    let v: Value = serde_json::from_str(&body).unwrap();
    v["status"].as_str().unwrap_or("?").to_string()
}

/// Waits for job `sid` to reach `want`.
fn wait_status(address: &str, sid: &str, want: &str) {
    let t0 = Instant::now();
    loop {
        let s = job_status(address, sid);
        if s == want {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "job {sid} is {s}, not {want}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The pipeline through Ray on `store` gives what a local run gives; both nodes ran jobs; a
/// rerun with the outs and lock gone is served from the store without a job.
fn same_bytes_as_local(address: &str, store: &str, tag: &str) {
    let local = project(&format!("ray-{tag}-local"), PIPELINE);
    let out = fil(&local, &["run", "p/pipe.toml", "-j", "2"]);
    assert!(out.status.success(), "local run: {}", text(&out));
    let want = artifacts(&local);

    let remote = project(&format!("ray-{tag}-remote"), PIPELINE);
    let out = fil(&remote, &ray_args(address, store));
    let log = text(&out);
    assert!(out.status.success(), "Ray run: {log}");
    assert!(log.contains("8 ran"), "{log}");
    let got = artifacts(&remote);
    assert_eq!(
        got.0.keys().collect::<Vec<_>>(),
        want.0.keys().collect::<Vec<_>>()
    );
    for (path, bytes) in &want.0 {
        assert!(got.0[path] == *bytes, "{path} differs from the local run's");
    }
    assert_eq!(got.1, want.1, "the nap stages' files differ");
    assert_eq!(got.2, want.2, "the lock differs from the local run's");
    // The training log is there too, with the lock's hash of it.
    assert!(remote.join("out/private.log.parquet").is_file());

    // Job info, kept beside the lock: the jobs ran on both nodes.
    let logs = remote.join("p/pipe.ray-logs");
    let mut nodes = BTreeSet::new();
    for entry in std::fs::read_dir(&logs).unwrap() {
        let p = entry.unwrap().path();
        if p.to_string_lossy().ends_with(".job.json") {
            let info: Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
            assert_eq!(info["status"], "SUCCEEDED", "{}", p.display());
            nodes.insert(info["driver_node_id"].as_str().unwrap().to_string());
        }
    }
    assert_eq!(
        nodes.len(),
        2,
        "the jobs ran on {nodes:?}, not on both nodes"
    );
    let record_log = std::fs::read_to_string(logs.join("record@w=1.log")).unwrap();
    assert!(record_log.contains("fil stage exec"), "{record_log}");

    // A rerun from nothing but the store: every stage's result is found, no job is submitted.
    let before = jobs_of(address, "render", store).len();
    std::fs::remove_dir_all(remote.join("out")).unwrap();
    for f in ["p/pipe.lock", "p/pipe.hashes", "p/nap1.txt"] {
        std::fs::remove_file(remote.join(f)).unwrap();
    }
    let out = fil(&remote, &ray_args(address, store));
    let log = text(&out);
    assert!(out.status.success(), "rerun: {log}");
    assert_eq!(
        log.matches("a result of this task is in the store").count(),
        8,
        "{log}"
    );
    assert_eq!(
        jobs_of(address, "render", store).len(),
        before,
        "the rerun submitted a job"
    );
    let again = artifacts(&remote);
    assert!(again.0 == want.0 && again.1 == want.1 && again.2 == want.2);
    // And a third run finds everything up to date, as a local one would.
    let out = fil(&remote, &ray_args(address, store));
    assert!(text(&out).contains("8 up to date"), "{}", text(&out));
}

#[test]
fn the_pipeline_through_ray_gives_the_local_bytes_on_file_stores() {
    let Some(address) = ray_address() else { return };
    let _one = CLUSTER.lock().unwrap_or_else(|p| p.into_inner());
    let store = scratch("ray-file-store");
    let url = format!("file://{}", store.display());
    same_bytes_as_local(&address, &url, "file");
}

/// `--ray-upload-fil`: the runner sends its own binary as the jobs' working_dir package (uploaded
/// once, found by the next run), the workers run it as `./fil`, and the artifacts and lock are a
/// local run's.
#[test]
fn an_uploaded_fil_runs_the_stages_and_is_sent_once() {
    let Some(address) = ray_address() else { return };
    let _one = CLUSTER.lock().unwrap_or_else(|p| p.into_inner());
    let local = project("ray-up-local", PIPELINE);
    let out = fil(&local, &["run", "p/pipe.toml", "-j", "2"]);
    assert!(out.status.success(), "local run: {}", text(&out));
    let want = artifacts(&local);
    let upload_args = |url: &str| -> Vec<String> {
        let mut a: Vec<String> = ray_args(&address, url)
            .iter()
            .map(|s| s.to_string())
            .collect();
        let at = a.iter().position(|x| x == "--ray-fil").unwrap();
        a.drain(at..at + 2);
        a.push("--ray-upload-fil".into());
        a
    };
    let mut sent = Vec::new();
    for tag in ["a", "b"] {
        let store = scratch(&format!("ray-up-store-{tag}"));
        let url = format!("file://{}", store.display());
        let remote = project(&format!("ray-up-remote-{tag}"), PIPELINE);
        let args = upload_args(&url);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = fil(&remote, &args);
        let log = text(&out);
        assert!(out.status.success(), "Ray run: {log}");
        assert!(log.contains("8 ran"), "{log}");
        let line = log
            .lines()
            .find(|l| l.contains("fil sent as gcs://_ray_pkg_"))
            .unwrap_or_else(|| panic!("no package named: {log}"))
            .to_string();
        sent.push(line);
        let got = artifacts(&remote);
        assert!(got.0 == want.0, "the artifacts differ from the local run's");
        assert_eq!(got.1, want.1, "the nap stages' files differ");
        assert_eq!(got.2, want.2, "the lock differs from the local run's");
        let jobs = jobs_of(&address, "render", &url);
        assert!(!jobs.is_empty(), "no render job on {url}");
        for j in &jobs {
            let e = j["entrypoint"].as_str().unwrap_or_default();
            assert!(e.starts_with("./fil stage exec"), "{e}");
            let wd = j["runtime_env"]["working_dir"].as_str().unwrap_or_default();
            assert!(wd.starts_with("gcs://_ray_pkg_"), "{j}");
        }
    }
    // The second run finds the first one's package in the cluster and sends nothing.
    assert!(sent[1].contains("(already in the cluster)"), "{}", sent[1]);
}

#[test]
fn the_pipeline_through_ray_gives_the_local_bytes_on_s3() {
    let Some(address) = ray_address() else { return };
    let Some(s3) = crate::common::stores::Cloud::S3.store() else {
        return;
    };
    let _one = CLUSTER.lock().unwrap_or_else(|p| p.into_inner());
    same_bytes_as_local(&address, &s3.fresh("ray"), "s3");
}

#[test]
fn a_failing_stage_fails_with_its_jobs_log_and_blocks_its_dependants() {
    let Some(address) = ray_address() else { return };
    let _one = CLUSTER.lock().unwrap_or_else(|p| p.into_inner());
    let d = project(
        "ray-fail",
        r#"
[stages.bad]
cmd = ["sh", "-c", "echo the stage says boom >&2; exit 3"]
outs = ["bad.txt"]
[stages.after]
cmd = ["sh", "-c", "cat bad.txt > after.txt"]
deps = ["bad.txt"]
outs = ["after.txt"]
[stages.good]
cmd = ["sh", "-c", "echo ok > good.txt"]
outs = ["good.txt"]
"#,
    );
    let store = format!("file://{}", d.join("store").display());
    let out = fil(&d, &ray_args(&address, &store));
    let log = text(&out);
    assert!(!out.status.success(), "{log}");
    assert!(log.contains("FAILED   bad"), "{log}");
    assert!(log.contains("FAILED (exit status 3)"), "{log}");
    assert!(
        log.contains("the stage says boom"),
        "the job's log tail: {log}"
    );
    assert!(log.contains("blocked  after"), "{log}");
    assert!(log.contains("1 ran"), "{log}");
    assert!(d.join("p/good.txt").is_file() && !d.join("p/after.txt").exists());
    let lock: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("p/pipe.lock")).unwrap()).unwrap();
    assert!(lock["stages"].get("bad").is_none(), "{lock}");
}

/// A pipeline of one slow stage; `tag` makes its task one test's own.
fn slow(tag: &str) -> String {
    format!(
        r#"
[stages.slow]
cmd = ["sh", "-c", "sleep 6; echo {tag} > slow.txt"]
outs = ["slow.txt"]
"#
    )
}

#[test]
fn a_job_stopped_from_outside_fails_its_stage_and_an_interrupt_stops_the_job() {
    let Some(address) = ray_address() else { return };
    let _one = CLUSTER.lock().unwrap_or_else(|p| p.into_inner());
    let d = project("ray-stop", &slow("stop"));
    let store = format!("file://{}", d.join("store").display());
    let args = ray_args(&address, &store);

    // Stopped from outside (`ray job stop`, here its REST call).
    let child = Command::new(FIL)
        .args(&args)
        .current_dir(&d)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let sid = running_job(&address, "slow", &store);
    let (status, body) = http("POST", &format!("{address}/api/jobs/{sid}/stop"), None);
    assert_eq!(status, 200, "{body}");
    let out = child.wait_with_output().unwrap();
    let log = text(&out);
    assert!(!out.status.success(), "{log}");
    assert!(log.contains(&format!("Ray job {sid} STOPPED")), "{log}");

    // The same task again: a new job (the stopped one keeps its id and log); SIGINT to the
    // runner stops it.
    let child = Command::new(FIL)
        .args(&args)
        .current_dir(&d)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let again = running_job(&address, "slow", &store);
    assert_eq!(
        again,
        format!("{sid}-r2"),
        "the task's second submission id"
    );
    // SAFETY: kill(2) on our own child's pid.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGINT);
    }
    let out = child.wait_with_output().unwrap();
    let log = text(&out);
    assert_eq!(out.status.code(), Some(130), "{log}");
    assert!(log.contains("interrupted"), "{log}");
    wait_status(&address, &again, "STOPPED");
    assert_eq!(job_status(&address, &sid), "STOPPED");
    assert!(!d.join("p/slow.txt").exists());
}

#[test]
fn a_runner_killed_mid_run_is_rerun_onto_the_job_still_running() {
    let Some(address) = ray_address() else { return };
    let _one = CLUSTER.lock().unwrap_or_else(|p| p.into_inner());
    let d = project("ray-kill", &slow("kill"));
    let store = format!("file://{}", d.join("store").display());
    let args = ray_args(&address, &store);
    let mut child = Command::new(FIL)
        .args(&args)
        .current_dir(&d)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let sid = running_job(&address, "slow", &store);
    child.kill().unwrap(); // SIGKILL: no chance to stop the job
    child.wait().unwrap();
    assert_eq!(job_status(&address, &sid), "RUNNING");
    let out = fil(&d, &args);
    let log = text(&out);
    assert!(out.status.success(), "{log}");
    assert!(
        log.contains(&format!("attached slow to Ray job {sid}")),
        "{log}"
    );
    assert_eq!(
        std::fs::read_to_string(d.join("p/slow.txt")).unwrap(),
        "kill\n"
    );
    assert_eq!(
        jobs_of(&address, "slow", &store).len(),
        1,
        "one job for the one task"
    );
}

/// A stand-in dashboard that answers every request with `status` and records what it was sent.
fn stand_in(status: &'static str) -> (String, std::sync::mpsc::Receiver<String>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let address = format!("http://{}", listener.local_addr().unwrap());
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for conn in listener.incoming() {
            let Ok(mut conn) = conn else { break };
            let mut reader = BufReader::new(conn.try_clone().unwrap());
            let mut head = String::new();
            loop {
                let mut line = String::new();
                if reader.read_line(&mut line).unwrap_or(0) == 0 || line == "\r\n" {
                    break;
                }
                head.push_str(&line);
            }
            let _ = tx.send(head);
            let body = "Unauthorized: Missing authentication token";
            let _ = write!(
                conn,
                "HTTP/1.1 {status}\r\nContent-Type: text/plain\r\nContent-Length: {}\r\n\
                 Connection: close\r\n\r\n{body}",
                body.len()
            );
        }
    });
    (address, rx)
}

#[test]
fn the_token_is_sent_as_bearer_and_a_401_says_how_to_set_it() {
    let d = project("ray-token", &slow("token"));
    let store = format!("file://{}", d.join("store").display());

    let (address, seen) = stand_in("401 Unauthorized");
    let out = Command::new(FIL)
        .args(ray_args(&address, &store))
        .current_dir(&d)
        .env_remove("RAY_AUTH_TOKEN")
        .env_remove("RAY_AUTH_TOKEN_PATH")
        .output()
        .unwrap();
    let log = text(&out);
    assert!(!out.status.success(), "{log}");
    assert!(
        log.contains("requires a token (401 Unauthorized, and none was sent)"),
        "{log}"
    );
    assert!(log.contains("set RAY_AUTH_TOKEN"), "{log}");
    assert!(!log.contains("panicked"), "{log}");
    let head = seen.recv_timeout(Duration::from_secs(10)).unwrap();
    assert!(!head.to_lowercase().contains("authorization"), "{head}");

    let (address, seen) = stand_in("403 Forbidden");
    let out = Command::new(FIL)
        .args(ray_args(&address, &store))
        .current_dir(&d)
        .env("RAY_AUTH_TOKEN", "s3cret-token")
        .output()
        .unwrap();
    let log = text(&out);
    assert!(!out.status.success(), "{log}");
    assert!(
        log.contains("refused the token sent (403 Forbidden)"),
        "{log}"
    );
    let head = seen.recv_timeout(Duration::from_secs(10)).unwrap();
    assert!(
        head.to_lowercase()
            .contains("authorization: bearer s3cret-token"),
        "{head}"
    );
}

#[test]
fn executor_arguments_are_checked() {
    let d = project("ray-args", &slow("args"));
    let out = fil(&d, &["run", "p/pipe.toml", "--executor", "ray"]);
    assert!(
        text(&out).contains("--executor ray needs --ray-address"),
        "{}",
        text(&out)
    );
    let out = fil(&d, &["run", "p/pipe.toml", "--store", "file:///tmp/x"]);
    assert!(
        text(&out).contains("are for --executor ray"),
        "{}",
        text(&out)
    );
    let out = fil(
        &d,
        &[
            "run",
            "p/pipe.toml",
            "--executor",
            "ray",
            "--ray-address",
            "127.0.0.1:8265",
            "--store",
            "s",
        ],
    );
    assert!(
        text(&out).contains("expected the dashboard's URL"),
        "{}",
        text(&out)
    );
    // Nothing listens there: a clear error, no panic.
    let out = fil(
        &d,
        &[
            "run",
            "p/pipe.toml",
            "--executor",
            "ray",
            "--ray-address",
            "http://127.0.0.1:9",
            "--store",
            "s",
        ],
    );
    let log = text(&out);
    assert!(log.contains("cannot reach the Ray dashboard"), "{log}");
    assert!(!log.contains("panicked"), "{log}");
}

/// `fil bench executor`: the synthetic pipeline run locally and through the cluster, the
/// per-stage overhead (the runner's time for a stage less its command's) and the bytes through
/// the store, each stage timed once.
#[test]
fn bench_executor_reports_the_per_stage_overhead() {
    let Some(address) = ray_address() else { return };
    let _one = CLUSTER.lock().unwrap_or_else(|e| e.into_inner());
    let d = scratch("ray-bench");
    let store = format!("file://{}", d.join("store").display());
    let out = fil(
        &d,
        &[
            "bench",
            "executor",
            "--ray-address",
            &address,
            "--store",
            &store,
            "--ray-fil",
            FIL,
            "--stages",
            "4",
            "--json",
        ],
    );
    assert!(out.status.success(), "{}", text(&out));
    let v: Value =
        serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {}", text(&out)));
    assert_eq!(v["stages"].as_f64(), Some(4.0), "{v}");
    let (median, p95) = (
        v["overhead_median_s"].as_f64().unwrap_or(f64::NAN),
        v["overhead_p95_s"].as_f64().unwrap_or(f64::NAN),
    );
    // Ray's job start is a Python process at least: positive, and below a minute here.
    assert!(median > 0.0 && median <= p95 && p95 < 60.0, "{v}");
    assert!(v["stage_median_s"].as_f64().is_some_and(|s| s > 0.0), "{v}");
    // Four drives of a second each, stored by the workers and fetched by the runner.
    assert!(
        v["store_bytes"].as_f64().is_some_and(|b| b > 8.0 * 1000.0),
        "{v}"
    );
    assert!(v["local_wall_s"].as_f64().is_some_and(|s| s > 0.0), "{v}");
    assert!(v["ray_wall_s"].as_f64().is_some_and(|s| s > 0.0), "{v}");
    assert!(v["ray_nodes"].as_f64().is_some_and(|n| n >= 1.0), "{v}");
    // Bad sizes are refused before anything runs.
    let bad = fil(
        &d,
        &[
            "bench",
            "executor",
            "--ray-address",
            &address,
            "--store",
            &store,
            "--stages",
            "0",
        ],
    );
    assert!(!bad.status.success());
    assert!(text(&bad).contains("at least 1"), "{}", text(&bad));
}
