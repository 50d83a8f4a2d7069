//! Interoperability: artifacts written by the `fil` binary, read back by the standard tools (mcap with CRC
//! validation, pyarrow, duckdb, safetensors, numpy) through `tests/interop/check_cli_artifacts.py`, which
//! compares what they see with `fil inspect --json`.
//!
//! Without those Python packages the test prints a SKIP line and passes, unless `FIL_REQUIRE_INTEROP=1`,
//! which turns their absence into a failure (CI sets it).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use crate::common::{python_or_skip, repo_root};

const PIP: &str = "pip install mcap pyarrow safetensors duckdb numpy";

fn fil(dir: &Path, args: &[&str]) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_fil"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap_or_else(|e| panic!("cannot spawn fil: {e}"));
    assert!(
        out.status.success(),
        "`fil {}` failed ({}):\n{}",
        args.join(" "),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs the checker in `dir` on the given `--kind path` arguments.
fn check(dir: &Path, args: &[&str]) -> Output {
    let script = repo_root().join("tests/interop/check_cli_artifacts.py");
    Command::new("python3")
        .arg(script)
        .args(["--fil", env!("CARGO_BIN_EXE_fil")])
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap_or_else(|e| panic!("cannot run python3: {e}"))
}

#[test]
fn cli_artifacts_read_back_by_standard_tools() {
    if !python_or_skip(
        "mcap, pyarrow, duckdb, safetensors, numpy",
        PIP,
        "cli_artifacts_read_back_by_standard_tools",
    ) {
        return;
    }
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("interop");
    if dir.exists() {
        std::fs::remove_dir_all(&dir).expect("clearing the interop folder");
    }
    std::fs::create_dir_all(&dir).expect("creating the interop folder");
    let d = dir.as_path();

    fil(
        d,
        &[
            "record",
            "--style",
            "town",
            "--seed",
            "4",
            "--duration",
            "5",
            "--camera",
            "rgb,depth,semantic",
            "--size",
            "32x64",
            "-o",
            "cloud.mcap",
        ],
    );
    fil(
        d,
        &[
            "record",
            "--style",
            "suburb",
            "--seed",
            "5",
            "--duration",
            "8",
            "-o",
            "robot.mcap",
        ],
    );
    fil(
        d,
        &[
            "render",
            "cloud.mcap",
            "--sensors",
            "rgb,depth,semantic",
            "--size",
            "32x64",
            "--weather",
            "fog",
            "--unlabeled",
            "--truth-out",
            "truth.parquet",
            "-o",
            "scenes.parquet",
        ],
    );
    fil(
        d,
        &[
            "render",
            "robot.mcap",
            "--sensors",
            "semantic",
            "--size",
            "32x64",
            "-o",
            "robot.parquet",
        ],
    );
    fil(
        d,
        &[
            "train-local",
            "--data",
            "robot.parquet",
            "--sensor",
            "semantic",
            "--epochs",
            "1",
            "--batch-size",
            "16",
            "-o",
            "model.safetensors",
        ],
    );
    fil(
        d,
        &[
            "export-weights",
            "model.safetensors",
            "--dtype",
            "f16",
            "-o",
            "upload_f16.safetensors",
        ],
    );
    fil(
        d,
        &[
            "train-local",
            "--data",
            "robot.parquet",
            "--sensor",
            "semantic",
            "--epochs",
            "1",
            "--batch-size",
            "16",
            "--seed",
            "1",
            "--model-id",
            "second",
            "-o",
            "second.safetensors",
        ],
    );
    fil(
        d,
        &[
            "fuse-label",
            "--data",
            "scenes.parquet",
            "--models",
            "upload_f16.safetensors",
            "second.safetensors",
            "--method",
            "mean",
            "-o",
            "fused.parquet",
        ],
    );
    fil(
        d,
        &[
            "evaluate",
            "--model",
            "model.safetensors",
            "--style",
            "suburb",
            "--laps",
            "1",
            "-o",
            "eval.parquet",
        ],
    );
    fil(
        d,
        &[
            "predict",
            "--model",
            "model.safetensors",
            "--data",
            "robot.parquet",
            "-o",
            "preds.parquet",
        ],
    );

    let args = [
        "--episode",
        "cloud.mcap",
        "--episode",
        "robot.mcap",
        "--dataset",
        "scenes.parquet",
        "--dataset",
        "robot.parquet",
        "--model",
        "model.safetensors",
        "--model",
        "upload_f16.safetensors",
        "--table",
        "fused.parquet",
        "--table",
        "eval.parquet",
        "--table",
        "model.log.parquet",
        "--table",
        "preds.parquet",
    ];
    let out = check(d, &args);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(
        out.status.success(),
        "standard tools disagree with fil:\n{stdout}{stderr}"
    );
    assert_eq!(
        stdout.lines().filter(|l| l.starts_with("ok ")).count(),
        10,
        "{stdout}"
    );
    println!("{stdout}");

    // The checker can fail: a flipped byte inside the recorded chunks is caught (CRC or decode error).
    let mut bytes = std::fs::read(d.join("cloud.mcap")).expect("reading cloud.mcap");
    let at = bytes.len() / 2;
    bytes[at] ^= 0x5a;
    std::fs::write(d.join("corrupt.mcap"), &bytes).expect("writing corrupt.mcap");
    let out = check(d, &["--episode", "corrupt.mcap"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(1),
        "a corrupt MCAP passed the checker:\n{stderr}"
    );
    assert!(
        stderr.contains("corrupt.mcap") && stderr.contains("mcap reader refuses"),
        "the mcap reader itself did not refuse the file (or the message lacks its name):\n{stderr}"
    );
}
