//! `fil evaluate`: closed-loop drives of policies in fil-sim, scored challenge by challenge.

use crate::args::parse_list;
use crate::{plot, progress};
use anyhow::{Context, Result};
use clap::Args;
use fil_formats::{write_eval, EvalRow, FrameReader};
use fil_sim::{
    CameraConfig, Degradation, DriveConfig, ExpertTimes, Style, Weather, World, WorldSpec,
};
use fil_steps::evaluate::{drive_all, summary_table, training_worlds, Drive};
use fil_steps::stats::{summarise, DriveTotals};
use fil_train::{FrameKind, Policy};
use std::collections::BTreeMap;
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

/// One control step of a drive's trace: (time, the driver's steer, the expert's steer).
type Step = (f64, f32, f32);

/// Runs `fil evaluate`.
pub fn run(a: &EvaluateArgs) -> Result<()> {
    let seeds: Vec<u64> = parse_list(&a.seed.join(","), "seed", |s| {
        s.parse::<u64>()
            .with_context(|| format!("seed `{s}` is not a number"))
    })?;
    let weathers: Vec<Weather> = parse_list(&a.weather, "weather", |s| {
        s.parse::<Weather>().map_err(|e| anyhow::anyhow!("{e}"))
    })?;
    let mut models = Vec::new();
    for m in &a.model {
        let (policy, meta) = Policy::load(m).with_context(|| format!("loading {}", m.display()))?;
        if models
            .iter()
            .any(|(_, mm, _): &(Policy, fil_formats::ModelMeta, _)| mm.model_id == meta.model_id)
        {
            anyhow::bail!(
                "{}: model id `{}` is given twice",
                m.display(),
                meta.model_id
            );
        }
        let worlds = training_worlds(&meta).with_context(|| format!("reading {}", m.display()))?;
        models.push((policy, meta, worlds));
    }
    // `--data` is read in full before any drive: the stored content hash and every value.
    let data = match &a.data {
        Some(d) => {
            let reader =
                FrameReader::open(d).with_context(|| format!("opening {}", d.display()))?;
            reader
                .verify()
                .with_context(|| format!("verifying {}", d.display()))?;
            Some((d, reader))
        }
        None => None,
    };
    let worlds: Vec<World> = seeds
        .iter()
        .map(|s| {
            World::generate(&WorldSpec::new(a.style, *s))
                .with_context(|| format!("generating {} seed {s}", a.style))
        })
        .collect::<Result<_>>()?;
    // The expert's times through each world's challenges (the judge's turn time-outs), measured
    // once per world for all of its drives.
    let experts: Vec<ExpertTimes> = worlds.iter().map(fil_sim::measure_expert_times).collect();
    // Every (model, weather, world) drive, in this fixed order: the results are gathered in it,
    // whatever the batching.
    let (nw, ns) = (weathers.len(), worlds.len());
    let jobs: Vec<(usize, usize, usize)> = (0..models.len())
        .flat_map(|m| (0..nw).flat_map(move |w| (0..ns).map(move |s| (m, w, s))))
        .collect();
    let drives: Vec<Drive> = jobs
        .iter()
        .map(|&(m, w, s)| {
            let (policy, meta, _) = &models[m];
            let spec = policy.spec();
            Ok(Drive {
                policy: m,
                world: &worlds[s],
                expert: &experts[s],
                cfg: DriveConfig {
                    seed: seeds[s],
                    laps: a.laps,
                    weather: weathers[w],
                    degradation: a.degradation,
                    camera: CameraConfig::new(spec.input_height, spec.input_width)?,
                    sensor: policy.sensor(),
                    control_hz: a.control_hz,
                },
                what: format!(
                    "driving {} in {} {} seed {}",
                    meta.model_id, a.style, weathers[w], seeds[s]
                ),
            })
        })
        .collect::<Result<_>>()?;
    let policies: Vec<&Policy> = models.iter().map(|(p, _, _)| p).collect();
    let pb = progress::bar(jobs.len() as u64, "evaluate");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads)
        .build()
        .context("starting the worker threads")?;
    let reports = pool.install(|| drive_all(&policies, &drives, a.cars, || pb.inc(1)))?;
    let mut rows = Vec::new();
    let mut totals: BTreeMap<(String, String), DriveTotals> = BTreeMap::new();
    // (model, weather) -> the first seed's trace.
    let mut traces: BTreeMap<(usize, usize), &[Step]> = BTreeMap::new();
    for (&(m, w, s), report) in jobs.iter().zip(&reports) {
        let (_, meta, trained_on) = &models[m];
        let (seed, weather) = (seeds[s], &weathers[w]);
        let training_world = trained_on.contains(&(a.style.to_string(), seed));
        let t = totals
            .entry((meta.model_id.clone(), weather.to_string()))
            .or_default();
        t.interventions += u64::from(report.interventions);
        t.distance_m += report.distance_m;
        t.sim_time_s += report.sim_time_s;
        let per = report.distance_m / report.outcomes.len().max(1) as f64;
        let challenges = worlds[s].challenges();
        for o in &report.outcomes {
            let obstacle_kind = challenges
                .iter()
                .find(|c| c.id == o.challenge_id)
                .and_then(|c| c.obstacle_kind)
                .map(|k| serde_json::to_value(k).map(|v| v.as_str().unwrap_or("").to_string()))
                .transpose()?;
            rows.push(EvalRow {
                model_id: meta.model_id.clone(),
                sensor: meta.sensor.name().to_string(),
                role: meta.role.to_string(),
                style: a.style.to_string(),
                seed,
                weather: weather.to_string(),
                lap: o.lap,
                challenge_kind: serde_json::to_value(o.kind)?
                    .as_str()
                    .unwrap_or("")
                    .to_string(),
                challenge_id: o.challenge_id,
                passed: o.passed,
                failure_reason: o.reason.clone(),
                distance_m: per,
                training_world,
                obstacle_kind,
            });
        }
        // The first world's trace stands for each model x weather.
        traces.entry((m, w)).or_insert(&report.trace);
    }
    if let Some(dir) = &a.traces {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for ((m, w), trace) in &traces {
            let (_, meta, _) = &models[*m];
            let weather = &weathers[*w];
            let name = format!("trace-{}-{}", meta.model_id, weather.kind);
            let pts: Vec<(f64, f64, f64)> = trace
                .iter()
                .map(|(t, p, e)| (*t, f64::from(*p), f64::from(*e)))
                .collect();
            plot::steering_trace(
                &dir.join(format!("{name}.png")),
                &format!(
                    "{} ({}) in {} {}",
                    meta.model_id, meta.role, a.style, weather
                ),
                &pts,
            )?;
        }
    }
    pb.finish_and_clear();
    let summary = summarise(&rows, &totals);
    let mut offline = serde_json::Map::new();
    if let Some((d, reader)) = data {
        // scene id -> (expert steering, challenge kind of the frame).
        let truth: BTreeMap<String, (f32, FrameKind)> = reader
            .read_meta()
            .with_context(|| format!("reading {}", d.display()))?
            .into_iter()
            .filter_map(|(m, l)| {
                l.map(|l| {
                    let kind = FrameKind::of_label(l.challenge.as_deref());
                    (m.scene_id, (l.steering, kind))
                })
            })
            .collect();
        if truth.is_empty() {
            anyhow::bail!("{}: no labels for offline metrics", d.display());
        }
        for (policy, meta, _) in &models {
            let preds = pool
                .install(|| fil_train::predict_dataset(policy, &reader, 64))
                .with_context(|| format!("running {} on {}", meta.model_id, d.display()))?;
            let pairs: Vec<(f32, f32, FrameKind)> = preds
                .iter()
                .filter_map(|(s, p)| truth.get(s).map(|(t, k)| (*p, *t, *k)))
                .collect();
            let (mae, rmse, n) = fil_steps::stats::errors(pairs.iter().map(|(p, t, _)| (*p, *t)));
            let mut by_kind = serde_json::Map::new();
            for kind in FrameKind::SCORED {
                let (mae, rmse, n) = fil_steps::stats::errors(
                    pairs
                        .iter()
                        .filter(|(_, _, k)| *k == kind)
                        .map(|(p, t, _)| (*p, *t)),
                );
                // No frame of the kind: null (JSON has no NaN).
                let num = |v: f64| (n > 0).then_some(v);
                by_kind.insert(
                    kind.name().to_string(),
                    serde_json::json!({"mae": num(mae), "rmse": num(rmse), "frames": n}),
                );
            }
            offline.insert(
                meta.model_id.clone(),
                serde_json::json!({"mae": mae, "rmse": rmse, "frames": n, "by_kind": by_kind}),
            );
            if let Some(dir) = &a.traces {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
                let pts: Vec<(f64, f64, f64)> = preds
                    .iter()
                    .enumerate()
                    .filter_map(|(i, (s, p))| {
                        truth
                            .get(s)
                            .map(|(t, _)| (i as f64, f64::from(*p), f64::from(*t)))
                    })
                    .collect();
                plot::steering_trace(
                    &dir.join(format!("offline-{}.png", meta.model_id)),
                    &format!(
                        "{} ({}) on {}: predicted vs expert steering",
                        meta.model_id,
                        meta.role,
                        d.display()
                    ),
                    &pts,
                )?;
            }
        }
    }
    let extra = serde_json::json!({
        "style": a.style.to_string(),
        "seeds": seeds,
        "laps": a.laps,
        "degradation": a.degradation,
        "totals": totals.iter().map(|((m, w), t)| serde_json::json!({"model_id": m, "weather": w, "totals": t})).collect::<Vec<_>>(),
        "summary": summary,
        "offline": offline,
    });
    write_eval(&a.output, &rows, extra)
        .with_context(|| format!("writing {}", a.output.display()))?;
    crate::out::print(&summary_table(&summary))?;
    for (m, v) in &offline {
        crate::out::line(&offline_line(m, v))?;
    }
    progress::log(format!(
        "{} challenge outcomes -> {}",
        rows.len(),
        a.output.display()
    ));
    Ok(())
}

/// The offline metrics of one model as one line: overall, then per challenge kind.
fn offline_line(model: &str, v: &serde_json::Value) -> String {
    let num = |x: &serde_json::Value| x.as_f64().map_or("-".to_string(), |x| format!("{x:.4}"));
    let kinds: Vec<String> = FrameKind::SCORED
        .iter()
        .map(|k| {
            let e = &v["by_kind"][k.name()];
            format!(
                "{} MAE {} over {}",
                k.name(),
                num(&e["mae"]),
                e["frames"].as_u64().unwrap_or(0)
            )
        })
        .collect();
    format!(
        "offline {model}: MAE {} RMSE {} over {} frames ({})",
        num(&v["mae"]),
        num(&v["rmse"]),
        v["frames"].as_u64().unwrap_or(0),
        kinds.join(", ")
    )
}
