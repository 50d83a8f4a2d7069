//! Helpers shared by the end-to-end test files: running the real `fil` binary in scratch folders,
//! reading what it wrote, and checking that bad input is refused cleanly; [`flow`], the shared
//! artifacts of the whole FIL flow; [`fleet`], the 100-robot fleet of the fleet and fault tests;
//! [`proxy`], HTTP proxies in front of a store's server; [`safetensors`], model files read by hand;
//! [`stores`], the cloud stores (S3, Azure) the exchange and fleet tests run on.
//!
//! A test that needs none of the cloud stores or proxies (a build without them, a filter that runs one
//! module) leaves some unused, hence the `dead_code` allowance.
#![allow(dead_code)]

pub mod fleet;
pub mod flow;
pub mod proxy;
pub mod safetensors;
pub mod stores;

use std::collections::BTreeSet;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use fil_exchange::{Exchange, GenerationManifest};
use serde_json::Value;

/// Image size of the end-to-end datasets and models: the smallest the networks take.
pub const SIZE: &str = "32x64";

/// The training flags of the end-to-end tests: one epoch of 16-frame batches, seed 0.
pub const TRAIN: [&str; 6] = ["--epochs", "1", "--batch-size", "16", "--seed", "0"];

/// Runs `fil ARGS` in `dir`.
pub fn fil(dir: &Path, args: &[&str]) -> Output {
    fil_env::<&str, &str>(dir, args, &[])
}

/// Runs `fil ARGS` in `dir` with the extra environment `env`.
pub fn fil_env<K: AsRef<OsStr>, V: AsRef<OsStr>>(
    dir: &Path,
    args: &[&str],
    env: &[(K, V)],
) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fil"))
        .args(args)
        .current_dir(dir)
        .envs(env.iter().map(|(k, v)| (k, v)))
        .output()
        .unwrap_or_else(|e| panic!("cannot spawn fil: {e}"))
}

/// Runs `fil ARGS` in `dir` like [`fil`], but kills it and fails the test if it runs longer than
/// `limit`: for inputs that once made a command hang, so a hang fails instead of stalling the suite.
/// Its output is read on threads while it runs, so a chatty command cannot block on a full pipe.
pub fn fil_within(dir: &Path, args: &[&str], limit: Duration) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_fil"))
        .args(args)
        .current_dir(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot spawn fil: {e}"));
    let drain = |r: Option<Box<dyn std::io::Read + Send>>| {
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            if let Some(mut r) = r {
                r.read_to_end(&mut buf).expect("reading fil's output");
            }
            buf
        })
    };
    let stdout = drain(child.stdout.take().map(|r| Box::new(r) as _));
    let stderr = drain(child.stderr.take().map(|r| Box::new(r) as _));
    let deadline = Instant::now() + limit;
    let status = loop {
        if let Some(status) = child.try_wait().expect("waiting for fil") {
            break status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("`fil {}` still running after {limit:?}", args.join(" "));
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    Output {
        status,
        stdout: stdout.join().expect("stdout reader"),
        stderr: stderr.join().expect("stderr reader"),
    }
}

/// Runs `fil ARGS` in `dir` and fails the test (showing stderr) unless it exits 0.
pub fn ok(dir: &Path, args: &[&str]) -> Output {
    ok_env::<&str, &str>(dir, args, &[])
}

/// [`fil_env`], failing the test like [`ok`] (with the exit status: a signal shows) unless it
/// exits 0.
pub fn ok_env<K: AsRef<OsStr>, V: AsRef<OsStr>>(
    dir: &Path,
    args: &[&str],
    env: &[(K, V)],
) -> Output {
    let out = fil_env(dir, args, env);
    assert!(
        out.status.success(),
        "`fil {}` in {} failed ({}):\nstdout:\n{}\nstderr:\n{}",
        args.join(" "),
        dir.display(),
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// `fil record --style STYLE --seed SEED --duration SECONDS -o OUT` in `dir` (the expert's
/// default perturbed drive), failing the test unless it exits 0.
pub fn record(dir: &Path, style: &str, seed: &str, seconds: &str, out: &str) -> Output {
    record_with(dir, style, seed, seconds, &[], out)
}

/// [`record`] with `--camera CAMERAS --size SIZE` (each camera's frames recorded, at [`SIZE`]).
pub fn record_cameras(
    dir: &Path,
    style: &str,
    seed: &str,
    seconds: &str,
    cameras: &str,
    out: &str,
) -> Output {
    record_with(
        dir,
        style,
        seed,
        seconds,
        &["--camera", cameras, "--size", SIZE],
        out,
    )
}

fn record_with(
    dir: &Path,
    style: &str,
    seed: &str,
    seconds: &str,
    extra: &[&str],
    out: &str,
) -> Output {
    let mut args = vec![
        "record",
        "--style",
        style,
        "--seed",
        seed,
        "--duration",
        seconds,
    ];
    args.extend_from_slice(extra);
    args.extend_from_slice(&["-o", out]);
    ok(dir, &args)
}

/// `fil render MCAP --sensors SENSORS --size SIZE -o OUT` in `dir` (at [`SIZE`]), failing the test
/// unless it exits 0.
pub fn render(dir: &Path, mcap: &str, sensors: &str, out: &str) -> Output {
    render_with(dir, mcap, sensors, &[], out)
}

/// [`render`] with `--unlabeled` (the cloud's data: frames without labels).
pub fn render_unlabeled(dir: &Path, mcap: &str, sensors: &str, out: &str) -> Output {
    render_with(dir, mcap, sensors, &["--unlabeled"], out)
}

fn render_with(dir: &Path, mcap: &str, sensors: &str, extra: &[&str], out: &str) -> Output {
    let mut args = vec!["render", mcap, "--sensors", sensors, "--size", SIZE];
    args.extend_from_slice(extra);
    args.extend_from_slice(&["-o", out]);
    ok(dir, &args)
}

/// `fil inspect --json PATH` in `dir`, parsed.
pub fn inspect(dir: &Path, path: &str) -> Value {
    let out = ok(dir, &["inspect", "--json", path]);
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(
        lines.len(),
        1,
        "inspect {path}: want one JSON document, got:\n{text}"
    );
    serde_json::from_str(lines[0])
        .unwrap_or_else(|e| panic!("inspect {path}: bad JSON ({e}):\n{text}"))
}

/// `inspect` asserting the artifact kind.
pub fn inspect_kind(dir: &Path, path: &str, kind: &str) -> Value {
    let v = inspect(dir, path);
    assert_eq!(v["kind"], kind, "inspect {path}: {v}");
    v
}

/// Names in `dir` (files and folders, hidden ones included), sorted.
pub fn listing(dir: &Path) -> BTreeSet<String> {
    std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("listing {}: {e}", dir.display()))
        .map(|e| {
            e.expect("dir entry")
                .file_name()
                .to_string_lossy()
                .into_owned()
        })
        .collect()
}

/// Creates `dir/sub` (and parents) and returns it.
pub fn mkdir(dir: &Path, sub: &str) -> PathBuf {
    let p = dir.join(sub);
    std::fs::create_dir_all(&p).unwrap_or_else(|e| panic!("mkdir {}: {e}", p.display()));
    p
}

/// The bytes of `path`.
pub fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()))
}

/// The generation manifests of a sensor on an exchange, by number.
pub fn generations(ex: &Exchange, sensor: &str) -> Vec<GenerationManifest> {
    ex.generations(sensor)
        .expect("generations")
        .into_iter()
        .map(|n| ex.generation(sensor, n).expect("a generation"))
        .collect()
}

/// The repository's root (fil-cli's parent folder), where `tests/interop/*.py` and `scripts/` are.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Whether `python3` imports every one of `modules` (`"onnx, onnxruntime"`), for a test that runs the
/// standard Python tools: `true` when it does; otherwise `false` after a SKIP line naming `test`,
/// what is missing and the `pip` line that installs it, or a panic under `FIL_REQUIRE_INTEROP=1`
/// (CI), where a missing package is a failure.
pub fn python_or_skip(modules: &str, pip: &str, test: &str) -> bool {
    let probe = Command::new("python3")
        .args(["-c", &format!("import {modules}")])
        .output();
    let why = match probe {
        Ok(out) if out.status.success() => return true,
        Ok(out) => String::from_utf8_lossy(&out.stderr).trim().to_owned(),
        Err(e) => format!("cannot run python3: {e}"),
    };
    if std::env::var("FIL_REQUIRE_INTEROP").as_deref() == Ok("1") {
        panic!("FIL_REQUIRE_INTEROP=1 but Python packages are missing ({why}): {pip}");
    }
    // Straight to stderr, past libtest's capture of `eprintln!`, so the skip is seen.
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr(),
        "SKIP {test}: Python packages missing ({why}); {pip}"
    );
    false
}

/// A fresh scratch folder under cargo's per-target temporary directory, emptied first, and
/// removed when the test that made it passes: a failing test (one whose thread is panicking when
/// the folder is dropped) leaves it for a look. A full run's folders came to 4.8 GB left behind
/// (the fleets' 100 robots' uploads, the online runs), enough to fill a CI machine's disk; a folder
/// that outlives its test (shared by later tests of the run) is [`Scratch::keep`]'s.
pub fn scratch(name: &str) -> Scratch {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    if dir.exists() {
        std::fs::remove_dir_all(&dir).unwrap_or_else(|e| panic!("clearing {}: {e}", dir.display()));
    }
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("mkdir {}: {e}", dir.display()));
    Scratch(Some(dir))
}

/// A scratch folder (see [`scratch`]): a path, removed on drop unless the thread is panicking.
pub struct Scratch(Option<PathBuf>);

impl Scratch {
    /// The folder's path, kept after the test: for folders later tests read.
    pub fn keep(mut self) -> PathBuf {
        self.0.take().expect("a scratch folder's path")
    }
}

impl std::ops::Deref for Scratch {
    type Target = Path;
    fn deref(&self) -> &Path {
        self.0.as_deref().expect("a scratch folder's path")
    }
}

impl AsRef<Path> for Scratch {
    fn as_ref(&self) -> &Path {
        self
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if let Some(dir) = self.0.take() {
            if !std::thread::panicking() {
                let _ = std::fs::remove_dir_all(&dir);
            }
        }
    }
}

/// `fil ARGS` in `dir` (its output folder) must fail cleanly: a non-zero exit that is neither a
/// panic nor an abort, and `dir` left as it was. Returns stderr.
fn fails_cleanly(dir: &Path, args: &[&str]) -> String {
    let before = listing(dir);
    let out = fil(dir, args);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let line = args.join(" ");
    assert!(
        !out.status.success(),
        "`fil {line}` succeeded on bad input:\n{stderr}"
    );
    assert!(
        out.status.code().is_some_and(|c| c != 134 && c != 101),
        "`fil {line}` aborted or panicked ({}):\n{stderr}",
        out.status
    );
    assert!(
        !stderr.contains("panicked"),
        "`fil {line}` panicked:\n{stderr}"
    );
    assert_eq!(listing(dir), before, "`fil {line}` left files behind");
    stderr
}

/// `fil ARGS` in `dir` must fail cleanly (see [`fails_cleanly`]) with a message naming at least
/// one of `names` (where either of two files may be the one blamed).
pub fn refuses(dir: &Path, args: &[&str], names: &[&str]) {
    let stderr = fails_cleanly(dir, args);
    assert!(
        names.iter().any(|n| stderr.contains(n)),
        "`fil {}`: stderr names none of {names:?}:\n{stderr}",
        args.join(" ")
    );
}

/// `fil ARGS` in `dir` must fail cleanly (see [`fails_cleanly`]) with a message containing every
/// one of `needles`. Returns stderr.
pub fn refuses_all(dir: &Path, args: &[&str], needles: &[&str]) -> String {
    let stderr = fails_cleanly(dir, args);
    for n in needles {
        assert!(
            stderr.contains(n),
            "`fil {}`: stderr lacks {n:?}:\n{stderr}",
            args.join(" ")
        );
    }
    stderr
}
