//! `fil bench`: throughput figures of the simulator, training, fusion and closed-loop evaluation.
//! Figures are medians over repeated runs; `--json` prints one JSON object for scripts.

mod exchange;
mod executor;
mod memory;

use crate::args::parse_size;
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use fil_formats::{FrameReader, Sensor};
use fil_sim::{
    CameraConfig, Degradation, DriveConfig, ExpertTimes, Style, Weather, World, WorldSpec,
};
use fil_steps::evaluate::{drive_all, Drive};
use fil_train::synthetic::{write_to, Synth};
use fil_train::{FusionRule, Measure, Normaliser, Policy, PolicySpec};
use std::collections::BTreeMap;
use std::time::Instant;

/// Arguments of `fil bench`.
#[derive(Args, Debug)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchWhat,
    /// Print JSON instead of text.
    #[arg(long, global = true)]
    pub json: bool,
    /// Seed of the synthetic inputs.
    #[arg(long, global = true, default_value_t = 0)]
    pub seed: u64,
}

/// `--repeat` of the benchmarks that repeat their measurement (all but `bench memory`).
#[derive(Args, Debug, Clone, Copy)]
pub struct Repeat {
    /// Repetitions; the median is reported.
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
}

/// What to benchmark.
#[derive(Subcommand, Debug)]
pub enum BenchWhat {
    /// Physics+expert steps/s, three-sensor rendered frames/s at 66x200 (one frame at a time on
    /// every core, and a frame per thread: `render_frames_per_s_frame_parallel`), and one sensor's.
    Sim {
        /// Seconds per measurement.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
        #[command(flatten)]
        runs: Repeat,
    },
    /// Training samples/s and inference frames/s of the default network, each also in GFLOP/s
    /// (`forward_mflop_per_sample`, `train_mflop_per_sample`: 2 per multiply-add) and as a share
    /// of the machine's FMA peak on as many threads (`fma_peak_gflop_per_s`: f32 FMAs in
    /// registers, the widest vectors the kernels use), which no kernel can beat.
    Train {
        /// Input size HxW.
        #[arg(long, default_value = "66x200")]
        size: String,
        /// The network's sensor (rgb, depth, semantic): its input channels and encoding.
        #[arg(long, default_value = "rgb")]
        sensor: Sensor,
        /// Batch size.
        #[arg(long, default_value_t = 32)]
        batch: usize,
        /// Threads (0 = all cores).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// Seconds for all measurements together.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        /// Measure only these (comma-separated; default: all three).
        #[arg(long, value_enum, value_delimiter = ',')]
        only: Vec<MeasureArg>,
        #[command(flatten)]
        runs: Repeat,
    },
    /// Fusion throughput: scenes/s labelled by three models (rgb, depth, semantic).
    Fuse {
        /// Scenes in the synthetic cloud dataset.
        #[arg(long, default_value_t = 512)]
        scenes: usize,
        /// Input size HxW.
        #[arg(long, default_value = "66x200")]
        size: String,
        #[command(flatten)]
        runs: Repeat,
    },
    /// Closed-loop evaluation speed: car-seconds simulated per wall second, rendering, inference
    /// and physics included. `sim_seconds_per_wall_s`: one RGB model driving `--cars` cars in
    /// lockstep with batch inference (as `fil evaluate`); `sim_seconds_per_wall_s_each_sensor`:
    /// one model of each sensor, each driving the same cars; `sim_seconds_per_wall_s_one_at_a_time`:
    /// the RGB model's drives one car at a time with one-frame inference; `eval_sim_s_per_wall_s`:
    /// the first of them alone (the old figure). And what rendering and inference alone allow:
    /// `render_only_sim_seconds_per_wall_s` (the cars' RGB frames rendered a frame per thread,
    /// nothing else), `inference_at_fma_peak_sim_seconds_per_wall_s` (the RGB network at the
    /// machine's FMA peak) and `ceiling_sim_seconds_per_wall_s` (the two in turn, physics free).
    Eval {
        /// Input size HxW.
        #[arg(long, default_value = "66x200")]
        size: String,
        /// Laps of the held-out neighborhood route per drive.
        #[arg(long, default_value_t = 1)]
        laps: u32,
        /// Cars per model (world seeds --seed, --seed + 1, ..., weathers clear, rain, snow, fog,
        /// dust in turn).
        #[arg(long, default_value_t = 8)]
        cars: usize,
        /// Threads (0 = all cores).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        #[command(flatten)]
        runs: Repeat,
    },
    /// Peak RSS and samples/s of one training epoch per sensor on a large frame dataset (built
    /// from long drives, default 10 GiB; measured once).
    Memory(memory::MemoryArgs),
    /// Online FIL's bookkeeping with 100 robots on a file:// exchange: uploads/s, the latency from
    /// upload to ack, and what a generation's pass spends beyond fusion and guide training.
    Exchange {
        #[command(flatten)]
        args: exchange::ExchangeArgs,
        #[command(flatten)]
        runs: Repeat,
    },
    /// What handing stages to Ray costs: a pipeline of short stages (default 100) run locally
    /// and through a Ray cluster (`fil run --executor ray`); per stage, the runner's time for it
    /// less the worker's command time, median and 95th percentile, and the bytes moved through
    /// the store (measured once).
    Executor(executor::ExecutorArgs),
}

impl BenchWhat {
    /// Repetitions of the measurement (`--repeat`; 1 for `bench memory`, which runs once).
    fn repeat(&self) -> usize {
        match self {
            BenchWhat::Sim { runs, .. }
            | BenchWhat::Train { runs, .. }
            | BenchWhat::Fuse { runs, .. }
            | BenchWhat::Eval { runs, .. }
            | BenchWhat::Exchange { runs, .. } => runs.repeat.max(1),
            BenchWhat::Memory(_) | BenchWhat::Executor(_) => 1,
        }
    }
}

/// A measurement of `fil bench train`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum MeasureArg {
    /// Training samples/s.
    Train,
    /// Batch inference samples/s.
    Infer,
    /// Batch-1 inference frames/s.
    Infer1,
}

impl From<MeasureArg> for Measure {
    fn from(m: MeasureArg) -> Self {
        match m {
            MeasureArg::Train => Measure::Train,
            MeasureArg::Infer => Measure::Infer,
            MeasureArg::Infer1 => Measure::Infer1,
        }
    }
}

/// Control (and render) rate of the evaluation benchmark's drives, as `fil evaluate`'s default.
const CONTROL_HZ: f64 = 10.0;

/// Threads of a pool built with `num_threads(threads)`: rayon's default (every core, or
/// `RAYON_NUM_THREADS`) for 0.
fn pool_threads(threads: usize) -> usize {
    if threads == 0 {
        rayon::current_num_threads()
    } else {
        threads
    }
}

/// Seconds of the FMA-peak measurement within a bench of `seconds`: a tenth, at most half a
/// second.
fn peak_seconds(seconds: f64) -> f64 {
    (seconds / 10.0).clamp(0.0, 0.5)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn medians(runs: Vec<BTreeMap<&'static str, f64>>) -> BTreeMap<&'static str, f64> {
    let mut out = BTreeMap::new();
    if let Some(first) = runs.first() {
        for k in first.keys() {
            out.insert(
                *k,
                median(runs.iter().filter_map(|r| r.get(k).copied()).collect()),
            );
        }
    }
    out
}

/// Runs `fil bench`.
pub fn run(a: &BenchArgs) -> Result<()> {
    let once_only = match &a.what {
        BenchWhat::Memory(m) => Some(memory::run(m, a.seed)?),
        BenchWhat::Executor(e) => Some(executor::run(e, a.seed)?),
        _ => None,
    };
    if let Some(figures) = once_only {
        if a.json {
            crate::out::line(&serde_json::to_string(&figures)?)?;
        } else {
            for (k, v) in &figures {
                crate::out::line(&format!("{k:<32} {v:>14.1}"))?;
            }
        }
        return Ok(());
    }
    let repeat = a.what.repeat();
    let mut runs = Vec::new();
    for _ in 0..repeat {
        runs.push(once(a)?);
    }
    let m = medians(runs);
    if a.json {
        crate::out::line(&serde_json::to_string(&m)?)?;
    } else {
        for (k, v) in &m {
            crate::out::line(&format!("{k:<24} {v:>12.1}   (median of {repeat})"))?;
        }
    }
    Ok(())
}

fn once(a: &BenchArgs) -> Result<BTreeMap<&'static str, f64>> {
    let mut out = BTreeMap::new();
    match &a.what {
        BenchWhat::Sim { seconds, .. } => {
            let b = fil_sim::bench(*seconds)?;
            out.insert("physics_steps_per_s", b.physics_steps_per_s);
            out.insert("render_frames_per_s", b.render_frames_per_s);
            out.insert(
                "render_frames_per_s_frame_parallel",
                b.render_frames_per_s_frame_parallel,
            );
            let [rgb, depth, semantic] = b.render_one_sensor_frames_per_s;
            out.insert("render_rgb_frames_per_s", rgb);
            out.insert("render_depth_frames_per_s", depth);
            out.insert("render_semantic_frames_per_s", semantic);
        }
        BenchWhat::Train {
            size,
            sensor,
            batch,
            threads,
            seconds,
            only,
            ..
        } => {
            let (h, w) = parse_size(size)?;
            let spec = PolicySpec::pilotnet(*sensor, h, w)?;
            let which: Vec<Measure> = if only.is_empty() {
                Measure::ALL.to_vec()
            } else {
                only.iter().map(|&m| m.into()).collect()
            };
            let b = fil_train::bench(&spec, *batch, *threads, *seconds, &which)?;
            let (fwd, train) = (spec.forward_flops(), spec.train_flops());
            out.insert("forward_mflop_per_sample", fwd / 1e6);
            out.insert("train_mflop_per_sample", train / 1e6);
            // The machine's FMA peak on as many threads: what no kernel can beat.
            let peak = fil_train::fma_peak_flops(pool_threads(*threads), peak_seconds(*seconds));
            if let Some(p) = peak {
                out.insert("fma_peak_gflop_per_s", p / 1e9);
            }
            // (rate, its key, FLOPs per sample, the GFLOP/s key, the share-of-peak key)
            let rates = [
                (
                    b.train_samples_per_s,
                    "train_samples_per_s",
                    train,
                    "train_gflop_per_s",
                    "train_share_of_fma_peak",
                ),
                (
                    b.infer_samples_per_s,
                    "infer_samples_per_s",
                    fwd,
                    "infer_gflop_per_s",
                    "infer_share_of_fma_peak",
                ),
                (
                    b.infer1_frames_per_s,
                    "infer1_frames_per_s",
                    fwd,
                    "infer1_gflop_per_s",
                    "infer1_share_of_fma_peak",
                ),
            ];
            for (v, key, flops, gflop_key, share_key) in rates {
                let Some(v) = v else { continue };
                out.insert(key, v);
                out.insert(gflop_key, v * flops / 1e9);
                if let Some(p) = peak {
                    out.insert(share_key, v * flops / p);
                }
            }
            // What the network sees after the centre crop, so a reference run can use the same.
            out.insert("network_input_height", spec.crop.height as f64);
            out.insert("network_input_width", spec.crop.width as f64);
        }
        BenchWhat::Fuse { scenes, size, .. } => {
            let (h, w) = parse_size(size)?;
            let dir = std::env::temp_dir().join(format!("fil-bench-fuse-{}", std::process::id()));
            std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
            let path = dir.join("cloud.parquet");
            let synth = Synth::scenes(&Sensor::ALL, (h, w), u32::try_from(*scenes)?, false, a.seed);
            write_to(&path, &synth).with_context(|| format!("writing {}", path.display()))?;
            let reader = FrameReader::open(&path)?;
            let policies: Vec<Policy> = Sensor::ALL
                .iter()
                .map(|s| {
                    let spec = PolicySpec::pilotnet(*s, h, w)?;
                    let norm = Normaliser::from_dataset(reader.info(), *s);
                    Ok(Policy::new(spec, norm, a.seed)?)
                })
                .collect::<Result<_>>()?;
            let t0 = Instant::now();
            let preds: Vec<BTreeMap<String, f32>> = policies
                .iter()
                .map(|p| {
                    Ok(fil_train::predict_dataset(p, &reader, 64)?
                        .into_iter()
                        .collect())
                })
                .collect::<Result<_>>()?;
            let scenes_ids: Vec<String> = reader
                .read_meta()?
                .into_iter()
                .map(|(m, _)| m.scene_id)
                .collect();
            let rows = fil_steps::fuse::fuse_rows(&scenes_ids, &preds, &FusionRule::Median)?;
            let dt = t0.elapsed().as_secs_f64();
            std::fs::remove_dir_all(&dir).ok();
            out.insert("fuse_scenes_per_s", rows.len() as f64 / dt);
        }
        BenchWhat::Eval {
            size,
            laps,
            cars,
            threads,
            ..
        } => {
            let (h, w) = parse_size(size)?;
            if *cars == 0 {
                anyhow::bail!("--cars must be at least 1");
            }
            let policies: Vec<Policy> = Sensor::ALL
                .iter()
                .map(|&s| {
                    let spec = PolicySpec::pilotnet(s, h, w)?;
                    Ok(Policy::new(spec, Normaliser::standard(s), a.seed)?)
                })
                .collect::<Result<_>>()?;
            let rgb = Sensor::ALL
                .iter()
                .position(|&s| s == Sensor::Rgb)
                .context("no RGB sensor")?;
            let worlds: Vec<World> = (0..*cars as u64)
                .map(|i| World::generate(&WorldSpec::new(Style::Neighborhood, a.seed + i)))
                .collect::<Result<_, _>>()?;
            let experts: Vec<ExpertTimes> =
                worlds.iter().map(fil_sim::measure_expert_times).collect();
            let cfg = |car: usize, sensor: Sensor| -> Result<DriveConfig> {
                Ok(DriveConfig {
                    seed: a.seed + car as u64,
                    laps: *laps,
                    weather: Weather::new(fil_sim::WeatherKind::ALL[car % 5]),
                    degradation: Degradation::SensorPlausible,
                    camera: CameraConfig::new(h, w)?,
                    sensor,
                    control_hz: CONTROL_HZ,
                })
            };
            let drives = |models: &[usize]| -> Result<Vec<Drive>> {
                let mut out = Vec::new();
                for &m in models {
                    for (car, (world, expert)) in worlds.iter().zip(&experts).enumerate() {
                        out.push(Drive {
                            policy: m,
                            world,
                            expert,
                            cfg: cfg(car, policies[m].sensor())?,
                            what: format!("bench car {car} ({})", policies[m].sensor()),
                        });
                    }
                }
                Ok(out)
            };
            let refs: Vec<&Policy> = policies.iter().collect();
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(*threads)
                .build()
                .context("starting the worker threads")?;
            let car_seconds = |drives: &[Drive], batch: usize| -> Result<f64> {
                let t0 = Instant::now();
                let reports = pool.install(|| drive_all(&refs, drives, batch, || {}))?;
                let dt = t0.elapsed().as_secs_f64();
                Ok(reports.iter().map(|r| r.sim_time_s).sum::<f64>() / dt)
            };
            out.insert("sim_seconds_per_wall_s", car_seconds(&drives(&[rgb])?, 0)?);
            let all: Vec<usize> = (0..policies.len()).collect();
            out.insert(
                "sim_seconds_per_wall_s_each_sensor",
                car_seconds(&drives(&all)?, 0)?,
            );
            // The same RGB drives one car at a time, one-frame inference.
            out.insert(
                "sim_seconds_per_wall_s_one_at_a_time",
                car_seconds(&drives(&[rgb])?, 1)?,
            );
            // The old figure: the first car alone, one-frame inference.
            out.insert(
                "eval_sim_s_per_wall_s",
                car_seconds(&drives(&[rgb])?[..1], 1)?,
            );
            out.insert("cars", *cars as f64);
            // What rendering and inference alone allow. Rendering: the RGB frames of the same
            // cars' worlds and weathers, a frame per thread, nothing else timed. Inference: the
            // RGB network's forward pass at the machine's FMA peak. Both at 10 frames per car-s.
            let scenes: Vec<(&World, Weather)> = worlds
                .iter()
                .enumerate()
                .map(|(car, w)| Ok((w, cfg(car, Sensor::Rgb)?.weather)))
                .collect::<Result<_>>()?;
            let camera = CameraConfig::new(h, w)?;
            let render = pool.install(|| {
                fil_sim::render_rate_frame_parallel(&scenes, &[Sensor::Rgb], camera, 1.0)
            }) / CONTROL_HZ;
            out.insert("render_only_sim_seconds_per_wall_s", render);
            let peak = fil_train::fma_peak_flops(pool.current_num_threads(), 0.5);
            if let Some(p) = peak {
                let infer = p / (policies[rgb].spec().forward_flops() * CONTROL_HZ);
                out.insert("fma_peak_gflop_per_s", p / 1e9);
                out.insert("inference_at_fma_peak_sim_seconds_per_wall_s", infer);
                // The two in turn on the same cores, physics and the rest free.
                out.insert(
                    "ceiling_sim_seconds_per_wall_s",
                    1.0 / (1.0 / render + 1.0 / infer),
                );
            }
        }
        BenchWhat::Exchange { args, .. } => out = exchange::run(args, a.seed)?,
        BenchWhat::Memory(_) | BenchWhat::Executor(_) => {
            anyhow::bail!("bench memory and bench executor run once, outside the repetitions")
        }
    }
    Ok(out)
}
