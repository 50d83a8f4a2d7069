//! Integrity end to end (issue 17), driving the real `fil` binary: readers that verify what they read,
//! outputs that commit whole, temporaries of killed writers cleaned up, a runner that stops its stages,
//! and a report that refuses what it cannot read.
//!
//! Every case damages a copy of a small, valid artifact set (one 8 s drive, 32x64 RGB) in a way a user
//! or a disk could, and checks that `fil` fails with a message naming the file (and the row or tensor),
//! without a panic or an abort, leaving no file behind, or, where the damage touches no byte a reader
//! uses, gives exactly what the undamaged input gives.

use std::collections::BTreeSet;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use arrow_array::{Array, ArrayRef, Float32Array, RecordBatch};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;

use crate::common::{fil, listing, mkdir, ok, read, record, refuses_all, scratch};

// ---------------------------------------------------------------------------------------------------------
// Running the binary: `common` (`refuses_all`: a clean failure naming every needle, nothing left behind)

fn write(path: &Path, bytes: &[u8]) {
    std::fs::write(path, bytes).unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
}

/// A tiny deterministic generator (seeded positions and instants).
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        self.0 >> 33
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
}

// ---------------------------------------------------------------------------------------------------------
// The artifacts every case starts from

const TRAIN: [&str; 10] = [
    "--epochs",
    "1",
    "--batch-size",
    "16",
    "--seed",
    "0",
    "--threads",
    "2",
    "--model-id",
    "m",
];

/// One drive, its labelled RGB dataset, an unlabeled cloud copy with withheld truth, a model
/// trained on it (with its log), its upload and fused labels from it.
fn base() -> &'static Path {
    static BASE: OnceLock<PathBuf> = OnceLock::new();
    BASE.get_or_init(|| {
        let d = scratch("integrity-base");
        record(&d, "town", "1", "8", "run.mcap");
        ok(
            &d,
            &[
                "render",
                "run.mcap",
                "--sensors",
                "rgb",
                "--size",
                "32x64",
                "-o",
                "frames.parquet",
            ],
        );
        ok(
            &d,
            &[
                "render",
                "run.mcap",
                "--sensors",
                "rgb",
                "--size",
                "32x64",
                "--unlabeled",
                "--truth-out",
                "truth.parquet",
                "-o",
                "cloud.parquet",
            ],
        );
        let mut args = vec![
            "train-local",
            "--data",
            "frames.parquet",
            "--sensor",
            "rgb",
            "-o",
            "model.safetensors",
        ];
        args.extend(TRAIN);
        ok(&d, &args);
        ok(
            &d,
            &[
                "export-weights",
                "model.safetensors",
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
        d.keep()
    })
}

fn abs(rel: &str) -> String {
    base().join(rel).to_string_lossy().into_owned()
}

/// Copies a Parquet file through arrow, letting `edit` change each batch and `kv` the FIL metadata
/// (under its own key: `fil.dataset` or `fil.table`).
fn rewrite(
    src: &Path,
    dst: &Path,
    edit: impl Fn(RecordBatch) -> RecordBatch,
    kv: impl Fn(&str) -> String,
) {
    let builder =
        ParquetRecordBatchReaderBuilder::try_new(File::open(src).expect("open")).expect("parquet");
    let kvs: Vec<KeyValue> = builder
        .metadata()
        .file_metadata()
        .key_value_metadata()
        .expect("key/value metadata")
        .iter()
        .filter(|k| k.key.starts_with("fil."))
        .map(|k| KeyValue::new(k.key.clone(), kv(k.value.as_deref().unwrap_or(""))))
        .collect();
    let batches: Vec<RecordBatch> = builder
        .build()
        .expect("reader")
        .map(|b| edit(b.expect("batch")))
        .collect();
    let props = WriterProperties::builder()
        .set_key_value_metadata(Some(kvs))
        .build();
    let mut w = ArrowWriter::try_new(
        File::create(dst).expect("create"),
        batches[0].schema(),
        Some(props),
    )
    .expect("writer");
    for b in &batches {
        w.write(b).expect("write");
    }
    w.close().expect("close");
}

/// `b` with `column` (Float32) set to `v` at `row`.
fn set_f32(b: RecordBatch, column: &str, row: usize, v: f32) -> RecordBatch {
    let schema = b.schema();
    let i = schema.index_of(column).expect("column");
    let col = b.column(i);
    let col = col
        .as_any()
        .downcast_ref::<Float32Array>()
        .expect("Float32");
    let vals: Vec<Option<f32>> = (0..col.len())
        .map(|r| {
            if r == row {
                Some(v)
            } else {
                (!col.is_null(r)).then(|| col.value(r))
            }
        })
        .collect();
    let mut fields: Vec<Field> = schema.fields().iter().map(|f| f.as_ref().clone()).collect();
    fields[i] = Field::new(column, DataType::Float32, fields[i].is_nullable());
    let mut cols: Vec<ArrayRef> = b.columns().to_vec();
    cols[i] = Arc::new(Float32Array::from(vals));
    RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).expect("batch")
}

// ---------------------------------------------------------------------------------------------------------
// Readers verify

#[test]
fn huge_declared_image_sizes_are_refused_before_anything_is_sized() {
    let b = base();
    let d = scratch("integrity-huge");
    let huge = d.join("huge.parquet");
    rewrite(
        &b.join("frames.parquet"),
        &huge,
        |x| x,
        |kv| kv.replace("\"height\":32", "\"height\":3000000"),
    );
    let h = huge.to_string_lossy().into_owned();
    let (model, fused) = (abs("model.safetensors"), abs("fused.parquet"));
    let runs: Vec<Vec<&str>> = vec![
        vec![
            "train-local",
            "--data",
            &h,
            "--sensor",
            "rgb",
            "-o",
            "m.safetensors",
        ],
        vec![
            "train-guide",
            "--data",
            &h,
            "--labels",
            &fused,
            "--sensor",
            "rgb",
            "-o",
            "g.safetensors",
        ],
        vec![
            "transfer",
            "--guide",
            &model,
            "--data",
            &h,
            "-o",
            "t.safetensors",
        ],
        vec!["inspect", &h],
    ];
    for args in &runs {
        refuses_all(&d, args, &["huge.parquet", "4096"]);
    }
    // Within the camera's limits, but not what the rows hold: the stored metadata hash tells, and
    // without one (a file of an older or foreign writer) the first row's byte length does.
    let tall = d.join("tall.parquet");
    rewrite(
        &b.join("frames.parquet"),
        &tall,
        |x| x,
        |kv| kv.replace("\"height\":32", "\"height\":48"),
    );
    let t = tall.to_string_lossy().into_owned();
    refuses_all(
        &d,
        &[
            "train-local",
            "--data",
            &t,
            "--sensor",
            "rgb",
            "-o",
            "m.safetensors",
        ],
        &["tall.parquet", "metadata_hash"],
    );
    rewrite(
        &b.join("frames.parquet"),
        &tall,
        |x| x,
        |kv| {
            let mut v: serde_json::Value = serde_json::from_str(kv).expect("JSON");
            v.as_object_mut().expect("object").remove("metadata_hash");
            v.to_string().replace("\"height\":32", "\"height\":48")
        },
    );
    refuses_all(
        &d,
        &[
            "train-local",
            "--data",
            &t,
            "--sensor",
            "rgb",
            "-o",
            "m.safetensors",
        ],
        &["tall.parquet", "bytes"],
    );
}

#[test]
fn nan_and_out_of_range_labels_are_refused_naming_file_and_row() {
    let b = base();
    let d = scratch("integrity-labels");
    let model = abs("model.safetensors");
    for (name, column, v) in [
        ("nan.parquet", "action.steering", f32::NAN),
        ("five.parquet", "action.steering", 5.0),
        ("reverse.parquet", "observation.speed", -1.0),
    ] {
        rewrite(
            &b.join("frames.parquet"),
            &d.join(name),
            |x| set_f32(x, column, 5, v),
            str::to_string,
        );
        let p = d.join(name).to_string_lossy().into_owned();
        let row = format!("row 5, column {column}");
        refuses_all(
            &d,
            &[
                "train-local",
                "--data",
                &p,
                "--sensor",
                "rgb",
                "-o",
                "m.safetensors",
            ],
            &[name, &row],
        );
        refuses_all(
            &d,
            &[
                "transfer",
                "--guide",
                &model,
                "--data",
                &p,
                "-o",
                "t.safetensors",
            ],
            &[name, &row],
        );
    }
    // Fused labels are read with the same care by train-guide.
    rewrite(
        &b.join("fused.parquet"),
        &d.join("fused-nan.parquet"),
        |x| set_f32(x, "label", 7, f32::NAN),
        str::to_string,
    );
    let cloud = abs("cloud.parquet");
    let labels = d.join("fused-nan.parquet").to_string_lossy().into_owned();
    refuses_all(
        &d,
        &[
            "train-guide",
            "--data",
            &cloud,
            "--labels",
            &labels,
            "--sensor",
            "rgb",
            "-o",
            "g.safetensors",
        ],
        &["fused-nan.parquet", "row 7", "label"],
    );
}

#[test]
fn diverging_training_stops_and_writes_no_model() {
    let d = scratch("integrity-diverge");
    let frames = abs("frames.parquet");
    let guide = abs("model.safetensors");
    let mut local = vec![
        "train-local",
        "--data",
        &frames,
        "--sensor",
        "rgb",
        "--lr",
        "1e9",
    ];
    local.extend_from_slice(&TRAIN);
    local.extend(["-o", "m.safetensors"]);
    refuses_all(&d, &local, &["diverged", "no model was written"]);
    let mut transfer = vec![
        "transfer", "--guide", &guide, "--data", &frames, "--lr", "1e9",
    ];
    transfer.extend_from_slice(&TRAIN);
    transfer.extend(["-o", "t.safetensors"]);
    refuses_all(&d, &transfer, &["diverged"]);
}

#[test]
fn non_finite_and_flipped_models_are_refused_everywhere() {
    let b = base();
    let d = scratch("integrity-models");
    let good = read(&b.join("model.safetensors"));
    let n = good.len();
    let mut nan = good.clone();
    nan[n - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
    write(&d.join("nan.safetensors"), &nan);
    let (frames, cloud) = (abs("frames.parquet"), abs("cloud.parquet"));
    for args in [
        vec!["export-weights", "nan.safetensors", "-o", "up.safetensors"],
        vec![
            "evaluate",
            "--model",
            "nan.safetensors",
            "--style",
            "town",
            "--seed",
            "1",
            "-o",
            "r.parquet",
        ],
        vec![
            "transfer",
            "--guide",
            "nan.safetensors",
            "--data",
            &frames,
            "-o",
            "t.safetensors",
        ],
        vec![
            "fuse-label",
            "--data",
            &cloud,
            "--models",
            "nan.safetensors",
            "-o",
            "f.parquet",
        ],
    ] {
        refuses_all(&d, &args, &["nan.safetensors", "tensor", "NaN"]);
    }
    // Flipped bytes anywhere: the stored hashes (or the structure checks) refuse every one, so
    // export-weights never stamps a fresh hash on damaged weights.
    let mut rng = Lcg(17);
    for k in 0..24 {
        // Half the flips land in the first 4 KiB (header and metadata), half anywhere.
        let i = if k % 2 == 0 {
            rng.below(4096.min(n as u64))
        } else {
            rng.below(n as u64)
        } as usize;
        let mut bad = good.clone();
        bad[i] ^= 1 << rng.below(8);
        write(&d.join("flipped.safetensors"), &bad);
        refuses_all(
            &d,
            &[
                "export-weights",
                "flipped.safetensors",
                "-o",
                "up.safetensors",
            ],
            &["flipped.safetensors"],
        );
        std::fs::remove_file(d.join("flipped.safetensors")).expect("rm");
    }
}

/// A model and a dataset whose contents no longer match their stored hashes (one weight and one
/// steering label changed, both still valid values) are refused, naming the hash; `--no-verify`
/// is the one way round it, says that it skips, and still refuses values no reader accepts.
#[test]
fn no_verify_is_the_one_way_past_a_hash_mismatch_and_says_so() {
    let b = base();
    let d = scratch("integrity-no-verify");
    let mut model = read(&b.join("model.safetensors"));
    let n = model.len();
    // The last four bytes are the last weight (little-endian): its lowest mantissa bit.
    model[n - 4] ^= 1;
    write(&d.join("m.safetensors"), &model);
    refuses_all(
        &d,
        &["export-weights", "m.safetensors", "-o", "up.safetensors"],
        &["m.safetensors", "model_hash"],
    );
    let out = ok(
        &d,
        &[
            "export-weights",
            "m.safetensors",
            "--no-verify",
            "-o",
            "up.safetensors",
        ],
    );
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--no-verify: not checking"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The upload carries fresh hashes over the weights as read: it verifies.
    ok(&d, &["inspect", "up.safetensors"]);
    rewrite(
        &b.join("frames.parquet"),
        &d.join("f.parquet"),
        |x| set_f32(x, "action.steering", 3, 0.125),
        str::to_string,
    );
    let mut args = vec![
        "train-local",
        "--data",
        "f.parquet",
        "--sensor",
        "rgb",
        "-o",
        "t.safetensors",
    ];
    args.extend(TRAIN);
    refuses_all(&d, &args, &["f.parquet", "content_hash"]);
    // `inspect` reads the metadata only; `inspect --verify` reads every row, as training does.
    ok(&d, &["inspect", "f.parquet"]);
    refuses_all(
        &d,
        &["inspect", "--verify", "f.parquet"],
        &["f.parquet", "content_hash"],
    );
    let out = ok(
        &d,
        &["inspect", "--verify", "--json", &abs("frames.parquet")],
    );
    assert!(
        String::from_utf8_lossy(&out.stdout)
            .contains("\"verified\":\"content hash and every row checked\""),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let out = ok(&d, &[&["--no-verify"], &args[..]].concat());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--no-verify"));
    assert!(d.join("t.safetensors").is_file());
    // Values are still checked: NaN steering is refused with --no-verify as without.
    rewrite(
        &b.join("frames.parquet"),
        &d.join("nan.parquet"),
        |x| set_f32(x, "action.steering", 3, f32::NAN),
        str::to_string,
    );
    args[2] = "nan.parquet";
    args[6] = "n.safetensors";
    refuses_all(
        &d,
        &[&["--no-verify"], &args[..]].concat(),
        &["nan.parquet", "row 3"],
    );
}

/// A dataset with flipped bytes is refused, or (when the flip hit bytes no reader uses) trains to
/// exactly the model the intact dataset gives: never to another model.
#[test]
fn flipped_datasets_never_train_another_model() {
    let b = base();
    let d = scratch("integrity-flip-data");
    let good = read(&b.join("frames.parquet"));
    let reference = read(&b.join("model.safetensors"));
    let mut rng = Lcg(4242);
    let (mut refused, mut same) = (0, 0);
    for _ in 0..16 {
        let i = rng.below(good.len() as u64) as usize;
        let mut bad = good.clone();
        bad[i] ^= 1 << rng.below(8);
        write(&d.join("flipped.parquet"), &bad);
        let mut args = vec![
            "train-local",
            "--data",
            "flipped.parquet",
            "--sensor",
            "rgb",
            "-o",
            "m.safetensors",
        ];
        args.extend(TRAIN);
        let before = listing(&d);
        let out = fil(&d, &args);
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(!stderr.contains("panicked"), "byte {i}: {stderr}");
        if out.status.success() {
            assert_eq!(
                read(&d.join("m.safetensors")),
                reference,
                "byte {i} flipped: trained another model without an error"
            );
            same += 1;
            std::fs::remove_file(d.join("m.safetensors")).expect("rm");
            std::fs::remove_file(d.join("m.log.parquet")).expect("rm");
        } else {
            assert!(
                stderr.contains("flipped.parquet"),
                "byte {i}: error does not name the file:\n{stderr}"
            );
            assert_eq!(listing(&d), before, "byte {i}: files left behind");
            refused += 1;
        }
        std::fs::remove_file(d.join("flipped.parquet")).expect("rm");
    }
    assert!(refused > 0, "no flip was refused ({same} inert)");
}

// ---------------------------------------------------------------------------------------------------------
// The last readers verify (issue 30): fused labels, withheld truth, `evaluate --data`, report's tables

/// `b` with the value at `row` of `column` changed in its lowest bit, as a flipped bit of a data page
/// that still decodes would (a steering of exactly +-1 is halved instead, to stay in range).
fn flip_value(b: RecordBatch, column: &str, row: usize) -> RecordBatch {
    let schema = b.schema();
    let i = schema.index_of(column).expect("column");
    let col = b.column(i).clone();
    let new: ArrayRef = match col.data_type() {
        DataType::Float32 => {
            let a = col.as_any().downcast_ref::<Float32Array>().expect("f32");
            let v = a.value(row);
            let flipped = if v.abs() == 1.0 {
                v * 0.5
            } else {
                f32::from_bits(v.to_bits() ^ 1)
            };
            return set_f32(b, column, row, flipped);
        }
        DataType::Float64 => {
            let a = col
                .as_any()
                .downcast_ref::<arrow_array::Float64Array>()
                .expect("f64");
            Arc::new(arrow_array::Float64Array::from_iter(
                a.iter().enumerate().map(|(r, v)| {
                    v.map(|v| {
                        if r == row {
                            f64::from_bits(v.to_bits() ^ 1)
                        } else {
                            v
                        }
                    })
                }),
            ))
        }
        DataType::UInt64 => {
            let a = col
                .as_any()
                .downcast_ref::<arrow_array::UInt64Array>()
                .expect("u64");
            Arc::new(arrow_array::UInt64Array::from_iter(
                a.iter()
                    .enumerate()
                    .map(|(r, v)| v.map(|v| if r == row { v ^ 1 } else { v })),
            ))
        }
        other => panic!("flip_value: column {column} is {other}"),
    };
    let mut cols = b.columns().to_vec();
    cols[i] = new;
    RecordBatch::try_new(schema, cols).expect("batch")
}

/// `src` copied to `d/name` with one value's lowest bit flipped (its metadata, and so its stored
/// content hash, kept); returns the copy's path as a string.
fn flipped(src: &Path, d: &Path, name: &str, column: &str, row: usize) -> String {
    let dst = d.join(name);
    rewrite(src, &dst, |b| flip_value(b, column, row), str::to_string);
    dst.to_string_lossy().into_owned()
}

#[test]
fn train_guide_refuses_flipped_and_out_of_range_fused_labels() {
    let b = base();
    let d = scratch("integrity-fused-labels");
    let cloud = abs("cloud.parquet");
    let guide = |labels: &str| -> Vec<String> {
        let mut args: Vec<String> = [
            "train-guide",
            "--data",
            &cloud,
            "--labels",
            labels,
            "--sensor",
            "rgb",
            "-o",
            "g.safetensors",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        args.extend(TRAIN.iter().map(|s| s.to_string()));
        args
    };
    let run = |extra: &[&str], labels: &str, needles: &[&str]| {
        let mut args: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        args.extend(guide(labels));
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        refuses_all(&d, &refs, needles);
    };
    // One bit of one fused label: a valid value, but not the content the hash was taken over.
    let labels = flipped(
        &b.join("fused.parquet"),
        &d,
        "fused-flipped.parquet",
        "label",
        2,
    );
    run(&[], &labels, &["fused-flipped.parquet", "content_hash"]);
    // A label of 5.0: refused by value, with --no-verify as without.
    rewrite(
        &b.join("fused.parquet"),
        &d.join("fused-five.parquet"),
        |x| set_f32(x, "label", 4, 5.0),
        str::to_string,
    );
    let five = d.join("fused-five.parquet").to_string_lossy().into_owned();
    for extra in [&[][..], &["--no-verify"][..]] {
        run(
            extra,
            &five,
            &["fused-five.parquet", "row 4", "label", "[-1, 1]"],
        );
    }
    // The intact labels still train (the hash is over the decoded rows: a re-encoded copy reads).
    rewrite(
        &b.join("fused.parquet"),
        &d.join("fused-copy.parquet"),
        |x| x,
        str::to_string,
    );
    let copy = d.join("fused-copy.parquet").to_string_lossy().into_owned();
    let args = guide(&copy);
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    ok(&d, &refs);
    assert!(d.join("g.safetensors").is_file());
}

#[test]
fn withheld_truth_with_a_flipped_label_is_refused_by_fuse_label_and_cloud_serve() {
    let b = base();
    let d = scratch("integrity-truth");
    let truth = flipped(
        &b.join("truth.parquet"),
        &d,
        "truth-flipped.parquet",
        "action.steering",
        3,
    );
    let (cloud, upload) = (abs("cloud.parquet"), abs("upload.safetensors"));
    let fuse = |extra: &[&'static str]| -> Vec<String> {
        let mut v: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        v.extend(
            [
                "fuse-label",
                "--data",
                &cloud,
                "--models",
                &upload,
                "--truth",
                &truth,
                "-o",
                "fused.parquet",
            ]
            .iter()
            .map(|s| s.to_string()),
        );
        v
    };
    let args = fuse(&[]);
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    refuses_all(&d, &refs, &["truth-flipped.parquet", "content_hash"]);
    // --no-verify reads it (and says so); the labels and their quality JSON are written.
    let args = fuse(&["--no-verify"]);
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = ok(&d, &refs);
    assert!(String::from_utf8_lossy(&out.stderr).contains("--no-verify"));
    assert!(d.join("fused.parquet").is_file());
    std::fs::remove_file(d.join("fused.parquet")).expect("rm");
    for e in listing(&d) {
        if e.ends_with(".quality.json") {
            std::fs::remove_file(d.join(e)).expect("rm");
        }
    }
    // `cloud serve --truth` checks it before it opens the exchange or makes its working folder.
    refuses_all(
        &d,
        &[
            "cloud",
            "serve",
            "--exchange",
            "ex",
            "--data",
            &cloud,
            "--truth",
            &truth,
            "--once",
            "--work",
            "work",
        ],
        &["truth-flipped.parquet", "content_hash"],
    );
}

#[test]
fn evaluate_refuses_a_flipped_data_file_before_driving() {
    let b = base();
    let d = scratch("integrity-evaluate-data");
    let data = flipped(
        &b.join("frames.parquet"),
        &d,
        "frames-flipped.parquet",
        "action.steering",
        6,
    );
    let model = abs("model.safetensors");
    let started = Instant::now();
    refuses_all(
        &d,
        &[
            "evaluate",
            "--model",
            &model,
            "--style",
            "town",
            "--seed",
            "100",
            "--laps",
            "1",
            "--data",
            &data,
            "--traces",
            "traces",
            "-o",
            "results.parquet",
        ],
        &["frames-flipped.parquet", "content_hash"],
    );
    assert!(
        started.elapsed() < Duration::from_secs(60),
        "the data was refused only after {:?}",
        started.elapsed()
    );
}

#[test]
fn report_refuses_each_kind_of_table_with_a_flipped_value() {
    let b = base();
    let d = scratch("integrity-report-tables");
    // An evaluation table and a traffic table from the library's writers (the ones `evaluate` and
    // the exchange ledger use); the training log and fused labels are the base's own.
    let eval = d.join("eval.parquet");
    let rows: Vec<fil_formats::EvalRow> = (0..4u32)
        .map(|i| fil_formats::EvalRow {
            model_id: "m".into(),
            sensor: "rgb".into(),
            role: fil_formats::Role::Private,
            style: "town".into(),
            seed: 100,
            weather: "clear".into(),
            lap: 0,
            challenge_kind: ["turn", "straight"][i as usize % 2].into(),
            challenge_id: i,
            passed: i != 1,
            failure_reason: (i == 1).then(|| "off_road".into()),
            distance_m: 20.25 + f64::from(i),
            training_world: false,
            obstacle_kind: None,
            train_rows: None,
        })
        .collect();
    fil_formats::write_eval(&eval, &rows, serde_json::Value::Null).expect("eval");
    let traffic = d.join("traffic.parquet");
    let rows: Vec<fil_formats::TrafficRow> = (0..2u64)
        .map(|i| fil_formats::TrafficRow {
            run: 1,
            side: "robot".into(),
            activity: ["upload", "guide"][i as usize].into(),
            exchange: "file:///srv/ex".into(),
            robot: Some("r1".into()),
            sensor: Some("rgb".into()),
            generation: Some(1),
            round: Some(1),
            upload_seq: (i == 0).then_some(1),
            requests: 3 + i,
            bytes_up: 1000 * (1 - i),
            bytes_down: 1000 * i,
        })
        .collect();
    fil_formats::write_traffic(&traffic, &rows, serde_json::Value::Null).expect("traffic");
    let log = b.join("model.log.parquet");
    let bad = mkdir(&d, "bad");
    for (src, name, column, row) in [
        (eval.as_path(), "eval-flipped.parquet", "distance_m", 2),
        (log.as_path(), "log-flipped.parquet", "train_loss", 0),
        (traffic.as_path(), "traffic-flipped.parquet", "bytes_up", 0),
    ] {
        // The intact table reads.
        ok(&d, &["report", &src.to_string_lossy(), "-o", "r"]);
        std::fs::remove_dir_all(d.join("r")).expect("rm");
        let p = flipped(src, &bad, name, column, row);
        refuses_all(&d, &["report", &p, "-o", "r"], &[name, "content_hash"]);
        // --no-verify is the one way past it.
        ok(&d, &["--no-verify", "report", &p, "-o", "r"]);
        std::fs::remove_dir_all(d.join("r")).expect("rm");
        std::fs::remove_file(&p).expect("rm");
    }
    // Fused labels in a results folder are read (to tell their kind) with the same checks.
    let folder = mkdir(&d, "results");
    std::fs::copy(&log, folder.join("model.log.parquet")).expect("copy");
    flipped(
        &b.join("fused.parquet"),
        &folder,
        "fused.parquet",
        "label",
        1,
    );
    refuses_all(
        &d,
        &["report", "results", "-o", "r"],
        &["fused.parquet", "content_hash"],
    );
    // A table written before tables stored a content hash: refused, saying so; --no-verify reads it.
    let old = bad.join("old-log.parquet");
    rewrite(
        &log,
        &old,
        |x| x,
        |doc| {
            let mut v: serde_json::Map<String, serde_json::Value> =
                serde_json::from_str(doc).expect("fil.table");
            assert!(
                v.remove("content_hash").is_some(),
                "the writer stores no content_hash"
            );
            fil_formats::json::to_canonical_string(&v).expect("json")
        },
    );
    let old = old.to_string_lossy().into_owned();
    refuses_all(
        &d,
        &["report", &old, "-o", "r"],
        &["old-log.parquet", "no content_hash", "--no-verify"],
    );
    ok(&d, &["--no-verify", "report", &old, "-o", "r"]);
}

// ---------------------------------------------------------------------------------------------------------
// Outputs commit whole

#[test]
fn a_bad_second_output_path_fails_before_anything_is_written() {
    let d = scratch("integrity-outputs");
    std::fs::create_dir(d.join("adir")).expect("mkdir");
    let (frames, cloud, truth, model, fused, upload, mcap) = (
        abs("frames.parquet"),
        abs("cloud.parquet"),
        abs("truth.parquet"),
        abs("model.safetensors"),
        abs("fused.parquet"),
        abs("upload.safetensors"),
        abs("run.mcap"),
    );
    for log in ["missing/m.log.parquet", "adir"] {
        let mut args = vec![
            "train-local",
            "--data",
            &frames,
            "--sensor",
            "rgb",
            "--log",
            log,
            "-o",
            "m.safetensors",
        ];
        args.extend(TRAIN);
        refuses_all(&d, &args, &[log]);
        refuses_all(
            &d,
            &[
                "train-guide",
                "--data",
                &cloud,
                "--labels",
                &fused,
                "--sensor",
                "rgb",
                "--log",
                log,
                "-o",
                "g.safetensors",
            ],
            &[log],
        );
        refuses_all(
            &d,
            &[
                "transfer",
                "--guide",
                &model,
                "--data",
                &frames,
                "--log",
                log,
                "-o",
                "t.safetensors",
            ],
            &[log],
        );
    }
    refuses_all(
        &d,
        &[
            "train-local",
            "--data",
            &frames,
            "--sensor",
            "rgb",
            "--log",
            "m.safetensors",
            "-o",
            "m.safetensors",
        ],
        &["--log"],
    );
    refuses_all(
        &d,
        &[
            "export-weights",
            &model,
            "--data",
            "missing.parquet",
            "-o",
            "up.safetensors",
        ],
        &["missing.parquet"],
    );
    refuses_all(
        &d,
        &[
            "render",
            &mcap,
            "--size",
            "32x64",
            "--preview",
            "missing/p.png",
            "-o",
            "f.parquet",
        ],
        &["missing/p.png"],
    );
    refuses_all(
        &d,
        &[
            "render",
            &mcap,
            "--size",
            "32x64",
            "--unlabeled",
            "--truth-out",
            "adir",
            "-o",
            "f.parquet",
        ],
        &["adir"],
    );
    // fuse-label -o DIR: no DIR.quality.json; a bad quality path: no fused labels.
    refuses_all(
        &d,
        &[
            "fuse-label",
            "--data",
            &cloud,
            "--models",
            &upload,
            "--truth",
            &truth,
            "-o",
            "adir",
        ],
        &["adir"],
    );
    refuses_all(
        &d,
        &[
            "fuse-label",
            "--data",
            &cloud,
            "--models",
            &upload,
            "--truth",
            &truth,
            "--quality-json",
            "missing/q.json",
            "-o",
            "f.parquet",
        ],
        &["missing/q.json"],
    );
    assert_eq!(
        listing(&d),
        BTreeSet::from(["adir".to_string()]),
        "outputs left behind"
    );
}

/// The pid of a process that has exited.
fn dead_pid() -> u32 {
    let mut c = Command::new("true").spawn().expect("spawn true");
    let pid = c.id();
    c.wait().expect("wait");
    pid
}

#[test]
fn temporaries_of_killed_writers_are_removed_by_the_next_write() {
    let d = scratch("integrity-stale");
    let dead = dead_pid();
    let stale = format!(".f.parquet.tmp-{dead}-3");
    let other = format!(".x.safetensors.tmp-{dead}-0");
    write(&d.join(&stale), &[0u8; 1000]);
    write(&d.join(&other), b"partial");
    let mcap = abs("run.mcap");
    ok(&d, &["render", &mcap, "--size", "32x64", "-o", "f.parquet"]);
    assert_eq!(listing(&d), BTreeSet::from(["f.parquet".to_string()]));
}

/// kill -9 at seeded instants of `run(dir, seed)`, a command that replaces the set of files
/// `names` in `dir`: `run(_, "1")` writes the old set, `run(_, "2")` the new one. After each kill
/// (once the next writer into the folder has run) the old set is intact or the new set complete,
/// and nothing else is there. The first `exact` names must equal a reference run's bytes; the
/// others (holding wall times) must differ from the old set's.
fn kill_leaves_old_set_or_new(
    d: &Path,
    names: &[&str],
    exact: usize,
    run: impl Fn(&Path, &str) -> Command,
) {
    let refdir = d.join("ref");
    std::fs::create_dir(&refdir).expect("mkdir");
    let t0 = Instant::now();
    assert!(run(&refdir, "2").status().expect("run").success());
    let full = t0.elapsed();
    let new_set: Vec<Vec<u8>> = names.iter().map(|n| read(&refdir.join(n))).collect();
    let work = d.join("work");
    std::fs::create_dir(&work).expect("mkdir");
    assert!(run(&work, "1").status().expect("run").success());
    let old_set: Vec<Vec<u8>> = names.iter().map(|n| read(&work.join(n))).collect();
    assert_ne!(old_set[0], new_set[0]);
    let expected: BTreeSet<String> = names.iter().map(|n| n.to_string()).collect();
    let mut rng = Lcg(99);
    let upload = abs("upload.safetensors");
    for _ in 0..6 {
        let at = full.mul_f64(rng.below(1200) as f64 / 1000.0);
        let mut child = run(&work, "2").spawn().expect("spawn");
        std::thread::sleep(at);
        let _ = child.kill();
        let _ = child.wait();
        // The next writer into the folder cleans up after the killed one.
        ok(
            &work,
            &["export-weights", &upload, "-o", "probe.safetensors"],
        );
        std::fs::remove_file(work.join("probe.safetensors")).expect("rm");
        assert_eq!(listing(&work), expected, "killed at {at:?}: leftovers");
        let now: Vec<Vec<u8>> = names.iter().map(|n| read(&work.join(n))).collect();
        let old = now == old_set;
        let new = (0..names.len()).all(|i| {
            if i < exact {
                now[i] == new_set[i]
            } else {
                now[i] != old_set[i]
            }
        });
        assert!(old || new, "killed at {at:?}: a mixed set");
        for (n, bytes) in names.iter().zip(&old_set) {
            write(&work.join(n), bytes);
        }
    }
}

/// kill -9 at seeded instants of a `train-local` run that replaces a model and its log.
#[test]
fn killed_training_leaves_the_old_pair_or_the_new_one() {
    let d = scratch("integrity-kill");
    let frames = abs("frames.parquet");
    kill_leaves_old_set_or_new(&d, &["m.safetensors", "m.log.parquet"], 1, |dir, seed| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_fil"));
        c.args([
            "train-local",
            "--data",
            &frames,
            "--sensor",
            "rgb",
            "--epochs",
            "2",
            "--batch-size",
            "16",
            "--threads",
            "2",
            "--model-id",
            "m",
            "--seed",
            seed,
            "-o",
            "m.safetensors",
        ])
        .current_dir(dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null());
        c
    });
}

/// kill -9 at seeded instants of a `render` that replaces a cloud dataset, its withheld truth and
/// its preview sheet: the three commit together.
#[test]
fn killed_render_leaves_the_old_set_or_the_new_one() {
    let d = scratch("integrity-kill-render");
    let mcap = abs("run.mcap");
    kill_leaves_old_set_or_new(&d, &["c.parquet", "t.parquet", "p.png"], 3, |dir, seed| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_fil"));
        c.args([
            "render",
            &mcap,
            "--sensors",
            "rgb,depth,semantic",
            "--size",
            "66x200",
            "--weather",
            "rain,snow,fog",
            "--unlabeled",
            "--truth-out",
            "t.parquet",
            "--preview",
            "p.png",
            "--seed",
            seed,
            "-o",
            "c.parquet",
        ])
        .current_dir(dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null());
        c
    });
}

// ---------------------------------------------------------------------------------------------------------
// The runner

/// Whether `pid` runs (a zombie or a missing entry does not).
fn running(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => !matches!(
            stat.rsplit_once(") ").and_then(|(_, s)| s.chars().next()),
            Some('Z') | Some('X') | None
        ),
        Err(_) => false,
    }
}

fn wait_for(path: &Path, limit: Duration) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        if path.is_file() && !read(path).is_empty() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

/// A killed or interrupted `fil run` stops its running stage (with what the stage started) and
/// records nothing for it.
#[test]
fn an_interrupted_runner_leaves_no_stage_running() {
    if !Path::new("/proc/self/stat").exists() {
        return;
    }
    for signal in ["TERM", "INT", "KILL"] {
        let d = scratch(&format!("integrity-runner-{signal}"));
        // The stage's shell starts a child of its own; only the shell is the runner's child.
        write(
            &d.join("p.toml"),
            br#"[stages.slow]
cmd = ["sh", "-c", "sleep 3 & echo $! > sleep.pid; echo $$ > sh.pid; wait; echo done > out.txt"]
outs = ["out.txt"]
"#,
        );
        let mut runner = Command::new(env!("CARGO_BIN_EXE_fil"))
            .args(["run", "p.toml"])
            .current_dir(&d)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn fil run");
        assert!(
            wait_for(&d.join("sh.pid"), Duration::from_secs(20)),
            "{signal}: the stage never started"
        );
        let pid = |f: &str| -> u32 {
            String::from_utf8_lossy(&read(&d.join(f)))
                .trim()
                .parse()
                .expect("pid")
        };
        let (sh, sleep) = (pid("sh.pid"), pid("sleep.pid"));
        let status = Command::new("kill")
            .args([&format!("-{signal}"), &runner.id().to_string()])
            .status()
            .expect("kill");
        assert!(status.success());
        let _ = runner.wait();
        let t0 = Instant::now();
        while running(sh) && t0.elapsed() < Duration::from_secs(2) {
            std::thread::sleep(Duration::from_millis(20));
        }
        assert!(!running(sh), "{signal}: the stage outlived the runner");
        if signal != "KILL" {
            // Ctrl-C and SIGTERM stop the stage's whole process group.
            assert!(
                !running(sleep),
                "{signal}: the stage's child outlived the runner"
            );
        }
        std::thread::sleep(Duration::from_millis(3500));
        assert!(
            !d.join("out.txt").exists(),
            "{signal}: the stage wrote its output after the runner died"
        );
        let lock = std::fs::read_to_string(d.join("p.lock")).unwrap_or_default();
        assert!(
            !lock.contains("slow"),
            "{signal}: the interrupted stage was recorded:\n{lock}"
        );
    }
}

// ---------------------------------------------------------------------------------------------------------
// The report

#[test]
fn report_refuses_unreadable_and_foreign_inputs_naming_them() {
    let b = base();
    let d = scratch("integrity-report");
    let log = read(&b.join("model.log.parquet"));
    write(&d.join("log.parquet"), &log);
    ok(&d, &["report", "log.parquet", "-o", "r"]);
    std::fs::remove_dir_all(d.join("r")).expect("rm");
    write(&d.join("truncated.parquet"), &log[..log.len() / 2]);
    write(&d.join("notes.txt"), b"not results\n");
    refuses_all(
        &d,
        &["report", "log.parquet", "truncated.parquet", "-o", "r"],
        &["truncated.parquet"],
    );
    refuses_all(
        &d,
        &["report", "log.parquet", "notes.txt", "-o", "r"],
        &["notes.txt"],
    );
    let frames = abs("frames.parquet");
    refuses_all(
        &d,
        &["report", "log.parquet", &frames, "-o", "r"],
        &["frames.parquet"],
    );
    // In a folder too: the truncated file is named (other kinds of files are passed over).
    let sub = d.join("results");
    std::fs::create_dir(&sub).expect("mkdir");
    write(&sub.join("log.parquet"), &log);
    write(&sub.join("notes.txt"), b"x");
    write(&sub.join("truncated.parquet"), &log[..log.len() / 2]);
    refuses_all(
        &d,
        &["report", "results", "-o", "r"],
        &["truncated.parquet"],
    );
    std::fs::remove_file(sub.join("truncated.parquet")).expect("rm");
    ok(&d, &["report", "results", "-o", "r"]);
}
