//! `fil run PIPELINE.toml`: a make-style pipeline runner with a content-hash cache.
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
//!   (see [`ray`]), its deps and outs carried by the object store ([`store`]) to and from
//!   `fil stage exec` on the workers ([`worker`]); a stage's optional `cpus` and `gpus` (numbers)
//!   are what its job reserves (1 CPU by default). The lock is the one a local run writes.

mod exec;
mod graph;
mod lock;
mod progress;
mod ray;
mod spec;
mod store;
#[cfg(test)]
mod tests;
mod worker;

pub use worker::{run as stage, StageArgs};

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};

use exec::{Options, Outcome};
use graph::Graph;
use progress::Reporter;
use ray::{Ray, RayOptions};
use spec::Pipeline;

/// Arguments of `fil run`.
#[derive(clap::Args, Debug, Clone)]
pub struct RunArgs {
    /// Pipeline file (TOML). Stages run in its folder.
    pub pipeline: PathBuf,
    /// Run up to N independent stages at once.
    #[arg(short = 'j', long, default_value_t = 1)]
    pub jobs: usize,
    /// Print which stages would run and why; run nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Rerun STAGE even if up to date (a full name, a matrix base name, or a `*` glob); all stages
    /// without a value.
    #[arg(long, value_name = "STAGE", num_args = 0..=1, default_missing_value = "*")]
    pub force: Option<String>,
    /// Print the stage graph (mermaid or dot) and exit.
    #[arg(long, value_name = "FORMAT", num_args = 0..=1, default_missing_value = "mermaid")]
    pub dag: Option<String>,
    /// List stale stages and why, and exit.
    #[arg(long)]
    pub status: bool,
    /// Override a param: --set key=value (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Also pass this seed as the param `seed` (`${seed}` in the stages' commands; the README
    /// lists the fil commands that take --seed).
    #[arg(long)]
    pub seed: Option<u64>,
}

/// `fil run`'s arguments: the pipeline's ([`RunArgs`]) and where its stages run.
#[derive(clap::Args, Debug, Clone)]
pub struct RunCommand {
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub executor: ExecutorArgs,
}

/// Where `fil run`'s stages run.
#[derive(clap::Args, Debug, Clone)]
pub struct ExecutorArgs {
    /// Where the stages run: here, or each as a job on a Ray cluster (needs --ray-address and
    /// --store; the fil binary must be on the workers, see --ray-fil).
    #[arg(long, value_enum, default_value_t = ExecutorKind::Local)]
    pub executor: ExecutorKind,
    /// The Ray dashboard's address for --executor ray, e.g. http://127.0.0.1:8265. A token in
    /// RAY_AUTH_TOKEN is sent as `Authorization: Bearer`.
    #[arg(long, value_name = "URL")]
    pub ray_address: Option<String>,
    /// The object store that carries deps and outs between the runner and the Ray workers:
    /// file:///folder (or a path), s3://bucket/prefix, gs://..., az://...
    #[arg(long, value_name = "URL")]
    pub store: Option<String>,
    /// The fil command the Ray jobs run on the workers: a name on their PATH, or a path there.
    /// It must be the same build as this fil.
    #[arg(long, value_name = "PATH", default_value = "fil")]
    pub ray_fil: String,
}

/// Where `fil run` runs the stages.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExecutorKind {
    /// As child processes of the runner.
    Local,
    /// As Ray jobs (Ray's Jobs REST API), files through the object store.
    Ray,
}

impl Default for ExecutorArgs {
    fn default() -> Self {
        ExecutorArgs {
            executor: ExecutorKind::Local,
            ray_address: None,
            store: None,
            ray_fil: "fil".into(),
        }
    }
}

/// Runs `fil run` with its executor arguments (see [`run_on`]).
pub fn run_command(cmd: &RunCommand) -> Result<()> {
    run_on(&cmd.run, &cmd.executor)
}

/// Runs `fil run` with the local executor (see [`run_on`]).
#[cfg(test)]
pub fn run(args: &RunArgs) -> Result<()> {
    run_on(args, &ExecutorArgs::default())
}

/// Runs `fil run`: loads and checks the pipeline, then prints the graph (`--dag`), the stale
/// stages (`--status`), the plan (`--dry-run`), or runs the stale stages, here or on Ray.
pub fn run_on(args: &RunArgs, exec_args: &ExecutorArgs) -> Result<()> {
    if args.jobs == 0 {
        bail!("-j/--jobs must be at least 1");
    }
    let fil = std::env::current_exe().context("cannot locate the running fil binary")?;
    let pipeline = spec::load(&args.pipeline, &args.set, args.seed, &fil)?;
    let graph = Graph::build(&pipeline)?;
    let force = match &args.force {
        Some(pattern) => select(&pipeline, pattern)?,
        None => BTreeSet::new(),
    };

    if let Some(format) = &args.dag {
        let text = match format.as_str() {
            "mermaid" => graph.to_mermaid(&pipeline),
            "dot" => graph.to_dot(&pipeline),
            other => bail!("--dag {other}: expected mermaid or dot"),
        };
        crate::out::print(&text)?;
        return Ok(());
    }
    if args.status || args.dry_run {
        crate::out::print(&describe_plan(&pipeline, &graph, &force, args.dry_run)?)?;
        return Ok(());
    }

    let ray = match exec_args.executor {
        ExecutorKind::Local => {
            if exec_args.ray_address.is_some() || exec_args.store.is_some() {
                bail!("--ray-address and --store are for --executor ray");
            }
            None
        }
        ExecutorKind::Ray => {
            let (Some(address), Some(store)) = (&exec_args.ray_address, &exec_args.store) else {
                bail!(
                    "--executor ray needs --ray-address http://HOST:8265 (the Ray dashboard) and \
                     --store URL (file:///folder, s3://bucket/prefix, ...)"
                );
            };
            let ray = Ray::connect(&RayOptions {
                address: address.clone(),
                store: store.clone(),
                worker_fil: exec_args.ray_fil.clone(),
                logs: pipeline.lock_path().with_extension("ray-logs"),
            })?;
            Some(Arc::new(ray))
        }
    };

    let t0 = Instant::now();
    let rep = Arc::new(Reporter::auto());
    if let Some(ray) = &ray {
        rep.line(&format!("executor: {}", ray.describe()));
    }
    let opts = Options {
        jobs: args.jobs,
        force,
    };
    let summary = match ray {
        None => exec::execute(&pipeline, &graph, &opts, &rep)?,
        ray => exec::execute_on(&pipeline, &graph, &opts, &rep, ray)?,
    };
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
    Ok(())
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
