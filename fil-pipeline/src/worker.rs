//! `fil stage exec --store URL --task KEY`: one stage of a remote run, on a worker (the
//! entrypoint of each Ray job `fil run --executor ray` submits; hidden from `fil --help`).
//!
//! It reads the task from the store, refuses to run it with another fil build than the runner's
//! (the lock names the runner's), fetches every dep by content hash into a scratch folder at its
//! path relative to the pipeline's folder, runs the stage's argv there (`${fil}`: this binary),
//! passing its stdout and stderr on to the job's log, then stores every out by content hash
//! and, last, the task's result: output hashes, exit code, wall time, peak RSS, the stderr tail,
//! the Ray node id and host. A stage that fails writes no result and exits with its status.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use crate::bail;
use crate::error::{Context, Result};

use crate::store::{Known, Put, Store, TaskResult, SCHEMA};

/// Most bytes of the stage's stdout kept in its result (the job's log has all of it).
const STDOUT_MAX: usize = 16 << 20;

/// The sha256 of this process's own binary, cached beside the temporary folder by the binary's
/// (path, size, mtime, inode), so a worker does not hash hundreds of megabytes per stage.
fn own_sha256() -> Result<String> {
    let exe = std::env::current_exe().context("cannot locate the running fil binary")?;
    let meta = std::fs::metadata(&exe).with_context(|| format!("cannot stat {}", exe.display()))?;
    #[cfg(unix)]
    let inode = std::os::unix::fs::MetadataExt::ino(&meta);
    #[cfg(not(unix))]
    let inode = 0u64;
    let mtime = meta
        .modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos());
    let id = format!("{} {} {mtime} {inode}", exe.display(), meta.len());
    let cache = std::env::temp_dir().join(format!(
        "fil-stage-exe-{}.sha256",
        &fil_formats::sha256_hex(id.as_bytes())[..16]
    ));
    if let Ok(text) = std::fs::read_to_string(&cache) {
        if let Some(hash) = text.strip_prefix(&format!("{id}\n")) {
            return Ok(hash.trim().to_string());
        }
    }
    let hash = fil_formats::file_sha256(&exe)
        .map_err(crate::PipelineError::from)
        .with_context(|| format!("cannot hash {}", exe.display()))?;
    // Only a speed-up: a cache that cannot be written is no error.
    let _ = fil_formats::atomic::write_bytes_atomic(&cache, format!("{id}\n{hash}\n").as_bytes());
    Ok(hash)
}

fn host_name() -> Option<String> {
    #[cfg(unix)]
    {
        let mut buf = [0u8; 256];
        // SAFETY: gethostname writes at most `buf.len()` bytes into `buf`.
        let r = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
        if r == 0 {
            let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
            return Some(String::from_utf8_lossy(&buf[..end]).into_owned());
        }
    }
    None
}

/// The folder `rel` (normalized, relative to the pipeline's folder) stands for under `work`.
fn under(work: &Path, rel: &str) -> Result<PathBuf> {
    if Path::new(rel).is_absolute() {
        bail!("{rel}: an absolute path cannot travel to a worker");
    }
    Ok(work.join(rel))
}

/// Ray stops a job with SIGTERM to the worker and to the stage, its child: the worker only
/// notes it, so it outlives the stage long enough to remove its scratch folder.
#[cfg(unix)]
fn outlive_the_stage() {
    extern "C" fn noted(_sig: i32) {
        STOPPED.store(true, std::sync::atomic::Ordering::SeqCst);
    }
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe; a handled signal
    // is reset to its default in the stage by exec, so the stage still dies of it.
    unsafe {
        libc::signal(
            libc::SIGTERM,
            noted as extern "C" fn(i32) as libc::sighandler_t,
        );
        libc::signal(
            libc::SIGINT,
            noted as extern "C" fn(i32) as libc::sighandler_t,
        );
    }
}

/// Whether the job was stopped (SIGTERM or SIGINT).
static STOPPED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

fn stopped() -> bool {
    STOPPED.load(std::sync::atomic::Ordering::SeqCst)
}

/// `fil stage exec --store URL --task KEY`: runs the stored task `key` of the store at `store`
/// (see the module's doc). A stage that fails stores no result, and the process exits with its
/// status.
pub fn exec(store: &str, key: &str) -> Result<()> {
    let t0 = Instant::now();
    #[cfg(unix)]
    outlive_the_stage();
    let store = Store::open(store)?;
    let task = store.task(key)?;
    let me = std::env::current_exe().context("cannot locate the running fil binary")?;
    let mine = own_sha256()?;
    if let Some(tool) = &task.tool {
        if *tool != mine {
            bail!(
                "stage {}: this worker's fil ({}, sha256 {mine}) is not the build the runner \
                 records in its lock (sha256 {tool}): install the runner's fil binary on the \
                 workers (or point --ray-fil at it)",
                task.stage,
                me.display()
            );
        }
    }
    let scratch = tempfile::Builder::new()
        .prefix("fil-stage-")
        .tempdir()
        .context("cannot create a scratch folder")?;
    let mut work = scratch.path().to_path_buf();
    for name in &task.dir {
        if name.is_empty() || name == "." || name == ".." || name.contains('/') {
            bail!("task {key}: bad folder name {name:?}");
        }
        work.push(name);
    }
    std::fs::create_dir_all(&work)
        .with_context(|| format!("cannot create folder {}", work.display()))?;
    let known = Known::default();
    let mut fetched = 0u64;
    for (rel, art) in &task.deps {
        let dest = under(&work, rel)?;
        if !dest.starts_with(scratch.path()) {
            bail!("task {key}: dep {rel} leaves the scratch folder");
        }
        store
            .download(art, &dest, &known)
            .with_context(|| format!("stage {}: fetching dep {rel}", task.stage))?;
        fetched += art.bytes();
    }
    for out in &task.outs {
        let dest = under(&work, out)?;
        if let Some(parent) = dest.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("cannot create folder {}", parent.display()))?;
        }
    }
    eprintln!(
        "fil stage exec: {} ({} deps, {fetched} bytes fetched in {:.2} s) in {}",
        task.stage,
        task.deps.len(),
        t0.elapsed().as_secs_f64(),
        work.display()
    );

    if stopped() {
        bail!("stage {}: stopped before it started", task.stage);
    }
    let fil = me.to_string_lossy().into_owned();
    let argv: Vec<String> = task.cmd.iter().map(|a| a.replace("${fil}", &fil)).collect();
    let Some((program, rest)) = argv.split_first() else {
        bail!("task {key}: empty command");
    };
    let started = Instant::now();
    let mut child = Command::new(program)
        .args(rest)
        .current_dir(&work)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("stage {}: cannot start `{program}`", task.stage))?;
    let stdout = child.stdout.take();
    let out_thread = std::thread::spawn(move || {
        let mut kept = Vec::new();
        let Some(mut stdout) = stdout else {
            return kept;
        };
        let mut buf = [0u8; 1 << 16];
        let mut echo = std::io::stdout();
        while let Ok(n) = stdout.read(&mut buf) {
            if n == 0 {
                break;
            }
            let _ = echo.write_all(&buf[..n]);
            let room = STDOUT_MAX.saturating_sub(kept.len());
            kept.extend_from_slice(&buf[..n.min(room)]);
        }
        let _ = echo.flush();
        kept
    });
    let mut echo = std::io::stderr();
    let tail = crate::exec::stderr_tail(child.stderr.take(), |raw, _| {
        let _ = echo.write_all(raw);
    });
    let (code, peak) = crate::rusage::wait_rusage(&mut child)?;
    let wall_s = started.elapsed().as_secs_f64();
    let stdout = out_thread.join().unwrap_or_default();
    if code != 0 {
        eprintln!(
            "fil stage exec: {} failed with exit status {code} after {wall_s:.1} s",
            task.stage
        );
        drop(scratch);
        std::process::exit(if code > 0 && code < 256 { code } else { 1 });
    }

    if stopped() {
        bail!("stage {}: stopped (its outs are not stored)", task.stage);
    }
    let mut outs = BTreeMap::new();
    for out in &task.outs {
        let full = under(&work, out)?;
        if !full.exists() {
            bail!(
                "stage {} succeeded but did not produce out {out}",
                task.stage
            );
        }
        let art = store
            .upload(&work, out, &known)
            .with_context(|| format!("stage {}: storing out {out}", task.stage))?;
        outs.insert(out.clone(), art);
    }
    let stdout = store.put_bytes(&stdout, &known)?;
    let result = TaskResult {
        schema: SCHEMA,
        task: key.to_string(),
        stage: task.stage.clone(),
        outs,
        stdout,
        exit_code: 0,
        wall_s,
        peak_rss_bytes: peak,
        stderr_tail: tail.into_iter().collect(),
        ray_node_id: std::env::var("RAY_NODE_ID").ok().filter(|s| !s.is_empty()),
        host: host_name(),
        fil_sha256: Some(mine),
    };
    match store.put_result(key, &result)? {
        Put::Created | Put::Identical => {}
        // Another worker finished the same task first; its outs are the same bytes.
        Put::Different => eprintln!(
            "fil stage exec: {}: a result of this task was already stored; kept it",
            task.stage
        ),
    }
    let (up, down) = store.blob_bytes();
    eprintln!(
        "fil stage exec: {} done in {wall_s:.2} s (peak RSS {} MB; {up} bytes stored, {down} \
         read; {:.2} s in all)",
        task.stage,
        peak / 1_000_000,
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}
