//! End-to-end tests of on-policy data aggregation (DAgger): `fil record --policy M --beta B` drives a
//! tiny trained policy mixed with the expert, labels every frame with the expert's steering, and writes
//! an ordinary episode log that `fil render` turns into a frame dataset. Also: determinism, beta = 1 is
//! the plain expert, and bad input refused with one line and nothing written.
//!
//! Every command runs the real binary (`CARGO_BIN_EXE_fil`) in a scratch folder with relative paths, at
//! the smallest sizes (32x64 images, a 10 s training drive, one epoch).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

use crate::common::{fil, inspect, listing, ok, read, scratch};

use fil_formats::{read_episode, read_model, Episode};
use serde_json::Value;

/// Image size of the tiny model.
const SIZE: &str = "32x64";

fn episode(path: &Path) -> Episode {
    read_episode(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()))
}

/// A folder holding `m.safetensors`, a tiny RGB policy trained on 10 s of the expert in town world 1
/// (and its data), built once per test process.
fn model_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = scratch("dagger-model");
        let rec = [
            "record",
            "--style",
            "town",
            "--seed",
            "1",
            "--duration",
            "10",
            "-o",
            "expert.mcap",
        ];
        ok(&d, &rec);
        let render = [
            "render",
            "expert.mcap",
            "--sensors",
            "rgb",
            "--size",
            SIZE,
            "-o",
            "expert.parquet",
        ];
        ok(&d, &render);
        let train = [
            "train-local",
            "--data",
            "expert.parquet",
            "--sensor",
            "rgb",
            "--model-id",
            "tiny_rgb",
            "--epochs",
            "1",
            "--batch-size",
            "16",
            "--seed",
            "0",
            "-o",
            "m.safetensors",
        ];
        ok(&d, &train);
        d.keep()
    })
}

/// `fil record` of 15 s in town world 1 with drive seed 2, plus `extra`, to `out` in `dir`.
fn record(dir: &Path, extra: &[&str], out: &str) -> Output {
    let mut args = vec![
        "record",
        "--style",
        "town",
        "--world-seed",
        "1",
        "--seed",
        "2",
        "--duration",
        "15",
    ];
    args.extend_from_slice(extra);
    args.extend_from_slice(&["-o", out]);
    ok(dir, &args)
}

#[test]
fn dagger_recording_mixes_the_policy_and_labels_with_the_expert() {
    let d = scratch("dagger-run");
    let model = model_dir().join("m.safetensors");
    let m = model.to_string_lossy().into_owned();
    let mixed = ["--policy", m.as_str(), "--beta", "0.5"];
    let out = record(&d, &mixed, "a.mcap");
    record(&d, &mixed, "b.mcap");
    assert!(
        read(&d.join("a.mcap")) == read(&d.join("b.mcap")),
        "two DAgger recordings with the same inputs and seed differ"
    );

    let ep = episode(&d.join("a.mcap"));
    assert_eq!(ep.states.len(), 150);
    assert_eq!(ep.controls.len(), 150);
    let sources: BTreeSet<&str> = ep.controls.iter().map(|c| c.source.as_str()).collect();
    assert!(
        sources.contains("policy") && sources.contains("expert"),
        "{sources:?}"
    );
    let policy_frames = ep.controls.iter().filter(|c| c.source == "policy").count();
    let share = policy_frames as f64 / 150.0;
    assert!(
        (0.3..0.7).contains(&share),
        "policy drove {share} of the frames"
    );
    for (s, c) in ep.states.iter().zip(&ep.controls) {
        assert_eq!(s.t_ns, c.t_ns);
        assert_eq!(s.steer, c.steer, "frame {}", s.frame_index);
        if c.source == "policy" {
            assert!(!s.noise_active, "frame {}", s.frame_index);
        } else if c.source == "expert" {
            // Without a perturbation the expert executes its own label.
            assert_eq!(s.steer, s.expert_steer, "frame {}", s.frame_index);
        }
    }
    // On the policy's frames the label is the expert's, not what was executed.
    assert!(ep
        .states
        .iter()
        .zip(&ep.controls)
        .any(|(s, c)| c.source == "policy" && (s.steer - s.expert_steer).abs() > 1e-3));

    // The header names the policy and beta.
    let rec = &ep.header.recording;
    assert_eq!(rec["beta"], 0.5, "{rec}");
    assert_eq!(rec["policy"]["model_id"], "tiny_rgb", "{rec}");
    assert_eq!(rec["policy"]["sensor"], "rgb", "{rec}");
    let (_, tensors) = read_model(&model).expect("reading the model");
    assert_eq!(
        rec["policy"]["model_hash"].as_str(),
        Some(fil_formats::model_hash(&tensors).as_str()),
        "{rec}"
    );
    // The summary line reports the policy's share and the mixed driver's failures.
    let stderr = String::from_utf8_lossy(&out.stderr);
    let want = format!("policy tiny_rgb (beta 0.5) drove {policy_frames}/150 frames");
    assert!(stderr.contains(&want), "want `{want}` in:\n{stderr}");
    assert!(stderr.contains("the mixed driver failed"), "{stderr}");

    // `fil render` treats it like any other log.
    let render = [
        "render",
        "a.mcap",
        "--sensors",
        "rgb",
        "--size",
        SIZE,
        "-o",
        "a.parquet",
    ];
    ok(&d, &render);
    let ds = inspect(&d, "a.parquet");
    assert_eq!(ds["kind"], "dataset", "{ds}");
    assert_eq!(ds["counts"]["rows"], 150, "{ds}");
}

#[test]
fn beta_one_drives_exactly_like_the_plain_expert() {
    let d = scratch("dagger-beta1");
    let m = model_dir()
        .join("m.safetensors")
        .to_string_lossy()
        .into_owned();
    record(&d, &[], "plain.mcap");
    record(&d, &["--policy", &m, "--beta", "1"], "beta1.mcap");
    let (plain, beta1) = (
        episode(&d.join("plain.mcap")),
        episode(&d.join("beta1.mcap")),
    );
    assert_eq!(plain.states, beta1.states);
    assert_eq!(plain.controls, beta1.controls);
    assert!(beta1.controls.iter().all(|c| c.source != "policy"));
    assert!(beta1.controls.iter().any(|c| c.source == "expert+noise"));
    assert!(plain.header.recording.get("policy").is_none());
    assert_eq!(beta1.header.recording["beta"], 1.0);
}

/// Runs a `fil record` expected to fail in `dir` and checks the contract: non-zero exit, one line
/// on stderr naming `what`, no panic, nothing written.
fn refuses(dir: &Path, extra: &[&str], what: &str) {
    let before = listing(dir);
    let mut args = vec!["record", "--duration", "3"];
    args.extend_from_slice(extra);
    args.extend_from_slice(&["-o", "out.mcap"]);
    let out = fil(dir, &args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let cmd = args.join(" ");
    assert!(!out.status.success(), "`fil {cmd}` succeeded:\n{stderr}");
    assert!(
        !stderr.contains("panicked"),
        "`fil {cmd}` panicked:\n{stderr}"
    );
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "`fil {cmd}`: want one line:\n{stderr}");
    assert!(
        lines[0].starts_with("error: ") && lines[0].contains(what),
        "`fil {cmd}`: want an error naming `{what}`:\n{stderr}"
    );
    assert_eq!(listing(dir), before, "`fil {cmd}` left files behind");
}

/// `src` with the `sensor` of its FIL metadata replaced by `sensor`.
fn with_sensor(src: &[u8], sensor: &str) -> Vec<u8> {
    let n = u64::from_le_bytes(src[..8].try_into().expect("8 bytes")) as usize;
    let mut header: serde_json::Map<String, Value> =
        serde_json::from_slice(&src[8..8 + n]).expect("header JSON");
    let meta = header
        .get_mut("__metadata__")
        .and_then(|m| m.get_mut("fil"))
        .expect("fil metadata");
    let mut fil_meta: Value = serde_json::from_str(meta.as_str().expect("string")).expect("JSON");
    fil_meta["sensor"] = Value::from(sensor);
    *meta = Value::from(fil_meta.to_string());
    let h = serde_json::to_vec(&header).expect("JSON");
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&h);
    out.extend_from_slice(&src[8 + n..]);
    out
}

#[test]
fn bad_policy_or_beta_is_refused_and_nothing_is_written() {
    let d = scratch("dagger-bad");
    let good = read(&model_dir().join("m.safetensors"));
    std::fs::write(d.join("m.safetensors"), &good).expect("write");
    std::fs::write(d.join("truncated.safetensors"), &good[..good.len() / 2]).expect("write");
    std::fs::write(d.join("lidar.safetensors"), with_sensor(&good, "lidar")).expect("write");
    std::fs::write(d.join("notes.safetensors"), b"not a model\n").expect("write");
    // The edited copy still loads when the sensor is a real one: the refusal is the sensor's.
    std::fs::write(d.join("rgb.safetensors"), with_sensor(&good, "rgb")).expect("write");
    record(
        &d,
        &["--policy", "rgb.safetensors", "--beta", "0.5"],
        "ok.mcap",
    );
    std::fs::remove_file(d.join("ok.mcap")).expect("remove");

    refuses(
        &d,
        &["--policy", "missing.safetensors", "--beta", "0.5"],
        "missing.safetensors",
    );
    refuses(
        &d,
        &["--policy", "truncated.safetensors", "--beta", "0.5"],
        "truncated.safetensors",
    );
    refuses(
        &d,
        &["--policy", "notes.safetensors", "--beta", "0.5"],
        "notes.safetensors",
    );
    refuses(
        &d,
        &["--policy", "lidar.safetensors", "--beta", "0.5"],
        "lidar",
    );
    refuses(
        &d,
        &["--policy", "m.safetensors", "--beta", "1.5"],
        "--beta 1.5",
    );
    refuses(
        &d,
        &["--policy", "m.safetensors", "--beta", "-0.1"],
        "--beta -0.1",
    );
    refuses(
        &d,
        &["--policy", "m.safetensors", "--beta", "nan"],
        "--beta NaN",
    );
    refuses(&d, &["--beta", "0.5"], "--beta needs --policy");
    refuses(&d, &["--policy", "m.safetensors"], "--policy needs --beta");
}
