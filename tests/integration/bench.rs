//! `fil bench train`: every figure it measures is reported, `--only` picks some, an unknown one is
//! refused.
//!
//! The real binary (`CARGO_BIN_EXE_fil`) in a scratch folder, at 32x64 with the shortest timings.

use crate::common::{fil, ok, scratch};
use serde_json::Value;

#[test]
fn bench_train_reports_what_it_measured() {
    let dir = scratch("bench-train");
    let json = |args: &[&str]| -> Value {
        let out = ok(&dir, args);
        let text = String::from_utf8_lossy(&out.stdout);
        serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("bad JSON ({e}):\n{text}"))
    };
    let base = [
        "bench",
        "train",
        "--size",
        "32x64",
        "--batch",
        "3",
        "--threads",
        "2",
        "--seconds",
        "0",
        "--repeat",
        "1",
        "--json",
    ];
    let all = json(&base);
    for k in [
        "train_samples_per_s",
        "infer_samples_per_s",
        "infer1_frames_per_s",
    ] {
        assert!(all[k].as_f64().is_some_and(|v| v > 0.0), "{k}: {all}");
    }
    // The work per sample and the rates in FLOP/s, set against the machine's FMA peak.
    let f = |k: &str| all[k].as_f64().unwrap_or_else(|| panic!("{k}: {all}"));
    assert!(f("forward_mflop_per_sample") > 0.0, "{all}");
    assert!(
        f("train_mflop_per_sample") > 2.0 * f("forward_mflop_per_sample"),
        "{all}"
    );
    assert!(
        f("train_mflop_per_sample") < 3.0 * f("forward_mflop_per_sample"),
        "{all}"
    );
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1.0);
    for (rate, mflop, what) in [
        ("train_samples_per_s", "train_mflop_per_sample", "train"),
        ("infer_samples_per_s", "forward_mflop_per_sample", "infer"),
        ("infer1_frames_per_s", "forward_mflop_per_sample", "infer1"),
    ] {
        let gflop = f(&format!("{what}_gflop_per_s"));
        assert!(close(gflop, f(rate) * f(mflop) / 1e3), "{what}: {all}");
        if let Some(peak) = all["fma_peak_gflop_per_s"].as_f64() {
            assert!(peak > 0.0, "{all}");
            assert!(
                close(f(&format!("{what}_share_of_fma_peak")), gflop / peak),
                "{all}"
            );
        }
    }
    // The crop the network sees, so a reference implementation can run the same convolutions.
    assert_eq!(
        (
            all["network_input_height"].as_f64(),
            all["network_input_width"].as_f64()
        ),
        (Some(25.0), Some(57.0))
    );
    let some = json(&[&base[..], &["--only", "infer,train"]].concat());
    assert!(
        some["infer_samples_per_s"]
            .as_f64()
            .is_some_and(|v| v > 0.0),
        "{some}"
    );
    assert!(
        some["train_samples_per_s"]
            .as_f64()
            .is_some_and(|v| v > 0.0),
        "{some}"
    );
    assert!(some.get("infer1_frames_per_s").is_none(), "{some}");
    let bad = fil(&dir, &[&base[..], &["--only", "fly"]].concat());
    assert!(!bad.status.success());
}

/// `fil bench memory` builds a dataset of about the size asked for, runs one epoch of
/// train-local per sensor, fuse-label over the exported models, one epoch of train-guide and of
/// transfer per sensor and the quickstart pipeline (here a shortened one), each in a child
/// process, and reports peak RSS and throughput of each; `--dir` keeps (and reuses) the dataset
/// and nothing else; bad sizes and stages without the stage they need are refused.
#[test]
fn bench_memory_reports_peak_rss_per_sensor() {
    let dir = scratch("bench-memory");
    let keep = dir.join("data");
    let args = [
        "bench",
        "memory",
        "--gib",
        "0.004",
        "--drive-s",
        "12",
        "--sensors",
        "semantic,rgb",
        "--threads",
        "2",
        "--dir",
        "data",
        "--json",
        "--pipeline-set",
        "robot_s=15",
        "--pipeline-set",
        "cloud_s=8",
        "--pipeline-set",
        "new_s=10",
        "--pipeline-set",
        "epochs=1",
        "--pipeline-set",
        "guide_epochs=1",
        "--pipeline-set",
        "new_epochs=1",
        // One training-seed chain and short DAgger drives: the quickstart's every kind of stage,
        // at half its work.
        "--pipeline-set",
        "train_seeds=[\"0\"]",
        "--pipeline-set",
        "dagger_s=8",
    ];
    let out = ok(&dir, &args);
    let text = String::from_utf8_lossy(&out.stdout);
    let v: Value =
        serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("bad JSON ({e}):\n{text}"));
    let bytes = v["dataset_bytes"].as_f64().unwrap_or(0.0);
    assert!(bytes >= 0.004 * (1u64 << 30) as f64, "{v}");
    assert!(v["dataset_frames"].as_f64().is_some_and(|n| n > 0.0), "{v}");
    for s in ["semantic", "rgb"] {
        // At least the binary's own pages; far below the machine.
        let rss = v[format!("{s}_peak_rss_mb")].as_f64().unwrap_or(0.0);
        assert!(rss > 5.0 && rss < 8192.0, "{s}: {v}");
        let rate = v[format!("{s}_train_samples_per_s")]
            .as_f64()
            .unwrap_or(0.0);
        assert!(rate > 0.0, "{s}: {v}");
        for step in ["guide", "transfer"] {
            let rss = v[format!("{s}_{step}_peak_rss_mb")].as_f64().unwrap_or(0.0);
            assert!(rss > 5.0 && rss < 8192.0, "{s} {step}: {v}");
            let rate = v[format!("{s}_{step}_samples_per_s")]
                .as_f64()
                .unwrap_or(0.0);
            assert!(rate > 0.0, "{s} {step}: {v}");
        }
    }
    for key in [
        "fuse_label_peak_rss_mb",
        "fuse_label_scenes_per_s",
        "quickstart_peak_rss_mb",
        "quickstart_wall_s",
    ] {
        let x = v[key].as_f64().unwrap_or(0.0);
        assert!(x > 0.0 && x < 1e6, "{key}: {v}");
    }
    assert!(
        v.get("depth_peak_rss_mb").is_none(),
        "only the sensors asked for: {v}"
    );
    // Only the dataset stays; a second run reuses it.
    let listing: Vec<String> = std::fs::read_dir(&keep)
        .expect("data dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(listing, vec!["frames.parquet".to_string()]);
    let again = ok(
        &dir,
        &[
            &args[..6],
            &["--sensors", "rgb", "--dir", "data", "--json"],
            &["--stages", "train-local"],
        ]
        .concat(),
    );
    assert!(String::from_utf8_lossy(&again.stderr).contains("reusing"));
    let v: Value = serde_json::from_slice(&again.stdout).expect("JSON");
    assert!(v.get("rgb_peak_rss_mb").is_some(), "{v}");
    assert!(v.get("fuse_label_peak_rss_mb").is_none(), "{v}");
    assert!(v.get("quickstart_peak_rss_mb").is_none(), "{v}");
    // A stage without the one whose output it works on is refused before anything runs.
    let out = fil(
        &dir,
        &["bench", "memory", "--stages", "train-guide", "--dir", "y"],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("train-guide needs fuse-label"), "{err}");
    assert!(!dir.join("y").join("frames.parquet").exists());
    for bad in ["0", "-1", "nan"] {
        let out = fil(&dir, &["bench", "memory", "--gib", bad, "--dir", "x"]);
        assert!(!out.status.success(), "--gib {bad} accepted");
    }
}

/// A `--gib` below one `--drive-s` drive shortens the drives, so the dataset follows the size asked
/// for (it built a whole drive, five times `--gib 0.05`); below one second of driving the size is
/// refused, naming the smallest one.
#[test]
fn bench_memory_dataset_follows_a_small_gib() {
    let dir = scratch("bench-memory-small");
    let target = 0.002 * (1u64 << 30) as f64;
    let out = ok(
        &dir,
        &[
            "bench",
            "memory",
            "--gib",
            "0.002",
            "--drive-s",
            "60",
            "--sensors",
            "rgb",
            "--stages",
            "train-local",
            "--threads",
            "2",
            "--json",
        ],
    );
    let v: Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let bytes = v["dataset_bytes"].as_f64().unwrap_or(0.0);
    assert!(
        bytes >= target && bytes < 2.0 * target,
        "{bytes} bytes for --gib 0.002 ({target}): {v}"
    );
    let out = fil(
        &dir,
        &[
            "bench",
            "memory",
            "--gib",
            "1e-7",
            "--drive-s",
            "20",
            "--stages",
            "train-local",
        ],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "--gib 1e-7 accepted:\n{err}");
    assert!(err.contains("one second of driving"), "{err}");
}

/// `fil bench exchange` runs robots and a cloud on a file:// exchange in a temporary folder and
/// reports uploads/s, the upload-to-ack latency and the bookkeeping share of a generation's
/// pass; it prints nothing but its figures, writes nothing into its working folder, and refuses
/// a fleet of one.
#[test]
fn bench_exchange_reports_uploads_latency_and_bookkeeping() {
    let dir = scratch("bench-exchange");
    let args = [
        "bench", "exchange", "--robots", "5", "--scenes", "16", "--size", "32x64", "--repeat", "1",
        "--json",
    ];
    let out = ok(&dir, &args);
    let text = String::from_utf8_lossy(&out.stdout);
    let v: Value =
        serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("bad JSON ({e}):\n{text}"));
    assert_eq!(v["robots"].as_f64(), Some(5.0), "{v}");
    for k in [
        "uploads_per_s",
        "upload_ms_median",
        "ack_latency_ms_median",
        "ack_latency_ms_p95",
        "generation_pass_s",
        "fuse_and_train_s",
    ] {
        assert!(v[k].as_f64().is_some_and(|x| x > 0.0), "{k}: {v}");
    }
    assert!(
        v["ack_latency_ms_p95"].as_f64() >= v["ack_latency_ms_median"].as_f64(),
        "{v}"
    );
    // The pass's fusion and training are timed within the pass: its share of bookkeeping is a
    // share, never negative nor over the whole.
    assert!(
        v["bookkeeping_pct"]
            .as_f64()
            .is_some_and(|p| (0.0..=100.0).contains(&p)),
        "bookkeeping_pct outside [0, 100]: {v}"
    );
    assert!(
        v["fuse_and_train_s"].as_f64() <= v["generation_pass_s"].as_f64(),
        "fusion and training took longer than the pass holding them: {v}"
    );
    assert!(v["bookkeeping_s"].as_f64().is_some_and(|s| s >= 0.0), "{v}");
    assert!(
        std::fs::read_dir(&dir).expect("dir").next().is_none(),
        "the benchmark wrote into its working folder"
    );
    let bad = fil(&dir, &["bench", "exchange", "--robots", "1"]);
    assert!(!bad.status.success());
}
