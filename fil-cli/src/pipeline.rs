//! `fil run` and `fil stage`: their arguments, mapped onto `fil_pipeline`'s options (the runner,
//! its lock, graph and executors live there; see that crate's documentation for the pipeline file).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use fil_pipeline::{Action, DagFormat, Executor, RunOptions};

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
    /// Send this fil binary with every Ray job instead of running the workers' own: it is
    /// uploaded once per build into the cluster (a runtime_env working_dir package, the way
    /// `ray job submit --working-dir` sends files) and run as `./fil`. No fil is needed on the
    /// workers, only the same platform.
    #[arg(long, conflicts_with = "ray_fil")]
    pub ray_upload_fil: bool,
}

/// Where `fil run` runs the stages.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExecutorKind {
    /// As child processes of the runner.
    Local,
    /// As Ray jobs (Ray's Jobs REST API), files through the object store.
    Ray,
}

/// Runs `fil run`: maps the arguments onto [`fil_pipeline::run`] and prints the text it returns
/// (`--dag`, `--status`, `--dry-run`).
pub fn run_command(cmd: &RunCommand) -> Result<()> {
    let args = &cmd.run;
    let exec_args = &cmd.executor;
    let action = match &args.dag {
        Some(format) => Action::Dag(match format.as_str() {
            "mermaid" => DagFormat::Mermaid,
            "dot" => DagFormat::Dot,
            other => bail!("--dag {other}: expected mermaid or dot"),
        }),
        None if args.dry_run => Action::DryRun,
        None if args.status => Action::Status,
        None => Action::Run,
    };
    let fil = std::env::current_exe().context("cannot locate the running fil binary")?;
    // Where the stages run matters only when they run.
    let executor = match exec_args.executor {
        _ if action != Action::Run => Executor::Local,
        ExecutorKind::Local => {
            if exec_args.ray_address.is_some() || exec_args.store.is_some() {
                bail!("--ray-address and --store are for --executor ray");
            }
            Executor::Local
        }
        ExecutorKind::Ray => {
            let (Some(address), Some(store)) = (&exec_args.ray_address, &exec_args.store) else {
                bail!(
                    "--executor ray needs --ray-address http://HOST:8265 (the Ray dashboard) and \
                     --store URL (file:///folder, s3://bucket/prefix, ...)"
                );
            };
            Executor::Ray {
                address: address.clone(),
                store: store.clone(),
                worker_fil: exec_args.ray_fil.clone(),
                upload_fil: if exec_args.ray_upload_fil {
                    Some(fil.clone())
                } else {
                    None
                },
            }
        }
    };
    let opts = RunOptions {
        pipeline: args.pipeline.clone(),
        fil,
        jobs: args.jobs,
        force: args.force.clone(),
        set: args.set.clone(),
        seed: args.seed,
    };
    if let Some(text) = fil_pipeline::run(&opts, action, &executor)? {
        crate::out::print(&text)?;
    }
    Ok(())
}

/// `fil stage`: the worker side of remote pipeline runs.
#[derive(clap::Args, Debug, Clone)]
pub struct StageArgs {
    #[command(subcommand)]
    pub command: StageCommand,
}

/// The subcommands of `fil stage`.
#[derive(clap::Subcommand, Debug, Clone)]
pub enum StageCommand {
    /// Run one stored stage: fetch its deps, run it, store its outs and its result.
    Exec(ExecArgs),
}

/// Arguments of `fil stage exec`.
#[derive(clap::Args, Debug, Clone)]
pub struct ExecArgs {
    /// The store the runner put the task in (the runner's --store).
    #[arg(long, value_name = "URL")]
    pub store: String,
    /// The task's key (the sha256 the runner printed).
    #[arg(long, value_name = "KEY")]
    pub task: String,
}

/// Runs `fil stage`.
pub fn stage(args: &StageArgs) -> Result<()> {
    match &args.command {
        StageCommand::Exec(a) => Ok(fil_pipeline::worker::exec(&a.store, &a.task)?),
    }
}
