//! `fil export-onnx`: the flow's policies of all three sensors as ONNX graphs, checked by the ONNX
//! tools (`tests/interop/check_onnx.py`: `onnx.checker`, then onnxruntime on the raw frames of a
//! 1,000-frame dataset of each sensor against `fil predict`, max |difference| <= 1e-5); the same
//! model gives the same bytes; a bad model or output is refused naming the file, nothing written.
//!
//! Without the Python packages the ONNX Runtime check prints a SKIP line and passes, unless
//! `FIL_REQUIRE_INTEROP=1`, which turns their absence into a failure (CI sets it).

use std::io::Write;
use std::path::Path;
use std::process::Command;

use crate::common::flow::flow;
use crate::common::{ok, python_or_skip, read, refuses, repo_root, scratch, SIZE};

const PIP: &str = "pip install onnx onnxruntime pyarrow numpy";

/// Frames per sensor the ONNX Runtime check runs on (the target).
const FRAMES: usize = 1000;

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// `true` when the ONNX Runtime check can run (see [`python_or_skip`]).
fn tools_or_skip(test: &str) -> bool {
    python_or_skip("onnx, onnxruntime, pyarrow, numpy", PIP, test)
}

#[test]
fn onnxruntime_reproduces_fil_predict_for_every_sensor() {
    if !tools_or_skip("onnxruntime_reproduces_fil_predict_for_every_sensor") {
        return;
    }
    let d = flow();
    let dir = scratch("onnx-runtime");
    // A 50 s drive at 20 frames a second, rendered for every sensor at the flow's size, in three
    // weathers: the flow's models' own input, 1,000 frames and more.
    ok(
        &dir,
        &[
            "record",
            "--style",
            "town",
            "--seed",
            "31",
            "--duration",
            "50",
            "--frame-hz",
            "20",
            "-o",
            "drive.mcap",
        ],
    );
    ok(
        &dir,
        &[
            "render",
            "drive.mcap",
            "--sensors",
            "rgb,depth,semantic",
            "--size",
            SIZE,
            "--weather",
            "clear,fog,rain",
            "-o",
            "frames.parquet",
        ],
    );
    let script = repo_root().join("tests/interop/check_onnx.py");
    let models = [
        ("rgb", "models/private_rgb.safetensors"),
        ("depth", "models/private_depth.safetensors"),
        ("semantic", "models/private_semantic.safetensors"),
        // An f16 upload: its rounded weights are what fil predicts with.
        ("semantic_f16", "uploads/upload_semantic_f16.safetensors"),
    ];
    for (name, model) in models {
        let model = s(&d.join(model));
        let onnx = format!("{name}.onnx");
        let preds = format!("{name}.preds.parquet");
        let out = ok(&dir, &["export-onnx", &model, "-o", &onnx]);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            stdout.contains(&onnx) && stdout.contains("opset 17"),
            "export-onnx said: {stdout}"
        );
        ok(
            &dir,
            &[
                "predict",
                "--model",
                &model,
                "--data",
                "frames.parquet",
                "-o",
                &preds,
            ],
        );
        let check = Command::new("python3")
            .arg(&script)
            .args([
                "--onnx",
                &onnx,
                "--data",
                "frames.parquet",
                "--preds",
                &preds,
            ])
            .args(["--model", &model, "--tolerance", "1e-5"])
            .args(["--min-frames", &FRAMES.to_string()])
            .current_dir(&dir)
            .output()
            .unwrap_or_else(|e| panic!("cannot run python3: {e}"));
        let (stdout, stderr) = (
            String::from_utf8_lossy(&check.stdout),
            String::from_utf8_lossy(&check.stderr),
        );
        assert!(
            check.status.success(),
            "check_onnx.py on {onnx} failed ({}):\n{stdout}\n{stderr}",
            check.status
        );
        let result: serde_json::Value =
            serde_json::from_str(stdout.trim()).expect("the checker's JSON line");
        assert!(
            result["frames"].as_u64().unwrap() >= FRAMES as u64,
            "{result}"
        );
        assert!(result["max_abs_diff"].as_f64().unwrap() <= 1e-5, "{result}");
        // Straight to stderr, so the figures are in the test's log.
        let _ = writeln!(std::io::stderr(), "{name}: {}", stdout.trim());
    }
}

#[test]
fn the_same_model_gives_the_same_onnx_bytes() {
    let d = flow();
    let dir = scratch("onnx-determinism");
    for sensor in ["rgb", "depth", "semantic"] {
        let model = s(&d.join(format!("models/private_{sensor}.safetensors")));
        ok(&dir, &["export-onnx", &model, "-o", "a.onnx"]);
        ok(
            &dir,
            &["export-onnx", &model, "--seed", "9", "-o", "b.onnx"],
        );
        assert_eq!(
            read(&dir.join("a.onnx")),
            read(&dir.join("b.onnx")),
            "{sensor}: two exports differ"
        );
    }
}

#[test]
fn bad_models_and_outputs_are_refused_naming_the_file() {
    let d = flow();
    let dir = scratch("onnx-bad");
    let inputs = scratch("onnx-bad-inputs");
    // A dataset, an episode log and a truncated model are not policies.
    let dataset = s(&d.join("robots/rgb.parquet"));
    let log = s(&d.join("robots/rgb.mcap"));
    let whole = read(&d.join("models/private_rgb.safetensors"));
    let cut = inputs.join("cut.safetensors");
    std::fs::write(&cut, &whole[..whole.len() / 2]).expect("writing the truncated model");
    let cut = s(&cut);
    for bad in [&dataset, &log, &cut] {
        refuses(&dir, &["export-onnx", bad, "-o", "out.onnx"], &[bad]);
    }
    let missing = s(&inputs.join("missing.safetensors"));
    refuses(
        &dir,
        &["export-onnx", &missing, "-o", "out.onnx"],
        &[&missing],
    );
    // An output folder that does not exist.
    let model = s(&d.join("models/private_rgb.safetensors"));
    refuses(
        &dir,
        &["export-onnx", &model, "-o", "no-such-folder/out.onnx"],
        &["no-such-folder"],
    );
}
