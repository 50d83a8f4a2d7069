//! `fil evaluate`: closed-loop drives of policies in fil-sim, scored challenge by challenge.
//!
//! The drives, their rows and the offline metrics are [`fil_steps::evaluate`]'s and
//! [`fil_steps::offline`]'s; this command maps its arguments to a [`Plan`], draws the progress bar
//! and the steering traces, and prints the summary.

use crate::args::parse_list;
use crate::{plot, progress};
use anyhow::{Context, Result};
use clap::Args;
use fil_sim::{Degradation, Style, Weather};
use fil_steps::evaluate::{
    closed_loop, load_models, open_data, summary_table, write_results, Candidate, Plan,
};
use fil_steps::offline::{self, Truth};
use std::path::PathBuf;

/// Arguments of `fil evaluate`.
#[derive(Args, Debug)]
pub struct EvaluateArgs {
    /// Policies to drive (they share the same worlds and seeds).
    #[arg(long, required = true, num_args = 1..)]
    pub model: Vec<PathBuf>,
    /// World style to drive in.
    #[arg(long, default_value = "neighborhood")]
    pub style: Style,
    /// World seed (several: comma-separated or one after another, e.g. 100,101,102 or
    /// 100 101 102 — one drive each).
    #[arg(long, default_value = "100", num_args = 1.., value_delimiter = ',')]
    pub seed: Vec<String>,
    /// Weathers, comma-separated (clear, rain, snow, fog, dust; optionally `:severity`).
    #[arg(long, default_value = "clear")]
    pub weather: String,
    /// Degradation of depth/semantic under weather: sensor-plausible or ground-truth.
    #[arg(long, default_value = "sensor-plausible")]
    pub degradation: Degradation,
    /// Laps per drive.
    #[arg(long, default_value_t = 1)]
    pub laps: u32,
    /// Control rate of the policy (Hz).
    #[arg(long, default_value_t = 10.0)]
    pub control_hz: f64,
    /// Cars driven in lockstep at most (0 = every drive at once). At each control tick the cars'
    /// frames are rendered in parallel and each model steers all of its cars with one batch
    /// inference; the results are bit for bit those of one car at a time. 1 drives one car at a
    /// time with one-frame inference (the reference).
    #[arg(long, default_value_t = 0)]
    pub cars: usize,
    /// Worker threads for rendering and inference, closed loop and offline (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Labelled frames to also compute offline metrics (MAE, RMSE against the expert), overall
    /// and per challenge kind of the frames' `challenge` label (obstacle windows, turns, straights).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Folder for steering-trace plots (policy vs expert): one per model × weather from the closed-loop
    /// drives, and one per model over the frames of `--data` (`offline-MODEL.png`).
    #[arg(long)]
    pub traces: Option<PathBuf>,
    /// Output per-challenge results (.parquet).
    #[arg(short, long)]
    pub output: PathBuf,
}

/// Runs `fil evaluate`.
pub fn run(a: &EvaluateArgs) -> Result<()> {
    let seeds: Vec<u64> = parse_list(&a.seed.join(","), "seed", |s| {
        s.parse::<u64>()
            .with_context(|| format!("seed `{s}` is not a number"))
    })?;
    let weathers: Vec<Weather> = parse_list(&a.weather, "weather", |s| {
        s.parse::<Weather>().map_err(|e| anyhow::anyhow!("{e}"))
    })?;
    let plan = Plan {
        style: a.style,
        seeds,
        weathers,
        degradation: a.degradation,
        laps: a.laps,
        control_hz: a.control_hz,
    };
    let models = load_models(&a.model)?;
    // `--data` is read in full before any drive: the stored content hash and every value.
    let data = match &a.data {
        Some(d) => Some((d, open_data(d)?)),
        None => None,
    };
    let course = plan.course()?;
    let pb = progress::bar(plan.drives(models.len()) as u64, "evaluate");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads)
        .build()
        .context("starting the worker threads")?;
    let results = pool.install(|| closed_loop(&plan, &models, &course, a.cars, || pb.inc(1)))?;
    if let Some(dir) = &a.traces {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for trace in &results.traces {
            let meta = &models[trace.model].meta;
            let name = format!("trace-{}-{}", meta.model_id, trace.weather.kind);
            let pts: Vec<(f64, f64, f64)> = trace
                .steps
                .iter()
                .map(|(t, p, e)| (*t, f64::from(*p), f64::from(*e)))
                .collect();
            plot::steering_trace(
                &dir.join(format!("{name}.png")),
                &format!(
                    "{} ({}) in {} {}",
                    meta.model_id, meta.role, a.style, trace.weather
                ),
                &pts,
            )?;
        }
    }
    pb.finish_and_clear();
    let summary = results.summary();
    let mut offline = serde_json::Map::new();
    // The models' offline lines, printed in model id order as the table stores them.
    let mut lines = std::collections::BTreeMap::new();
    if let Some((d, reader)) = data {
        let truth = Truth::read(&reader, d)?;
        for Candidate { policy, meta, .. } in &models {
            let scored =
                pool.install(|| offline::score(policy, &meta.model_id, &reader, d, &truth))?;
            offline.insert(meta.model_id.clone(), scored.metrics.to_json());
            lines.insert(&meta.model_id, scored.metrics.line(&meta.model_id));
            if let Some(dir) = &a.traces {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
                plot::steering_trace(
                    &dir.join(format!("offline-{}.png", meta.model_id)),
                    &format!(
                        "{} ({}) on {}: predicted vs expert steering",
                        meta.model_id,
                        meta.role,
                        d.display()
                    ),
                    &scored.trace,
                )?;
            }
        }
    }
    write_results(&a.output, &plan, &results, &summary, &offline)?;
    crate::out::print(&summary_table(&summary))?;
    for line in lines.values() {
        crate::out::line(line)?;
    }
    progress::log(format!(
        "{} challenge outcomes -> {}",
        results.rows.len(),
        a.output.display()
    ));
    Ok(())
}
