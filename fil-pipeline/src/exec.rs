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

/// Stopping the running stages when the runner is interrupted.
#[cfg(unix)]
mod interrupt {
    use std::sync::atomic::{AtomicI32, Ordering};
    use std::sync::Once;

    const SIGINT: i32 = 2;
    const SIGKILL: i32 = 9;
    const SIGTERM: i32 = 15;
    /// Most stages tracked at once (more run unprotected, still killed by the death signal).
    const SLOTS: usize = 256;

    /// Process group ids of the running stages (0: free slot).
    static GROUPS: [AtomicI32; SLOTS] = [const { AtomicI32::new(0) }; SLOTS];

    #[repr(C)]
    struct Timespec {
        tv_sec: i64,
        tv_nsec: i64,
    }

    extern "C" {
        fn signal(signum: i32, handler: usize) -> usize;
        fn kill(pid: i32, sig: i32) -> i32;
        fn nanosleep(req: *const Timespec, rem: *mut Timespec) -> i32;
        fn write(fd: i32, buf: *const u8, count: usize) -> isize;
        fn _exit(status: i32) -> !;
    }

    fn signal_groups(sig: i32) {
        for g in &GROUPS {
            let pgid = g.load(Ordering::SeqCst);
            if pgid > 0 {
                // SAFETY: kill(2) is async-signal-safe; a negative pid names a process group.
                unsafe {
                    kill(-pgid, sig);
                }
            }
        }
    }

    /// The handler: only async-signal-safe calls (atomics, kill, nanosleep, write, _exit).
    extern "C" fn on_signal(sig: i32) {
        signal_groups(SIGTERM);
        let grace = Timespec {
            tv_sec: 0,
            tv_nsec: 200_000_000,
        };
        let msg =
            b"\nfil run: interrupted; stopped the running stages (nothing is recorded for them)\n";
        // SAFETY: nanosleep, write and _exit are async-signal-safe; the buffers outlive the calls.
        unsafe {
            nanosleep(&grace, std::ptr::null_mut());
            signal_groups(SIGKILL);
            write(2, msg.as_ptr(), msg.len());
            _exit(128 + sig);
        }
    }

    /// The signal that interrupted a runner whose stages are remote jobs (0: none yet).
    static FLAGGED: AtomicI32 = AtomicI32::new(0);

    /// The handler of a runner whose stages are remote jobs: it only notes the signal, and the
    /// stage threads stop their jobs (HTTP calls, which a handler cannot make). A second signal
    /// leaves at once.
    extern "C" fn on_signal_flag(sig: i32) {
        if FLAGGED.swap(sig, Ordering::SeqCst) != 0 {
            let msg = b"\nfil run: interrupted again; left without waiting for the jobs to stop\n";
            // SAFETY: write and _exit are async-signal-safe; the buffer outlives the call.
            unsafe {
                write(2, msg.as_ptr(), msg.len());
                _exit(128 + sig);
            }
        }
    }

    /// Installs the noting handler for SIGINT and SIGTERM instead (once per process).
    pub fn install_flag() {
        static ONCE: Once = Once::new();
        ONCE.call_once(|| {
            let handler = on_signal_flag as extern "C" fn(i32) as usize;
            // SAFETY: the handler only makes async-signal-safe calls.
            unsafe {
                signal(SIGINT, handler);
                signal(SIGTERM, handler);
            }
        });
    }

    /// The signal the noting handler saw (0: none).
    pub fn flagged() -> i32 {
        FLAGGED.load(Ordering::SeqCst)
    }

    /// Installs the handler for SIGINT and SIGTERM (once per process).
    pub fn install() {
        static ONCE: Once = Once::new();
        ONCE.call_once(|| {
            let handler = on_signal as extern "C" fn(i32) as usize;
            // SAFETY: the handler only makes async-signal-safe calls.
            unsafe {
                signal(SIGINT, handler);
                signal(SIGTERM, handler);
            }
        });
    }

    /// Tracks the process group `pgid` (a stage's pid, as it leads its own group) until the
    /// returned guard is dropped; the warden, where there is one, tracks it too.
    pub fn track(pgid: u32) -> Tracked {
        let Ok(pgid) = i32::try_from(pgid) else {
            return Tracked(None, 0);
        };
        let slot = GROUPS.iter().position(|g| {
            g.compare_exchange(0, pgid, Ordering::SeqCst, Ordering::SeqCst)
                .is_ok()
        });
        #[cfg(target_os = "linux")]
        warden::tell(pgid);
        Tracked(slot, pgid)
    }

    /// A tracked process group; dropping it stops the tracking.
    pub struct Tracked(Option<usize>, i32);

    impl Drop for Tracked {
        fn drop(&mut self) {
            if let Some(i) = self.0 {
                GROUPS[i].store(0, Ordering::SeqCst);
            }
            #[cfg(target_os = "linux")]
            if self.1 > 0 {
                warden::tell(-self.1);
            }
        }
    }

    /// The runner's warden (Linux): a process forked from the runner before its first stage, that
    /// outlives it. It holds the read end of a pipe whose only write end is the runner's; the
    /// runner writes each stage's process group to it as the stage starts (`+pgid`, four bytes)
    /// and ends (`-pgid`). However the runner ends, kill -9 included, the kernel closes the write
    /// end: the warden reads the end of the file, stops the groups still listed (SIGTERM, then
    /// SIGKILL 0.2 s later) and exits. So a stage's children go with it, which the stage's own
    /// death signal cannot arrange.
    #[cfg(target_os = "linux")]
    pub mod warden {
        use super::{SIGKILL, SIGTERM, SLOTS};
        use std::sync::atomic::{AtomicI32, Ordering};
        use std::sync::Once;

        /// The runner's end of the pipe (-1: no warden).
        static PIPE: AtomicI32 = AtomicI32::new(-1);

        /// Descriptors the warden closes (all it may have inherited but its own).
        const MAX_FD: i32 = 4096;

        /// Starts the warden, once per process; without one (no pipe, no fork) the stages still
        /// have their death signal.
        pub fn start() {
            static ONCE: Once = Once::new();
            ONCE.call_once(|| {
                let mut fds = [0i32; 2];
                // SAFETY: pipe2 fills the two descriptors it is given room for.
                if unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) } != 0 {
                    return;
                }
                let [read_end, write_end] = fds;
                // SAFETY: the child only makes async-signal-safe calls (close, signal, setpgid,
                // read, kill, nanosleep, _exit) on its own stack, as a child of a threaded
                // process must.
                match unsafe { libc::fork() } {
                    0 => unsafe { watch(read_end) },
                    -1 => unsafe {
                        libc::close(read_end);
                        libc::close(write_end);
                    },
                    _ => {
                        // SAFETY: the read end is the warden's alone.
                        unsafe { libc::close(read_end) };
                        PIPE.store(write_end, Ordering::SeqCst);
                    }
                }
            });
        }

        /// Tells the warden a group started (`pgid > 0`) or ended (`-pgid`). A failed write (no
        /// warden, or a dead one) leaves the stage to its death signal.
        pub fn tell(group: i32) {
            let fd = PIPE.load(Ordering::SeqCst);
            if fd < 0 {
                return;
            }
            let bytes = group.to_ne_bytes();
            // SAFETY: writes four bytes from a live buffer; at most PIPE_BUF, so atomic.
            unsafe {
                libc::write(fd, bytes.as_ptr().cast(), bytes.len());
            }
        }

        /// The warden's life, in the forked child.
        unsafe fn watch(read_end: i32) -> ! {
            for fd in 0..MAX_FD {
                if fd != read_end {
                    libc::close(fd);
                }
            }
            // Out of the terminal's signals and job control: it must outlive the runner.
            libc::setpgid(0, 0);
            for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP, libc::SIGQUIT] {
                libc::signal(sig, libc::SIG_IGN);
            }
            let mut groups = [0i32; SLOTS];
            let mut record = [0u8; 4];
            loop {
                let n = libc::read(read_end, record.as_mut_ptr().cast(), record.len());
                if n == 4 {
                    let g = i32::from_ne_bytes(record);
                    if g > 0 {
                        if let Some(slot) = groups.iter_mut().find(|s| **s == 0) {
                            *slot = g;
                        }
                    } else if let Some(slot) = groups.iter_mut().find(|s| **s == -g) {
                        *slot = 0;
                    }
                    continue;
                }
                if n < 0 && *libc::__errno_location() == libc::EINTR {
                    continue;
                }
                break;
            }
            if groups.iter().any(|&g| g > 0) {
                for sig in [SIGTERM, SIGKILL] {
                    for &g in &groups {
                        if g > 0 {
                            libc::kill(-g, sig);
                        }
                    }
                    if sig == SIGTERM {
                        let grace = libc::timespec {
                            tv_sec: 0,
                            tv_nsec: 200_000_000,
                        };
                        libc::nanosleep(&grace, std::ptr::null_mut());
                    }
                }
            }
            libc::_exit(0)
        }
    }

    /// Makes `cmd` start its process in a new process group, sent SIGTERM (on Linux) when the
    /// thread that started it, which waits for it, dies with the runner.
    pub fn isolate(cmd: &mut std::process::Command) {
        use std::os::unix::process::CommandExt;
        cmd.process_group(0);
        #[cfg(target_os = "linux")]
        {
            let parent = std::process::id() as i32;
            // SAFETY: runs between fork and exec; prctl, getppid and _exit are async-signal-safe.
            unsafe {
                cmd.pre_exec(move || {
                    libc::prctl(
                        libc::PR_SET_PDEATHSIG,
                        libc::SIGTERM as libc::c_ulong,
                        0,
                        0,
                        0,
                    );
                    // The runner may have died before the death signal was set up.
                    if libc::getppid() != parent {
                        _exit(1);
                    }
                    Ok(())
                });
            }
        }
    }
}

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
    return interrupt::flagged() != 0;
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
        interrupt::install_flag();
    } else {
        interrupt::install();
    }
    // Remote stages start no process here for a warden to stop.
    #[cfg(target_os = "linux")]
    if ray.is_none() {
        interrupt::warden::start();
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
    if ray.is_some() && interrupt::flagged() != 0 {
        let _ = hasher.save(&cache_path);
        eprintln!(
            "\nfil run: interrupted; stopped the Ray jobs in flight (nothing is recorded for them)"
        );
        std::process::exit(128 + interrupt::flagged());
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
    interrupt::isolate(&mut command);
    let mut child = command
        .spawn()
        .map_err(|e| fail(format!("cannot start `{}`: {e}", stage.cmd[0])))?;
    #[cfg(unix)]
    let _tracked = interrupt::track(child.id());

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
