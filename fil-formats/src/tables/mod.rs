//! Small Parquet tables: fusion labels, evaluation results, training logs, exchange traffic.
//!
//! Each file is ZSTD-compressed and carries the key/value metadata key [`TABLE_METADATA_KEY`]
//! holding canonical JSON `{"kind": ..., "schema_version": 1, ...}` plus the caller's `extra`
//! fields merged at the top level (an object; keys `kind`, `schema_version` and `content_hash`, and
//! for fusion tables `model_ids` and `method`, are reserved).
//!
//! **Content hash.** The document's `content_hash` is the SHA-256 (hex) of the table as decoded: the
//! canonical JSON of the `fil.table` document without `content_hash`, then every column in file
//! order (see [`table_hash`] for the byte stream). It depends on neither the Parquet encoding,
//! compression nor row grouping, so the same rows and metadata always give the same hash (and the
//! writer's bytes stay deterministic). Every reader checks it after the values, so a flipped data
//! page that still decodes is refused as a `HashMismatch` naming the file; a table that stores none
//! (written before tables carried one) is refused with a message saying so, and is read only with
//! hash checks skipped (the CLI's `--no-verify`, [`crate::hash::skip_hash_checks`]).
//!
//! **Fusion** (`kind = "fusion"`): `scene_id` Utf8, then one `pred.<model_id>` Float32 (nullable)
//! per model in `model_ids` order, `label` Float32 nullable (the fused label), `spread` Float32
//! nullable (disagreement between models), `n_models` UInt32 (predictions that were present),
//! `method` Utf8 (fusion rule, e.g. `median`). Predictions and labels are steering values, finite
//! and in [-1, 1]; the spread is finite and in [0, 2]; `n_models` counts the predictions present.
//!
//! **Evaluation** (`kind = "eval"`): `model_id`, `sensor`, `role`, `style` Utf8, `seed` UInt64,
//! `weather` Utf8, `lap` UInt32, `challenge_kind` Utf8, `challenge_id` UInt32, `passed` Boolean,
//! `failure_reason` Utf8 nullable, `distance_m` Float64, `training_world` Boolean (the drive's style
//! and world seed are among the worlds the model was trained on; tables written before this column
//! existed read as `false`), `obstacle_kind` Utf8 nullable (`car`, `pedestrian`, `cones` or
//! `barrier` for obstacle challenges, null otherwise and in tables that predate the column),
//! `train_rows` UInt64 nullable (the frames of the model's training data, its provenance's
//! `dataset_rows`: the data budget; null for a model that does not record it and in tables that
//! predate the column). One row per (model, world, weather, lap, challenge).
//!
//! **Training log** (`kind = "train-log"`): `epoch` UInt32, `step` UInt64, `samples_seen` UInt64,
//! `train_loss`, `val_loss`, `val_mae`, `val_mae_obstacle`, `val_mae_turn`, `val_mae_straight`,
//! `wall_s` Float64 (a per-kind MAE is NaN when the validation split has no frame of that challenge
//! kind). `wall_s` is a measurement, so it is the one column that differs between otherwise
//! identical runs. Losses and MAEs are >= 0 or NaN (nothing to measure), never infinite; `wall_s`
//! is finite and >= 0.
//!
//! **Traffic** (`kind = "traffic"`): `run` UInt32 (1 for the first run that wrote the table, one
//! more for each run that appended to it), `side` Utf8 (`robot` or `cloud`), `activity` Utf8 (what
//! the requests were for: `upload`, `guide`, `review`, `poll`, `fuse`, `publish`), `exchange`
//! Utf8 (its URL), `robot` Utf8 nullable, `sensor` Utf8 nullable, `generation` UInt64 nullable,
//! `round` UInt64 nullable, `upload_seq` UInt64 nullable, `requests`, `bytes_up`, `bytes_down`
//! UInt64. One row per accounted activity of one run; the counts are what the exchange handle
//! measured (polls while waiting depend on timing).

use std::path::Path;
use std::sync::Arc;

use arrow_array::{
    Array, ArrayRef, BooleanArray, Float32Array, Float64Array, RecordBatch, StringArray,
    UInt32Array, UInt64Array,
};
use arrow_schema::{DataType, Schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::file::metadata::KeyValue;
use serde_json::{Map, Value};
use sha2::{Digest, Sha256};

use crate::atomic::write_atomic;
use crate::error::{FormatError, Result};
use crate::json::to_canonical_string;
use crate::model::{ParseRoleError, Role};
use crate::pq::{self, Columns};

mod eval;
mod fusion;
mod traffic;
mod train_log;
pub use eval::{read_eval, write_eval};
pub use fusion::{read_fusion, write_fusion};
pub use traffic::{read_traffic, write_traffic};
pub use train_log::{read_train_log, write_train_log};

/// Parquet key/value metadata key of every table.
pub const TABLE_METADATA_KEY: &str = "fil.table";
/// Member of the `fil.table` document holding the table's content hash (see the module docs).
pub const CONTENT_HASH_FIELD: &str = "content_hash";
/// Version of the table layouts written by this build.
pub const TABLE_SCHEMA_VERSION: u32 = 1;
/// `kind` of fusion tables.
pub const FUSION_KIND: &str = "fusion";
/// `kind` of evaluation tables.
pub const EVAL_KIND: &str = "eval";
/// `kind` of training logs.
pub const TRAIN_LOG_KIND: &str = "train-log";
/// `kind` of exchange traffic tables.
pub const TRAFFIC_KIND: &str = "traffic";

/// One scene's predictions and fused label.
#[derive(Clone, Debug, PartialEq)]
pub struct FusionRow {
    /// Scene id (joins with the cloud dataset's `scene_id`).
    pub scene_id: String,
    /// One prediction per model, in [`FusionTable::model_ids`] order (`None`: model abstained).
    pub predictions: Vec<Option<f32>>,
    /// Fused label (`None` when no model predicted).
    pub fused: Option<f32>,
    /// Disagreement between the models' predictions.
    pub spread: Option<f32>,
    /// Number of predictions present.
    pub n_models: u32,
}

/// A fusion-labels table.
#[derive(Clone, Debug, PartialEq)]
pub struct FusionTable {
    /// Ids of the models whose predictions are fused, in column order.
    pub model_ids: Vec<String>,
    /// Fusion rule (e.g. `"median"`).
    pub method: String,
    /// One row per scene.
    pub rows: Vec<FusionRow>,
    /// Extra metadata fields (object or null).
    pub extra: Value,
}

/// One judged challenge of one evaluation run.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalRow {
    /// Model evaluated.
    pub model_id: String,
    /// Its sensor.
    pub sensor: String,
    /// Its role (a table holding another name is refused).
    pub role: Role,
    /// World style.
    pub style: String,
    /// World seed.
    pub seed: u64,
    /// Weather.
    pub weather: String,
    /// Lap.
    pub lap: u32,
    /// Challenge kind (`turn`, `obstacle`, `straight`, ...).
    pub challenge_kind: String,
    /// Challenge id on the route.
    pub challenge_id: u32,
    /// Whether the car passed it.
    pub passed: bool,
    /// Why it failed, when it did.
    pub failure_reason: Option<String>,
    /// Distance driven in the challenge, m.
    pub distance_m: f64,
    /// Whether the drive's (style, world seed) is one of the worlds the model's training data came
    /// from (read as `false` from tables that predate the column).
    pub training_world: bool,
    /// For obstacle challenges, what stood in the lane (`car`, `pedestrian`, `cones`, `barrier`;
    /// `None` for other challenges and in tables that predate the column).
    pub obstacle_kind: Option<String>,
    /// How many frames the model's training data held (its provenance's `dataset_rows`; `None`
    /// when the model does not say and in tables that predate the column).
    pub train_rows: Option<u64>,
}

/// One logged training step/epoch.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainLogRow {
    /// Epoch.
    pub epoch: u32,
    /// Optimiser step.
    pub step: u64,
    /// Samples seen so far.
    pub samples_seen: u64,
    /// Training loss.
    pub train_loss: f64,
    /// Validation loss.
    pub val_loss: f64,
    /// Validation mean absolute error.
    pub val_mae: f64,
    /// Validation MAE on frames inside obstacle windows (NaN when there are none).
    pub val_mae_obstacle: f64,
    /// Validation MAE on frames in turns (NaN when there are none).
    pub val_mae_turn: f64,
    /// Validation MAE on frames on straights (NaN when there are none).
    pub val_mae_straight: f64,
    /// Wall-clock seconds since training started (a measurement).
    pub wall_s: f64,
}

/// Traffic of one activity of one run with an exchange (communication accounting).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TrafficRow {
    /// Which run appended the row: 1, 2, ... in the order the runs wrote the table.
    pub run: u32,
    /// `robot` or `cloud`.
    pub side: String,
    /// What the requests were for (`upload`, `guide`, `review`, `poll`, `fuse`, `publish`).
    pub activity: String,
    /// The exchange's URL.
    pub exchange: String,
    /// The robot concerned (the robot itself, or the robot whose upload the cloud reviewed).
    pub robot: Option<String>,
    /// The sensor concerned.
    pub sensor: Option<String>,
    /// The guide generation concerned (fetched by a robot, published by the cloud).
    pub generation: Option<u64>,
    /// The robot's training round.
    pub round: Option<u64>,
    /// The upload concerned (its sequence number among the robot's uploads).
    pub upload_seq: Option<u64>,
    /// Requests sent to the store.
    pub requests: u64,
    /// Payload bytes written.
    pub bytes_up: u64,
    /// Payload bytes read.
    pub bytes_down: u64,
}

/// The `fil.table` document of a table (without its content hash, which [`write_table`] adds).
pub(crate) fn table_json(
    path: &Path,
    kind: &str,
    fixed: Vec<(&str, Value)>,
    extra: &Value,
) -> Result<Map<String, Value>> {
    let mut map = Map::new();
    map.insert("kind".into(), Value::from(kind));
    map.insert("schema_version".into(), Value::from(TABLE_SCHEMA_VERSION));
    for (k, v) in fixed {
        map.insert(k.into(), v);
    }
    match extra {
        Value::Null => {}
        Value::Object(e) => {
            for (k, v) in e {
                if map.contains_key(k) || k == CONTENT_HASH_FIELD {
                    return Err(FormatError::invalid(
                        path,
                        format!("extra metadata key {k:?} is reserved"),
                    ));
                }
                map.insert(k.clone(), v.clone());
            }
        }
        other => {
            return Err(FormatError::invalid(
                path,
                format!("extra metadata must be a JSON object or null, got {other}"),
            ))
        }
    }
    Ok(map)
}

fn hash_bytes(h: &mut Sha256, b: &[u8]) {
    h.update((b.len() as u64).to_le_bytes());
    h.update(b);
}

/// The content hash of a table (lower-case hex SHA-256) over its decoded content, independent of
/// how the rows are encoded, compressed or split into row groups and batches. The byte stream:
/// the canonical JSON of `doc` (the `fil.table` document; any `content_hash` member left out),
/// length-prefixed; the total row count and the column count (u64 LE); then for each column of
/// `schema` in order, its name (length-prefixed) and a one-byte type tag (`s` Utf8, `b` Boolean,
/// `u` UInt32, `U` UInt64, `f` Float32, `F` Float64), followed by its values in row order, each
/// as `0` (null) or `1` and the value: a string length-prefixed, a boolean as one byte, a number
/// as its little-endian bits. Length prefixes are u64 LE.
pub(crate) fn table_hash(
    path: &Path,
    doc: &Map<String, Value>,
    schema: &Schema,
    batches: &[RecordBatch],
) -> Result<String> {
    let mut doc = doc.clone();
    doc.remove(CONTENT_HASH_FIELD);
    let json =
        to_canonical_string(&Value::Object(doc)).map_err(|e| FormatError::invalid(path, e))?;
    let mut h = Sha256::new();
    hash_bytes(&mut h, json.as_bytes());
    let rows: usize = batches.iter().map(RecordBatch::num_rows).sum();
    h.update((rows as u64).to_le_bytes());
    h.update((schema.fields().len() as u64).to_le_bytes());
    for (i, field) in schema.fields().iter().enumerate() {
        hash_bytes(&mut h, field.name().as_bytes());
        let tag: u8 = match field.data_type() {
            DataType::Utf8 => b's',
            DataType::Boolean => b'b',
            DataType::UInt32 => b'u',
            DataType::UInt64 => b'U',
            DataType::Float32 => b'f',
            DataType::Float64 => b'F',
            other => {
                return Err(FormatError::invalid(
                    path,
                    format!(
                        "column {} has type {other}, which no table holds",
                        field.name()
                    ),
                ))
            }
        };
        h.update([tag]);
        for batch in batches {
            let col = batch.column(i);
            let wrong = || FormatError::WrongType {
                path: path.to_path_buf(),
                column: field.name().clone(),
                expected: field.data_type().to_string(),
                found: col.data_type().to_string(),
            };
            macro_rules! each {
                ($t:ty, $put:expr) => {{
                    let a = col.as_any().downcast_ref::<$t>().ok_or_else(wrong)?;
                    for r in 0..a.len() {
                        if a.is_null(r) {
                            h.update([0u8]);
                        } else {
                            h.update([1u8]);
                            #[allow(clippy::redundant_closure_call)]
                            ($put)(&mut h, a.value(r));
                        }
                    }
                }};
            }
            match tag {
                b's' => each!(StringArray, |h: &mut Sha256, v: &str| hash_bytes(
                    h,
                    v.as_bytes()
                )),
                b'b' => each!(BooleanArray, |h: &mut Sha256, v: bool| h
                    .update([u8::from(v)])),
                b'u' => each!(UInt32Array, |h: &mut Sha256, v: u32| h
                    .update(v.to_le_bytes())),
                b'U' => each!(UInt64Array, |h: &mut Sha256, v: u64| h
                    .update(v.to_le_bytes())),
                b'f' => each!(Float32Array, |h: &mut Sha256, v: f32| h
                    .update(v.to_bits().to_le_bytes())),
                _ => each!(Float64Array, |h: &mut Sha256, v: f64| h
                    .update(v.to_bits().to_le_bytes())),
            }
        }
    }
    Ok(crate::hash::hex(&h.finalize()))
}

pub(crate) fn write_table(
    path: &Path,
    schema: Arc<Schema>,
    cols: Vec<ArrayRef>,
    mut doc: Map<String, Value>,
) -> Result<()> {
    let batch = RecordBatch::try_new(schema.clone(), cols).map_err(|e| pq::arrow_err(path, e))?;
    let hash = table_hash(path, &doc, &schema, std::slice::from_ref(&batch))?;
    doc.insert(CONTENT_HASH_FIELD.into(), Value::from(hash));
    let meta_json =
        to_canonical_string(&Value::Object(doc)).map_err(|e| FormatError::invalid(path, e))?;
    write_atomic(path, |w| {
        let props = pq::writer_properties(vec![KeyValue::new(
            TABLE_METADATA_KEY.to_string(),
            meta_json,
        )]);
        let mut writer =
            ArrowWriter::try_new(w, schema, Some(props)).map_err(|e| pq::parquet_err(path, e))?;
        writer.write(&batch).map_err(|e| pq::parquet_err(path, e))?;
        writer.close().map_err(|e| pq::parquet_err(path, e))?;
        Ok(())
    })
}

/// A table as read by [`read_table`], its content not yet checked against its hash.
pub(crate) struct ReadTable {
    pub(crate) batches: Vec<RecordBatch>,
    /// The `fil.table` document.
    obj: Map<String, Value>,
    /// The file's schema (every batch has it; an empty table may have no batch).
    schema: Arc<Schema>,
}

impl ReadTable {
    /// Checks the stored content hash against the content read (after the caller has checked the
    /// values, so a bad value is reported as such) and returns the document without it. A table
    /// without one is refused unless hash checks are skipped.
    pub(crate) fn verified(self, path: &Path) -> Result<(Vec<RecordBatch>, Map<String, Value>)> {
        let ReadTable {
            batches,
            mut obj,
            schema,
        } = self;
        let stored = obj.remove(CONTENT_HASH_FIELD);
        if crate::hash::hash_checks_skipped() {
            return Ok((batches, obj));
        }
        match stored {
            Some(Value::String(stored)) => {
                let computed = table_hash(path, &obj, &schema, &batches)?;
                crate::hash::check_stored(path, CONTENT_HASH_FIELD, &stored, &computed)?;
            }
            Some(other) => {
                return Err(FormatError::bad_metadata(
                    path,
                    format!("content_hash is {other}, not a string"),
                ))
            }
            None => {
                return Err(FormatError::bad_metadata(
                    path,
                    "no content_hash (the table was written before tables stored one): write it \
again, or read it unchecked with --no-verify",
                ))
            }
        }
        Ok((batches, obj))
    }
}

/// Reads a table of `kind`: checks the metadata and the columns `(name, type)`, and returns the
/// batches, the table JSON object and the schema, for the caller to check the values and then the
/// content hash ([`ReadTable::verified`]).
pub(crate) fn read_table(
    path: &Path,
    kind: &str,
    columns: &[(String, DataType)],
) -> Result<ReadTable> {
    let (file, meta) = pq::open(path)?;
    let json = pq::kv_value(&meta, TABLE_METADATA_KEY).ok_or_else(|| FormatError::NoMetadata {
        path: path.to_path_buf(),
    })?;
    let obj = parse_table_json(path, json)?;
    let found_kind = obj.get("kind").and_then(Value::as_str).unwrap_or("");
    if found_kind != kind {
        return Err(FormatError::bad_metadata(
            path,
            format!("table kind is {found_kind:?}, expected {kind:?}"),
        ));
    }
    let schema = meta.schema().clone();
    for (name, t) in columns {
        pq::require_column(path, &schema, name, t)?;
    }
    let reader = ParquetRecordBatchReaderBuilder::new_with_metadata(file, meta)
        .build()
        .map_err(|e| FormatError::corrupt(path, e))?;
    let mut batches = Vec::new();
    for b in reader {
        batches.push(b.map_err(|e| FormatError::corrupt(path, e))?);
    }
    Ok(ReadTable {
        batches,
        obj,
        schema,
    })
}

/// Parses and version-checks a `fil.table` JSON document.
pub(crate) fn parse_table_json(path: &Path, json: &str) -> Result<Map<String, Value>> {
    let v: Value = serde_json::from_str(json).map_err(|e| FormatError::bad_metadata(path, e))?;
    let Value::Object(obj) = v else {
        return Err(FormatError::bad_metadata(
            path,
            "fil.table is not a JSON object",
        ));
    };
    let version = obj
        .get("schema_version")
        .and_then(Value::as_u64)
        .ok_or_else(|| FormatError::bad_metadata(path, "no numeric schema_version"))?;
    if version != u64::from(TABLE_SCHEMA_VERSION) {
        return Err(FormatError::SchemaVersion {
            path: path.to_path_buf(),
            found: u32::try_from(version).unwrap_or(u32::MAX),
            expected: TABLE_SCHEMA_VERSION,
        });
    }
    Ok(obj)
}

pub(crate) fn extra_of(mut obj: Map<String, Value>, reserved: &[&str]) -> Value {
    obj.remove("kind");
    obj.remove("schema_version");
    for k in reserved {
        obj.remove(*k);
    }
    if obj.is_empty() {
        Value::Null
    } else {
        Value::Object(obj)
    }
}

pub(crate) fn owned(cols: &[(&str, DataType, bool)]) -> Vec<(String, DataType, bool)> {
    cols.iter()
        .map(|(n, t, b)| (n.to_string(), t.clone(), *b))
        .collect()
}

pub(crate) fn spec_of(cols: &[(&str, DataType, bool)]) -> Vec<(String, DataType)> {
    cols.iter()
        .map(|(n, t, _)| (n.to_string(), t.clone()))
        .collect()
}

pub(crate) fn check_nulls(c: &Columns<'_>, cols: &[(&str, DataType, bool)]) -> Result<()> {
    for (n, _, nullable) in cols {
        if !nullable {
            c.no_nulls(n)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::eval::{
        eval_arrays, EVAL_COLUMNS, EVAL_OBSTACLE_KIND, EVAL_TRAINING_WORLD, EVAL_TRAIN_ROWS,
    };
    use super::fusion::fusion_columns;
    use super::*;
    use crate::testutil::TestDir;
    use serde_json::json;

    fn fusion() -> FusionTable {
        FusionTable {
            model_ids: vec!["private_rgb".into(), "private_depth".into()],
            method: "median".into(),
            rows: (0..5)
                .map(|i| FusionRow {
                    scene_id: format!("s{i}"),
                    predictions: vec![Some(0.1 * i as f32), (i != 2).then_some(-0.2)],
                    fused: (i != 4).then_some(0.05),
                    spread: Some(0.3),
                    n_models: if i == 2 { 1 } else { 2 },
                })
                .collect(),
            extra: json!({"cloud_dataset_hash": "abc"}),
        }
    }

    fn evals() -> Vec<EvalRow> {
        (0..4)
            .map(|i| EvalRow {
                model_id: "guide_rgb".into(),
                sensor: "rgb".into(),
                role: Role::Guide,
                style: "town".into(),
                seed: 11,
                weather: "rain".into(),
                lap: i / 2,
                challenge_kind: "turn".into(),
                challenge_id: i,
                passed: i % 2 == 0,
                failure_reason: (i % 2 == 1).then(|| "off_road".into()),
                distance_m: 12.5 * f64::from(i),
                training_world: i == 1,
                obstacle_kind: (i == 3).then(|| "pedestrian".into()),
                train_rows: (i != 2).then_some(800),
            })
            .collect()
    }

    fn log() -> Vec<TrainLogRow> {
        (0..3)
            .map(|i| TrainLogRow {
                epoch: i,
                step: u64::from(i) * 10,
                samples_seen: u64::from(i) * 320,
                train_loss: 1.0 / f64::from(i + 1),
                val_loss: 0.5,
                val_mae: 0.25,
                val_mae_obstacle: 0.5,
                val_mae_turn: 0.75,
                val_mae_straight: 0.125,
                wall_s: 1.5,
            })
            .collect()
    }

    fn traffic() -> Vec<TrafficRow> {
        (0..3u32)
            .map(|i| TrafficRow {
                run: 1 + i / 2,
                side: if i == 2 { "cloud" } else { "robot" }.into(),
                activity: ["upload", "guide", "publish"][i as usize].into(),
                exchange: "file:///srv/fleet".into(),
                robot: (i < 2).then(|| "r1".into()),
                sensor: Some("rgb".into()),
                generation: (i > 0).then_some(3),
                round: (i < 2).then_some(2),
                upload_seq: (i == 0).then_some(1),
                requests: u64::from(i) + 2,
                bytes_up: 1 << 40,
                bytes_down: u64::from(i) * 1000,
            })
            .collect()
    }

    #[test]
    fn traffic_round_trip_and_checks() {
        let dir = TestDir::new("t-traffic");
        let (a, b) = (dir.path().join("a.parquet"), dir.path().join("b.parquet"));
        write_traffic(&a, &traffic(), json!({"by": "robot"})).unwrap();
        write_traffic(&b, &traffic(), json!({"by": "robot"})).unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        assert_eq!(
            read_traffic(&a).unwrap(),
            (traffic(), json!({"by": "robot"}))
        );
        write_traffic(&b, &[], Value::Null).unwrap();
        assert_eq!(read_traffic(&b).unwrap(), (Vec::new(), Value::Null));
        // Another kind of table is refused, naming the file; so is a row of run 0.
        let e = read_eval(&a).unwrap_err();
        assert!(matches!(e, FormatError::BadMetadata { .. }), "{e}");
        let mut bad = traffic();
        bad[1].run = 0;
        let c = dir.path().join("c.parquet");
        let e = write_traffic(&c, &bad, Value::Null).unwrap_err();
        assert!(e.to_string().contains("row 1"), "{e}");
        assert!(!c.exists());
    }

    #[test]
    fn fusion_round_trip_and_determinism() {
        let dir = TestDir::new("t-fusion");
        let (a, b) = (dir.path().join("a.parquet"), dir.path().join("b.parquet"));
        write_fusion(&a, &fusion()).unwrap();
        write_fusion(&b, &fusion()).unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        assert_eq!(read_fusion(&a).unwrap(), fusion());
    }

    #[test]
    fn eval_and_log_round_trip() {
        let dir = TestDir::new("t-eval");
        let p = dir.path().join("results.parquet");
        write_eval(&p, &evals(), json!({"episodes": 2})).unwrap();
        assert_eq!(read_eval(&p).unwrap(), (evals(), json!({"episodes": 2})));
        let q = dir.path().join("log.parquet");
        write_train_log(&q, &log(), Value::Null).unwrap();
        assert_eq!(read_train_log(&q).unwrap(), (log(), Value::Null));
        write_eval(&p, &[], Value::Null).unwrap();
        assert!(read_eval(&p).unwrap().0.is_empty());
    }

    #[test]
    fn eval_tables_without_training_world_read_as_false() {
        let dir = TestDir::new("t-eval-old");
        let p = dir.path().join("old.parquet");
        // The layout before `training_world`: the first twelve columns only.
        let mut cols = eval_arrays(&evals());
        cols.truncate(EVAL_COLUMNS.len());
        let json = table_json(&p, EVAL_KIND, vec![], &Value::Null).unwrap();
        write_table(&p, pq::schema(owned(&EVAL_COLUMNS)), cols, json).unwrap();
        let (rows, _) = read_eval(&p).unwrap();
        let mut want = evals();
        assert!(want.iter().any(|r| r.training_world));
        for r in &mut want {
            r.training_world = false;
            r.obstacle_kind = None;
            r.train_rows = None;
        }
        assert_eq!(rows, want);
        // The layout before `obstacle_kind`: kinds read as none, training worlds as written.
        let o = dir.path().join("older.parquet");
        let mut cols = eval_arrays(&evals());
        cols.truncate(EVAL_COLUMNS.len() + 1);
        let mut columns = owned(&EVAL_COLUMNS);
        columns.extend(owned(&[EVAL_TRAINING_WORLD]));
        let json = table_json(&o, EVAL_KIND, vec![], &Value::Null).unwrap();
        write_table(&o, pq::schema(columns), cols, json).unwrap();
        let mut want = evals();
        for r in &mut want {
            r.obstacle_kind = None;
            r.train_rows = None;
        }
        assert_eq!(read_eval(&o).unwrap().0, want);
        // The layout before `train_rows`: budgets read as none, kinds as written.
        let n = dir.path().join("budgetless.parquet");
        let mut cols = eval_arrays(&evals());
        cols.pop();
        let mut columns = owned(&EVAL_COLUMNS);
        columns.extend(owned(&[EVAL_TRAINING_WORLD, EVAL_OBSTACLE_KIND]));
        let json = table_json(&n, EVAL_KIND, vec![], &Value::Null).unwrap();
        write_table(&n, pq::schema(columns), cols, json).unwrap();
        let mut want = evals();
        for r in &mut want {
            r.train_rows = None;
        }
        assert_eq!(read_eval(&n).unwrap().0, want);
        // A training_world column of another type is an error naming the file and column.
        let q = dir.path().join("bad.parquet");
        let mut cols = eval_arrays(&evals());
        cols.truncate(EVAL_COLUMNS.len());
        cols.push(Arc::new(UInt32Array::from_iter_values(0..4)));
        let mut columns = owned(&EVAL_COLUMNS);
        columns.push(("training_world".into(), DataType::UInt32, false));
        let json = table_json(&q, EVAL_KIND, vec![], &Value::Null).unwrap();
        write_table(&q, pq::schema(columns), cols, json).unwrap();
        let e = read_eval(&q).unwrap_err();
        assert!(
            matches!(&e, FormatError::WrongType { column, .. } if column == "training_world"),
            "{e}"
        );
        assert!(e.to_string().contains("bad.parquet"), "{e}");
    }

    #[test]
    fn an_unknown_role_is_refused_naming_the_file_and_row() {
        let dir = TestDir::new("t-eval-role");
        let p = dir.path().join("roles.parquet");
        let mut cols = eval_arrays(&evals());
        let roles = ["guide", "private", "teacher", "guide"];
        cols[2] = Arc::new(arrow_array::StringArray::from_iter_values(roles));
        let mut columns = owned(&EVAL_COLUMNS);
        columns.extend(owned(&[
            EVAL_TRAINING_WORLD,
            EVAL_OBSTACLE_KIND,
            EVAL_TRAIN_ROWS,
        ]));
        let json = table_json(&p, EVAL_KIND, vec![], &Value::Null).unwrap();
        write_table(&p, pq::schema(columns), cols, json).unwrap();
        let e = read_eval(&p).unwrap_err().to_string();
        assert!(
            e.contains("roles.parquet") && e.contains("row 2, column role"),
            "{e}"
        );
        assert!(e.contains("unknown role \"teacher\""), "{e}");
    }

    #[test]
    fn rejects_wrong_kind_and_bad_input() {
        let dir = TestDir::new("t-kind");
        let p = dir.path().join("log.parquet");
        write_train_log(&p, &log(), Value::Null).unwrap();
        let e = read_eval(&p).unwrap_err();
        assert!(matches!(e, FormatError::BadMetadata { .. }), "{e}");
        assert!(e.to_string().contains("log.parquet"));
        assert!(write_eval(&p, &evals(), json!({"kind": "x"})).is_err());
        assert!(write_eval(&p, &evals(), json!([1])).is_err());
        let mut f = fusion();
        f.rows[1].predictions.pop();
        let q = dir.path().join("f.parquet");
        assert!(write_fusion(&q, &f).is_err());
        assert_eq!(dir.entries(), vec!["log.parquet".to_string()]);
    }

    #[test]
    fn non_finite_labels_are_refused_on_write_and_read() {
        let dir = TestDir::new("t-nan");
        let p = dir.path().join("f.parquet");
        let mut f = fusion();
        f.rows[3].fused = Some(f32::NAN);
        let e = write_fusion(&p, &f).unwrap_err();
        assert!(e.to_string().contains("row 3 (s3), column label"), "{e}");
        assert!(dir.entries().is_empty());
        // Written past the writer's check (as a foreign or damaged file would be): the reader
        // refuses it too.
        let schema = pq::schema(fusion_columns(&f.model_ids));
        let n = f.rows.len();
        let cols: Vec<ArrayRef> = vec![
            Arc::new(StringArray::from_iter_values(
                f.rows.iter().map(|r| r.scene_id.clone()),
            )),
            Arc::new(Float32Array::from(vec![Some(0.1f32); n])),
            Arc::new(Float32Array::from(vec![Some(0.2f32); n])),
            Arc::new(Float32Array::from(
                f.rows.iter().map(|r| r.fused).collect::<Vec<_>>(),
            )),
            Arc::new(Float32Array::from(vec![Some(0.1f32); n])),
            Arc::new(UInt32Array::from(vec![2u32; n])),
            Arc::new(StringArray::from_iter_values(vec!["median"; n])),
        ];
        let json = table_json(
            &p,
            FUSION_KIND,
            vec![
                ("model_ids", Value::from(f.model_ids.clone())),
                ("method", Value::from("median")),
            ],
            &Value::Null,
        )
        .unwrap();
        write_table(&p, schema, cols, json).unwrap();
        let e = read_fusion(&p).unwrap_err();
        assert!(matches!(e, FormatError::BadValue { .. }), "{e}");
        assert!(
            e.to_string().contains("f.parquet") && e.to_string().contains("row 3"),
            "{e}"
        );
    }

    #[test]
    fn rejects_missing_column() {
        let dir = TestDir::new("t-nocol");
        let p = dir.path().join("f.parquet");
        // A fusion table whose metadata names a model that has no column.
        let mut f = fusion();
        f.model_ids.pop();
        for r in &mut f.rows {
            r.predictions.pop();
            r.n_models = r.predictions.iter().flatten().count() as u32;
        }
        write_fusion(&p, &f).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let needle = b"[\"private_rgb\"]";
        let pos = bytes
            .windows(needle.len())
            .position(|w| w == needle)
            .unwrap();
        // Same length replacement keeps the footer valid: rename the model in the metadata only.
        let mut bad = bytes.clone();
        bad[pos..pos + needle.len()].copy_from_slice(b"[\"private_xyz\"]");
        std::fs::write(&p, &bad).unwrap();
        let e = read_fusion(&p).unwrap_err();
        assert!(
            matches!(&e, FormatError::MissingColumn { column, .. } if column == "pred.private_xyz"),
            "{e}"
        );
    }

    /// Copies table `src` to `dst` through arrow (uncompressed, `group` rows per row group), its
    /// `fil.table` document as `kv` makes it from the stored one, letting `edit` change each batch.
    fn rewrite(
        src: &Path,
        dst: &Path,
        group: usize,
        edit: impl Fn(RecordBatch) -> RecordBatch,
        kv: impl Fn(&str) -> String,
    ) {
        let doc = kv(&{
            let (_, meta) = pq::open(src).unwrap();
            pq::kv_value(&meta, TABLE_METADATA_KEY).unwrap().to_string()
        });
        let builder =
            ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(src).unwrap()).unwrap();
        let schema = builder.schema().clone();
        let batches: Vec<RecordBatch> =
            builder.build().unwrap().map(|b| edit(b.unwrap())).collect();
        let props = parquet::file::properties::WriterProperties::builder()
            .set_max_row_group_row_count(Some(group))
            .set_key_value_metadata(Some(vec![KeyValue::new(TABLE_METADATA_KEY.into(), doc)]))
            .build();
        let schema = batches.first().map_or(schema, |b| b.schema());
        let mut w =
            ArrowWriter::try_new(std::fs::File::create(dst).unwrap(), schema, Some(props)).unwrap();
        for b in &batches {
            w.write(b).unwrap();
        }
        w.close().unwrap();
    }

    /// `b` with the value at `row` of the numeric column `name` changed in its lowest bit (a flipped
    /// bit of a data page that still decodes).
    fn flip(b: RecordBatch, name: &str, row: usize) -> RecordBatch {
        let i = b.schema().index_of(name).unwrap();
        let col = b.column(i);
        let new: ArrayRef = match col.data_type() {
            DataType::Float32 => {
                let a = col.as_any().downcast_ref::<Float32Array>().unwrap();
                Arc::new(Float32Array::from_iter(a.iter().enumerate().map(
                    |(r, v)| {
                        v.map(|v| {
                            if r == row {
                                f32::from_bits(v.to_bits() ^ 1)
                            } else {
                                v
                            }
                        })
                    },
                )))
            }
            DataType::Float64 => {
                let a = col.as_any().downcast_ref::<Float64Array>().unwrap();
                Arc::new(Float64Array::from_iter(a.iter().enumerate().map(
                    |(r, v)| {
                        v.map(|v| {
                            if r == row {
                                f64::from_bits(v.to_bits() ^ 1)
                            } else {
                                v
                            }
                        })
                    },
                )))
            }
            DataType::UInt64 => {
                let a = col.as_any().downcast_ref::<UInt64Array>().unwrap();
                Arc::new(UInt64Array::from_iter(
                    a.iter()
                        .enumerate()
                        .map(|(r, v)| v.map(|v| if r == row { v ^ 1 } else { v })),
                ))
            }
            other => panic!("flip: {other}"),
        };
        let mut cols = b.columns().to_vec();
        cols[i] = new;
        RecordBatch::try_new(b.schema(), cols).unwrap()
    }

    #[test]
    fn content_hash_survives_re_encoding_and_catches_one_flipped_bit() {
        let dir = TestDir::new("t-hash");
        let f = dir.path().join("fused.parquet");
        let e = dir.path().join("results.parquet");
        let l = dir.path().join("log.parquet");
        let t = dir.path().join("traffic.parquet");
        write_fusion(&f, &fusion()).unwrap();
        write_eval(&e, &evals(), json!({"totals": [1.5]})).unwrap();
        write_train_log(&l, &log(), Value::Null).unwrap();
        write_traffic(&t, &traffic(), Value::Null).unwrap();
        // Stored in the document, and not handed back as an extra field.
        assert!(kv_text(&f).contains("\"content_hash\":\""));
        assert_eq!(read_eval(&e).unwrap().1, json!({"totals": [1.5]}));
        type Check = fn(&Path) -> Result<()>;
        let cases: [(&Path, &str, usize, Check); 4] = [
            (&f, "label", 1, |p| read_fusion(p).map(drop)),
            (&e, "distance_m", 2, |p| read_eval(p).map(drop)),
            (&l, "val_mae", 1, |p| read_train_log(p).map(drop)),
            (&t, "bytes_down", 2, |p| read_traffic(p).map(drop)),
        ];
        for (src, column, row, check) in cases {
            // Another encoding and row grouping of the same content: the same hash.
            let same = dir.path().join("same.parquet");
            rewrite(src, &same, 2, |b| b, str::to_string);
            check(&same).unwrap_or_else(|e| panic!("{}: {e}", src.display()));
            // One bit of one value: refused, naming the file and the hash.
            let bad = dir.path().join("flipped.parquet");
            rewrite(src, &bad, 2, |b| flip(b, column, row), str::to_string);
            let err = check(&bad).unwrap_err();
            assert!(
                matches!(&err, FormatError::HashMismatch { what, .. } if what == "content_hash"),
                "{column}: {err}"
            );
            assert!(err.to_string().contains("flipped.parquet"), "{err}");
            // The metadata is covered too.
            let meta = dir.path().join("meta.parquet");
            rewrite(
                src,
                &meta,
                256,
                |b| b,
                |d| d.replacen("\"schema_version\":1", "\"schema_version\":1,\"x\":1", 1),
            );
            assert!(matches!(
                check(&meta).unwrap_err(),
                FormatError::HashMismatch { .. }
            ));
            // A table that stores no hash (an older writer's) is refused, saying what to do.
            let old = dir.path().join("old.parquet");
            rewrite(
                src,
                &old,
                256,
                |b| b,
                |d| {
                    let mut v: Map<String, Value> = serde_json::from_str(d).unwrap();
                    v.remove(CONTENT_HASH_FIELD);
                    to_canonical_string(&v).unwrap()
                },
            );
            let err = check(&old).unwrap_err();
            assert!(matches!(err, FormatError::BadMetadata { .. }), "{err}");
            assert!(
                err.to_string().contains("old.parquet")
                    && err.to_string().contains("no content_hash")
                    && err.to_string().contains("--no-verify"),
                "{err}"
            );
        }
        // The hash is the writer's own: the key is reserved in `extra`.
        let q = dir.path().join("x.parquet");
        let err = write_eval(&q, &evals(), json!({"content_hash": "0"})).unwrap_err();
        assert!(err.to_string().contains("reserved"), "{err}");
        assert!(!q.exists());
    }

    fn kv_text(path: &Path) -> String {
        let (_, meta) = pq::open(path).unwrap();
        pq::kv_value(&meta, TABLE_METADATA_KEY).unwrap().to_string()
    }

    #[test]
    fn out_of_range_labels_and_bad_scores_are_refused_on_write_and_read() {
        let dir = TestDir::new("t-range");
        let p = dir.path().join("f.parquet");
        // A fused label of 5.0 and a prediction of -1.5: outside [-1, 1], refused by the writer.
        let mut f = fusion();
        f.rows[2].fused = Some(5.0);
        let err = write_fusion(&p, &f).unwrap_err();
        assert!(
            err.to_string().contains("row 2 (s2), column label"),
            "{err}"
        );
        assert!(err.to_string().contains("[-1, 1]"), "{err}");
        let mut f = fusion();
        f.rows[1].predictions[0] = Some(-1.5);
        assert!(write_fusion(&p, &f)
            .unwrap_err()
            .to_string()
            .contains("column pred"));
        let mut f = fusion();
        f.rows[0].n_models = 1;
        assert!(write_fusion(&p, &f)
            .unwrap_err()
            .to_string()
            .contains("n_models"));
        assert!(dir.entries().is_empty());
        // Past the writer (a rewritten file): the reader refuses 5.0 by value, before the hash.
        write_fusion(&p, &fusion()).unwrap();
        let q = dir.path().join("five.parquet");
        rewrite(
            &p,
            &q,
            256,
            |b| {
                let i = b.schema().index_of("label").unwrap();
                let mut cols = b.columns().to_vec();
                cols[i] = Arc::new(Float32Array::from(vec![Some(5.0f32); b.num_rows()]));
                RecordBatch::try_new(b.schema(), cols).unwrap()
            },
            str::to_string,
        );
        let err = read_fusion(&q).unwrap_err();
        assert!(matches!(err, FormatError::BadValue { .. }), "{err}");
        assert!(
            err.to_string().contains("five.parquet")
                && err.to_string().contains("row 0 (s0), column label"),
            "{err}"
        );
        // Training logs: NaN means nothing measured; infinite or negative losses are refused.
        let l = dir.path().join("log.parquet");
        let mut rows = log();
        rows[0].val_mae_turn = f64::NAN;
        write_train_log(&l, &rows, Value::Null).unwrap();
        assert!(read_train_log(&l).unwrap().0[0].val_mae_turn.is_nan());
        for (set, col) in [
            (
                (|r: &mut TrainLogRow| r.train_loss = f64::INFINITY) as fn(&mut TrainLogRow),
                "train_loss",
            ),
            (|r: &mut TrainLogRow| r.val_mae = -0.5, "val_mae"),
            (|r: &mut TrainLogRow| r.wall_s = f64::NAN, "wall_s"),
        ] {
            let mut rows = log();
            set(&mut rows[1]);
            let err = write_train_log(&l, &rows, Value::Null).unwrap_err();
            assert!(
                err.to_string().contains(&format!("row 1, column {col}")),
                "{err}"
            );
        }
    }

    /// Every single-bit flip of every byte of each kind of table is refused, or (where the byte is
    /// one no reader uses: statistics, padding) reads back exactly the table written: never other
    /// content, and never a panic (flips of a page's encoding made the parquet crate's decoders
    /// panic until `pages` checked encodings against the chunk's list).
    #[test]
    fn no_flipped_byte_reads_as_other_content() {
        let dir = TestDir::new("t-flip-all");
        let src = dir.path().join("src.parquet");
        let bad = dir.path().join("bad.parquet");
        let flip_all = |write: &dyn Fn(&Path), same: &dyn Fn(&Path) -> Option<bool>| {
            write(&src);
            let good = std::fs::read(&src).unwrap();
            let (mut refused, mut inert, mut panics) = (0, 0, Vec::new());
            for i in 0..good.len() {
                let mut b = good.clone();
                b[i] ^= 1 << (i % 8);
                std::fs::write(&bad, &b).unwrap();
                match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| same(&bad))) {
                    Err(_) => panics.push(i),
                    Ok(None) => refused += 1,
                    Ok(Some(true)) => inert += 1,
                    Ok(Some(false)) => {
                        panic!("byte {i} of {}: read as other content", good.len())
                    }
                }
            }
            assert!(panics.is_empty(), "flips of bytes {panics:?} panicked");
            assert!(refused > good.len() / 2, "{refused} refused, {inert} inert");
        };
        flip_all(&|p| write_fusion(p, &fusion()).unwrap(), &|p| {
            read_fusion(p).ok().map(|t| t == fusion())
        });
        let extra = json!({"totals": [{"distance_m": 12.5}]});
        flip_all(&|p| write_eval(p, &evals(), extra.clone()).unwrap(), &|p| {
            read_eval(p).ok().map(|t| t == (evals(), extra.clone()))
        });
        flip_all(
            &|p| write_train_log(p, &log(), Value::Null).unwrap(),
            &|p| read_train_log(p).ok().map(|t| t == (log(), Value::Null)),
        );
        flip_all(
            &|p| write_traffic(p, &traffic(), Value::Null).unwrap(),
            &|p| read_traffic(p).ok().map(|t| t == (traffic(), Value::Null)),
        );
    }
}
