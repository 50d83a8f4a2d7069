//! `fil bench exchange`: what the online loop's bookkeeping costs, with `--robots` robots (100)
//! and one cloud worker on a `file://` exchange in a temporary folder, all in this process.
//!
//! 1. **Uploads and acks.** The robots (`fil_steps::robot`, from `--robot-threads` threads) each
//!    upload a perturbed copy of one random PilotNet while the cloud (`fil_steps::cloud::serve`,
//!    one pass after another, fusing nothing yet) reviews and acks them. `uploads_per_s`: uploads
//!    over the wall time of the robots' phase; `ack_latency_ms_median`/`_p95`: from a robot's
//!    upload being written to its ack being readable (the robot polls every 2 ms).
//! 2. **A generation.** One cloud pass fuses every robot's upload (median) over `--scenes` cloud
//!    scenes, trains the guide (`--epochs`) and publishes it: `generation_pass_s`. Within that
//!    same pass, the time its fusion and training take (`fil_steps::generation::work_time`):
//!    `fuse_and_train_s`. `bookkeeping_s` is what the pass spends beyond them (the snapshot of the
//!    exchange, the uploads' manifests and blobs, the published blobs and manifest), and
//!    `bookkeeping_pct` that as a share of the pass: one measurement per repeat, in [0, 100] by
//!    construction; `fil bench` reports the median of the repeats' shares.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Args;
use fil_exchange::{Exchange, UploadId};
use fil_formats::{read_model, write_model, FrameReader, Role, Sensor, StoreDtype};
use fil_steps::cloud::ServeArgs;
use fil_steps::generation;
use fil_steps::robot::RobotArgs;
use fil_train::{Normaliser, Policy, PolicySpec};

use crate::args::parse_size;
use fil_train::synthetic::{write_to, Synth};

/// Arguments of `fil bench exchange`.
#[derive(Args, Debug)]
pub struct ExchangeArgs {
    /// Robots, one upload each.
    #[arg(long, default_value_t = 100)]
    pub robots: usize,
    /// Threads the robots upload from.
    #[arg(long, default_value_t = 4)]
    pub robot_threads: usize,
    /// Scenes of the cloud's (synthetic, RGB) dataset.
    #[arg(long, default_value_t = 256)]
    pub scenes: usize,
    /// Input size HxW of the models and the scenes.
    #[arg(long, default_value = "66x200")]
    pub size: String,
    /// Epochs of the guide's training.
    #[arg(long, default_value_t = 1)]
    pub epochs: u32,
}

/// The median of `v` (NaN if empty) and its 95th percentile.
fn median_p95(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.95))
}

/// The share of a pass of wall time `pass` that is not its fusion and training `work` (timed
/// within it, so `work <= pass` and the share is in [0, 100]; `saturating_sub` only guards the
/// arithmetic, and an empty pass counts as all bookkeeping).
fn bookkeeping_pct(pass: Duration, work: Duration) -> f64 {
    if pass.is_zero() {
        return 100.0;
    }
    100.0 * pass.saturating_sub(work).as_secs_f64() / pass.as_secs_f64()
}

/// One cloud pass on `url` with `--min-uploads min`, its work in `work`.
fn cloud_pass(a: &ExchangeArgs, url: &str, dir: &Path, min: usize, seed: u64) -> Result<()> {
    let mut argv = vec![
        "serve".to_string(),
        "--exchange".into(),
        url.into(),
        "--data".into(),
        dir.join("cloud.parquet").display().to_string(),
        "--work".into(),
        dir.join("work").display().to_string(),
        "--once".into(),
        "--min-uploads".into(),
        min.to_string(),
        "--epochs".into(),
        a.epochs.to_string(),
        "--seed".into(),
        seed.to_string(),
    ];
    argv.push("--sensors".into());
    argv.push("rgb".into());
    let s: ServeArgs = fil_steps::parse_args(argv)?;
    Ok(fil_steps::cloud::serve(&s)?)
}

/// Robot `k`'s model: the base model with the robot's id and its last tensor shifted.
fn robot_model(base: &Path, dir: &Path, k: usize) -> Result<PathBuf> {
    let (mut meta, mut tensors) =
        read_model(base).with_context(|| format!("reading {}", base.display()))?;
    meta.model_id = format!("r{k:04}");
    if let Some(last) = tensors.last_mut() {
        for v in &mut last.data {
            *v += 1e-4 * (k as f32 + 1.0);
        }
    }
    let path = dir.join(format!("{}.safetensors", meta.model_id));
    write_model(&path, &meta, &tensors, StoreDtype::F32)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// Robot `k` uploads `model`; returns when its ack is readable: (upload s, upload-to-ack s).
fn upload_and_wait(url: &str, dir: &Path, k: usize, model: &Path) -> Result<(f64, f64)> {
    let id = format!("r{k:04}");
    let argv = [
        "robot".to_string(),
        "--exchange".into(),
        url.into(),
        "--id".into(),
        id.clone(),
        "--sensor".into(),
        "rgb".into(),
        "--data".into(),
        dir.join("robot.parquet").display().to_string(),
        "--model".into(),
        model.display().to_string(),
        "--no-guide".into(),
        "-o".into(),
        dir.join("robots").join(&id).display().to_string(),
    ];
    let r: RobotArgs = fil_steps::parse_args(argv)?;
    let t0 = Instant::now();
    fil_steps::robot::run(&r)?;
    let uploaded = Instant::now();
    let ex = Exchange::open(url)?;
    let upload = UploadId { robot: id, seq: 1 };
    let deadline = uploaded + Duration::from_secs(600);
    while ex.ack_of(&upload)?.is_none() {
        if Instant::now() > deadline {
            bail!("upload {upload}: no ack after 600 s");
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok((
        (uploaded - t0).as_secs_f64(),
        uploaded.elapsed().as_secs_f64(),
    ))
}

/// One run of the benchmark in `dir`.
fn measure(a: &ExchangeArgs, dir: &Path, seed: u64) -> Result<BTreeMap<&'static str, f64>> {
    let (h, w) = parse_size(&a.size)?;
    for (name, scenes, labelled, seed) in [
        ("robot.parquet", 16, true, seed),
        ("cloud.parquet", u32::try_from(a.scenes)?, false, seed ^ 1),
    ] {
        let path = dir.join(name);
        write_to(
            &path,
            &Synth::scenes(&[Sensor::Rgb], (h, w), scenes, labelled, seed),
        )
        .with_context(|| format!("writing {}", path.display()))?;
    }
    let reader = FrameReader::open(&dir.join("robot.parquet"))?;
    let spec = PolicySpec::pilotnet(Sensor::Rgb, h, w)?;
    let base = Policy::new(
        spec,
        Normaliser::from_dataset(reader.info(), Sensor::Rgb),
        seed,
    )?;
    let base_path = dir.join("base.safetensors");
    base.save(
        &base_path,
        base.meta("base", Role::Private, serde_json::json!({"bench": true})),
    )?;
    let models_dir = dir.join("models");
    std::fs::create_dir_all(&models_dir)?;
    let models: Vec<PathBuf> = (0..a.robots)
        .map(|k| robot_model(&base_path, &models_dir, k))
        .collect::<Result<_>>()?;
    let url = format!("file://{}", dir.join("exchange").display());

    // 1. Uploads and acks, the cloud reviewing as they come (no fusion: min-uploads above all).
    let next = AtomicUsize::new(0);
    let left = AtomicUsize::new(a.robot_threads);
    let times = Mutex::new(Vec::new());
    let t0 = Instant::now();
    let robots_s = std::thread::scope(|s| -> Result<f64> {
        let robots: Vec<_> = (0..a.robot_threads)
            .map(|_| {
                s.spawn(|| -> Result<()> {
                    let result = (|| loop {
                        let k = next.fetch_add(1, Ordering::SeqCst);
                        if k >= a.robots {
                            return Ok(());
                        }
                        let t = upload_and_wait(&url, dir, k, &models[k])?;
                        times
                            .lock()
                            .map_err(|_| anyhow::anyhow!("a robot panicked"))?
                            .push(t);
                    })();
                    left.fetch_sub(1, Ordering::SeqCst);
                    result
                })
            })
            .collect();
        let cloud = s.spawn(|| -> Result<()> {
            while left.load(Ordering::SeqCst) > 0 {
                cloud_pass(a, &url, dir, a.robots + 1, seed)?;
            }
            Ok(())
        });
        for r in robots {
            r.join()
                .map_err(|_| anyhow::anyhow!("a robot thread panicked"))??;
        }
        let robots_s = t0.elapsed().as_secs_f64();
        cloud
            .join()
            .map_err(|_| anyhow::anyhow!("the cloud thread panicked"))??;
        Ok(robots_s)
    })?;
    let times = times
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a robot panicked"))?;
    let (lat_med, lat_p95) = median_p95(times.iter().map(|t| 1e3 * t.1).collect());
    let (up_med, _) = median_p95(times.iter().map(|t| 1e3 * t.0).collect());

    // 2. One generation: fusion of every upload, guide training, publication. The fusion and
    // training are timed inside the same pass (`generation::work_time`, which the pass's calls of
    // `fuse_uploads` and `train_guide` add to), so their sum lies within the pass's wall time.
    let work_before = generation::work_time();
    let t = Instant::now();
    cloud_pass(a, &url, dir, 2, seed)?;
    let pass = t.elapsed();
    let work = generation::work_time().saturating_sub(work_before);
    let ex = Exchange::open(&url)?;
    let g = ex
        .latest_generation("rgb")?
        .context("the cloud published no generation")?;
    if g.uploads.len() != a.robots {
        bail!(
            "the generation fused {} uploads, not {}",
            g.uploads.len(),
            a.robots
        );
    }
    let (pass_s, work_s) = (pass.as_secs_f64(), work.as_secs_f64());
    let mut out = BTreeMap::new();
    out.insert("robots", a.robots as f64);
    out.insert("uploads_per_s", a.robots as f64 / robots_s);
    out.insert("upload_ms_median", up_med);
    out.insert("ack_latency_ms_median", lat_med);
    out.insert("ack_latency_ms_p95", lat_p95);
    out.insert("generation_pass_s", pass_s);
    out.insert("fuse_and_train_s", work_s);
    out.insert("bookkeeping_s", pass.saturating_sub(work).as_secs_f64());
    out.insert("bookkeeping_pct", bookkeeping_pct(pass, work));
    Ok(out)
}

/// Runs one measurement of `fil bench exchange` in a fresh temporary folder (removed after).
pub fn run(a: &ExchangeArgs, seed: u64) -> Result<BTreeMap<&'static str, f64>> {
    if a.robots < 2 || a.robot_threads == 0 || a.scenes == 0 || a.epochs == 0 {
        bail!(
            "fil bench exchange needs --robots >= 2 and --robot-threads, --scenes, --epochs >= 1"
        );
    }
    let dir = tempfile::Builder::new()
        .prefix("fil-bench-exchange-")
        .tempdir()
        .context("creating a temporary folder")?;
    fil_steps::progress::set_quiet(true);
    let result = measure(a, dir.path(), seed);
    fil_steps::progress::set_quiet(false);
    result
}
