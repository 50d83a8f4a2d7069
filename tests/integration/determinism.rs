//! Determinism: the same inputs and `--seed` give byte-identical artifacts (record, render,
//! train-local, fuse-label, in two folders), except the `wall_s` column of training logs.
//!
//! Every command runs the real binary (`CARGO_BIN_EXE_fil`) in a scratch folder with relative paths, the
//! way a user runs it, at the smallest sizes that exercise every stage (32x64 images, short drives, one
//! epoch).

use std::path::Path;

use crate::common::{listing, ok, read, scratch, SIZE};

/// record, render, train-local and fuse-label in `dir`, relative paths only.
fn deterministic_chain(dir: &Path) {
    ok(
        dir,
        &[
            "record",
            "--style",
            "suburb",
            "--seed",
            "5",
            "--duration",
            "10",
            "--noise",
            "0.3",
            "-o",
            "robot.mcap",
        ],
    );
    ok(
        dir,
        &[
            "record",
            "--style",
            "downtown",
            "--seed",
            "6",
            "--duration",
            "10",
            "--camera",
            "rgb",
            "--size",
            SIZE,
            "-o",
            "cloud.mcap",
        ],
    );
    ok(
        dir,
        &[
            "render",
            "robot.mcap",
            "--sensors",
            "rgb",
            "--size",
            SIZE,
            "--weather",
            "rain",
            "--seed",
            "3",
            "-o",
            "robot.parquet",
        ],
    );
    ok(
        dir,
        &[
            "render",
            "cloud.mcap",
            "--sensors",
            "rgb,depth",
            "--size",
            SIZE,
            "--unlabeled",
            "--truth-out",
            "truth.parquet",
            "--seed",
            "3",
            "-o",
            "cloud.parquet",
        ],
    );
    ok(
        dir,
        &[
            "train-local",
            "--data",
            "robot.parquet",
            "--sensor",
            "rgb",
            "--epochs",
            "1",
            "--batch-size",
            "8",
            "--seed",
            "9",
            "--augment",
            "-o",
            "model.safetensors",
        ],
    );
    ok(
        dir,
        &[
            "fuse-label",
            "--data",
            "cloud.parquet",
            "--models",
            "model.safetensors",
            "--method",
            "median",
            "--truth",
            "truth.parquet",
            "--seed",
            "9",
            "-o",
            "fused.parquet",
        ],
    );
}

#[test]
fn same_inputs_and_seed_give_identical_bytes() {
    let (a, b) = (scratch("e2e-determinism-a"), scratch("e2e-determinism-b"));
    deterministic_chain(&a);
    deterministic_chain(&b);
    let names = listing(&a);
    assert_eq!(names, listing(&b));
    for want in [
        "robot.mcap",
        "cloud.mcap",
        "robot.parquet",
        "cloud.parquet",
        "truth.parquet",
        "model.safetensors",
        "model.log.parquet",
        "fused.parquet",
        "fused.quality.json",
    ] {
        assert!(names.contains(want), "{want} missing: {names:?}");
    }
    for name in &names {
        if name == "model.log.parquet" {
            // The documented exception: `wall_s` is a measurement; every other column must match.
            let (ra, _) = fil_formats::read_train_log(&a.join(name)).expect("log a");
            let (rb, _) = fil_formats::read_train_log(&b.join(name)).expect("log b");
            assert_eq!(ra.len(), rb.len());
            for (x, y) in ra.iter().zip(&rb) {
                let key = |r: &fil_formats::TrainLogRow| {
                    (
                        r.epoch,
                        r.step,
                        r.samples_seen,
                        r.train_loss.to_bits(),
                        r.val_loss.to_bits(),
                        r.val_mae.to_bits(),
                    )
                };
                assert_eq!(key(x), key(y), "training logs differ beyond wall_s");
            }
            continue;
        }
        assert!(
            read(&a.join(name)) == read(&b.join(name)),
            "{name} differs between two identical runs"
        );
    }
    // A different seed must change the model (the check above could not fail otherwise).
    ok(
        &a,
        &[
            "train-local",
            "--data",
            "robot.parquet",
            "--sensor",
            "rgb",
            "--epochs",
            "1",
            "--batch-size",
            "8",
            "--seed",
            "10",
            "--augment",
            "-o",
            "other.safetensors",
        ],
    );
    assert!(
        read(&a.join("other.safetensors")) != read(&a.join("model.safetensors")),
        "the seed has no effect"
    );
}
