//! `fil run PIPELINE.toml`: a make-style pipeline runner with a content-hash cache. The `fil`
//! binary parses the arguments into [`RunOptions`], [`Action`] and [`Executor`] and calls [`run`];
//! `fil stage exec` calls [`worker::exec`].
//!
//! A pipeline file declares params and stages:
//!
//! ```toml
//! params_file = "params.toml"          # optional; overlays [params]
//!
//! [params]
//! seed = 1
//! seconds = 30
//! sensors = ["rgb", "depth"]
//!
//! [stages.record]
//! cmd = ["${fil}", "record", "--duration", "${seconds}", "--seed", "${seed}", "-o", "data/run.mcap"]
//! outs = ["data/run.mcap"]
//!
//! [stages.train]
//! matrix = { sensor = "${sensors}" }   # or a literal list: ["rgb", "depth"]
//! cmd = ["${fil}", "train-local", "--sensor", "${sensor}", "--data", "data/frames.parquet", "-o", "models/${sensor}.st"]
//! deps = ["data/frames.parquet"]               # written by a `fil render` stage
//! outs = ["models/${sensor}.st"]
//! params = ["train.lr"]                # params read other than through ${...}
//! ```
//!
//! * Every stage runs with the pipeline file's folder as working directory; relative `deps` and
//!   `outs` are relative to it too.
//! * `cmd` is an argv (no shell). `${name}` interpolates a param, a matrix variable, or `fil` (the
//!   running `fil` binary); `$${` is a literal `${`; a lone `$` stays as is. An item that is exactly
//!   `${p}` with `p` an array param splices one argv item (dep, out) per element. Nested param
//!   tables are addressed with dots (`${train.lr}`).
//! * `matrix` expands a stage into one stage per combination, named `NAME@var=value,...`.
//! * Param precedence, lowest first: `[params]`, `params_file`, `--set key=value`, `--seed N`
//!   (which sets the param `seed`).
//! * Staleness is by content, recorded in `PIPELINE.lock` (JSON, sorted keys): a stage reruns when
//!   its command, a param it reads, a dep's or out's sha256 changed, or an out is missing. Deps are
//!   hashed when the stage is about to run, so a rerun upstream stage whose outs come out
//!   identical does not rerun its dependants (early cutoff). File hashes are cached by (size,
//!   mtime, inode) in `PIPELINE.hashes`. Folders hash recursively in sorted order.
//! * A failing stage blocks its dependants; independent stages continue; the run exits non-zero.
//! * `--executor ray --ray-address http://HOST:8265 --store URL` runs each stage as a Ray job
//!   (see `ray`), its deps and outs carried by the object store (`store`) to and from
//!   `fil stage exec` on the workers (`worker`); a stage's optional `cpus` and `gpus` (numbers)
//!   are what its job reserves (1 CPU by default). The lock is the one a local run writes.

mod error;
pub mod exec;
pub mod graph;
#[cfg(unix)]
mod interrupt;
pub mod lock;
pub mod progress;
#[cfg(feature = "remote")]
pub mod ray;
pub mod rusage;
pub mod spec;
#[cfg(feature = "remote")]
pub mod store;
#[cfg(test)]
mod tests;
#[cfg(feature = "remote")]
pub mod worker;

pub use error::{Context, PipelineError, Result};

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use exec::{Options, Outcome};
use graph::Graph;
use progress::Reporter;
use spec::Pipeline;

/// What `fil run` is asked to do with a pipeline.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The pipeline file (TOML). Stages run in its folder.
    pub pipeline: PathBuf,
    /// The `fil` binary `${fil}` stands for.
    pub fil: PathBuf,
    /// Stages run at most at once (at least 1).
    pub jobs: usize,
    /// Stages to rerun even when up to date: a full name, a matrix base name or a `*` glob.
    pub force: Option<String>,
    /// Param overrides, `key=value`.
    pub set: Vec<String>,
    /// The param `seed`, set last.
    pub seed: Option<u64>,
}

/// What [`run`] does once the pipeline is loaded and checked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Run the stale stages.
    Run,
    /// Every stage, and the command of those that would run; nothing runs.
    DryRun,
    /// The stale stages and why; nothing runs.
    Status,
    /// The stage graph as text; nothing runs.
    Dag(DagFormat),
}

/// The text formats of the stage graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DagFormat {
    /// A mermaid flowchart.
    Mermaid,
    /// Graphviz dot.
    Dot,
}

/// Where the stages run.
#[derive(Debug, Clone)]
pub enum Executor {
    /// As child processes of the runner.
    Local,
    /// As Ray jobs, files through the object store.
    #[cfg(feature = "remote")]
    Ray {
        /// The dashboard's address, `http://HOST:8265`.
        address: String,
        /// The store URL.
        store: String,
        /// The fil command the workers run.
        worker_fil: String,
        /// A fil binary to send with every job instead (run as `./fil` in its working folder).
        upload_fil: Option<PathBuf>,
    },
}

/// Loads and checks the pipeline of `opts`, then does `action`: returns the text of
/// [`Action::DryRun`], [`Action::Status`] and [`Action::Dag`] for the caller to print, or runs
/// the stale stages here or on Ray ([`Action::Run`], `None`), an error naming the failed stages
/// when any failed.
pub fn run(opts: &RunOptions, action: Action, executor: &Executor) -> Result<Option<String>> {
    if opts.jobs == 0 {
        bail!("-j/--jobs must be at least 1");
    }
    let pipeline = spec::load(&opts.pipeline, &opts.set, opts.seed, &opts.fil)?;
    let graph = Graph::build(&pipeline)?;
    let force = match &opts.force {
        Some(pattern) => select(&pipeline, pattern)?,
        None => BTreeSet::new(),
    };
    match action {
        Action::Dag(DagFormat::Mermaid) => return Ok(Some(graph.to_mermaid(&pipeline))),
        Action::Dag(DagFormat::Dot) => return Ok(Some(graph.to_dot(&pipeline))),
        Action::DryRun | Action::Status => {
            let dry_run = action == Action::DryRun;
            return describe_plan(&pipeline, &graph, &force, dry_run).map(Some);
        }
        Action::Run => {}
    }
    let remote: Option<Arc<dyn exec::Remote>> = match executor {
        Executor::Local => None,
        #[cfg(feature = "remote")]
        Executor::Ray {
            address,
            store,
            worker_fil,
            upload_fil,
        } => Some(Arc::new(ray::Ray::connect(&ray::RayOptions {
            address: address.clone(),
            store: store.clone(),
            worker_fil: worker_fil.clone(),
            upload_fil: upload_fil.clone(),
            logs: pipeline.lock_path().with_extension("ray-logs"),
        })?)),
    };

    let t0 = Instant::now();
    let rep = Arc::new(Reporter::auto());
    if let Some(remote) = &remote {
        rep.line(&format!("executor: {}", remote.describe()));
    }
    let exec_opts = Options {
        jobs: opts.jobs,
        force,
    };
    let summary = exec::execute_on(&pipeline, &graph, &exec_opts, &rep, remote)?;
    let failed = summary.with(Outcome::Failed);
    let blocked = summary.with(Outcome::Blocked);
    rep.line(&format!(
        "{}: {} ran, {} up to date, {} failed, {} blocked in {:.1} s",
        pipeline.path.display(),
        summary.with(Outcome::Ran).len(),
        summary.with(Outcome::Skipped).len(),
        failed.len(),
        blocked.len(),
        t0.elapsed().as_secs_f64()
    ));
    if !failed.is_empty() {
        bail!(
            "{}: stage(s) failed: {}{}",
            pipeline.path.display(),
            failed.join(", "),
            if blocked.is_empty() {
                String::new()
            } else {
                format!("; not run: {}", blocked.join(", "))
            }
        );
    }
    Ok(None)
}

/// The stages `pattern` names: `*`-glob on the full name (`train@sensor=rgb`) or the base name
/// (`train`, every matrix expansion). Matching nothing is an error.
fn select(pipeline: &Pipeline, pattern: &str) -> Result<BTreeSet<usize>> {
    let picked: BTreeSet<usize> = pipeline
        .stages
        .iter()
        .enumerate()
        .filter(|(_, s)| glob(pattern, &s.name) || glob(pattern, &s.base))
        .map(|(i, _)| i)
        .collect();
    if picked.is_empty() {
        let names: Vec<&str> = pipeline.stages.iter().map(|s| s.name.as_str()).collect();
        bail!(
            "--force {pattern}: no such stage (stages: {})",
            names.join(", ")
        );
    }
    Ok(picked)
}

/// Matches `text` against `pattern`, where `*` matches any run of characters.
fn glob(pattern: &str, text: &str) -> bool {
    let p: Vec<char> = pattern.chars().collect();
    let t: Vec<char> = text.chars().collect();
    // Classic two-pointer wildcard match with backtracking to the last `*`.
    let (mut pi, mut ti) = (0, 0);
    let mut star: Option<(usize, usize)> = None;
    while ti < t.len() {
        if pi < p.len() && p[pi] == '*' {
            star = Some((pi, ti));
            pi += 1;
        } else if pi < p.len() && p[pi] == t[ti] {
            pi += 1;
            ti += 1;
        } else if let Some((sp, st)) = star {
            pi = sp + 1;
            ti = st + 1;
            star = Some((sp, st + 1));
        } else {
            return false;
        }
    }
    p[pi..].iter().all(|&c| c == '*')
}

/// The text of `--dry-run` (every stage, with the command of those that would run) or `--status`
/// (stale stages only, and a count).
fn describe_plan(
    pipeline: &Pipeline,
    graph: &Graph,
    force: &BTreeSet<usize>,
    dry_run: bool,
) -> Result<String> {
    let plan = exec::plan(pipeline, graph, force)?;
    let mut s = String::new();
    let mut stale = 0;
    for (i, reason) in &plan {
        let stage = &pipeline.stages[*i];
        match reason {
            Some(r) => {
                stale += 1;
                if dry_run {
                    s.push_str(&format!("would run   {}: {r}\n", stage.name));
                    s.push_str(&format!(
                        "            $ {}\n",
                        exec::shell_words(&stage.cmd)
                    ));
                } else {
                    s.push_str(&format!("stale       {}: {r}\n", stage.name));
                }
            }
            None if dry_run => s.push_str(&format!("up to date  {}\n", stage.name)),
            None => {}
        }
    }
    if !dry_run {
        if stale == 0 {
            s.push_str(&format!("all {} stages up to date\n", plan.len()));
        } else {
            s.push_str(&format!("{stale} of {} stages stale\n", plan.len()));
        }
    }
    Ok(s)
}
