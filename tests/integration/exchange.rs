//! End-to-end tests of online FIL on an exchange (Algorithm 1): `fil robot` uploads to a `file://`
//! exchange, `fil cloud serve` reviews, acks, fuses and publishes guide generations, a robot takes
//! the guide and transfers. Also: bad uploads refused with a reason each, a second pass that does
//! nothing, the same inputs giving the same manifests byte for byte, a published generation
//! replayed from its manifest (`fil cloud replay`) into the same guide, the traffic tables of
//! robots and cloud and their section of `fil report`, and a cloud killed (-9) in the middle of a
//! pass resuming with nothing lost or counted twice.
//!
//! The kill -9 round also runs on each cloud store of [`common::stores`] (S3 on moto, Azure on
//! Azurite, under `scripts/with_s3.sh` and `scripts/with_azurite.sh`), and so does a round through
//! a proxy that closes every connection after one response; an unreachable S3 or Azure endpoint
//! fails naming the URL, each cause once.
//!
//! Every command runs the real binary at the smallest sizes (32x64 images, 10 s drives, one epoch).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use crate::common::proxy::{self, Proxy};
use crate::common::stores::Cloud;
use crate::common::{
    fil, fil_env, generations, listing, ok, ok_env, read, record, record_cameras, render,
    render_unlabeled, scratch, Scratch, TRAIN,
};
use fil_exchange::{Ack, Exchange, UploadId, UploadManifest, Verdict};

/// A folder with the datasets, built once per test process: `rgb.parquet` and `depth.parquet`
/// (two robots' labelled data, two worlds) and `cloud.parquet` (unlabeled, rgb + depth, a third).
fn data() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = scratch("exchange-data");
        for (sensor, style, seed) in [("rgb", "town", "1"), ("depth", "suburb", "2")] {
            let mcap = format!("{sensor}.mcap");
            record(&d, style, seed, "10", &mcap);
            render(&d, &mcap, sensor, &format!("{sensor}.parquet"));
        }
        record_cameras(&d, "countryside", "3", "10", "rgb,depth", "cloud.mcap");
        render_unlabeled(&d, "cloud.mcap", "rgb,depth", "cloud.parquet");
        d.keep()
    })
}

/// A scratch folder holding copies of the datasets, so every command can use relative paths.
fn workspace(name: &str) -> Scratch {
    let d = scratch(name);
    for f in ["rgb.parquet", "depth.parquet", "cloud.parquet"] {
        std::fs::copy(data().join(f), d.join(f)).unwrap_or_else(|e| panic!("copying {f}: {e}"));
    }
    d
}

fn stdout(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn robot(dir: &Path, ex: &str, id: &str, sensor: &str, extra: &[&str]) -> String {
    let data = format!("{sensor}.parquet");
    let mut args = vec![
        "robot",
        "--exchange",
        ex,
        "--id",
        id,
        "--sensor",
        sensor,
        "--data",
        &data,
        "-o",
        id,
    ];
    args.extend_from_slice(extra);
    args.extend_from_slice(&TRAIN);
    stdout(&ok(dir, &args))
}

fn cloud_args<'a>(ex: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "cloud",
        "serve",
        "--exchange",
        ex,
        "--data",
        "cloud.parquet",
        "--work",
        "work",
    ];
    args.extend_from_slice(extra);
    args.extend_from_slice(&TRAIN);
    args
}

fn cloud(dir: &Path, ex: &str, extra: &[&str]) -> String {
    let mut args = cloud_args(ex, extra);
    args.push("--once");
    stdout(&ok(dir, &args))
}

/// Every ack of the exchange, by upload.
fn acks(ex: &Exchange) -> BTreeMap<UploadId, Ack> {
    ex.snapshot().expect("snapshot").acks
}

fn id(robot: &str, seq: u64) -> UploadId {
    UploadId {
        robot: robot.into(),
        seq,
    }
}

/// Publishes `bytes` as upload 1 of `robot` with the given sensor, as a misbehaving robot would.
fn inject(ex: &Exchange, robot: &str, sensor: &str, bytes: &[u8], like: &UploadManifest) {
    let mut m = like.clone();
    m.robot = robot.into();
    m.sensor = sensor.into();
    m.seq = 1;
    ex.publish_upload(&m, bytes)
        .unwrap_or_else(|e| panic!("injecting {robot}: {e}"));
}

#[test]
fn one_online_round_with_bad_uploads_on_file() {
    let d = workspace("exchange-round");
    // A plain path is a file:// exchange relative to the working folder.
    let url = "ex";
    let first = robot(&d, url, "a", "rgb", &[]);
    assert!(
        first.contains("uploaded a#1") && first.contains("no rgb guide yet"),
        "{first}"
    );
    robot(&d, url, "b", "depth", &[]);
    let ex = Exchange::open(d.join("ex").to_str().unwrap()).unwrap();
    let (a1, _) = ex.upload(&id("a", 1)).unwrap();
    assert_eq!(a1.sensor, "rgb");
    assert_eq!(a1.round, 1);
    assert_eq!(a1.fil_version, env!("CARGO_PKG_VERSION"));
    assert_eq!(
        a1.blob.sha256,
        fil_formats::sha256_hex(&read(&d.join("a/upload_r1.safetensors")))
    );

    // Misbehaving robots: every kind of bad upload, each refused with its reason.
    let good = ex.get_blob(&a1.blob, 1 << 30).unwrap();
    let mut nan = good.clone();
    let n = nan.len();
    nan[n - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
    inject(&ex, "nan", "rgb", &nan, &a1);
    let mut oversized = good.clone();
    oversized.resize(good.len() * 3, 0);
    inject(&ex, "big", "rgb", &oversized, &a1);
    inject(&ex, "wrongsensor", "semantic", &good, &a1);
    inject(&ex, "lidar", "lidar", &good, &a1);
    inject(&ex, "impostor", "rgb", &good, &a1);
    // Corrupt: a blob whose bytes were changed after it was stored.
    let mut other = good.clone();
    other.push(0);
    inject(&ex, "corrupt", "rgb", &other, &a1);
    let (c, _) = ex.upload(&id("corrupt", 1)).unwrap();
    let blob = d.join("ex/blobs/sha256").join(&c.blob.sha256);
    let mut flipped = read(&blob);
    flipped[100] ^= 0xff;
    std::fs::write(&blob, flipped).unwrap();

    let limit = (good.len() * 2).to_string();
    let out = cloud(&d, url, &["--max-upload-bytes", &limit]);
    assert!(
        out.contains("2 accepted, 6 refused") && out.contains("published rgb/1, depth/1"),
        "{out}"
    );
    let ex = Exchange::open(d.join("ex").to_str().unwrap()).unwrap();
    let all = acks(&ex);
    assert_eq!(all.len(), 8, "{all:?}");
    let reason = |r: &str| -> String {
        let a = &all[&id(r, 1)];
        assert_eq!(a.verdict, Verdict::Refused, "{r}: {a:?}");
        a.reason.clone().expect("a refusal has a reason")
    };
    for (r, words) in [
        ("nan", &["not a valid policy", "NaN"][..]),
        ("big", &["oversized"]),
        ("wrongsensor", &["wrong sensor", "semantic"]),
        ("lidar", &["unknown sensor", "lidar"]),
        ("impostor", &["model's id `a`", "`impostor`"]),
        ("corrupt", &["corrupt upload", "sha256"]),
    ] {
        let why = reason(r);
        for w in words {
            assert!(why.contains(w), "{r}: `{why}` lacks `{w}`");
        }
    }
    for r in ["a", "b"] {
        assert_eq!(all[&id(r, 1)].verdict, Verdict::Accepted);
        assert_eq!(all[&id(r, 1)].reason, None);
    }

    // One generation per sensor, from the two accepted uploads; the guide's hash checks out.
    for sensor in ["rgb", "depth"] {
        let gens = generations(&ex, sensor);
        assert_eq!(gens.len(), 1, "{sensor}");
        let g = &gens[0];
        let inputs: Vec<&UploadId> = g.uploads.iter().map(|i| &i.upload).collect();
        assert_eq!(inputs, vec![&id("a", 1), &id("b", 1)]);
        assert_eq!(g.fusion, "median");
        let guide = ex.guide(g, 1 << 30).unwrap();
        assert_eq!(fil_formats::sha256_hex(&guide), g.guide.sha256);
        let path = d.join(format!("guide-{sensor}.safetensors"));
        std::fs::write(&path, &guide).unwrap();
        let (meta, _) = fil_formats::read_model(&path).unwrap();
        assert_eq!(meta.sensor.name(), sensor);
        assert_eq!(meta.model_id, format!("guide_{sensor}_g1"));
        assert_eq!(meta.architecture, g.guide_spec);
    }
    replays(&d, &ex);
    first_traffic(&d, &ex);

    // Nothing pending, nothing due: a second pass writes nothing.
    let before = tree(&d.join("ex"));
    let again = cloud(&d, url, &["--max-upload-bytes", &limit]);
    assert!(
        again.contains("0 accepted, 0 refused") && !again.contains("published"),
        "{again}"
    );
    assert_eq!(tree(&d.join("ex")), before);
    // ... but it appends its polls to the cloud's traffic table, as a second run.
    let runs: std::collections::BTreeSet<u32> =
        traffic(&d.join("work")).iter().map(|r| r.run).collect();
    assert_eq!(runs.into_iter().collect::<Vec<_>>(), vec![1, 2]);

    // A new robot asks for the guide of its sensor and transfers it.
    let c = robot(&d, url, "c", "rgb", &[]);
    assert!(
        c.contains("uploaded c#1") && c.contains("guide rgb/1"),
        "{c}"
    );
    let t = d.join("c/transferred_rgb_g1_r1.safetensors");
    let (meta, _) = fil_formats::read_model(&t).unwrap();
    assert_eq!(meta.role.to_string(), "transferred");
    assert_eq!(
        read(&d.join("c/guide_rgb_g1.safetensors")),
        ex.guide(&generations(&ex, "rgb")[0], 1 << 30).unwrap()
    );
    let fetch = traffic(&d.join("c"))
        .into_iter()
        .find(|r| r.activity == "guide")
        .expect("c's guide row");
    assert_eq!(
        (fetch.generation, fetch.sensor.as_deref()),
        (Some(1), Some("rgb"))
    );
    assert!(
        fetch.bytes_down >= generations(&ex, "rgb")[0].guide.bytes,
        "{fetch:?}"
    );
    communication_report(&d);
    // Its upload changes the set: the next pass publishes generation 2 of both sensors.
    let out = cloud(&d, url, &["--max-upload-bytes", &limit]);
    assert!(
        out.contains("1 accepted, 0 refused") && out.contains("published rgb/2, depth/2"),
        "{out}"
    );
    let g2 = &generations(&ex, "depth")[1];
    assert_eq!(g2.uploads.len(), 3);

    // `fil transfer` takes a generation by reference: named (`/1`) or the latest (no `/N`).
    let mut xfer = vec![
        "transfer",
        "--guide",
        "exchange+ex#rgb/1",
        "--data",
        "rgb.parquet",
    ];
    xfer.extend_from_slice(&TRAIN);
    let mut named = xfer.clone();
    named.extend(["-o", "byref/t1.safetensors"]);
    std::fs::create_dir_all(d.join("byref")).unwrap();
    ok(&d, &named);
    assert_eq!(
        read(&d.join("byref/guide_rgb_g1.safetensors")),
        read(&d.join("c/guide_rgb_g1.safetensors"))
    );
    let (meta, _) = fil_formats::read_model(&d.join("byref/t1.safetensors")).unwrap();
    assert_eq!(meta.role.to_string(), "transferred");
    let mut latest = xfer.clone();
    latest[2] = "exchange+ex#rgb";
    latest.extend(["-o", "byref/t2.safetensors"]);
    ok(&d, &latest);
    assert!(d.join("byref/guide_rgb_g2.safetensors").exists());
    // A generation that does not exist, or a malformed reference: an error naming it, no model.
    for (guide, word) in [
        ("exchange+ex#rgb/9", "rgb/9"),
        ("exchange+ex#rgb/x", "generation number"),
    ] {
        let mut bad = xfer.clone();
        bad[2] = guide;
        bad.extend(["-o", "byref/bad.safetensors"]);
        let out = fil(&d, &bad);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(word),
            "{guide}: {err}"
        );
        assert!(!d.join("byref/bad.safetensors").exists());
    }

    // An upload that steers far from the other robots: refused with --outlier-mae, while a
    // robot trained like the others passes the same check. The outlier is a's model with the
    // last layer's bias pushed up (output tanh: it steers hard right everywhere).
    let (mut meta, mut tensors) =
        fil_formats::read_model(&d.join("a/upload_r1.safetensors")).unwrap();
    meta.model_id = "outlier".into();
    let last = tensors
        .iter_mut()
        .find(|t| t.shape == vec![1])
        .expect("the output layer's bias");
    last.data[0] = 6.0;
    let path = d.join("outlier.safetensors");
    fil_formats::write_model(&path, &meta, &tensors, fil_formats::StoreDtype::F32).unwrap();
    inject(&ex, "outlier", "rgb", &read(&path), &a1);

    // Update frequency q = 2: two rounds of learning, one upload, at round 2.
    let d2 = robot(
        &d,
        url,
        "d",
        "rgb",
        &["--rounds", "2", "--q", "2", "--no-guide"],
    );
    assert!(
        d2.contains("robot d round 1: trained") && d2.contains("robot d round 2: uploaded d#1"),
        "{d2}"
    );
    assert_eq!(ex.next_seq("d").unwrap(), 2);
    assert_eq!(ex.upload(&id("d", 1)).unwrap().0.round, 2);
    assert!(
        d.join("d/private_r1.safetensors").exists() && !d.join("d/upload_r1.safetensors").exists()
    );
    let out = cloud(
        &d,
        url,
        &["--max-upload-bytes", &limit, "--outlier-mae", "0.3"],
    );
    assert!(out.contains("1 accepted, 1 refused"), "{out}");
    let all = acks(&ex);
    assert_eq!(
        all[&id("d", 1)].verdict,
        Verdict::Accepted,
        "{:?}",
        all[&id("d", 1)]
    );
    let why = all[&id("outlier", 1)].reason.clone().unwrap_or_default();
    assert!(
        why.contains("outlier") && why.contains("3 other robots"),
        "{why}"
    );

    // A robot id that cannot be a key is refused before anything is written.
    let bad = fil(
        &d,
        &[
            "robot",
            "--exchange",
            url,
            "--id",
            "../x",
            "--sensor",
            "rgb",
            "--data",
            "rgb.parquet",
            "-o",
            "x",
        ],
    );
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("robot id"));
    assert!(!d.join("x").exists());
}

/// The rows of `dir/traffic.parquet`.
fn traffic(dir: &Path) -> Vec<fil_formats::TrafficRow> {
    fil_formats::read_traffic(&dir.join("traffic.parquet"))
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .0
}

/// The traffic tables after the first round: robot a's upload and guide request, the cloud's
/// reviews, fusion and publications, each with counts that fit what moved.
fn first_traffic(d: &Path, ex: &Exchange) {
    let rows = traffic(&d.join("a"));
    let upload = rows
        .iter()
        .find(|r| r.activity == "upload")
        .expect("a's upload row");
    let model = std::fs::metadata(d.join("a/upload_r1.safetensors"))
        .unwrap()
        .len();
    assert!(
        upload.bytes_up >= model && upload.requests >= 2,
        "{upload:?} (model {model} bytes)"
    );
    assert_eq!(
        (
            upload.run,
            upload.side.as_str(),
            upload.robot.as_deref(),
            upload.round,
            upload.upload_seq
        ),
        (1, "robot", Some("a"), Some(1), Some(1))
    );
    let ask = rows
        .iter()
        .find(|r| r.activity == "guide")
        .expect("a's guide row");
    assert!(
        ask.generation.is_none() && ask.requests >= 1 && ask.bytes_up == 0,
        "{ask:?}"
    );
    let cloud = traffic(&d.join("work"));
    assert!(cloud
        .iter()
        .all(|r| r.side == "cloud" && r.run == 1 && r.requests > 0));
    let (a1, _) = ex.upload(&id("a", 1)).unwrap();
    let review = cloud
        .iter()
        .find(|r| r.activity == "review" && r.robot.as_deref() == Some("a"))
        .expect("the review of a#1");
    assert!(
        review.bytes_down >= a1.blob.bytes && review.bytes_up > 0,
        "{review:?}"
    );
    let reviewed: std::collections::BTreeSet<&str> = cloud
        .iter()
        .filter(|r| r.activity == "review")
        .filter_map(|r| r.robot.as_deref())
        .collect();
    assert_eq!(reviewed.len(), 8, "{reviewed:?}");
    for sensor in ["rgb", "depth"] {
        let g = &generations(ex, sensor)[0];
        let publish = cloud
            .iter()
            .find(|r| r.activity == "publish" && r.sensor.as_deref() == Some(sensor))
            .expect("a publish row");
        assert_eq!(publish.generation, Some(1));
        assert!(publish.bytes_up >= g.guide.bytes, "{publish:?}");
        let fuse = cloud
            .iter()
            .find(|r| r.activity == "fuse")
            .expect("the fusion row");
        assert!(fuse.bytes_up >= g.fused_labels.bytes, "{fuse:?}");
    }
}

/// `fil report` on the traffic tables: a Communication section whose totals are the tables' sums.
fn communication_report(d: &Path) {
    let (mut requests, mut up, mut down) = (0, 0, 0);
    for dir in ["a", "b", "c", "work"] {
        for r in traffic(&d.join(dir)) {
            requests += r.requests;
            up += r.bytes_up;
            down += r.bytes_down;
        }
    }
    let out = stdout(&ok(d, &["report", "a", "b", "c", "work", "-o", "rep"]));
    assert!(out.contains("## Communication"), "{out}");
    let md = String::from_utf8(read(&d.join("rep/report.md"))).unwrap();
    for line in [
        "| a | robot |",
        "| a | cloud |",
        "| c | robot |",
        "| rgb/1 | cloud |",
        "| rgb/1 | robot |",
        "| depth/1 | cloud |",
        &format!("| all | {requests} | {up} | {down} |"),
    ] {
        assert!(md.contains(line), "no `{line}` in:\n{md}");
    }
}

/// Copies the folder `from` to `to`.
fn copy_tree(from: &Path, to: &Path) {
    for (rel, bytes) in tree(from) {
        let path = to.join(rel);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, bytes).unwrap();
    }
}

/// Runs a `fil` command that must fail, naming every one of `words`, and write nothing in `d`
/// (nor in the exchange folder `ex`).
fn refused(d: &Path, ex: &Path, args: &[&str], words: &[&str]) {
    let (before, exchange) = (listing(d), tree(ex));
    let out = fil(d, args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "`fil {}` succeeded", args.join(" "));
    for w in words {
        assert!(
            err.contains(w),
            "`fil {}`: no `{w}` in:\n{err}",
            args.join(" ")
        );
    }
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(listing(d), before, "`fil {}` left files", args.join(" "));
    assert!(
        tree(ex) == exchange,
        "`fil {}` wrote to the exchange",
        args.join(" ")
    );
}

/// `fil cloud replay` of generation rgb/1: identical from the manifest alone; a wrong dataset or
/// a tampered manifest fails with both hashes and writes nothing.
fn replays(d: &Path, ex: &Exchange) {
    let g = generations(ex, "rgb").remove(0);
    let args = |url: &'static str, data: &'static str, out: &'static str| {
        vec![
            "cloud",
            "replay",
            "--exchange",
            url,
            "--generation",
            "1",
            "--sensor",
            "rgb",
            "--data",
            data,
            "-o",
            out,
        ]
    };
    let before = tree(&d.join("ex"));
    let out = stdout(&ok(d, &args("ex", "cloud.parquet", "replayed.safetensors")));
    assert!(
        out.contains(&format!(
            "replayed rgb/1: identical (sha256 {})",
            g.guide.sha256
        )),
        "{out}"
    );
    assert_eq!(
        read(&d.join("replayed.safetensors")),
        ex.guide(&g, 1 << 30).unwrap()
    );
    assert!(
        tree(&d.join("ex")) == before,
        "the replay wrote to the exchange"
    );

    // Another dataset than the cloud's: refused before any work, naming both hashes.
    let rgb = fil_formats::FrameReader::open(&d.join("rgb.parquet"))
        .unwrap()
        .info()
        .content_hash
        .clone();
    refused(
        d,
        &d.join("ex"),
        &args("ex", "rgb.parquet", "bad.safetensors"),
        &["cloud_data_hash", rgb.as_str(), g.cloud_data_hash.as_str()],
    );

    // Tampered manifests (on a copy of the exchange): another seed gives another guide, another
    // fusion rule other labels; each fails naming the manifest's hash and the rebuilt one.
    let tampered = d.join("ex-tampered");
    copy_tree(&d.join("ex"), &tampered);
    let manifest = tampered.join("generations/rgb/1.json");
    let original: serde_json::Value = serde_json::from_slice(&read(&manifest)).unwrap();
    for (key, value, word, hash) in [
        (
            "train",
            serde_json::json!(1),
            "rebuilt guide has sha256",
            &g.guide.sha256,
        ),
        (
            "fusion",
            serde_json::json!("mean"),
            "rebuilt fused labels have sha256",
            &g.fused_labels.sha256,
        ),
    ] {
        let mut m = original.clone();
        if key == "train" {
            m["train"]["seed"] = value;
        } else {
            m[key] = value;
        }
        let text = fil_formats::json::to_canonical_string(&m).unwrap() + "\n";
        std::fs::write(&manifest, text).unwrap();
        refused(
            d,
            &tampered,
            &args("ex-tampered", "cloud.parquet", "bad.safetensors"),
            &["replayed rgb/1 differs", word, hash.as_str()],
        );
    }
    std::fs::remove_dir_all(&tampered).unwrap();
}

/// Every file under `dir` with its bytes, relative paths sorted.
fn tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(p) = stack.pop() {
        for e in std::fs::read_dir(&p).unwrap() {
            let path = e.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let rel = path
                    .strip_prefix(dir)
                    .unwrap()
                    .to_string_lossy()
                    .into_owned();
                out.insert(rel, read(&path));
            }
        }
    }
    out
}

#[test]
fn the_same_round_twice_gives_the_same_exchange() {
    let run = |name: &str| {
        let d = workspace(name);
        robot(&d, "ex", "a", "rgb", &[]);
        robot(&d, "ex", "b", "depth", &[]);
        cloud(&d, "ex", &[]);
        tree(&d.join("ex"))
    };
    let one = run("exchange-det-1");
    let two = run("exchange-det-2");
    assert!(one.keys().any(|k| k.starts_with("generations/rgb/")));
    assert_eq!(
        one.keys().collect::<Vec<_>>(),
        two.keys().collect::<Vec<_>>()
    );
    for (k, v) in &one {
        assert!(two[k] == *v, "{k} differs between two identical runs");
    }
}

/// `fil cloud serve` running in the background; killed (SIGKILL) by `stop` or when dropped, so a
/// failing test leaves no service behind.
struct Service(Option<std::process::Child>);

impl Service {
    fn start(dir: &Path, args: &[&str]) -> Service {
        let child = Command::new(env!("CARGO_BIN_EXE_fil"))
            .args(args)
            .current_dir(dir)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawning the cloud");
        Service(Some(child))
    }

    fn stop(&mut self) {
        if let Some(mut c) = self.0.take() {
            c.kill().expect("kill -9 of the cloud");
            c.wait().expect("reaping the cloud");
        }
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The cloud killed (-9) mid-pass on the exchange at `url`, restarted, and then serving a robot
/// that waits for its guide: nothing lost, nothing acked twice, generations without a gap.
fn a_killed_cloud_resumes(d: &Path, url: &str) {
    let url = url.to_string();
    robot(d, &url, "a", "rgb", &["--no-guide"]);
    robot(d, &url, "b", "depth", &["--no-guide"]);
    robot(d, &url, "c", "rgb", &["--no-guide"]);
    // The service, killed with SIGKILL as soon as its first ack is stored (mid-pass: the two
    // other uploads are still pending, no generation is published).
    let args = cloud_args(&url, &["--every", "1"]);
    let mut child = Service::start(d, &args);
    let probe = Exchange::open(&url).unwrap();
    let deadline = Instant::now() + Duration::from_secs(300);
    while !probe.ack_of(&id("a", 1)).is_ok_and(|a| a.is_some()) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    child.stop();
    let ex = Exchange::open(&url).unwrap();
    let early = acks(&ex);
    assert!(!early.is_empty() && early.len() <= 3, "{early:?}");

    // Restarted: it acks what is left, and publishes each sensor's next generation once.
    cloud(d, &url, &[]);
    let ex = Exchange::open(&url).unwrap();
    let all = acks(&ex);
    assert_eq!(
        all.keys().cloned().collect::<Vec<_>>(),
        vec![id("a", 1), id("b", 1), id("c", 1)]
    );
    for (k, v) in &early {
        assert_eq!(&all[k], v, "the ack of {k} changed");
    }
    assert!(all.values().all(|a| a.verdict == Verdict::Accepted));
    for sensor in ["rgb", "depth"] {
        let gens = generations(&ex, sensor);
        let numbers: Vec<u64> = gens.iter().map(|g| g.generation).collect();
        assert!(!numbers.is_empty(), "{sensor}: no generation");
        assert_eq!(numbers, (1..=numbers.len() as u64).collect::<Vec<_>>());
        let last = gens.last().unwrap();
        assert_eq!(last.uploads.len(), 3, "{sensor}: {last:?}");
    }

    // A robot that waits gets a generation that includes its own upload, from a running cloud.
    let mut child = Service::start(d, &args);
    let e = robot(d, &url, "e", "depth", &["--wait", "300"]);
    child.stop();
    let latest = ex
        .latest_generation("depth")
        .unwrap()
        .expect("a depth generation");
    assert!(
        latest.uploads.iter().any(|i| i.upload == id("e", 1)),
        "{latest:?}"
    );
    assert!(
        e.contains(&format!("guide depth/{}", latest.generation)),
        "{e}"
    );
}

#[test]
fn a_killed_cloud_resumes_without_loss_or_duplicates() {
    let d = workspace("exchange-crash");
    let url = format!("file://{}", d.join("ex").display());
    a_killed_cloud_resumes(&d, &url);
}

/// The same on a cloud store, where it is set up (see [`Cloud::store`]).
fn a_killed_cloud_resumes_on(cloud: Cloud) {
    let Some(store) = cloud.store() else { return };
    let d = workspace(&format!("exchange-crash-{}", cloud.name()));
    a_killed_cloud_resumes(&d, &store.fresh("crash"));
}

#[test]
fn a_killed_cloud_resumes_without_loss_or_duplicates_on_s3() {
    a_killed_cloud_resumes_on(Cloud::S3);
}

#[test]
fn a_killed_cloud_resumes_without_loss_or_duplicates_on_azure() {
    a_killed_cloud_resumes_on(Cloud::Azure);
}

// ---------------------------------------------------------------------------------------------------------
// Real networks: a store that closes connections, a store that does not answer

/// The `error:` line of a failed command: each segment (between `": "`) said once, and no panic.
fn assert_each_cause_once(stderr: &str) {
    assert!(!stderr.contains("panicked"), "{stderr}");
    let line = stderr
        .lines()
        .find(|l| l.starts_with("error: "))
        .unwrap_or_else(|| panic!("no error line:\n{stderr}"));
    let mut seen = BTreeMap::new();
    for seg in line.split(": ").map(str::trim).filter(|s| s.len() > 3) {
        *seen.entry(seg).or_insert(0) += 1;
    }
    let repeated: Vec<_> = seen.iter().filter(|(_, n)| **n > 1).collect();
    assert!(repeated.is_empty(), "repeated {repeated:?} in:\n{line}");
}

/// An HTTP/1.1 proxy in front of a server that, like a real object store closing idle pooled
/// connections, closes every client connection after one response without announcing it (no
/// `Connection: close`): a client that reuses the connection writes to a socket the other side
/// has closed (a reset, then EPIPE: SIGPIPE where it is not ignored). A thread per connection,
/// each with read timeouts; at most `MAX_CONNECTIONS` connections, after which it stops
/// accepting.
struct ClosingProxy {
    proxy: Proxy,
    served: std::sync::Arc<std::sync::atomic::AtomicUsize>,
}

impl ClosingProxy {
    const MAX_CONNECTIONS: usize = 20_000;

    /// A proxy on a free port of 127.0.0.1 in front of `upstream` (`http://host:port`).
    fn start(upstream: &str) -> ClosingProxy {
        let served = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let served2 = served.clone();
        let proxy = Proxy::start(
            upstream,
            Self::MAX_CONNECTIONS,
            Duration::from_millis(2),
            move |client, target| {
                if Self::one_exchange(client, target).is_ok() {
                    served2.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                }
            },
        );
        ClosingProxy { proxy, served }
    }

    /// The endpoint to give a client instead of the server's.
    fn endpoint(&self) -> String {
        self.proxy.endpoint()
    }

    /// Responses forwarded in full so far.
    fn served(&self) -> usize {
        self.served.load(std::sync::atomic::Ordering::SeqCst)
    }

    /// Forwards one request from `client` to a fresh connection to `target` and its response
    /// back, then closes the client's connection (whatever it sent since stays unread).
    fn one_exchange(client: std::net::TcpStream, target: &str) -> std::io::Result<()> {
        use std::io::{BufReader, Write};
        client.set_nonblocking(false)?;
        let limit = Duration::from_secs(60);
        client.set_read_timeout(Some(limit))?;
        let mut from_client = BufReader::new(client.try_clone()?);
        let request =
            proxy::read_head(&mut from_client)?.ok_or(std::io::ErrorKind::UnexpectedEof)?;
        let body = proxy::read_body(&mut from_client, request.length, request.chunked, false)?;
        let (response, body, _) = proxy::round_trip(target, &request, &body, limit)?;
        let mut to_client = client;
        to_client.write_all(&response.bytes())?;
        to_client.write_all(&body)?;
        to_client.flush()?;
        drop(from_client);
        proxy::close_soon(&to_client);
        Ok(())
    }
}

/// An online round on a cloud store through a server that closes every connection after one
/// response: the robots upload and the cloud acks, fuses and publishes both guides, each `fil`
/// exiting 0 (a write to a closed connection is an error the exchange retries, never SIGPIPE's
/// silent death, which is how `fil cloud serve` once died on Azurite).
fn closing_round(cloud: Cloud) {
    let Some(store) = cloud.store() else {
        return;
    };
    let Some(endpoint) = store.endpoint.clone() else {
        eprintln!(
            "{} closing-proxy test not run: the store has no local endpoint to proxy",
            cloud.name()
        );
        return;
    };
    let d = workspace(&format!("exchange-{}-closing", cloud.name()));
    let url = store.fresh("closing");
    let proxy = ClosingProxy::start(&endpoint);
    let env = cloud.endpoint_env(&proxy.endpoint());
    for (id, sensor) in [("a", "rgb"), ("b", "depth")] {
        let data = format!("{sensor}.parquet");
        let mut args = vec![
            "robot",
            "--exchange",
            &url,
            "--id",
            id,
            "--sensor",
            sensor,
            "--data",
            &data,
            "--no-guide",
            "-o",
            id,
        ];
        args.extend_from_slice(&TRAIN);
        let out = stdout(&ok_env(&d, &args, &env));
        assert!(out.contains(&format!("uploaded {id}#1")), "{out}");
    }
    let mut args = cloud_args(&url, &[]);
    args.push("--once");
    let out = stdout(&ok_env(&d, &args, &env));
    assert!(
        out.contains("2 accepted") && out.contains("published rgb/1, depth/1"),
        "{out}"
    );
    assert!(
        proxy.served() > 10,
        "only {} responses went through the proxy",
        proxy.served()
    );
    // Read back straight from the server: both guides are there, each from both uploads.
    let ex = Exchange::open(&url).expect("opening the exchange");
    for sensor in ["rgb", "depth"] {
        let g = generations(&ex, sensor);
        assert_eq!(g.len(), 1, "{sensor}: {g:?}");
        assert_eq!(g[0].uploads.len(), 2, "{sensor}: {:?}", g[0]);
    }
}

#[test]
fn a_store_that_closes_connections_still_gets_every_guide_on_s3() {
    closing_round(Cloud::S3);
}

#[test]
fn a_store_that_closes_connections_still_gets_every_guide_on_azure() {
    closing_round(Cloud::Azure);
}

/// A store that does not answer (nothing listens on port 9 of this machine): `fil cloud serve`
/// fails naming the URL, each cause of the error said once. Needs no server: it runs for every
/// cloud kind, whatever is set up, the kinds at once (each waits out its retries).
#[test]
fn an_unreachable_store_is_named_with_each_cause_once() {
    let d = workspace("exchange-unreachable");
    std::thread::scope(|s| {
        for cloud in Cloud::ALL {
            let d = &d;
            s.spawn(move || {
                let url = cloud.nowhere();
                let mut args = cloud_args(url, &[]);
                args.push("--once");
                let env = cloud.offline_env("http://127.0.0.1:9");
                let started = Instant::now();
                let out = fil_env(d, &args, &env);
                let err = String::from_utf8_lossy(&out.stderr);
                eprintln!(
                    "{url}: failed after {:.1} s",
                    started.elapsed().as_secs_f64()
                );
                assert_eq!(out.status.code(), Some(1), "{url}: {:?}: {err}", out.status);
                assert!(err.contains(url), "the error does not name {url}: {err}");
                assert_each_cause_once(&err);
            });
        }
    });
}
