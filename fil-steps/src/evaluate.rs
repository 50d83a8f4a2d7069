//! Closed-loop evaluation, `fil evaluate`: the models to drive ([`load_models`]), the worlds of a
//! [`Plan`] with the expert's times through them ([`Plan::course`]), every (model, weather, world)
//! drive in lockstep with batched inference ([`drive_all`]), the drives' outcomes as evaluation
//! rows with their totals and traces ([`closed_loop`]), the results table ([`write_results`]),
//! the worlds a model was trained on ([`training_worlds`]), and the per-model × weather summary as
//! text ([`summary_table`]). The offline metrics of `--data` are [`crate::offline`]'s.

use crate::driver::PolicyDriver;
use crate::error::{Context, Result};
use crate::sensors::frame_bytes;
use crate::stats::{summarise, DriveTotals, Summary};
use fil_formats::{write_eval, EvalRow, FrameReader, ModelMeta};
use fil_sim::{
    CameraConfig, Degradation, DriveConfig, DriveReport, DriveState, ExpertTimes, ObstacleKind,
    Style, Weather, World, WorldSpec,
};
use fil_train::Policy;
use rayon::prelude::*;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// One closed-loop drive of an evaluation.
pub struct Drive<'w> {
    /// Index of the policy that steers.
    pub policy: usize,
    /// The world driven.
    pub world: &'w World,
    /// The expert's times through that world's challenges ([`fil_sim::measure_expert_times`]).
    pub expert: &'w ExpertTimes,
    /// Seed, laps, weather, camera (the policy's input size) and sensor (its own).
    pub cfg: DriveConfig,
    /// What the drive is, for error messages.
    pub what: String,
}

/// Drives every drive with its policy and returns the reports in the order of `drives`.
///
/// Up to `cars` drives (0: all) run in lockstep: at each control tick every car's frame is
/// rendered, in parallel on the current rayon pool, then each policy predicts the steering of all
/// of its cars as one batch. Batch inference gives every row the bits of one-frame inference, and a
/// drive's frames depend only on its own settings, so each report is the one
/// [`fil_sim::drive`] gives with a [`PolicyDriver`]. `cars == 1` runs exactly that, one drive after
/// the other. `done` is called once per finished drive.
pub fn drive_all(
    policies: &[&Policy],
    drives: &[Drive],
    cars: usize,
    done: impl Fn() + Sync,
) -> Result<Vec<DriveReport>> {
    if let Some(d) = drives.iter().find(|d| d.policy >= policies.len()) {
        crate::bail!("{}: no policy {}", d.what, d.policy);
    }
    if cars == 1 {
        return drives
            .iter()
            .map(|d| {
                let mut driver = PolicyDriver::new(policies[d.policy]);
                let r = fil_sim::drive(d.world, d.expert, &mut driver, &d.cfg)
                    .with_context(|| d.what.clone())?;
                done();
                Ok(r)
            })
            .collect();
    }
    let cars = if cars == 0 { drives.len() } else { cars };
    let mut reports: Vec<Option<DriveReport>> = drives.iter().map(|_| None).collect();
    // (index into `drives`, its state, the steering chosen at its last tick), in the order the
    // drives started.
    let mut active: Vec<(usize, DriveState, Option<f32>)> = Vec::new();
    let mut next = 0;
    loop {
        while active.len() < cars && next < drives.len() {
            let d = &drives[next];
            let car = DriveState::new(d.world, d.expert, &d.cfg).with_context(|| d.what.clone())?;
            active.push((next, car, None));
            next += 1;
        }
        if active.is_empty() {
            break;
        }
        // With a car per thread or more, each frame is rendered on one thread; with fewer, the
        // columns of each frame are spread over the threads as well.
        let parallel = active.len() < rayon::current_num_threads();
        // One parallel region a tick: every car steers as chosen at its last tick up to this
        // one, then renders what it sees (nothing once its drive is over).
        let frames: Vec<Option<Vec<u8>>> = active
            .par_iter_mut()
            .map(|(i, car, steer)| {
                if let Some(s) = steer.take() {
                    car.act(s);
                }
                let d = &drives[*i];
                let sensor = policies[d.policy].sensor();
                car.set_parallel_render(parallel);
                match car.observe() {
                    None => Ok(None),
                    Some((frame, _)) => frame_bytes(&frame, sensor)
                        .map(Some)
                        .with_context(|| format!("{}: no {sensor} image rendered", d.what)),
                }
            })
            .collect::<Result<_>>()?;
        let mut seen = Vec::with_capacity(frames.len());
        for ((i, car, _), frame) in std::mem::take(&mut active).into_iter().zip(frames) {
            match frame {
                Some(f) => {
                    active.push((i, car, None));
                    seen.push(f);
                }
                None => {
                    reports[i] = Some(car.finish());
                    done();
                }
            }
        }
        for (p, policy) in policies.iter().enumerate() {
            let rows: Vec<usize> = (0..active.len())
                .filter(|&k| drives[active[k].0].policy == p)
                .collect();
            if rows.is_empty() {
                continue;
            }
            let raws: Vec<&[u8]> = rows.iter().map(|&k| seen[k].as_slice()).collect();
            let out = policy
                .predict_raw(&raws)
                .with_context(|| drives[active[rows[0]].0].what.clone())?;
            for (&k, v) in rows.iter().zip(out) {
                active[k].2 = Some(v);
            }
        }
    }
    reports
        .into_iter()
        .zip(drives)
        .map(|(r, d)| r.with_context(|| format!("{}: not driven", d.what)))
        .collect()
}

/// The worlds a model was trained on, `(style, world seed)`, from its provenance's `worlds` (written
/// by `fil train-local`, `train-guide` and `transfer`); empty for models that predate the field.
pub fn training_worlds(meta: &fil_formats::ModelMeta) -> Result<BTreeSet<(String, u64)>> {
    let Some(worlds) = meta.provenance.get("worlds") else {
        return Ok(BTreeSet::new());
    };
    let list = worlds
        .as_array()
        .with_context(|| format!("provenance `worlds` is not a list: {worlds}"))?;
    list.iter()
        .map(|w| match w.as_array().map(Vec::as_slice) {
            Some([style, seed]) => match (style.as_str(), seed.as_u64()) {
                (Some(style), Some(seed)) => Ok((style.to_string(), seed)),
                _ => crate::bail!("provenance world {w} is not [style, seed]"),
            },
            _ => crate::bail!("provenance world {w} is not [style, seed]"),
        })
        .collect()
}

/// The per-model × weather summary as aligned text.
pub fn summary_table(s: &[Summary]) -> String {
    let mut out = format!(
        "{:<22} {:<11} {:<8} {:>13} {:>13} {:>13} {:>13} {:>8} {:>8}\n",
        "model",
        "role",
        "weather",
        "hit obstacle",
        "miss turns",
        "straight",
        "error rate",
        "int/km",
        "autonomy"
    );
    for r in s {
        let short = |x: &crate::stats::Rate| format!("{:.1}% ({}/{})", 100.0 * x.p, x.k, x.n);
        out.push_str(&format!(
            "{:<22} {:<11} {:<8} {:>13} {:>13} {:>13} {:>13} {:>8.2} {:>7.1}%\n",
            r.model_id,
            r.role,
            r.weather,
            short(&r.hit_obstacle),
            short(&r.miss_turns),
            short(&r.mistakes_in_straight),
            short(&r.error_rate),
            r.interventions_per_km,
            r.autonomy_pct
        ));
    }
    out
}

/// A model to evaluate: its policy, its metadata and the worlds it was trained on.
pub struct Candidate {
    /// The policy that steers.
    pub policy: Policy,
    /// Its metadata (id, role, sensor, provenance).
    pub meta: ModelMeta,
    /// The `(style, world seed)` worlds its training data came from ([`training_worlds`]).
    pub trained_on: BTreeSet<(String, u64)>,
}

/// Loads the models to evaluate, in order; a model id given twice is refused (the results are
/// told apart by it).
pub fn load_models(paths: &[PathBuf]) -> Result<Vec<Candidate>> {
    let mut models: Vec<Candidate> = Vec::new();
    for m in paths {
        let (policy, meta) = Policy::load(m).with_context(|| format!("loading {}", m.display()))?;
        if models.iter().any(|c| c.meta.model_id == meta.model_id) {
            crate::bail!(
                "{}: model id `{}` is given twice",
                m.display(),
                meta.model_id
            );
        }
        let trained_on =
            training_worlds(&meta).with_context(|| format!("reading {}", m.display()))?;
        models.push(Candidate {
            policy,
            meta,
            trained_on,
        });
    }
    Ok(models)
}

/// Opens the labelled frames of the offline metrics and checks them in full (the stored content
/// hash and every value) before any drive.
pub fn open_data(path: &Path) -> Result<FrameReader> {
    let reader = FrameReader::open(path).with_context(|| format!("opening {}", path.display()))?;
    reader
        .verify()
        .with_context(|| format!("verifying {}", path.display()))?;
    Ok(reader)
}

/// What an evaluation drives: every model in every weather through every world of one style.
#[derive(Clone, Debug)]
pub struct Plan {
    /// The worlds' style.
    pub style: Style,
    /// The worlds' seeds, one drive each.
    pub seeds: Vec<u64>,
    /// The weathers.
    pub weathers: Vec<Weather>,
    /// How depth and semantic images degrade under weather.
    pub degradation: Degradation,
    /// Laps per drive.
    pub laps: u32,
    /// The policies' control rate (Hz).
    pub control_hz: f64,
}

/// The worlds of a [`Plan`], one per seed, with the expert's times through each world's
/// challenges (the judge's turn time-outs), measured once per world for all of its drives.
pub struct Course {
    worlds: Vec<World>,
    experts: Vec<ExpertTimes>,
}

impl Plan {
    /// Generates the plan's worlds and measures the expert through them.
    pub fn course(&self) -> Result<Course> {
        let worlds: Vec<World> = self
            .seeds
            .iter()
            .map(|s| {
                World::generate(&WorldSpec::new(self.style, *s))
                    .with_context(|| format!("generating {} seed {s}", self.style))
            })
            .collect::<Result<_>>()?;
        let experts = worlds.iter().map(fil_sim::measure_expert_times).collect();
        Ok(Course { worlds, experts })
    }

    /// Every (model, weather, world) drive of `models` models, in the fixed order the results
    /// are gathered in, whatever the batching.
    fn jobs(&self, models: usize) -> Vec<(usize, usize, usize)> {
        let (nw, ns) = (self.weathers.len(), self.seeds.len());
        (0..models)
            .flat_map(|m| (0..nw).flat_map(move |w| (0..ns).map(move |s| (m, w, s))))
            .collect()
    }

    /// How many drives `models` models make.
    pub fn drives(&self, models: usize) -> usize {
        models * self.weathers.len() * self.seeds.len()
    }
}

/// One control step of a drive's trace: (time, the driver's steer, the expert's steer).
pub type Step = (f64, f32, f32);

/// The steering trace of one model in one weather: its drive through the first world.
pub struct Trace {
    /// Index of the model among the evaluated ones.
    pub model: usize,
    /// The weather.
    pub weather: Weather,
    /// Its steps.
    pub steps: Vec<Step>,
}

/// The outcomes of an evaluation's drives.
pub struct ClosedLoop {
    /// One row per challenge passed or failed, per lap, in drive order.
    pub rows: Vec<EvalRow>,
    /// Interventions, distance and simulated time per (model id, weather).
    pub totals: BTreeMap<(String, String), DriveTotals>,
    /// One trace per model × weather, in that order.
    pub traces: Vec<Trace>,
}

impl ClosedLoop {
    /// The per-model × weather summary.
    pub fn summary(&self) -> Vec<Summary> {
        summarise(&self.rows, &self.totals)
    }
}

/// The name an evaluation table gives an obstacle kind (`car`, `pedestrian`, `cones`, `barrier`).
pub fn obstacle_name(kind: ObstacleKind) -> String {
    serde_json::to_value(kind)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

/// Drives every model of `models` in every weather of `plan` through every world of `course`
/// ([`drive_all`], up to `cars` cars in lockstep, on the current rayon pool), and scores each
/// challenge as a row; `done` is called once per finished drive.
pub fn closed_loop(
    plan: &Plan,
    models: &[Candidate],
    course: &Course,
    cars: usize,
    done: impl Fn() + Sync,
) -> Result<ClosedLoop> {
    let jobs = plan.jobs(models.len());
    let drives: Vec<Drive> = jobs
        .iter()
        .map(|&(m, w, s)| {
            let Candidate { policy, meta, .. } = &models[m];
            let spec = policy.spec();
            Ok(Drive {
                policy: m,
                world: &course.worlds[s],
                expert: &course.experts[s],
                cfg: DriveConfig {
                    seed: plan.seeds[s],
                    laps: plan.laps,
                    weather: plan.weathers[w],
                    degradation: plan.degradation,
                    camera: CameraConfig::new(spec.input_height, spec.input_width)?,
                    sensor: policy.sensor(),
                    control_hz: plan.control_hz,
                },
                what: format!(
                    "driving {} in {} {} seed {}",
                    meta.model_id, plan.style, plan.weathers[w], plan.seeds[s]
                ),
            })
        })
        .collect::<Result<_>>()?;
    let policies: Vec<&Policy> = models.iter().map(|c| &c.policy).collect();
    let reports = drive_all(&policies, &drives, cars, done)?;
    let style = plan.style.to_string();
    let mut rows = Vec::new();
    let mut totals: BTreeMap<(String, String), DriveTotals> = BTreeMap::new();
    let mut traces: Vec<Trace> = Vec::new();
    for (&(m, w, s), report) in jobs.iter().zip(reports) {
        let Candidate {
            meta, trained_on, ..
        } = &models[m];
        let (seed, weather) = (plan.seeds[s], plan.weathers[w]);
        let training_world = trained_on.contains(&(style.clone(), seed));
        let t = totals
            .entry((meta.model_id.clone(), weather.to_string()))
            .or_default();
        t.interventions += u64::from(report.interventions);
        t.distance_m += report.distance_m;
        t.sim_time_s += report.sim_time_s;
        let per = report.distance_m / report.outcomes.len().max(1) as f64;
        let challenges = course.worlds[s].challenges();
        for o in &report.outcomes {
            let obstacle_kind = challenges
                .iter()
                .find(|c| c.id == o.challenge_id)
                .and_then(|c| c.obstacle_kind)
                .map(obstacle_name);
            rows.push(EvalRow {
                model_id: meta.model_id.clone(),
                sensor: meta.sensor.name().to_string(),
                role: meta.role,
                style: style.clone(),
                seed,
                weather: weather.to_string(),
                lap: o.lap,
                challenge_kind: o.kind.name().to_string(),
                challenge_id: o.challenge_id,
                passed: o.passed,
                failure_reason: o.reason.clone(),
                distance_m: per,
                training_world,
                obstacle_kind,
                train_rows: meta
                    .provenance
                    .get("dataset_rows")
                    .and_then(serde_json::Value::as_u64),
            });
        }
        // The first world's trace stands for each model × weather (the jobs run through the
        // worlds innermost, so the traces come in model × weather order).
        if s == 0 {
            traces.push(Trace {
                model: m,
                weather,
                steps: report.trace,
            });
        }
    }
    Ok(ClosedLoop {
        rows,
        totals,
        traces,
    })
}

/// Writes the results table: the rows, and in its document the plan, the totals, the summary
/// and the offline metrics (model id → [`crate::offline::OfflineMetrics::to_json`]).
pub fn write_results(
    path: &Path,
    plan: &Plan,
    results: &ClosedLoop,
    summary: &[Summary],
    offline: &serde_json::Map<String, serde_json::Value>,
) -> Result<()> {
    let extra = serde_json::json!({
        "style": plan.style.to_string(),
        "seeds": plan.seeds,
        "laps": plan.laps,
        "degradation": plan.degradation,
        "totals": results.totals.iter().map(|((m, w), t)| serde_json::json!({"model_id": m, "weather": w, "totals": t})).collect::<Vec<_>>(),
        "summary": summary,
        "offline": offline,
    });
    write_eval(path, &results.rows, extra)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
