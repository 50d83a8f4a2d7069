//! `fil bench executor`: what handing stages to Ray costs. A synthetic pipeline of short
//! independent stages (each records a one-second drive) runs twice, in fresh folders: with the
//! local executor and through a Ray cluster (`fil run --executor ray`). Per stage, the Ray
//! executor's overhead is the time the runner took for it (deps stored, job submitted and
//! polled, outs fetched and hashed: its `STAGE.timing.json`) minus the time the worker's command
//! ran; the median and 95th percentile of it, the walls of both runs, and the bytes the deps and
//! outs moved through the store.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde_json::Value;

/// Arguments of `fil bench executor`.
#[derive(clap::Args, Debug, Clone)]
pub struct ExecutorArgs {
    /// The Ray dashboard's address (as `fil run --ray-address`).
    #[arg(long, value_name = "URL")]
    pub ray_address: String,
    /// The store the stages' files travel through (as `fil run --store`); the benchmark writes
    /// under a prefix of its own there.
    #[arg(long, value_name = "URL")]
    pub store: String,
    /// The fil command the Ray jobs run on the workers (as `fil run --ray-fil`; default: this
    /// binary, for a cluster on this machine).
    #[arg(long, value_name = "PATH")]
    pub ray_fil: Option<String>,
    /// Stages of the synthetic pipeline.
    #[arg(long, default_value_t = 100)]
    pub stages: usize,
    /// Stages run at once, locally and on Ray (`fil run -j`).
    #[arg(long, short = 'j', default_value_t = 2)]
    pub jobs: usize,
}

/// The synthetic pipeline: `n` independent stages, each a one-second drive of its own world.
fn pipeline(n: usize) -> String {
    let worlds: Vec<String> = (1..=n).map(|i| format!("\"{i}\"")).collect();
    format!(
        "# fil bench executor: {n} short independent stages.\n[params]\nout = \"out\"\nworlds = [{}]\n\n\
[stages.drive]\nmatrix = {{ w = \"${{worlds}}\" }}\n\
cmd = [\"${{fil}}\", \"record\", \"--style\", \"town\", \"--seed\", \"${{w}}\", \"--duration\", \"1\", \"-o\", \"${{out}}/w${{w}}.mcap\"]\n\
outs = [\"${{out}}/w${{w}}.mcap\"]\n",
        worlds.join(", ")
    )
}

/// Runs `fil run` in `dir` with `extra` arguments; returns its wall time in seconds.
fn run_pipeline(exe: &Path, dir: &Path, jobs: usize, extra: &[String]) -> Result<f64> {
    let t0 = Instant::now();
    let out = Command::new(exe)
        .current_dir(dir)
        .args(["run", "bench.toml", "-j", &jobs.to_string()])
        .args(extra)
        .output()
        .with_context(|| format!("running {} run in {}", exe.display(), dir.display()))?;
    let took = t0.elapsed().as_secs_f64();
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let tail: Vec<&str> = err.lines().rev().take(20).collect();
        bail!(
            "the synthetic pipeline failed in {} ({}):\n{}",
            dir.display(),
            out.status,
            tail.into_iter().rev().collect::<Vec<_>>().join("\n")
        );
    }
    Ok(took)
}

/// The `q` quantile of sorted `v` (linear between the two nearest ranks).
fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let pos = q * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// Runs `fil bench executor`: the figures, by name.
pub fn run(a: &ExecutorArgs, seed: u64) -> Result<BTreeMap<String, f64>> {
    if a.stages == 0 || a.jobs == 0 {
        bail!("--stages and -j must be at least 1");
    }
    let exe = std::env::current_exe().context("locating the fil binary")?;
    let tmp = tempfile::tempdir().context("creating a temporary folder")?;
    let text = pipeline(a.stages);
    let (local, ray) = (tmp.path().join("local"), tmp.path().join("ray"));
    for d in [&local, &ray] {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
        std::fs::write(d.join("bench.toml"), &text)
            .with_context(|| format!("writing {}", d.join("bench.toml").display()))?;
    }
    eprintln!(
        "bench executor: {} stages, -j {}, locally in {}",
        a.stages,
        a.jobs,
        local.display()
    );
    let local_s = run_pipeline(&exe, &local, a.jobs, &[])?;
    // A prefix of its own in the store: no result of an earlier run answers for a stage.
    let prefix = format!(
        "fil-bench-executor-{}-{seed}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_millis())
            .unwrap_or(0)
    );
    let store = if a.store.contains("://") {
        format!("{}/{prefix}", a.store.trim_end_matches('/'))
    } else {
        Path::new(&a.store).join(&prefix).display().to_string()
    };
    let worker = a
        .ray_fil
        .clone()
        .unwrap_or_else(|| exe.display().to_string());
    eprintln!(
        "bench executor: the same through Ray at {} (store {store})",
        a.ray_address
    );
    let ray_s = run_pipeline(
        &exe,
        &ray,
        a.jobs,
        &[
            "--executor".into(),
            "ray".into(),
            "--ray-address".into(),
            a.ray_address.clone(),
            "--store".into(),
            store,
            "--ray-fil".into(),
            worker,
        ],
    )?;
    let logs = ray.join("bench.ray-logs");
    let mut overhead = Vec::new();
    let mut own = Vec::new();
    let (mut bytes, mut nodes) = (0u64, std::collections::BTreeSet::new());
    for entry in std::fs::read_dir(&logs).with_context(|| format!("reading {}", logs.display()))? {
        let path = entry?.path();
        if !path.to_string_lossy().ends_with(".timing.json") {
            continue;
        }
        let v: Value = serde_json::from_slice(
            &std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?,
        )
        .with_context(|| format!("{}: not JSON", path.display()))?;
        let (runner, stage) = (v["runner_s"].as_f64(), v["stage_s"].as_f64());
        let (Some(runner), Some(stage)) = (runner, stage) else {
            bail!("{}: no runner_s and stage_s", path.display());
        };
        overhead.push(runner - stage);
        own.push(stage);
        // Deps go up from the runner; outs up from the worker and down to the runner.
        bytes += v["dep_bytes"].as_u64().unwrap_or(0) + 2 * v["out_bytes"].as_u64().unwrap_or(0);
        if let Some(n) = v["ray_node_id"].as_str() {
            nodes.insert(n.to_string());
        }
    }
    if overhead.len() != a.stages {
        bail!(
            "{} holds the timing of {} stages, not {}",
            logs.display(),
            overhead.len(),
            a.stages
        );
    }
    overhead.sort_by(f64::total_cmp);
    own.sort_by(f64::total_cmp);
    let mut m = BTreeMap::new();
    m.insert("stages".into(), a.stages as f64);
    m.insert("jobs".into(), a.jobs as f64);
    m.insert("local_wall_s".into(), local_s);
    m.insert("ray_wall_s".into(), ray_s);
    m.insert("overhead_median_s".into(), quantile(&overhead, 0.5));
    m.insert("overhead_p95_s".into(), quantile(&overhead, 0.95));
    m.insert("stage_median_s".into(), quantile(&own, 0.5));
    m.insert("store_bytes".into(), bytes as f64);
    m.insert("ray_nodes".into(), nodes.len() as f64);
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_between_ranks() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile(&v, 0.5), 2.5);
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&v, 1.0), 4.0);
        assert!(quantile(&[], 0.5).is_nan());
    }

    #[test]
    fn the_pipeline_has_one_stage_per_world() {
        let text = pipeline(3);
        assert!(text.contains("worlds = [\"1\", \"2\", \"3\"]"), "{text}");
        assert!(text.contains("\"--duration\", \"1\""), "{text}");
    }
}
