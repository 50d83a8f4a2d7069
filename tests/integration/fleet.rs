//! Scale: 100 robots and two cloud workers in one process, on `memory://` and on `file://`
//! (issue 15). Each robot uploads two perturbed copies of one small model (`fil_steps::robot`,
//! from four threads), while two cloud workers (`fil_steps::cloud::serve`, one pass at a time)
//! review, ack, fuse and publish guide generations concurrently. Afterwards every upload has
//! exactly one ack, all accepted; the generations of the guide are 1..=N without a gap; no
//! generation holds a robot twice or an upload that was not accepted; consecutive generations
//! differ in their inputs; and the last one fuses every robot's latest upload.
//!
//! The same runs on each cloud store of [`common::stores`]: S3 when `FIL_S3_URL` names a bucket
//! and prefix (a moto server under `scripts/with_s3.sh`), Azure Blob Storage when `FIL_AZ_URL`
//! names a container and prefix (Azurite under `scripts/with_azurite.sh`); `.ci/run` starts both
//! on 127.0.0.1 and sets `FIL_REQUIRE_S3` and `FIL_REQUIRE_AZURE`, so a missing one fails. On
//! each, an unreachable endpoint is refused naming the URL.
//!
//! The datasets and the base model come from the real binary (32x64 images, a 10 s drive).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crate::common::fleet::{latest, uploads};
use crate::common::scratch;
use crate::common::stores::Cloud;
use fil_exchange::{Exchange, UploadId, Verdict};

/// The fleet's data (see [`common::fleet::build_data`]), built once per test process.
fn data() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| crate::common::fleet::build_data("fleet-data"))
}

/// One pass of a cloud worker with its own working folder.
fn cloud_pass(url: &str, dir: &Path, worker: usize) {
    let a = crate::common::fleet::serve_args(url, data(), dir, worker);
    fil_steps::cloud::serve(&a).unwrap_or_else(|e| panic!("cloud worker {worker}: {e}"));
}

/// Robot `k` uploads its model of upload `seq` (no guide asked for).
fn robot_upload(url: &str, dir: &Path, k: usize, seq: u64) {
    let a = crate::common::fleet::robot_args(url, data(), dir, k, seq);
    fil_steps::robot::run(&a).unwrap_or_else(|e| panic!("robot {k} upload {seq}: {e}"));
}

fn fleet(url: &str, dir: &Path) {
    std::fs::create_dir_all(dir.join("models")).expect("models folder");
    data();
    let start = std::time::Instant::now();
    crate::common::fleet::drive(
        |k, seq| robot_upload(url, dir, k, seq),
        |worker| cloud_pass(url, dir, worker),
    );
    eprintln!(
        "{url}: robots done after {:.1} s",
        start.elapsed().as_secs_f64()
    );
    // What the robots uploaded after the workers' last passes.
    cloud_pass(url, dir, 0);
    eprintln!(
        "{url}: last pass done after {:.1} s",
        start.elapsed().as_secs_f64()
    );
    check(&Exchange::open(url).expect("opening the exchange"));
}

fn check(ex: &Exchange) {
    let snap = ex.snapshot().expect("snapshot");
    assert!(snap.problems.is_empty(), "{:?}", snap.problems);
    let expected = uploads();
    assert_eq!(snap.uploads, expected, "an upload is missing or extra");
    assert!(snap.pending().is_empty(), "unacked: {:?}", snap.pending());
    assert_eq!(snap.acks.len(), expected.len(), "one ack per upload");
    for (id, ack) in &snap.acks {
        assert_eq!(ack.verdict, Verdict::Accepted, "{id}: {:?}", ack.reason);
    }
    let numbers = ex.generations("rgb").expect("generations");
    assert!(!numbers.is_empty(), "no generation was published");
    assert_eq!(
        numbers,
        (1..=numbers.len() as u64).collect::<Vec<_>>(),
        "a gap in the generations"
    );
    let mut previous: Option<Vec<UploadId>> = None;
    for &n in &numbers {
        let g = ex.generation("rgb", n).expect("a generation");
        let inputs: Vec<UploadId> = g.uploads.iter().map(|i| i.upload.clone()).collect();
        let robots: BTreeSet<&str> = inputs.iter().map(|u| u.robot.as_str()).collect();
        assert_eq!(
            robots.len(),
            inputs.len(),
            "generation {n} holds a robot twice"
        );
        assert!(
            inputs.len() >= 2,
            "generation {n} fused fewer than --min-uploads"
        );
        for u in &inputs {
            assert!(
                snap.acks.contains_key(u),
                "generation {n}: {u} was never acked"
            );
        }
        assert_ne!(
            previous.as_ref(),
            Some(&inputs),
            "generation {n} repeats its predecessor"
        );
        previous = Some(inputs);
    }
    let last = previous.expect("a generation");
    assert_eq!(
        last,
        latest(),
        "the last generation fuses every robot's latest upload"
    );
}

#[test]
fn a_hundred_robots_on_memory() {
    fleet("memory://fleet", &scratch("fleet-memory"));
}

#[test]
fn a_hundred_robots_on_file() {
    let dir = scratch("fleet-file");
    let url = format!("file://{}", dir.join("exchange").display());
    fleet(&url, &dir);
}

/// The fleet on a fresh prefix of the `cloud` store, where it is set up (see [`Cloud::store`]).
fn a_hundred_robots_on_cloud(cloud: Cloud) {
    let Some(store) = cloud.store() else { return };
    fleet(
        &store.fresh("fleet"),
        &scratch(&format!("fleet-{}", cloud.name())),
    );
}

#[test]
fn a_hundred_robots_on_s3() {
    a_hundred_robots_on_cloud(Cloud::S3);
}

#[test]
fn a_hundred_robots_on_azure() {
    a_hundred_robots_on_cloud(Cloud::Azure);
}

/// A store that does not answer (its endpoint moved to port 9, where nothing listens): the cloud
/// retries with backoff, then fails with an error that names the URL (no panic).
fn an_unreachable_store_is_named(cloud: Cloud) {
    let Some(store) = cloud.store() else { return };
    let dir = scratch(&format!("fleet-{}-unreachable", cloud.name()));
    let url = format!("{}/unreachable", store.base);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_fil"))
        .args([
            "cloud",
            "serve",
            "--exchange",
            &url,
            "--once",
            "--work",
            "work",
            "--data",
        ])
        .arg(data().join("cloud.parquet"))
        .envs(cloud.endpoint_env("http://127.0.0.1:9"))
        .current_dir(&dir)
        .output()
        .expect("running fil");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "an unreachable store was accepted");
    assert!(err.contains(&url), "the error does not name {url}: {err}");
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn an_unreachable_s3_store_is_named() {
    an_unreachable_store_is_named(Cloud::S3);
}

#[test]
fn an_unreachable_azure_store_is_named() {
    an_unreachable_store_is_named(Cloud::Azure);
}
