//! Running a pipeline: deciding which stages are stale, running them (up to `jobs` at once) in
//! dependency order, recording each success in the lock, and stopping the dependants of failures.
//!
//! Each stage runs in a process group of its own. When the runner is interrupted (Ctrl-C, SIGINT,
//! SIGTERM) it stops every running stage's group (SIGTERM, then SIGKILL 0.2 s later) and exits
//! with 128 + the signal, recording nothing for them. On Linux a stage also dies with a runner
//! that had no chance to stop it (kill -9): the stage's own process through `PR_SET_PDEATHSIG`
//! (SIGTERM), and its whole group, what the stage started included, through the runner's warden
//! (a process forked before any stage, which stops the groups still running when the runner's
//! end of a pipe closes). Elsewhere a runner killed with SIGKILL leaves its stages running.

use std::cmp::Reverse;
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::fmt;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::{mpsc, Arc};
use std::time::Instant;

use crate::error::Result;

use crate::graph::Graph;
use crate::lock::{Hasher, Lock, StageLock};
use crate::progress::Reporter;
use crate::spec::{Pipeline, Stage};

/// How many stderr lines of a failed stage are shown.
const STDERR_TAIL: usize = 20;

/// Why a stage is stale.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Reason {
    /// `--force` named it.
    Forced,
    /// The lock has no entry for it.
    NeverRun,
    /// The interpolated command differs from the recorded one.
    CmdChanged,
    /// A param it reads has a new value (`None`: not read before / not read any more).
    ParamChanged {
        /// Param name.
        name: String,
        /// Recorded value.
        old: Option<String>,
        /// Current value.
        new: Option<String>,
    },
    /// The `fil` binary differs from the one it last ran with.
    ToolChanged,
    /// Its list of deps differs from the recorded one.
    DepsChanged,
    /// A dep's content changed.
    DepChanged(String),
    /// A dep does not exist (yet).
    DepMissing(String),
    /// Its list of outs differs from the recorded one.
    OutsChanged,
    /// An out does not exist.
    OutMissing(String),
    /// An out's content differs from what the stage produced.
    OutModified(String),
    /// Not stale itself, but an upstream stage will run (only in dry runs and status: a rerun may
    /// still produce identical outs and stop there).
    Upstream(String),
}

impl fmt::Display for Reason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let show = |v: &Option<String>| v.clone().unwrap_or_else(|| "(unset)".to_string());
        match self {
            Reason::Forced => write!(f, "forced"),
            Reason::NeverRun => write!(f, "never run"),
            Reason::CmdChanged => write!(f, "command changed"),
            Reason::ParamChanged { name, old, new } => {
                write!(f, "param {name} changed: {} -> {}", show(old), show(new))
            }
            Reason::ToolChanged => write!(f, "the fil binary changed"),
            Reason::DepsChanged => write!(f, "list of deps changed"),
            Reason::DepChanged(p) => write!(f, "dep {p} changed"),
            Reason::DepMissing(p) => write!(f, "dep {p} missing"),
            Reason::OutsChanged => write!(f, "list of outs changed"),
            Reason::OutMissing(p) => write!(f, "out {p} missing"),
            Reason::OutModified(p) => write!(f, "out {p} modified"),
            Reason::Upstream(s) => write!(f, "upstream stage {s} will run"),
        }
    }
}

/// The state of one stage against the lock.
#[derive(Debug, Clone)]
pub struct Check {
    /// Why it must run; `None` when up to date.
    pub reason: Option<Reason>,
    /// Current dep hashes (`None`: missing).
    pub deps: BTreeMap<String, Option<String>>,
    /// Current hash of the stage's `fil` binary (`None`: not used, or not a readable file).
    pub tool: Option<String>,
}

/// Compares a stage with its lock entry, hashing its deps and outs.
pub fn check(
    stage: &Stage,
    entry: Option<&StageLock>,
    hasher: &Hasher,
    forced: bool,
) -> Result<Check> {
    let mut deps = BTreeMap::new();
    for dep in &stage.deps {
        deps.insert(dep.clone(), hasher.hash(dep)?);
    }
    let tool = match &stage.tool {
        Some(t) => hasher.hash(t)?,
        None => None,
    };
    let reason = stale_reason(stage, entry, hasher, forced, &deps, tool.as_ref())?;
    Ok(Check { reason, deps, tool })
}

fn stale_reason(
    stage: &Stage,
    entry: Option<&StageLock>,
    hasher: &Hasher,
    forced: bool,
    deps: &BTreeMap<String, Option<String>>,
    tool: Option<&String>,
) -> Result<Option<Reason>> {
    if let Some((dep, _)) = deps.iter().find(|(_, h)| h.is_none()) {
        return Ok(Some(Reason::DepMissing(dep.clone())));
    }
    if forced {
        return Ok(Some(Reason::Forced));
    }
    let Some(entry) = entry else {
        return Ok(Some(Reason::NeverRun));
    };
    let names: BTreeSet<&String> = entry.params.keys().chain(stage.params.keys()).collect();
    for name in names {
        let (old, new) = (entry.params.get(name), stage.params.get(name));
        if old != new {
            return Ok(Some(Reason::ParamChanged {
                name: name.clone(),
                old: old.cloned(),
                new: new.cloned(),
            }));
        }
    }
    if entry.cmd != stage.cmd_record {
        return Ok(Some(Reason::CmdChanged));
    }
    if entry.tool.as_ref() != tool {
        return Ok(Some(Reason::ToolChanged));
    }
    if !entry.deps.keys().eq(deps.keys()) {
        return Ok(Some(Reason::DepsChanged));
    }
    for (dep, hash) in deps {
        if entry.deps.get(dep) != hash.as_ref() {
            return Ok(Some(Reason::DepChanged(dep.clone())));
        }
    }
    if !entry.outs.keys().eq(stage.outs.iter()) {
        return Ok(Some(Reason::OutsChanged));
    }
    for (out, recorded) in &entry.outs {
        match hasher.hash(out)? {
            None => return Ok(Some(Reason::OutMissing(out.clone()))),
            Some(h) if &h != recorded => return Ok(Some(Reason::OutModified(out.clone()))),
            Some(_) => {}
        }
    }
    Ok(None)
}

/// What became of one stage in a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Up to date, not run.
    Skipped,
    /// Ran and succeeded.
    Ran,
    /// Ran (or could not start) and failed.
    Failed,
    /// Not run because an upstream stage failed.
    Blocked,
}

/// The result of [`execute`].
#[derive(Debug, Clone, Default)]
pub struct Summary {
    /// Stage name -> outcome (stages never reached, after a fatal error, are absent).
    pub outcomes: BTreeMap<String, Outcome>,
    /// Stages in the order they were started.
    pub started: Vec<String>,
}

impl Summary {
    /// Names of the stages with outcome `o`.
    pub fn with(&self, o: Outcome) -> Vec<&str> {
        self.outcomes
            .iter()
            .filter(|(_, &v)| v == o)
            .map(|(k, _)| k.as_str())
            .collect()
    }
}

/// Run options.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// Stages to run at most at once (0 counts as 1).
    pub jobs: usize,
    /// Indices of stages to run even when up to date.
    pub force: BTreeSet<usize>,
}

/// Whether a runner of remote jobs was interrupted (its stage threads then stop their jobs).
pub fn interrupted() -> bool {
    #[cfg(unix)]
    return crate::interrupt::flagged() != 0;
    #[cfg(not(unix))]
    return false;
}

/// A failed stage run.
pub struct Failure {
    /// What went wrong, in one line.
    pub what: String,
    /// The last lines the stage wrote to stderr.
    pub stderr_tail: Vec<String>,
}

/// A stage run's outs and their hashes, or why it failed.
pub type StageResult = std::result::Result<BTreeMap<String, String>, Failure>;

/// An executor that runs stages elsewhere (a Ray cluster: `ray::Ray`): the runner keeps the
/// graph, the order, the lock and `-j`, and hands each stage to [`Remote::run_stage`] on its own
/// thread.
pub trait Remote: Send + Sync {
    /// One line saying where the stages run.
    fn describe(&self) -> String;
    /// Runs `stage` (recorded as `entry` once it succeeds) with the pipeline's folder `dir`:
    /// its deps go out, its outs come back into `dir`, hashed by `hasher`.
    fn run_stage(
        &self,
        stage: &Stage,
        entry: &StageLock,
        dir: &Path,
        hasher: &Hasher,
        rep: &Reporter,
    ) -> StageResult;
}

/// Runs the stale stages of `pipeline` in dependency order, at most `opts.jobs` at once. Of the
/// stages ready to start, the one heading the longest chain of stages ([`Graph::height`]) goes
/// first (ties: the smaller index), so that with few workers the long chains are not starved.
///
/// After each successful stage the lock (and hash cache) is rewritten atomically. A failed stage
/// blocks its descendants; independent stages go on. Stage failures are reported in the
/// [`Summary`]; the `Err` case is reserved for the runner itself failing (e.g. the lock cannot be
/// written), after the stages already running have finished.
pub fn execute(
    pipeline: &Pipeline,
    graph: &Graph,
    opts: &Options,
    rep: &Arc<Reporter>,
) -> Result<Summary> {
    execute_on(pipeline, graph, opts, rep, None)
}

/// [`execute`], with the stages run by `ray` where it is given (Ray jobs) (the runner's graph, order,
/// lock and `-j` unchanged: `-j` is then the number of jobs in flight).
pub fn execute_on(
    pipeline: &Pipeline,
    graph: &Graph,
    opts: &Options,
    rep: &Arc<Reporter>,
    ray: Option<Arc<dyn Remote>>,
) -> Result<Summary> {
    let lock_path = pipeline.lock_path();
    let cache_path = pipeline.hash_cache_path();
    let mut lock = Lock::load(&lock_path)?;
    #[cfg(unix)]
    if ray.is_some() {
        crate::interrupt::install_flag();
    } else {
        crate::interrupt::install();
    }
    // Remote stages start no process here for a warden to stop.
    #[cfg(target_os = "linux")]
    if ray.is_none() {
        crate::interrupt::warden::start();
    }
    let hasher = Arc::new(Hasher::new(&pipeline.dir, &cache_path));
    let stages = &pipeline.stages;
    let n = stages.len();
    let jobs = opts.jobs.max(1);

    let mut waiting: Vec<usize> = graph.upstream.iter().map(Vec::len).collect();
    let mut outcome: Vec<Option<Outcome>> = vec![None; n];
    // Ready stages, greatest height first, then smallest index.
    let key = |i: usize| (Reverse(graph.height[i]), i);
    let mut ready: BTreeSet<(Reverse<usize>, usize)> =
        (0..n).filter(|&i| waiting[i] == 0).map(key).collect();
    let mut started_at: Vec<Option<Instant>> = vec![None; n];
    let mut summary = Summary::default();
    let mut fatal: Option<crate::PipelineError> = None;
    let (tx, rx) = mpsc::channel::<(usize, StageResult)>();
    let mut running = 0usize;
    // Lock entries of running stages (dep hashes taken before they started), awaiting their outs.
    let mut pending: BTreeMap<usize, StageLock> = BTreeMap::new();

    let finish = |i: usize,
                  waiting: &mut Vec<usize>,
                  ready: &mut BTreeSet<(Reverse<usize>, usize)>,
                  outcome: &[Option<Outcome>]| {
        for &d in &graph.downstream[i] {
            waiting[d] -= 1;
            if waiting[d] == 0 && outcome[d].is_none() {
                ready.insert(key(d));
            }
        }
    };
    let block = |i: usize, outcome: &mut Vec<Option<Outcome>>| {
        for d in graph.descendants(i) {
            if outcome[d].is_none() {
                outcome[d] = Some(Outcome::Blocked);
                rep.line(&format!(
                    "blocked  {} (upstream {} failed)",
                    stages[d].name, stages[i].name
                ));
            }
        }
    };

    loop {
        while fatal.is_none() && running < jobs && !interrupted() {
            let Some((_, i)) = ready.pop_first() else {
                break;
            };
            let stage = &stages[i];
            let checked = check(
                stage,
                lock.stages.get(&stage.name),
                &hasher,
                opts.force.contains(&i),
            );
            let checked = match checked {
                Ok(c) => c,
                Err(e) => {
                    rep.line(&format!("FAILED   {}: {e:#}", stage.name));
                    outcome[i] = Some(Outcome::Failed);
                    block(i, &mut outcome);
                    continue;
                }
            };
            match checked.reason {
                None => {
                    rep.line(&format!("skipped  {} (up to date)", stage.name));
                    outcome[i] = Some(Outcome::Skipped);
                    finish(i, &mut waiting, &mut ready, &outcome);
                }
                Some(Reason::DepMissing(dep)) => {
                    rep.line(&format!(
                        "FAILED   {}: dep {dep} does not exist",
                        stage.name
                    ));
                    outcome[i] = Some(Outcome::Failed);
                    block(i, &mut outcome);
                }
                Some(reason) => {
                    rep.line(&format!("running  {} ({reason})", stage.name));
                    summary.started.push(stage.name.clone());
                    started_at[i] = Some(Instant::now());
                    let deps: BTreeMap<String, String> = checked
                        .deps
                        .into_iter()
                        .filter_map(|(k, v)| v.map(|v| (k, v)))
                        .collect();
                    let entry = StageLock {
                        cmd: stage.cmd_record.clone(),
                        deps,
                        outs: BTreeMap::new(),
                        params: stage.params.clone(),
                        tool: checked.tool.clone(),
                    };
                    pending.insert(i, entry.clone());
                    let (stage, dir, hasher, rep, tx, ray) = (
                        stage.clone(),
                        pipeline.dir.clone(),
                        hasher.clone(),
                        rep.clone(),
                        tx.clone(),
                        ray.clone(),
                    );
                    std::thread::spawn(move || {
                        let result = match &ray {
                            Some(ray) => ray.run_stage(&stage, &entry, &dir, &hasher, &rep),
                            None => run_stage(&stage, &dir, &hasher, &rep),
                        };
                        // The receiver outlives every worker; a send error cannot happen.
                        let _ = tx.send((i, result));
                    });
                    running += 1;
                }
            }
        }
        if running == 0 {
            break;
        }
        let Ok((i, result)) = rx.recv() else { break };
        running -= 1;
        let stage = &stages[i];
        let secs = started_at[i].map_or(0.0, |t| t.elapsed().as_secs_f64());
        match result {
            Ok(outs) => {
                if let Some(entry) = pending.remove(&i) {
                    lock.stages
                        .insert(stage.name.clone(), StageLock { outs, ..entry });
                }
                let saved = lock
                    .save(&lock_path)
                    .and_then(|()| hasher.save(&cache_path));
                if let Err(e) = saved {
                    fatal.get_or_insert(e);
                }
                rep.line(&format!("done     {} in {secs:.1} s", stage.name));
                outcome[i] = Some(Outcome::Ran);
                finish(i, &mut waiting, &mut ready, &outcome);
            }
            Err(failure) => {
                pending.remove(&i);
                let mut msg = format!(
                    "FAILED   {} after {secs:.1} s: {}\n    command: {}",
                    stage.name,
                    failure.what,
                    shell_words(&stage.cmd)
                );
                if !failure.stderr_tail.is_empty() {
                    msg.push_str(&format!(
                        "\n    stderr (last {} lines):",
                        failure.stderr_tail.len()
                    ));
                    for l in &failure.stderr_tail {
                        msg.push_str("\n    | ");
                        msg.push_str(l);
                    }
                }
                rep.line(&msg);
                outcome[i] = Some(Outcome::Failed);
                block(i, &mut outcome);
            }
        }
    }
    drop(tx);
    #[cfg(unix)]
    if ray.is_some() && crate::interrupt::flagged() != 0 {
        let _ = hasher.save(&cache_path);
        eprintln!(
            "\nfil run: interrupted; stopped the Ray jobs in flight (nothing is recorded for them)"
        );
        std::process::exit(128 + crate::interrupt::flagged());
    }
    for (i, o) in outcome.iter().enumerate() {
        if let Some(o) = o {
            summary.outcomes.insert(stages[i].name.clone(), *o);
        }
    }
    if let Some(e) = fatal {
        return Err(e);
    }
    hasher.save(&cache_path)?;
    Ok(summary)
}

/// Runs one stage's command in `dir`, forwarding its stdout, keeping the tail of its stderr, and
/// hashes its outs on success.
fn run_stage(stage: &Stage, dir: &Path, hasher: &Hasher, rep: &Arc<Reporter>) -> StageResult {
    let fail = |what: String| Failure {
        what,
        stderr_tail: Vec::new(),
    };
    for out in &stage.outs {
        if let Some(parent) = Path::new(out).parent() {
            if !parent.as_os_str().is_empty() {
                std::fs::create_dir_all(dir.join(parent))
                    .map_err(|e| fail(format!("cannot create folder {}: {e}", parent.display())))?;
            }
        }
    }
    let mut command = Command::new(&stage.cmd[0]);
    command
        .args(&stage.cmd[1..])
        .current_dir(dir)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    #[cfg(unix)]
    crate::interrupt::isolate(&mut command);
    let mut child = command
        .spawn()
        .map_err(|e| fail(format!("cannot start `{}`: {e}", stage.cmd[0])))?;
    #[cfg(unix)]
    let _tracked = crate::interrupt::track(child.id());

    let stdout = child.stdout.take();
    let rep_out = rep.clone();
    let forward = std::thread::spawn(move || {
        let Some(stdout) = stdout else { return };
        let mut reader = BufReader::new(stdout);
        let mut line = Vec::new();
        while matches!(reader.read_until(b'\n', &mut line), Ok(n) if n > 0) {
            rep_out.stdout(&line);
            line.clear();
        }
    });

    let bar = rep.spinner(&stage.name);
    let tail = stderr_tail(child.stderr.take(), |_, line| {
        bar.set_message(line.to_string())
    });
    let status = child.wait();
    let _ = forward.join();
    bar.finish_and_clear();
    let status = status.map_err(|e| fail(format!("cannot wait for `{}`: {e}", stage.cmd[0])))?;
    if !status.success() {
        return Err(Failure {
            what: status.to_string(),
            stderr_tail: tail.into_iter().collect(),
        });
    }
    let mut outs = BTreeMap::new();
    for out in &stage.outs {
        match hasher.hash(out) {
            Ok(Some(h)) => {
                outs.insert(out.clone(), h);
            }
            Ok(None) => return Err(fail(format!("succeeded but did not produce out {out}"))),
            Err(e) => return Err(fail(format!("{e:#}"))),
        }
    }
    Ok(outs)
}

/// `argv` as a shell line a user can copy.
pub fn shell_words(argv: &[String]) -> String {
    argv.iter()
        .map(|a| {
            let plain = !a.is_empty()
                && a.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "_./=:,+@%-".contains(c));
            if plain {
                a.clone()
            } else {
                format!("'{}'", a.replace('\'', "'\\''"))
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// For each stage in topological order, why it would run now (`None`: it would be skipped),
/// without running or writing anything. A stage that is fresh itself but below a stage that
/// would run gets [`Reason::Upstream`].
pub fn plan(
    pipeline: &Pipeline,
    graph: &Graph,
    force: &BTreeSet<usize>,
) -> Result<Vec<(usize, Option<Reason>)>> {
    let lock = Lock::load(&pipeline.lock_path())?;
    let hasher = Hasher::new(&pipeline.dir, &pipeline.hash_cache_path());
    let mut will_run = vec![false; pipeline.stages.len()];
    let mut out = Vec::with_capacity(pipeline.stages.len());
    for &i in &graph.order {
        let stage = &pipeline.stages[i];
        let own = check(
            stage,
            lock.stages.get(&stage.name),
            &hasher,
            force.contains(&i),
        )?
        .reason;
        let upstream = graph.upstream[i]
            .iter()
            .find(|&&u| will_run[u])
            .map(|&u| Reason::Upstream(pipeline.stages[u].name.clone()));
        let reason = match (own, upstream) {
            (Some(Reason::DepMissing(_)), Some(up)) | (None, Some(up)) => Some(up),
            (own, _) => own,
        };
        will_run[i] = reason.is_some();
        out.push((i, reason));
    }
    Ok(out)
}

/// Reads a stage's stderr to its end, handing `seen` each raw line and its text (of a line that
/// progress output rewrites with `\r`, the latest update), and returns the last [`STDERR_TAIL`]
/// lines for the error of a stage that fails.
pub(crate) fn stderr_tail(
    stderr: Option<std::process::ChildStderr>,
    mut seen: impl FnMut(&[u8], &str),
) -> VecDeque<String> {
    let mut tail: VecDeque<String> = VecDeque::with_capacity(STDERR_TAIL);
    let Some(stderr) = stderr else {
        return tail;
    };
    let mut reader = BufReader::new(stderr);
    let mut raw = Vec::new();
    while matches!(reader.read_until(b'\n', &mut raw), Ok(n) if n > 0) {
        let text = String::from_utf8_lossy(&raw);
        let line = text
            .trim_end()
            .rsplit('\r')
            .next()
            .unwrap_or("")
            .to_string();
        seen(&raw, &line);
        raw.clear();
        if tail.len() == STDERR_TAIL {
            tail.pop_front();
        }
        tail.push_back(line);
    }
    tail
}
