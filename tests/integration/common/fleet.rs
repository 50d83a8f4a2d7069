//! The fleet of `fleet.rs`, which `faults.rs` runs again through a proxy that injects faults: 100
//! robots, each uploading two perturbed copies of one small model (`fil_steps::robot`, from four
//! threads), and two cloud workers (`fil_steps::cloud::serve`, one pass at a time). Its datasets
//! and base model come from the real binary (32x64 images, a 10 s drive).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use fil_exchange::UploadId;
use fil_formats::{read_model, write_model, StoreDtype};
use fil_steps::cloud::ServeArgs;
use fil_steps::robot::RobotArgs;

use super::{ok, record, render, render_unlabeled, scratch, TRAIN};

pub const ROBOTS: usize = 100;
pub const UPLOADS_PER_ROBOT: u64 = 2;
pub const ROBOT_THREADS: usize = 4;

/// Builds, in the scratch folder `name`, the robots' labelled data `rgb.parquet`, the cloud's
/// unlabeled `cloud.parquet` and the one private model `base.safetensors` every robot's uploads
/// are perturbed copies of.
pub fn build_data(name: &str) -> PathBuf {
    let d = scratch(name);
    record(&d, "town", "1", "10", "rgb.mcap");
    render(&d, "rgb.mcap", "rgb", "rgb.parquet");
    record(&d, "countryside", "3", "10", "cloud.mcap");
    render_unlabeled(&d, "cloud.mcap", "rgb", "cloud.parquet");
    let mut args = vec![
        "train-local",
        "--data",
        "rgb.parquet",
        "--sensor",
        "rgb",
        "-o",
        "base.safetensors",
    ];
    args.extend_from_slice(&TRAIN);
    ok(&d, &args);
    d.keep()
}

pub fn robot_id(k: usize) -> String {
    format!("r{k:03}")
}

/// Robot `k`'s private model of upload `seq`, written to `dir`: the base model of the folder
/// `data` (see [`build_data`]) with the robot's id, its last tensor shifted by a small amount that
/// differs per robot and upload.
pub fn perturbed(data: &Path, dir: &Path, k: usize, seq: u64) -> PathBuf {
    let (mut meta, mut tensors) = read_model(&data.join("base.safetensors")).expect("base");
    meta.model_id = robot_id(k);
    let last = tensors.last_mut().expect("a tensor");
    let shift = 1e-4 * (k as f32 + 1.0) * seq as f32;
    for v in &mut last.data {
        *v += shift;
    }
    let path = dir.join(format!("{}_{seq}.safetensors", robot_id(k)));
    write_model(&path, &meta, &tensors, StoreDtype::F32).expect("writing a copy");
    path
}

/// The arguments of one pass of cloud worker `worker` on `url`, on the unlabeled data of the
/// folder `data`, with its own working folder under `dir`.
pub fn serve_args(url: &str, data: &Path, dir: &Path, worker: usize) -> ServeArgs {
    let data = data.join("cloud.parquet");
    let work = dir.join(format!("cloud{worker}"));
    let mut argv = vec![
        "serve".to_string(),
        "--exchange".into(),
        url.into(),
        "--data".into(),
        data.display().to_string(),
        "--work".into(),
        work.display().to_string(),
        "--once".into(),
        "--sensors".into(),
        "rgb".into(),
    ];
    argv.extend(TRAIN.iter().map(|s| s.to_string()));
    fil_steps::parse_args(argv).expect("serve arguments")
}

/// The arguments of robot `k`'s upload `seq` on `url` (no guide asked for), on the labelled data
/// of the folder `data`; writes the model it uploads ([`perturbed`]) to `dir/models`.
pub fn robot_args(url: &str, data: &Path, dir: &Path, k: usize, seq: u64) -> RobotArgs {
    let model = perturbed(data, &dir.join("models"), k, seq);
    let out = dir.join("robots").join(robot_id(k));
    let argv = [
        "robot".to_string(),
        "--exchange".into(),
        url.into(),
        "--id".into(),
        robot_id(k),
        "--sensor".into(),
        "rgb".into(),
        "--data".into(),
        data.join("rgb.parquet").display().to_string(),
        "--model".into(),
        model.display().to_string(),
        "--no-guide".into(),
        "-o".into(),
        out.display().to_string(),
    ];
    fil_steps::parse_args(argv).expect("robot arguments")
}

/// Runs the fleet: [`ROBOT_THREADS`] threads make the robots' uploads (`upload(k, seq)`: robot
/// `k`'s upload `seq`, each robot's first ones first), while two cloud workers make passes
/// (`pass(worker)`, 100 ms apart) until the robots are done. What the robots uploaded after the
/// workers' last passes is left to the caller.
pub fn drive(upload: impl Fn(usize, u64) + Sync, pass: impl Fn(usize) + Sync) {
    let robots_left = AtomicUsize::new(ROBOT_THREADS);
    let (upload, pass, robots_left) = (&upload, &pass, &robots_left);
    std::thread::scope(|s| {
        for t in 0..ROBOT_THREADS {
            s.spawn(move || {
                for seq in 1..=UPLOADS_PER_ROBOT {
                    for k in (t..ROBOTS).step_by(ROBOT_THREADS) {
                        upload(k, seq);
                    }
                }
                robots_left.fetch_sub(1, Ordering::SeqCst);
            });
        }
        for worker in 0..2 {
            s.spawn(move || {
                while robots_left.load(Ordering::SeqCst) > 0 {
                    pass(worker);
                    std::thread::sleep(Duration::from_millis(100));
                }
            });
        }
    });
}

/// Every upload of the fleet.
pub fn uploads() -> BTreeSet<UploadId> {
    (0..ROBOTS)
        .flat_map(|k| {
            (1..=UPLOADS_PER_ROBOT).map(move |seq| UploadId {
                robot: robot_id(k),
                seq,
            })
        })
        .collect()
}

/// Every robot's latest upload, in robot order: what the fleet's last generation fuses.
pub fn latest() -> Vec<UploadId> {
    (0..ROBOTS)
        .map(|k| UploadId {
            robot: robot_id(k),
            seq: UPLOADS_PER_ROBOT,
        })
        .collect()
}
