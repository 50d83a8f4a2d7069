//! The shared flow: three robots, a cloud, a guide, a new robot, evaluation and a report, at the
//! smallest sizes that exercise every stage (32x64 images, 10-15 s drives, one epoch). The paper
//! flow's test (`flow.rs`) checks it; `report.rs`, `transfer.rs` and `bad_input.rs` read it.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use super::{mkdir, ok, record, record_cameras, render, scratch, SIZE, TRAIN};

/// Robots and their world styles (the paper's three companies).
pub const ROBOTS: [(&str, &str, &str); 3] = [
    ("rgb", "town", "1"),
    ("semantic", "suburb", "2"),
    ("depth", "industrial", "3"),
];

/// The folder holding every artifact of the flow, built once per `cargo test` run (see
/// [`shared`]) and never written to afterwards.
pub fn flow() -> &'static Path {
    static FLOW: OnceLock<PathBuf> = OnceLock::new();
    FLOW.get_or_init(|| shared("e2e-flow", build_flow))
}

/// `CARGO_TARGET_TMPDIR/NAME`, made by `build`, unless a test process of the same run with the
/// same `fil` binary made it already: `cargo test` runs the test files one after another as its
/// children, so a folder stamped with the parent's process id and the binary's size and mtime
/// was built in this run by this binary. A lock file keeps two processes from building at once;
/// a build that fails leaves no stamp, so the next process builds afresh.
fn shared(name: &str, build: fn() -> PathBuf) -> PathBuf {
    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let lock_path = tmp.join(format!("{name}.lock"));
    let lock = File::create(&lock_path)
        .unwrap_or_else(|e| panic!("creating {}: {e}", lock_path.display()));
    lock.lock()
        .unwrap_or_else(|e| panic!("locking {}: {e}", lock_path.display()));
    let bin = std::fs::metadata(env!("CARGO_BIN_EXE_fil"))
        .unwrap_or_else(|e| panic!("the fil binary: {e}"));
    let key = format!(
        "run {} fil {} bytes, modified {:?}\n",
        std::os::unix::process::parent_id(),
        bin.len(),
        bin.modified().ok()
    );
    let (dir, stamp) = (tmp.join(name), tmp.join(format!("{name}.built")));
    if dir.is_dir() && std::fs::read_to_string(&stamp).is_ok_and(|s| s == key) {
        return dir;
    }
    let _ = std::fs::remove_file(&stamp);
    let built = build();
    std::fs::write(&stamp, key).unwrap_or_else(|e| panic!("writing {}: {e}", stamp.display()));
    built
}

/// Records, renders, trains, uploads, fuses, trains the guide, transfers, evaluates and reports.
fn build_flow() -> PathBuf {
    let d = scratch("e2e-flow");
    for sub in ["robots", "cloud", "models", "uploads", "new", "results"] {
        mkdir(&d, sub);
    }
    for (sensor, style, seed) in ROBOTS {
        let mcap = format!("robots/{sensor}.mcap");
        let data = format!("robots/{sensor}.parquet");
        let model = format!("models/private_{sensor}.safetensors");
        let id = format!("local_{sensor}");
        record(&d, style, seed, "15", &mcap);
        render(&d, &mcap, sensor, &data);
        let mut args = vec![
            "train-local",
            "--data",
            &data,
            "--sensor",
            sensor,
            "--model-id",
            &id,
            "-o",
            &model,
        ];
        args.extend(TRAIN);
        ok(&d, &args);
        let upload = format!("uploads/upload_{sensor}.safetensors");
        ok(
            &d,
            &["export-weights", &model, "--data", &data, "-o", &upload],
        );
    }
    ok(
        &d,
        &[
            "export-weights",
            "models/private_semantic.safetensors",
            "--dtype",
            "f16",
            "-o",
            "uploads/upload_semantic_f16.safetensors",
        ],
    );

    record_cameras(
        &d,
        "countryside",
        "11",
        "10",
        "rgb,depth,semantic",
        "cloud/scenes.mcap",
    );
    ok(
        &d,
        &[
            "render",
            "cloud/scenes.mcap",
            "--sensors",
            "rgb,depth,semantic",
            "--size",
            SIZE,
            "--unlabeled",
            "--truth-out",
            "cloud/truth.parquet",
            "-o",
            "cloud/scenes.parquet",
        ],
    );
    // The semantic upload goes in as f16: fusion must read either precision.
    ok(
        &d,
        &[
            "fuse-label",
            "--data",
            "cloud/scenes.parquet",
            "--models",
            "uploads/upload_rgb.safetensors",
            "uploads/upload_semantic_f16.safetensors",
            "uploads/upload_depth.safetensors",
            "--method",
            "median",
            "--truth",
            "cloud/truth.parquet",
            "-o",
            "cloud/fused.parquet",
        ],
    );
    let mut args = vec![
        "train-guide",
        "--data",
        "cloud/scenes.parquet",
        "--labels",
        "cloud/fused.parquet",
        "--sensor",
        "rgb",
        "--model-id",
        "cloud_rgb",
        "-o",
        "models/guide_rgb.safetensors",
    ];
    args.extend(TRAIN);
    ok(&d, &args);

    record(&d, "neighborhood", "21", "10", "new/drive.mcap");
    render(&d, "new/drive.mcap", "rgb", "new/rgb.parquet");
    let mut args = vec![
        "transfer",
        "--guide",
        "models/guide_rgb.safetensors",
        "--data",
        "new/rgb.parquet",
        "--freeze",
        "conv",
        "--model-id",
        "transferred_rgb",
        "-o",
        "models/transferred_rgb.safetensors",
    ];
    args.extend(TRAIN);
    ok(&d, &args);
    let mut args = vec![
        "transfer",
        "--from-scratch",
        "--guide",
        "models/guide_rgb.safetensors",
        "--data",
        "new/rgb.parquet",
        "--model-id",
        "standard_rgb",
        "-o",
        "models/standard_rgb.safetensors",
    ];
    args.extend(TRAIN);
    ok(&d, &args);

    ok(
        &d,
        &[
            "evaluate",
            "--model",
            "models/standard_rgb.safetensors",
            "models/transferred_rgb.safetensors",
            "--style",
            "neighborhood",
            "--seed",
            "100",
            "--laps",
            "1",
            "--weather",
            "clear,fog",
            "-o",
            "results/table2.parquet",
        ],
    );
    ok(
        &d,
        &[
            "evaluate",
            "--model",
            "models/private_rgb.safetensors",
            "models/guide_rgb.safetensors",
            "--style",
            "town",
            "--seed",
            "100",
            "--laps",
            "1",
            "--weather",
            "clear",
            "-o",
            "results/table1-town.parquet",
        ],
    );
    ok(
        &d,
        &["report", "results", "cloud", "models", "-o", "report"],
    );
    d.keep()
}
