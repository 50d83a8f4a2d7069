//! `fil bench train`: every figure it measures is reported, `--only` picks some, an unknown one is
//! refused.
//!
//! The real binary (`CARGO_BIN_EXE_fil`) in a scratch folder, at 32x64 with the shortest timings.

mod common;

use common::{fil, ok, scratch};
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
