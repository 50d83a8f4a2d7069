//! `fil import ros2` on bags written by third-party Python writers (`tests/interop/write_ros2_bags.py`:
//! rosbags' rosbag2 writer and typestore, mcap-ros2-support, the plain mcap writer with ros2idl schemas),
//! then `fil train-local` on what it wrote: rgb8, bgr8 and JPEG cameras, 16UC1 and 32FC1 depth, mono8
//! labels through a class map, Twist, TwistStamped and Ackermann commands at different rates, a command
//! topic with a gap, big-endian CDR; and each class of bad bag (truncated, corrupted CDR, missing topic,
//! unsupported encoding) refused naming the file, with nothing left behind.
//!
//! Without the Python packages the tests print a SKIP line and pass, unless `FIL_REQUIRE_INTEROP=1`
//! (CI), which makes their absence a failure.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use crate::common::{
    inspect_kind, mkdir, ok, python_or_skip, read, refuses_all, repo_root, scratch, SIZE, TRAIN,
};
use fil_formats::{FrameReader, Sensor};

const PIP: &str = "pip install rosbags mcap-ros2-support mcap numpy pillow";

/// The folder of bags the writer script made (once per test binary), or `None` (skip) when the
/// Python packages are missing and `FIL_REQUIRE_INTEROP` is not 1.
fn bags(test: &str) -> Option<PathBuf> {
    if !python_or_skip("rosbags, mcap_ros2, mcap, numpy, PIL", PIP, test) {
        return None;
    }
    static BAGS: OnceLock<PathBuf> = OnceLock::new();
    let dir = BAGS.get_or_init(|| {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("ros2-bags");
        if dir.exists() {
            std::fs::remove_dir_all(&dir).expect("clearing the bag folder");
        }
        let out = Command::new("python3")
            .arg(repo_root().join("tests/interop/write_ros2_bags.py"))
            .arg(&dir)
            .output()
            .expect("running write_ros2_bags.py");
        assert!(
            out.status.success(),
            "write_ros2_bags.py failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        dir
    });
    Some(dir.clone())
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// `fil import ros2 BAG ARGS... --size SIZE -o OUT` in `dir`; its stderr.
fn import(dir: &Path, bag: &Path, args: &[&str], out: &str) -> String {
    let bag = s(bag);
    let mut argv = vec!["import", "ros2", bag.as_str()];
    argv.extend_from_slice(args);
    argv.extend_from_slice(&["--size", SIZE, "-o", out]);
    let o = ok(dir, &argv);
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn train(dir: &Path, data: &str, sensor: &str, model: &str) {
    let id = format!("ros2_{sensor}");
    let mut args = vec![
        "train-local",
        "--data",
        data,
        "--sensor",
        sensor,
        "--model-id",
        &id,
        "-o",
        model,
    ];
    args.extend(TRAIN);
    ok(dir, &args);
    inspect_kind(dir, model, "model");
}

/// fil's steering of the writer's scene at `t` seconds from the bag's start.
fn steer(t: f64) -> f64 {
    0.5 * (2.0 * std::f64::consts::PI * t / 4.0).sin()
}

const T0: u64 = 1_700_000_000_000_000_000;

fn frames(path: &Path, sensors: &[Sensor]) -> Vec<fil_formats::Frame> {
    let r = FrameReader::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    r.verify().expect("verify");
    r.read_all(sensors).expect("read")
}

#[test]
fn an_ackermann_bag_trains_a_policy_and_imports_byte_identically() {
    let Some(b) = bags("an_ackermann_bag_trains_a_policy_and_imports_byte_identically") else {
        return;
    };
    let d = scratch("ros2-ackermann");
    let bag = b.join("drive_a");
    let args = [
        "--image-topic",
        "/camera/image_raw",
        "--command-topic",
        "/ackermann_cmd",
        "--seed",
        "3",
    ];
    let err = import(&d, &bag, &args, "rgb.parquet");
    // 80 frames at 20 Hz, each with an Ackermann command at the same instant (50 Hz); the six
    // in [3.0, 3.3) s ask for 0.9 rad, beyond 0.69.
    assert!(err.contains("imported 80 frames (rgb, 32x64)"), "{err}");
    assert!(err.contains("0 unpaired"), "{err}");
    assert!(
        err.contains("steering clamped to [-1, 1]: 6 frames"),
        "{err}"
    );
    assert!(err.contains("median 0.0 ms"), "{err}");
    let v = inspect_kind(&d, "rgb.parquet", "dataset");
    assert_eq!(v["counts"]["rows"], 80, "{v}");
    let fr = frames(&d.join("rgb.parquet"), &[Sensor::Rgb]);
    for f in &fr {
        // Frames between two commands (10 ms each way) take the earlier: within 0.01 of s(t).
        let t = (f.meta.timestamp_ns - T0) as f64 / 1e9;
        let l = f.labels.as_ref().expect("labels");
        let want = if (3.0..3.3).contains(&t) {
            1.0
        } else {
            steer(t)
        };
        assert!((f64::from(l.steering) - want).abs() < 0.01, "t {t}: {l:?}");
        assert_eq!(l.speed, 3.0);
        assert_eq!(f.meta.style, "ros2");
    }
    let info = FrameReader::open(&d.join("rgb.parquet"))
        .unwrap()
        .info()
        .clone();
    assert_eq!(info.provenance["seed"], 3);
    let files = &info.provenance["bags"][0]["files"][0];
    assert_eq!(files["name"], "drive_a.mcap");
    assert_eq!(files["sha256"].as_str().map(str::len), Some(64));
    train(&d, "rgb.parquet", "rgb", "private_rgb.safetensors");
    // Same bags and options: the same bytes.
    import(&d, &bag, &args, "again.parquet");
    assert_eq!(read(&d.join("rgb.parquet")), read(&d.join("again.parquet")));
}

#[test]
fn fuse_label_transfer_and_evaluate_take_the_imports_unchanged() {
    let Some(b) = bags("fuse_label_transfer_and_evaluate_take_the_imports_unchanged") else {
        return;
    };
    let d = scratch("ros2-downstream");
    import(
        &d,
        &b.join("drive_a"),
        &[
            "--image-topic",
            "/camera/image_raw",
            "--command-topic",
            "/cmd_vel",
        ],
        "robot.parquet",
    );
    // The cloud's unlabeled scenes, from another writer's bag.
    let err = import(
        &d,
        &b.join("drive_idl.mcap"),
        &["--image-topic", "/camera/image_raw", "--unlabeled"],
        "cloud.parquet",
    );
    assert!(err.contains("imported 80 frames"), "{err}");
    train(&d, "robot.parquet", "rgb", "private.safetensors");
    ok(
        &d,
        &[
            "export-weights",
            "private.safetensors",
            "--data",
            "robot.parquet",
            "-o",
            "upload.safetensors",
        ],
    );
    ok(
        &d,
        &[
            "fuse-label",
            "--data",
            "cloud.parquet",
            "--models",
            "upload.safetensors",
            "-o",
            "fused.parquet",
        ],
    );
    let mut args = vec![
        "transfer",
        "--guide",
        "private.safetensors",
        "--data",
        "robot.parquet",
        "-o",
        "transferred.safetensors",
    ];
    args.extend(TRAIN);
    ok(&d, &args);
    let out = ok(
        &d,
        &[
            "evaluate",
            "--model",
            "transferred.safetensors",
            "--data",
            "robot.parquet",
            "-o",
            "results.parquet",
        ],
    );
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    assert!(text.contains("over 72 frames"), "{text}");
}

#[test]
fn twist_with_a_gap_pairs_what_it_can_and_counts_the_rest() {
    let Some(b) = bags("twist_with_a_gap_pairs_what_it_can_and_counts_the_rest") else {
        return;
    };
    let d = scratch("ros2-twist");
    let err = import(
        &d,
        &b.join("drive_a"),
        &[
            "--image-topic",
            "/camera/image_bgr",
            "--command-topic",
            "/cmd_vel",
        ],
        "bgr.parquet",
    );
    // 60 bgr8 frames at 15 Hz; /cmd_vel (30 Hz) has nothing in [1.5, 2.0) s, so the 7 frames
    // from 1.533 to 1.933 s are more than 50 ms from a command.
    assert!(err.contains("imported 53 frames"), "{err}");
    assert!(err.contains("7 unpaired"), "{err}");
    let fr = frames(&d.join("bgr.parquet"), &[Sensor::Rgb]);
    for f in &fr {
        let t = (f.meta.timestamp_ns - T0) as f64 / 1e9;
        assert!(!(1.51..1.95).contains(&t), "frame at {t} s in the gap");
        let l = f.labels.as_ref().expect("labels");
        assert!(
            (f64::from(l.steering) - steer(t)).abs() < 1e-4,
            "t {t}: {l:?}"
        );
    }
    // bgr8 came out in RGB order: the sky (top-left pixel) is blue-ish, as in the rgb8 topic.
    let px = &fr[0].images[&Sensor::Rgb][..3];
    assert!(px[2] > px[0], "{px:?}");
    train(&d, "bgr.parquet", "rgb", "private_bgr.safetensors");
}

#[test]
fn both_depth_encodings_give_the_same_metres_and_train() {
    let Some(b) = bags("both_depth_encodings_give_the_same_metres_and_train") else {
        return;
    };
    let d = scratch("ros2-depth");
    let bag = b.join("drive_a");
    for (topic, out) in [
        ("/camera/depth", "mm.parquet"),
        ("/camera/depth_m", "m.parquet"),
    ] {
        let err = import(
            &d,
            &bag,
            &["--depth-topic", topic, "--command-topic", "/ackermann_cmd"],
            out,
        );
        assert!(err.contains("imported 40 frames (depth, 32x64)"), "{err}");
    }
    let mm = frames(&d.join("mm.parquet"), &[Sensor::Depth]);
    let m = frames(&d.join("m.parquet"), &[Sensor::Depth]);
    let px = |f: &fil_formats::Frame| -> Vec<f32> {
        f.images[&Sensor::Depth]
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    };
    let (a, c) = (px(&mm[0]), px(&m[0]));
    assert!(
        a[0].is_infinite() && c[0].is_infinite(),
        "the sky is no return"
    );
    let last = a.len() - 1;
    assert!(a[last].is_finite() && a[last] > 0.0, "{}", a[last]);
    for (x, y) in a.iter().zip(&c) {
        assert!(x == y || (x - y).abs() < 1e-4, "{x} vs {y}");
    }
    train(&d, "mm.parquet", "depth", "private_depth.safetensors");
}

#[test]
fn jpeg_and_mapped_labels_with_stamped_twist() {
    let Some(b) = bags("jpeg_and_mapped_labels_with_stamped_twist") else {
        return;
    };
    let d = scratch("ros2-jpeg");
    let classes = s(&b.join("classes.json"));
    // 80 JPEG frames at 20 Hz; labels at 10 Hz, so with a 40 ms skew every other frame has none.
    let err = import(
        &d,
        &b.join("drive_b.mcap"),
        &[
            "--image-topic",
            "/camera/image/compressed",
            "--semantic-topic",
            "/semantic",
            "--classes",
            &classes,
            "--max-skew",
            "40",
        ],
        "jpeg.parquet",
    );
    assert!(
        err.contains("imported 40 frames (rgb,semantic, 32x64)"),
        "{err}"
    );
    assert!(err.contains("40 without a depth/label image"), "{err}");
    assert!(
        err.contains("/cmd_vel_stamped (geometry_msgs/msg/TwistStamped)"),
        "{err}"
    );
    let fr = frames(&d.join("jpeg.parquet"), &[Sensor::Rgb, Sensor::Semantic]);
    let mut seen = std::collections::BTreeSet::new();
    for f in &fr {
        seen.extend(f.images[&Sensor::Semantic].iter().copied());
    }
    assert_eq!(
        seen,
        [1u8, 9, 11, 14].into_iter().collect(),
        "fil ids of the map"
    );
    train(
        &d,
        "jpeg.parquet",
        "semantic",
        "private_semantic.safetensors",
    );
    train(&d, "jpeg.parquet", "rgb", "private_jpeg_rgb.safetensors");
}

#[test]
fn ros2idl_schemas_and_big_endian_images_read_as_the_same_pixels() {
    let Some(b) = bags("ros2idl_schemas_and_big_endian_images_read_as_the_same_pixels") else {
        return;
    };
    let d = scratch("ros2-idl");
    let err = import(
        &d,
        &b.join("drive_idl.mcap"),
        &["--image-topic", "/camera/image_raw"],
        "idl.parquet",
    );
    assert!(err.contains("imported 80 frames"), "{err}");
    import(
        &d,
        &b.join("drive_a"),
        &[
            "--image-topic",
            "/camera/image_raw",
            "--command-topic",
            "/cmd_vel",
            "--max-skew",
            "1000",
        ],
        "msg.parquet",
    );
    let idl = frames(&d.join("idl.parquet"), &[Sensor::Rgb]);
    let msg = frames(&d.join("msg.parquet"), &[Sensor::Rgb]);
    assert_eq!(idl.len(), msg.len());
    for (x, y) in idl.iter().zip(&msg) {
        assert_eq!(x.meta.timestamp_ns, y.meta.timestamp_ns);
        assert_eq!(
            x.images, y.images,
            "big-endian ros2idl and little-endian ros2msg images differ"
        );
    }
}

#[test]
fn bad_bags_are_refused_naming_the_file_and_leave_nothing() {
    let Some(b) = bags("bad_bags_are_refused_naming_the_file_and_leave_nothing") else {
        return;
    };
    let d = scratch("ros2-bad");
    mkdir(&d, "out");
    let bad = b.join("bad");
    let run = |bag: &Path, topic: &str, needles: &[&str]| {
        let bag = s(bag);
        refuses_all(
            &d,
            &[
                "import",
                "ros2",
                &bag,
                "--image-topic",
                topic,
                "-o",
                "out/x.parquet",
            ],
            needles,
        );
    };
    run(
        &bad.join("truncated.mcap"),
        "/camera/image/compressed",
        &["truncated.mcap", "byte offset", "truncated"],
    );
    run(
        &bad.join("corrupt_cdr.mcap"),
        "/camera/image_raw",
        &[
            "corrupt_cdr.mcap",
            "message 4 of topic /camera/image_raw",
            "byte offset",
            "CDR",
        ],
    );
    run(
        &b.join("drive_b.mcap"),
        "/camera/front",
        &[
            "drive_b.mcap",
            "/camera/front",
            "/camera/image/compressed (sensor_msgs/msg/CompressedImage, 80 messages)",
            "/cmd_vel_stamped (geometry_msgs/msg/TwistStamped, 100 messages)",
        ],
    );
    run(
        &bad.join("unsupported.mcap"),
        "/camera/image_raw",
        &["unsupported.mcap", "bayer_rggb8", "not supported", "rgb8"],
    );
    assert!(
        crate::common::listing(&d.join("out")).is_empty(),
        "output left behind"
    );
}
