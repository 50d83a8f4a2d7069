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

mod exec;
mod graph;
mod lock;
mod progress;
mod spec;
#[cfg(test)]
mod tests;

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};

use exec::{Options, Outcome};
use graph::Graph;
use progress::Reporter;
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

/// Runs `fil run`: loads and checks the pipeline, then prints the graph (`--dag`), the stale
/// stages (`--status`), the plan (`--dry-run`), or runs the stale stages.
pub fn run(args: &RunArgs) -> Result<()> {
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

    let t0 = Instant::now();
    let rep = Arc::new(Reporter::auto());
    let opts = Options {
        jobs: args.jobs,
        force,
    };
    let summary = exec::execute(&pipeline, &graph, &opts, &rep)?;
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
