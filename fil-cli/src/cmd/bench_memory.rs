//! `fil bench memory`: peak resident memory and samples/s of training on a large frame dataset.
//!
//! Builds (or reuses, in `--dir`) a frame dataset of about `--gib` GiB on disk from long recorded
//! drives, all three sensors at 66x200 in the five weathers, then trains one epoch per sensor in
//! a child `fil train-local` (the same binary) and reports the child's peak RSS (`VmHWM`, polled
//! from `/proc`) and its training samples per wall second of the epoch (from the training log,
//! the validation pass included). Each command runs as a user
//! would run it, so the figures include the program, the loader, the shuffle buffer at its CLI
//! default and the allocator.

use anyhow::{bail, Context, Result};
use clap::Args;
use fil_formats::FrameReader;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::args::parse_sensors;
use fil_steps::units::show_bytes;

/// Arguments of `fil bench memory`.
#[derive(Args, Debug)]
pub struct MemoryArgs {
    /// Size of the frame dataset on disk, GiB.
    #[arg(long, default_value_t = 10.0)]
    pub gib: f64,
    /// Sensors to train (one epoch each).
    #[arg(long, default_value = "rgb,depth,semantic")]
    pub sensors: String,
    /// Simulated seconds per recorded drive.
    #[arg(long, default_value_t = 600)]
    pub drive_s: u32,
    /// Folder for the dataset; a `frames.parquet` already there of at least the size asked for
    /// is reused. Default: a temporary folder, removed afterwards.
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Training threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

/// The five training styles the drives cycle through.
const STYLES: [&str; 5] = ["town", "suburb", "industrial", "countryside", "downtown"];

/// Runs `exe ARGS` to completion; an error with its stderr if it fails.
fn run_child(exe: &Path, args: &[String]) -> Result<()> {
    let out = Command::new(exe)
        .args(args)
        .stdout(Stdio::null())
        .output()
        .with_context(|| format!("starting {}", exe.display()))?;
    if !out.status.success() {
        bail!(
            "`fil {}` failed ({}): {}",
            args.join(" "),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(())
}

fn s(v: &[&str]) -> Vec<String> {
    v.iter().map(|x| x.to_string()).collect()
}

/// Records drive `i` (style and seed from `i`) into `dir`; returns its path.
fn record(exe: &Path, dir: &Path, i: usize, drive_s: u32, seed: u64) -> Result<PathBuf> {
    let out = dir.join(format!("drive-{i}.mcap"));
    let world = (seed + 1 + i as u64).to_string();
    let dur = drive_s.to_string();
    let o = out.to_string_lossy().into_owned();
    let style = STYLES[i % STYLES.len()];
    run_child(
        exe,
        &s(&[
            "record",
            "--style",
            style,
            "--seed",
            &world,
            "--duration",
            &dur,
            "--noise",
            "0.25",
            "-o",
            &o,
        ]),
    )?;
    Ok(out)
}

/// Renders `logs` with all three sensors into `out`.
fn render(exe: &Path, logs: &[PathBuf], out: &Path, seed: u64) -> Result<()> {
    let mut args: Vec<String> = vec!["render".into()];
    args.extend(logs.iter().map(|p| p.to_string_lossy().into_owned()));
    args.extend(s(&[
        "--sensors",
        "rgb,depth,semantic",
        "--size",
        "66x200",
        "--weather",
        "clear,rain,snow,fog,dust",
        "--seed",
        &seed.to_string(),
        "-o",
        &out.to_string_lossy(),
    ]));
    run_child(exe, &args)
}

fn file_len(p: &Path) -> Result<u64> {
    Ok(std::fs::metadata(p)
        .with_context(|| format!("reading {}", p.display()))?
        .len())
}

/// Builds `data` of about `target` bytes: one probe drive gives the bytes per drive, then as many
/// drives as the size needs are recorded and rendered into one dataset.
fn build(
    exe: &Path,
    dir: &Path,
    data: &Path,
    target: u64,
    a: &MemoryArgs,
    seed: u64,
) -> Result<()> {
    let probe_log = record(exe, dir, 0, a.drive_s, seed)?;
    let probe = dir.join("probe.parquet");
    render(exe, std::slice::from_ref(&probe_log), &probe, seed)?;
    let per_drive = file_len(&probe)?.max(1);
    std::fs::remove_file(&probe).with_context(|| format!("removing {}", probe.display()))?;
    let drives = target.div_ceil(per_drive).max(1) as usize;
    eprintln!(
        "bench memory: {drives} drives of {} s ({} each) for {} in {}",
        a.drive_s,
        show_bytes(per_drive),
        show_bytes(target),
        data.display()
    );
    let mut logs = vec![probe_log];
    for i in 1..drives {
        logs.push(record(exe, dir, i, a.drive_s, seed)?);
    }
    render(exe, &logs, data, seed)?;
    for l in &logs {
        std::fs::remove_file(l).with_context(|| format!("removing {}", l.display()))?;
    }
    Ok(())
}

/// Peak resident set (`VmHWM`) of process `pid` in bytes, if `/proc` tells.
fn peak_rss(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// One epoch of `fil train-local` on `data` for `sensor`: (peak RSS bytes, samples/s).
fn train_once(
    exe: &Path,
    dir: &Path,
    data: &Path,
    sensor: &str,
    threads: usize,
) -> Result<(u64, f64)> {
    let model = dir.join(format!("bench-{sensor}.safetensors"));
    let log = dir.join(format!("bench-{sensor}.log.parquet"));
    let args = s(&[
        "train-local",
        "--data",
        &data.to_string_lossy(),
        "--sensor",
        sensor,
        "--epochs",
        "1",
        "--threads",
        &threads.to_string(),
        "--log",
        &log.to_string_lossy(),
        "-o",
        &model.to_string_lossy(),
    ]);
    let mut child = Command::new(exe)
        .args(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    let pid = child.id();
    let mut peak = 0u64;
    let status = loop {
        if let Some(p) = peak_rss(pid) {
            peak = peak.max(p);
        }
        if let Some(st) = child.try_wait().context("waiting for train-local")? {
            break st;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    if !status.success() {
        let mut err = String::new();
        if let Some(mut e) = child.stderr.take() {
            use std::io::Read;
            let _ = e.read_to_string(&mut err);
        }
        bail!("`fil {}` failed ({status}): {}", args.join(" "), err.trim());
    }
    if peak == 0 {
        bail!("no peak RSS for the child (needs Linux's /proc)");
    }
    let (rows, _) =
        fil_formats::read_train_log(&log).with_context(|| format!("reading {}", log.display()))?;
    let last = rows
        .last()
        .with_context(|| format!("{} holds no epoch", log.display()))?;
    let rate = last.samples_seen as f64 / last.wall_s.max(1e-9);
    for p in [&model, &log] {
        std::fs::remove_file(p).with_context(|| format!("removing {}", p.display()))?;
    }
    Ok((peak, rate))
}

/// Runs `fil bench memory` and returns its figures.
pub fn run(a: &MemoryArgs, seed: u64) -> Result<BTreeMap<String, f64>> {
    if !(a.gib.is_finite() && a.gib > 0.0) {
        bail!("--gib {} must be a positive size", a.gib);
    }
    if a.drive_s == 0 {
        bail!("--drive-s must be at least 1");
    }
    let sensors = parse_sensors(&a.sensors)?;
    let exe = std::env::current_exe().context("locating the fil binary")?;
    let tmp;
    let dir = match &a.dir {
        Some(d) => {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
            d.clone()
        }
        None => {
            tmp = tempfile::tempdir().context("creating a temporary folder")?;
            tmp.path().to_path_buf()
        }
    };
    let target = (a.gib * (1u64 << 30) as f64) as u64;
    let data = dir.join("frames.parquet");
    let t0 = Instant::now();
    if file_len(&data).map_or(true, |n| n < target) {
        build(&exe, &dir, &data, target, a, seed)?;
    } else {
        eprintln!("bench memory: reusing {}", data.display());
    }
    let mut out = BTreeMap::new();
    let frames = FrameReader::open(&data)
        .with_context(|| format!("opening {}", data.display()))?
        .info()
        .rows;
    out.insert("dataset_bytes".into(), file_len(&data)? as f64);
    out.insert("dataset_frames".into(), frames as f64);
    out.insert("build_s".into(), t0.elapsed().as_secs_f64());
    for sensor in sensors {
        let name = sensor.to_string();
        eprintln!("bench memory: one epoch of {name} on {frames} frames");
        let (peak, rate) = train_once(&exe, &dir, &data, &name, a.threads)?;
        out.insert(
            format!("{name}_peak_rss_mb"),
            peak as f64 / (1u64 << 20) as f64,
        );
        out.insert(format!("{name}_train_samples_per_s"), rate);
    }
    Ok(out)
}
