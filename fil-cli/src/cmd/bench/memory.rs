//! `fil bench memory`: peak resident memory and throughput of every FIL step on a large frame
//! dataset, and of the whole quickstart.
//!
//! Builds (or reuses, in `--dir`) a frame dataset of about `--gib` GiB on disk (at least that, and
//! about 5 % more) from long recorded drives, all three sensors at 66x200 in the five weathers;
//! for a size below one `--drive-s` drive the drives are shortened, down to one second, the
//! smallest dataset it builds (a smaller `--gib` is refused, naming that size). On it, each step runs as a child
//! `fil` (the same binary), as a user would run it: one epoch of `train-local` per sensor, then
//! `fuse-label` over the exported models (the dataset standing in for the cloud's scenes), one
//! epoch of `train-guide` per sensor on the fused labels, and one epoch of `transfer` per sensor
//! from its guide. Last, the quickstart pipeline (embedded; `--pipeline` for another) runs with
//! `fil run -j 2` in a fresh folder. Peak RSS is the kernel's high-water mark of the child and
//! of everything it waited for (`wait4`'s `ru_maxrss`: for the pipeline, its largest stage or the
//! runner), so the figures include the program, the loader, the shuffle buffer at its CLI
//! default and the allocator. Training rates are samples per wall second of the epoch (from the
//! training log, the validation pass included); fusion's is scenes per wall second of the
//! command.

use anyhow::{bail, Context, Result};
use clap::Args;
use fil_formats::FrameReader;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use crate::args::parse_sensors;
use fil_steps::units::show_bytes;

/// The quickstart pipeline, measured by the `quickstart` stage unless `--pipeline` names another.
const QUICKSTART: &str = include_str!("../../../../pipelines/quickstart.toml");

/// What `fil bench memory` measures, in the order it runs them.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Stage {
    /// One epoch of `fil train-local` per sensor.
    TrainLocal,
    /// `fil fuse-label` with the exported local models (needs train-local).
    FuseLabel,
    /// One epoch of `fil train-guide` per sensor on the fused labels (needs fuse-label).
    TrainGuide,
    /// One epoch of `fil transfer` per sensor from its guide (needs train-guide).
    Transfer,
    /// The whole quickstart pipeline (`fil run -j 2`), from nothing.
    Quickstart,
}

/// Arguments of `fil bench memory`.
#[derive(Args, Debug)]
pub struct MemoryArgs {
    /// Size of the frame dataset on disk, GiB (at least this, about 5 % more; below one drive of
    /// --drive-s the drives are shortened, to one second at the least, and a size below one
    /// second of driving is refused).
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
    /// What to measure (comma-separated; each needs the ones before it in this list, the
    /// quickstart stands alone).
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "train-local,fuse-label,train-guide,transfer,quickstart"
    )]
    pub stages: Vec<Stage>,
    /// Pipeline file for the `quickstart` stage (default: the embedded pipelines/quickstart.toml).
    /// It is copied into `pipelines/` of a fresh folder and run there, so its outputs must lie
    /// under that folder.
    #[arg(long)]
    pub pipeline: Option<PathBuf>,
    /// A param of the measured pipeline, as `fil run --set KEY=VALUE` (repeatable).
    #[arg(long = "pipeline-set", value_name = "KEY=VALUE")]
    pub pipeline_set: Vec<String>,
    /// Stages the pipeline runs at once (`fil run -j`).
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
}

/// The five training styles the drives cycle through.
const STYLES: [&str; 5] = ["town", "suburb", "industrial", "countryside", "downtown"];

/// Runs `exe ARGS` to completion, unmeasured (see [`measure`]).
fn run_child(exe: &Path, dir: &Path, name: &str, args: &[String]) -> Result<()> {
    measure(exe, dir, name, args).map(drop)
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
        dir,
        "record",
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
fn render(exe: &Path, dir: &Path, logs: &[PathBuf], out: &Path, seed: u64) -> Result<()> {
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
    run_child(exe, dir, "render", &args)
}

fn file_len(p: &Path) -> Result<u64> {
    Ok(std::fs::metadata(p)
        .with_context(|| format!("reading {}", p.display()))?
        .len())
}

/// The drives for a dataset of `target` bytes when one drive of `drive_s` seconds gives
/// `per_drive` bytes: (how many, seconds each). As many drives as the size needs, each shortened
/// so that together they give the size and about 5 % to spare (so the dataset reaches it), never
/// longer than `drive_s` nor shorter than one second; `None` when one second of driving already
/// gives more than `target` bytes.
fn plan_drives(target: u64, per_drive: u64, drive_s: u32) -> Option<(usize, u32)> {
    let per_drive = per_drive.max(1);
    let per_s = per_drive as f64 / f64::from(drive_s.max(1));
    if per_s > target as f64 {
        return None;
    }
    let drives = target.div_ceil(per_drive).max(1);
    let secs = (target as f64 * 1.05 / (per_s * drives as f64)).ceil();
    let secs = (secs as u32).clamp(1, drive_s.max(1));
    Some((usize::try_from(drives).ok()?, secs))
}

/// Builds `data` of about `target` bytes: one probe drive gives the bytes per second of driving,
/// then as many drives as the size needs, shortened for small sizes ([`plan_drives`]), are
/// recorded and rendered into one dataset; while it is smaller than `target` (the styles differ
/// in bytes per second), one more drive is added.
fn build(
    exe: &Path,
    dir: &Path,
    data: &Path,
    target: u64,
    a: &MemoryArgs,
    seed: u64,
) -> Result<()> {
    let mut probe_log = record(exe, dir, 0, a.drive_s, seed)?;
    let probe = dir.join("probe.parquet");
    render(exe, dir, std::slice::from_ref(&probe_log), &probe, seed)?;
    let per_drive = file_len(&probe)?.max(1);
    std::fs::remove_file(&probe).with_context(|| format!("removing {}", probe.display()))?;
    let Some((drives, secs)) = plan_drives(target, per_drive, a.drive_s) else {
        let smallest = per_drive / u64::from(a.drive_s.max(1));
        bail!(
            "--gib {}: {} is less than one second of driving gives (about {}, {:.4} GiB), the \
             smallest dataset bench memory builds",
            a.gib,
            show_bytes(target),
            show_bytes(smallest),
            smallest as f64 / (1u64 << 30) as f64
        );
    };
    if secs < a.drive_s {
        std::fs::remove_file(&probe_log)
            .with_context(|| format!("removing {}", probe_log.display()))?;
        probe_log = record(exe, dir, 0, secs, seed)?;
    }
    eprintln!(
        "bench memory: {drives} drives of {secs} s (a drive of {} s: {}) for {} in {}",
        a.drive_s,
        show_bytes(per_drive),
        show_bytes(target),
        data.display()
    );
    let mut logs = vec![probe_log];
    for i in 1..drives {
        logs.push(record(exe, dir, i, secs, seed)?);
    }
    render(exe, dir, &logs, data, seed)?;
    // A few more drives at most: the 5 % to spare covers the styles' differences.
    for _ in 0..3 {
        if file_len(data)? >= target {
            break;
        }
        logs.push(record(exe, dir, logs.len(), secs, seed)?);
        render(exe, dir, &logs, data, seed)?;
    }
    for l in &logs {
        std::fs::remove_file(l).with_context(|| format!("removing {}", l.display()))?;
    }
    Ok(())
}

/// What one child `fil` took: the peak resident set of it and everything it waited for, and its
/// wall time.
struct Measured {
    peak_bytes: u64,
    wall_s: f64,
}

/// Runs `exe ARGS` to completion with its stderr in `dir/NAME.stderr` (removed on success), and
/// measures it; an error with the end of its stderr if it fails.
fn measure(exe: &Path, dir: &Path, name: &str, args: &[String]) -> Result<Measured> {
    let err_path = dir.join(format!("{name}.stderr"));
    let err_file = std::fs::File::create(&err_path)
        .with_context(|| format!("creating {}", err_path.display()))?;
    let t0 = Instant::now();
    let mut child = Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(err_file)
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    let (status, peak_bytes) = fil_pipeline::rusage::wait_rusage(&mut child)
        .with_context(|| format!("waiting for `fil {}`", args.join(" ")))?;
    let wall_s = t0.elapsed().as_secs_f64();
    if status != 0 {
        let text = std::fs::read_to_string(&err_path).unwrap_or_default();
        let tail: Vec<&str> = text.lines().rev().take(20).collect();
        let tail: Vec<&str> = tail.into_iter().rev().collect();
        bail!(
            "`fil {}` failed ({status}): {}",
            args.join(" "),
            tail.join("\n").trim()
        );
    }
    std::fs::remove_file(&err_path).with_context(|| format!("removing {}", err_path.display()))?;
    if peak_bytes == 0 {
        bail!(
            "the kernel reported no peak RSS for `fil {}`",
            args.join(" ")
        );
    }
    Ok(Measured { peak_bytes, wall_s })
}

/// Samples per wall second of the last epoch in training log `log`.
fn log_rate(log: &Path) -> Result<f64> {
    let (rows, _) =
        fil_formats::read_train_log(log).with_context(|| format!("reading {}", log.display()))?;
    let last = rows
        .last()
        .with_context(|| format!("{} holds no epoch", log.display()))?;
    Ok(last.samples_seen as f64 / last.wall_s.max(1e-9))
}

/// One epoch of a training command (`train-local`, `train-guide` or `transfer`) with `extra`
/// arguments, writing `dir/MODEL.safetensors` (kept) and its log (removed): (peak RSS, samples/s).
fn train_once(
    exe: &Path,
    dir: &Path,
    command: &str,
    model: &str,
    extra: &[String],
    threads: usize,
) -> Result<(u64, f64)> {
    let out = dir.join(format!("{model}.safetensors"));
    let log = dir.join(format!("{model}.log.parquet"));
    let mut args = s(&[command]);
    args.extend_from_slice(extra);
    args.extend(s(&[
        "--epochs",
        "1",
        "--threads",
        &threads.to_string(),
        "--log",
        &log.to_string_lossy(),
        "-o",
        &out.to_string_lossy(),
    ]));
    let m = measure(exe, dir, model, &args)?;
    let rate = log_rate(&log)?;
    std::fs::remove_file(&log).with_context(|| format!("removing {}", log.display()))?;
    Ok((m.peak_bytes, rate))
}

fn mb(bytes: u64) -> f64 {
    bytes as f64 / (1u64 << 20) as f64
}

/// Checks that every stage asked for has the ones it needs.
fn check_stages(stages: &[Stage]) -> Result<()> {
    let needs = [
        (Stage::FuseLabel, Stage::TrainLocal),
        (Stage::TrainGuide, Stage::FuseLabel),
        (Stage::Transfer, Stage::TrainGuide),
    ];
    for (stage, need) in needs {
        if stages.contains(&stage) && !stages.contains(&need) {
            let name = |s: Stage| {
                clap::ValueEnum::to_possible_value(&s)
                    .map(|v| v.get_name().to_string())
                    .unwrap_or_default()
            };
            bail!(
                "--stages {} needs {} (it works on that stage's output)",
                name(stage),
                name(need)
            );
        }
    }
    Ok(())
}

/// The quickstart (or `--pipeline`) run from nothing in `dir/pipeline`: (peak RSS of the runner
/// or its largest stage, wall seconds).
fn quickstart(exe: &Path, dir: &Path, a: &MemoryArgs) -> Result<Measured> {
    let text = match &a.pipeline {
        Some(p) => {
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?
        }
        None => QUICKSTART.to_string(),
    };
    let root = dir.join("pipeline");
    if root.exists() {
        std::fs::remove_dir_all(&root).with_context(|| format!("clearing {}", root.display()))?;
    }
    let pipelines = root.join("pipelines");
    std::fs::create_dir_all(&pipelines)
        .with_context(|| format!("creating {}", pipelines.display()))?;
    let file = pipelines.join("pipeline.toml");
    std::fs::write(&file, text).with_context(|| format!("writing {}", file.display()))?;
    let mut args = s(&[
        "run",
        &file.to_string_lossy(),
        "-j",
        &a.jobs.max(1).to_string(),
    ]);
    for kv in &a.pipeline_set {
        args.push("--set".into());
        args.push(kv.clone());
    }
    let m = measure(exe, dir, "pipeline", &args)?;
    std::fs::remove_dir_all(&root).with_context(|| format!("removing {}", root.display()))?;
    Ok(m)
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
    check_stages(&a.stages)?;
    if let Some(p) = &a.pipeline {
        if !p.is_file() {
            bail!("--pipeline {}: no such file", p.display());
        }
    }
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
    let mut out = BTreeMap::new();
    let has = |s: Stage| a.stages.contains(&s);
    let steps = a.stages.iter().any(|&s| s != Stage::Quickstart);
    // The models of the steps, removed at the end (only the dataset stays in `--dir`).
    let mut made: Vec<PathBuf> = Vec::new();
    if steps {
        let target = (a.gib * (1u64 << 30) as f64) as u64;
        let data = dir.join("frames.parquet");
        let t0 = Instant::now();
        if file_len(&data).map_or(true, |n| n < target) {
            build(&exe, &dir, &data, target, a, seed)?;
        } else {
            eprintln!("bench memory: reusing {}", data.display());
        }
        let frames = FrameReader::open(&data)
            .with_context(|| format!("opening {}", data.display()))?
            .info()
            .rows;
        out.insert("dataset_bytes".into(), file_len(&data)? as f64);
        out.insert("dataset_frames".into(), frames as f64);
        out.insert("build_s".into(), t0.elapsed().as_secs_f64());
        let d = data.to_string_lossy().into_owned();
        let threads = a.threads;
        let mut uploads = Vec::new();
        for &sensor in sensors.iter().filter(|_| has(Stage::TrainLocal)) {
            let name = sensor.to_string();
            eprintln!("bench memory: one epoch of train-local {name} on {frames} frames");
            let model = format!("local-{name}");
            made.push(dir.join(format!("{model}.safetensors")));
            let extra = s(&["--data", &d, "--sensor", &name, "--seed", &seed.to_string()]);
            let (peak, rate) = train_once(&exe, &dir, "train-local", &model, &extra, threads)?;
            out.insert(format!("{name}_peak_rss_mb"), mb(peak));
            out.insert(format!("{name}_train_samples_per_s"), rate);
            if has(Stage::FuseLabel) {
                let up = dir.join(format!("upload-{name}.safetensors"));
                made.push(up.clone());
                run_child(
                    &exe,
                    &dir,
                    "export-weights",
                    &s(&[
                        "export-weights",
                        &dir.join(format!("{model}.safetensors")).to_string_lossy(),
                        "-o",
                        &up.to_string_lossy(),
                    ]),
                )?;
                uploads.push(up.to_string_lossy().into_owned());
            }
        }
        let fused = dir.join("fused.parquet");
        if has(Stage::FuseLabel) {
            eprintln!(
                "bench memory: fuse-label with {} models on {frames} scenes",
                uploads.len()
            );
            made.push(fused.clone());
            let mut args = s(&["fuse-label", "--data", &d, "--models"]);
            args.extend(uploads.iter().cloned());
            args.extend(s(&[
                "--seed",
                &seed.to_string(),
                "-o",
                &fused.to_string_lossy(),
            ]));
            let m = measure(&exe, &dir, "fuse-label", &args)?;
            out.insert("fuse_label_peak_rss_mb".into(), mb(m.peak_bytes));
            out.insert(
                "fuse_label_scenes_per_s".into(),
                frames as f64 / m.wall_s.max(1e-9),
            );
        }
        for &sensor in sensors.iter().filter(|_| has(Stage::TrainGuide)) {
            let name = sensor.to_string();
            eprintln!("bench memory: one epoch of train-guide {name} on {frames} scenes");
            let guide = format!("guide-{name}");
            made.push(dir.join(format!("{guide}.safetensors")));
            let extra = s(&[
                "--data",
                &d,
                "--labels",
                &fused.to_string_lossy(),
                "--sensor",
                &name,
                "--seed",
                &seed.to_string(),
            ]);
            let (peak, rate) = train_once(&exe, &dir, "train-guide", &guide, &extra, threads)?;
            out.insert(format!("{name}_guide_peak_rss_mb"), mb(peak));
            out.insert(format!("{name}_guide_samples_per_s"), rate);
            if has(Stage::Transfer) {
                eprintln!("bench memory: one epoch of transfer {name} on {frames} frames");
                let model = format!("transfer-{name}");
                made.push(dir.join(format!("{model}.safetensors")));
                let extra = s(&[
                    "--guide",
                    &dir.join(format!("{guide}.safetensors")).to_string_lossy(),
                    "--data",
                    &d,
                    "--seed",
                    &seed.to_string(),
                ]);
                let (peak, rate) = train_once(&exe, &dir, "transfer", &model, &extra, threads)?;
                out.insert(format!("{name}_transfer_peak_rss_mb"), mb(peak));
                out.insert(format!("{name}_transfer_samples_per_s"), rate);
            }
        }
    }
    for p in &made {
        if p.exists() {
            std::fs::remove_file(p).with_context(|| format!("removing {}", p.display()))?;
        }
    }
    if has(Stage::Quickstart) {
        eprintln!("bench memory: the quickstart pipeline, from nothing");
        let m = quickstart(&exe, &dir, a)?;
        out.insert("quickstart_peak_rss_mb".into(), mb(m.peak_bytes));
        out.insert("quickstart_wall_s".into(), m.wall_s);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_sizes_shorten_the_drives() {
        const MIB: u64 = 1 << 20;
        // --gib 0.05 against 600 s drives of 256 MiB: one drive of 0.05 GiB and 5 % more.
        let (drives, secs) = plan_drives(51 * MIB, 256 * MIB, 600).expect("a plan");
        assert_eq!(drives, 1);
        assert!((120..=127).contains(&secs), "{secs} s");
        // Large sizes keep whole drives, as many as the size needs.
        let (drives, secs) = plan_drives(10 << 30, 256 * MIB, 600).expect("a plan");
        assert_eq!(drives, 40);
        assert_eq!(secs, 600);
        // Never longer than --drive-s, never shorter than a second.
        let (drives, secs) = plan_drives(1000 * MIB, 500 * MIB, 600).expect("a plan");
        assert_eq!((drives, secs), (2, 600));
        assert_eq!(plan_drives(MIB, 600 * MIB, 600), Some((1, 2)));
        // Below a second of driving: refused.
        assert_eq!(plan_drives(MIB / 2, 600 * MIB, 600), None);
    }
}
