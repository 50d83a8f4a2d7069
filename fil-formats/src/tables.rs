//! Small Parquet tables: fusion labels, evaluation results, training logs, exchange traffic.
//!
//! Each file is ZSTD-compressed and carries the key/value metadata key [`TABLE_METADATA_KEY`]
//! holding canonical JSON `{"kind": ..., "schema_version": 1, ...}` plus the caller's `extra`
//! fields merged at the top level (an object; keys `kind` and `schema_version`, and for fusion
//! tables `model_ids` and `method`, are reserved).
//!
//! **Fusion** (`kind = "fusion"`): `scene_id` Utf8, then one `pred.<model_id>` Float32 (nullable)
//! per model in `model_ids` order, `label` Float32 nullable (the fused label), `spread` Float32
//! nullable (disagreement between models), `n_models` UInt32 (predictions that were present),
//! `method` Utf8 (fusion rule, e.g. `median`).
//!
//! **Evaluation** (`kind = "eval"`): `model_id`, `sensor`, `role`, `style` Utf8, `seed` UInt64,
//! `weather` Utf8, `lap` UInt32, `challenge_kind` Utf8, `challenge_id` UInt32, `passed` Boolean,
//! `failure_reason` Utf8 nullable, `distance_m` Float64, `training_world` Boolean (the drive's style
//! and world seed are among the worlds the model was trained on; tables written before this column
//! existed read as `false`), `obstacle_kind` Utf8 nullable (`car`, `pedestrian`, `cones` or
//! `barrier` for obstacle challenges, null otherwise and in tables that predate the column). One row
//! per (model, world, weather, lap, challenge).
//!
//! **Training log** (`kind = "train-log"`): `epoch` UInt32, `step` UInt64, `samples_seen` UInt64,
//! `train_loss`, `val_loss`, `val_mae`, `val_mae_obstacle`, `val_mae_turn`, `val_mae_straight`,
//! `wall_s` Float64 (a per-kind MAE is NaN when the validation split has no frame of that challenge
//! kind). `wall_s` is a measurement, so it is the one column that differs between otherwise
//! identical runs.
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
    ArrayRef, BooleanArray, Float32Array, Float64Array, RecordBatch, StringArray, UInt32Array,
    UInt64Array,
};
use arrow_schema::{DataType, Schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::file::metadata::KeyValue;
use serde_json::{Map, Value};

use crate::atomic::write_atomic;
use crate::error::{FormatError, Result};
use crate::json::to_canonical_string;
use crate::pq::{self, Columns};

/// Parquet key/value metadata key of every table.
pub const TABLE_METADATA_KEY: &str = "fil.table";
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
    /// Its role.
    pub role: String,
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

fn table_json(path: &Path, kind: &str, fixed: Vec<(&str, Value)>, extra: &Value) -> Result<String> {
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
                if map.contains_key(k) {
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
    to_canonical_string(&Value::Object(map)).map_err(|e| FormatError::invalid(path, e))
}

fn write_table(
    path: &Path,
    schema: Arc<Schema>,
    cols: Vec<ArrayRef>,
    meta_json: String,
) -> Result<()> {
    let batch = RecordBatch::try_new(schema.clone(), cols).map_err(|e| pq::arrow_err(path, e))?;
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

/// Reads a table of `kind`: checks the metadata, the columns `(name, type)` and returns the batches
/// and the table JSON object.
fn read_table(
    path: &Path,
    kind: &str,
    columns: &[(String, DataType)],
) -> Result<(Vec<RecordBatch>, Map<String, Value>)> {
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
    Ok((batches, obj))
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

fn extra_of(mut obj: Map<String, Value>, reserved: &[&str]) -> Value {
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

fn fusion_columns(model_ids: &[String]) -> Vec<(String, DataType, bool)> {
    let mut cols = vec![("scene_id".to_string(), DataType::Utf8, false)];
    for id in model_ids {
        cols.push((format!("pred.{id}"), DataType::Float32, true));
    }
    cols.push(("label".into(), DataType::Float32, true));
    cols.push(("spread".into(), DataType::Float32, true));
    cols.push(("n_models".into(), DataType::UInt32, false));
    cols.push(("method".into(), DataType::Utf8, false));
    cols
}

/// The rules every fusion row obeys (checked by the writer and again by the reader): predictions
/// and label finite, the spread finite and not negative.
fn check_fusion_row(r: &FusionRow) -> std::result::Result<(), (&'static str, String)> {
    for v in r.predictions.iter().flatten() {
        if !v.is_finite() {
            return Err(("pred", format!("prediction {v} is not finite")));
        }
    }
    if let Some(v) = r.fused {
        if !v.is_finite() {
            return Err(("label", format!("label {v} is not finite")));
        }
    }
    if let Some(v) = r.spread {
        if !(v.is_finite() && v >= 0.0) {
            return Err(("spread", format!("spread {v} is not a finite value >= 0")));
        }
    }
    Ok(())
}

/// Writes a fusion table (columns in the module docs).
pub fn write_fusion(path: &Path, t: &FusionTable) -> Result<()> {
    let mut ids = t.model_ids.clone();
    ids.sort();
    if ids.windows(2).any(|w| w[0] == w[1]) {
        return Err(FormatError::invalid(path, "duplicate model id"));
    }
    for (i, r) in t.rows.iter().enumerate() {
        if r.predictions.len() != t.model_ids.len() {
            return Err(FormatError::invalid(
                path,
                format!(
                    "row {i} ({}) has {} predictions for {} models",
                    r.scene_id,
                    r.predictions.len(),
                    t.model_ids.len()
                ),
            ));
        }
        check_fusion_row(r).map_err(|(col, d)| {
            FormatError::bad_value(path, format!("row {i} ({}), column {col}", r.scene_id), d)
        })?;
    }
    let schema = pq::schema(fusion_columns(&t.model_ids));
    let mut cols: Vec<ArrayRef> = vec![Arc::new(StringArray::from_iter_values(
        t.rows.iter().map(|r| r.scene_id.as_str()),
    ))];
    for m in 0..t.model_ids.len() {
        cols.push(Arc::new(Float32Array::from(
            t.rows.iter().map(|r| r.predictions[m]).collect::<Vec<_>>(),
        )));
    }
    cols.push(Arc::new(Float32Array::from(
        t.rows.iter().map(|r| r.fused).collect::<Vec<_>>(),
    )));
    cols.push(Arc::new(Float32Array::from(
        t.rows.iter().map(|r| r.spread).collect::<Vec<_>>(),
    )));
    cols.push(Arc::new(UInt32Array::from_iter_values(
        t.rows.iter().map(|r| r.n_models),
    )));
    cols.push(Arc::new(StringArray::from_iter_values(
        t.rows.iter().map(|_| t.method.as_str()),
    )));
    let json = table_json(
        path,
        FUSION_KIND,
        vec![
            ("model_ids", Value::from(t.model_ids.clone())),
            ("method", Value::from(t.method.clone())),
        ],
        &t.extra,
    )?;
    write_table(path, schema, cols, json)
}

/// Reads and validates a fusion table.
pub fn read_fusion(path: &Path) -> Result<FusionTable> {
    // The model ids come from the metadata, so read it before checking columns.
    let (_, meta) = pq::open(path)?;
    let json = pq::kv_value(&meta, TABLE_METADATA_KEY).ok_or_else(|| FormatError::NoMetadata {
        path: path.to_path_buf(),
    })?;
    let obj = parse_table_json(path, json)?;
    let model_ids: Vec<String> = obj
        .get("model_ids")
        .and_then(|v| serde_json::from_value(v.clone()).ok())
        .ok_or_else(|| FormatError::bad_metadata(path, "fusion table lacks model_ids"))?;
    let method = obj
        .get("method")
        .and_then(Value::as_str)
        .ok_or_else(|| FormatError::bad_metadata(path, "fusion table lacks method"))?
        .to_string();
    let spec: Vec<(String, DataType)> = fusion_columns(&model_ids)
        .into_iter()
        .map(|(n, t, _)| (n, t))
        .collect();
    let (batches, obj) = read_table(path, FUSION_KIND, &spec)?;
    let mut rows = Vec::new();
    for batch in &batches {
        let c = Columns { path, batch };
        c.no_nulls("scene_id")?;
        c.no_nulls("n_models")?;
        let scene = c.get::<StringArray>("scene_id", "Utf8")?;
        let preds = model_ids
            .iter()
            .map(|id| c.get::<Float32Array>(&format!("pred.{id}"), "Float32"))
            .collect::<Result<Vec<_>>>()?;
        let label = c.get::<Float32Array>("label", "Float32")?;
        let spread = c.get::<Float32Array>("spread", "Float32")?;
        let n = c.get::<UInt32Array>("n_models", "UInt32")?;
        let opt =
            |a: &Float32Array, r: usize| (!arrow_array::Array::is_null(a, r)).then(|| a.value(r));
        for r in 0..batch.num_rows() {
            let row = FusionRow {
                scene_id: scene.value(r).to_string(),
                predictions: preds.iter().map(|p| opt(p, r)).collect(),
                fused: opt(label, r),
                spread: opt(spread, r),
                n_models: n.value(r),
            };
            check_fusion_row(&row).map_err(|(col, d)| {
                FormatError::bad_value(
                    path,
                    format!("row {} ({}), column {col}", rows.len(), row.scene_id),
                    d,
                )
            })?;
            rows.push(row);
        }
    }
    Ok(FusionTable {
        model_ids,
        method,
        rows,
        extra: extra_of(obj, &["model_ids", "method"]),
    })
}

const EVAL_COLUMNS: [(&str, DataType, bool); 12] = [
    ("model_id", DataType::Utf8, false),
    ("sensor", DataType::Utf8, false),
    ("role", DataType::Utf8, false),
    ("style", DataType::Utf8, false),
    ("seed", DataType::UInt64, false),
    ("weather", DataType::Utf8, false),
    ("lap", DataType::UInt32, false),
    ("challenge_kind", DataType::Utf8, false),
    ("challenge_id", DataType::UInt32, false),
    ("passed", DataType::Boolean, false),
    ("failure_reason", DataType::Utf8, true),
    ("distance_m", DataType::Float64, false),
];

/// The evaluation column added after the first layout: written always, optional on read (older
/// tables lack it, and their rows read as `false`).
const EVAL_TRAINING_WORLD: (&str, DataType, bool) = ("training_world", DataType::Boolean, false);
/// The second added column: what stood in the lane of an obstacle challenge (optional on read).
const EVAL_OBSTACLE_KIND: (&str, DataType, bool) = ("obstacle_kind", DataType::Utf8, true);

fn owned(cols: &[(&str, DataType, bool)]) -> Vec<(String, DataType, bool)> {
    cols.iter()
        .map(|(n, t, b)| (n.to_string(), t.clone(), *b))
        .collect()
}

fn spec_of(cols: &[(&str, DataType, bool)]) -> Vec<(String, DataType)> {
    cols.iter()
        .map(|(n, t, _)| (n.to_string(), t.clone()))
        .collect()
}

fn check_nulls(c: &Columns<'_>, cols: &[(&str, DataType, bool)]) -> Result<()> {
    for (n, _, nullable) in cols {
        if !nullable {
            c.no_nulls(n)?;
        }
    }
    Ok(())
}

/// Writes an evaluation table (columns in the module docs).
pub fn write_eval(path: &Path, rows: &[EvalRow], extra: Value) -> Result<()> {
    if let Some((i, r)) = rows
        .iter()
        .enumerate()
        .find(|(_, r)| !r.distance_m.is_finite())
    {
        return Err(FormatError::bad_value(
            path,
            format!("row {i}, column distance_m"),
            format!("distance {} is not finite", r.distance_m),
        ));
    }
    let json = table_json(path, EVAL_KIND, vec![], &extra)?;
    let mut columns = owned(&EVAL_COLUMNS);
    columns.extend(owned(&[EVAL_TRAINING_WORLD, EVAL_OBSTACLE_KIND]));
    write_table(path, pq::schema(columns), eval_arrays(rows), json)
}

/// The arrays of an evaluation table, in column order ([`EVAL_COLUMNS`], then `training_world`
/// and `obstacle_kind`).
fn eval_arrays(rows: &[EvalRow]) -> Vec<ArrayRef> {
    let s = |f: fn(&EvalRow) -> &str| -> ArrayRef {
        Arc::new(StringArray::from_iter_values(rows.iter().map(f)))
    };
    vec![
        s(|r| &r.model_id),
        s(|r| &r.sensor),
        s(|r| &r.role),
        s(|r| &r.style),
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.seed))),
        s(|r| &r.weather),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.lap))),
        s(|r| &r.challenge_kind),
        Arc::new(UInt32Array::from_iter_values(
            rows.iter().map(|r| r.challenge_id),
        )),
        Arc::new(BooleanArray::from(
            rows.iter().map(|r| r.passed).collect::<Vec<_>>(),
        )),
        Arc::new(StringArray::from(
            rows.iter()
                .map(|r| r.failure_reason.as_deref())
                .collect::<Vec<_>>(),
        )),
        Arc::new(Float64Array::from_iter_values(
            rows.iter().map(|r| r.distance_m),
        )),
        Arc::new(BooleanArray::from(
            rows.iter().map(|r| r.training_world).collect::<Vec<_>>(),
        )),
        Arc::new(StringArray::from(
            rows.iter()
                .map(|r| r.obstacle_kind.as_deref())
                .collect::<Vec<_>>(),
        )),
    ]
}

/// Reads and validates an evaluation table; returns its rows and `extra`.
pub fn read_eval(path: &Path) -> Result<(Vec<EvalRow>, Value)> {
    let (batches, obj) = read_table(path, EVAL_KIND, &spec_of(&EVAL_COLUMNS))?;
    let (tw_name, tw_type, _) = &EVAL_TRAINING_WORLD;
    let mut rows = Vec::new();
    for batch in &batches {
        let c = Columns { path, batch };
        check_nulls(&c, &EVAL_COLUMNS)?;
        let training_world = match batch.schema().column_with_name(tw_name) {
            Some(_) => {
                pq::require_column(path, &batch.schema(), tw_name, tw_type)?;
                c.no_nulls(tw_name)?;
                Some(c.get::<BooleanArray>(tw_name, "Boolean")?)
            }
            None => None,
        };
        let (ok_name, ok_type, _) = &EVAL_OBSTACLE_KIND;
        let obstacle_kind = match batch.schema().column_with_name(ok_name) {
            Some(_) => {
                pq::require_column(path, &batch.schema(), ok_name, ok_type)?;
                Some(c.get::<StringArray>(ok_name, "Utf8")?)
            }
            None => None,
        };
        let s = |n: &str| c.get::<StringArray>(n, "Utf8");
        let (model, sensor, role, style, weather, kind, reason) = (
            s("model_id")?,
            s("sensor")?,
            s("role")?,
            s("style")?,
            s("weather")?,
            s("challenge_kind")?,
            s("failure_reason")?,
        );
        let seed = c.get::<UInt64Array>("seed", "UInt64")?;
        let lap = c.get::<UInt32Array>("lap", "UInt32")?;
        let cid = c.get::<UInt32Array>("challenge_id", "UInt32")?;
        let passed = c.get::<BooleanArray>("passed", "Boolean")?;
        let dist = c.get::<Float64Array>("distance_m", "Float64")?;
        for r in 0..batch.num_rows() {
            if !dist.value(r).is_finite() {
                return Err(FormatError::bad_value(
                    path,
                    format!("row {}, column distance_m", rows.len()),
                    format!("distance {} is not finite", dist.value(r)),
                ));
            }
            rows.push(EvalRow {
                model_id: model.value(r).to_string(),
                sensor: sensor.value(r).to_string(),
                role: role.value(r).to_string(),
                style: style.value(r).to_string(),
                seed: seed.value(r),
                weather: weather.value(r).to_string(),
                lap: lap.value(r),
                challenge_kind: kind.value(r).to_string(),
                challenge_id: cid.value(r),
                passed: passed.value(r),
                failure_reason: (!arrow_array::Array::is_null(reason, r))
                    .then(|| reason.value(r).to_string()),
                distance_m: dist.value(r),
                training_world: training_world.is_some_and(|a| a.value(r)),
                obstacle_kind: obstacle_kind
                    .filter(|a| !arrow_array::Array::is_null(*a, r))
                    .map(|a| a.value(r).to_string()),
            });
        }
    }
    Ok((rows, extra_of(obj, &[])))
}

const TRAIN_LOG_COLUMNS: [(&str, DataType, bool); 10] = [
    ("epoch", DataType::UInt32, false),
    ("step", DataType::UInt64, false),
    ("samples_seen", DataType::UInt64, false),
    ("train_loss", DataType::Float64, false),
    ("val_loss", DataType::Float64, false),
    ("val_mae", DataType::Float64, false),
    ("val_mae_obstacle", DataType::Float64, false),
    ("val_mae_turn", DataType::Float64, false),
    ("val_mae_straight", DataType::Float64, false),
    ("wall_s", DataType::Float64, false),
];

/// Writes a training log (columns in the module docs).
pub fn write_train_log(path: &Path, rows: &[TrainLogRow], extra: Value) -> Result<()> {
    let f = |g: fn(&TrainLogRow) -> f64| -> ArrayRef {
        Arc::new(Float64Array::from_iter_values(rows.iter().map(g)))
    };
    let cols: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.epoch))),
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.step))),
        Arc::new(UInt64Array::from_iter_values(
            rows.iter().map(|r| r.samples_seen),
        )),
        f(|r| r.train_loss),
        f(|r| r.val_loss),
        f(|r| r.val_mae),
        f(|r| r.val_mae_obstacle),
        f(|r| r.val_mae_turn),
        f(|r| r.val_mae_straight),
        f(|r| r.wall_s),
    ];
    let json = table_json(path, TRAIN_LOG_KIND, vec![], &extra)?;
    write_table(path, pq::schema(owned(&TRAIN_LOG_COLUMNS)), cols, json)
}

/// Reads and validates a training log; returns its rows and `extra`.
pub fn read_train_log(path: &Path) -> Result<(Vec<TrainLogRow>, Value)> {
    let (batches, obj) = read_table(path, TRAIN_LOG_KIND, &spec_of(&TRAIN_LOG_COLUMNS))?;
    let mut rows = Vec::new();
    for batch in &batches {
        let c = Columns { path, batch };
        check_nulls(&c, &TRAIN_LOG_COLUMNS)?;
        let epoch = c.get::<UInt32Array>("epoch", "UInt32")?;
        let step = c.get::<UInt64Array>("step", "UInt64")?;
        let seen = c.get::<UInt64Array>("samples_seen", "UInt64")?;
        let f = |n: &str| c.get::<Float64Array>(n, "Float64");
        let (tl, vl, vm, ws) = (
            f("train_loss")?,
            f("val_loss")?,
            f("val_mae")?,
            f("wall_s")?,
        );
        let (mo, mt, ms) = (
            f("val_mae_obstacle")?,
            f("val_mae_turn")?,
            f("val_mae_straight")?,
        );
        for r in 0..batch.num_rows() {
            rows.push(TrainLogRow {
                epoch: epoch.value(r),
                step: step.value(r),
                samples_seen: seen.value(r),
                train_loss: tl.value(r),
                val_loss: vl.value(r),
                val_mae: vm.value(r),
                val_mae_obstacle: mo.value(r),
                val_mae_turn: mt.value(r),
                val_mae_straight: ms.value(r),
                wall_s: ws.value(r),
            });
        }
    }
    Ok((rows, extra_of(obj, &[])))
}

const TRAFFIC_COLUMNS: [(&str, DataType, bool); 12] = [
    ("run", DataType::UInt32, false),
    ("side", DataType::Utf8, false),
    ("activity", DataType::Utf8, false),
    ("exchange", DataType::Utf8, false),
    ("robot", DataType::Utf8, true),
    ("sensor", DataType::Utf8, true),
    ("generation", DataType::UInt64, true),
    ("round", DataType::UInt64, true),
    ("upload_seq", DataType::UInt64, true),
    ("requests", DataType::UInt64, false),
    ("bytes_up", DataType::UInt64, false),
    ("bytes_down", DataType::UInt64, false),
];

/// The rule every traffic row obeys (checked by the writer and the reader): runs count from 1.
fn check_traffic_row(r: &TrafficRow) -> std::result::Result<(), String> {
    if r.run == 0 {
        return Err("run 0 (runs count from 1)".into());
    }
    Ok(())
}

/// Writes a traffic table (columns in the module docs).
pub fn write_traffic(path: &Path, rows: &[TrafficRow], extra: Value) -> Result<()> {
    for (i, r) in rows.iter().enumerate() {
        check_traffic_row(r)
            .map_err(|d| FormatError::bad_value(path, format!("row {i}, column run"), d))?;
    }
    let s = |f: fn(&TrafficRow) -> &str| -> ArrayRef {
        Arc::new(StringArray::from_iter_values(rows.iter().map(f)))
    };
    let so = |f: fn(&TrafficRow) -> Option<&str>| -> ArrayRef {
        Arc::new(StringArray::from(rows.iter().map(f).collect::<Vec<_>>()))
    };
    let uo = |f: fn(&TrafficRow) -> Option<u64>| -> ArrayRef {
        Arc::new(UInt64Array::from(rows.iter().map(f).collect::<Vec<_>>()))
    };
    let u = |f: fn(&TrafficRow) -> u64| -> ArrayRef {
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(f)))
    };
    let cols: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.run))),
        s(|r| &r.side),
        s(|r| &r.activity),
        s(|r| &r.exchange),
        so(|r| r.robot.as_deref()),
        so(|r| r.sensor.as_deref()),
        uo(|r| r.generation),
        uo(|r| r.round),
        uo(|r| r.upload_seq),
        u(|r| r.requests),
        u(|r| r.bytes_up),
        u(|r| r.bytes_down),
    ];
    let json = table_json(path, TRAFFIC_KIND, vec![], &extra)?;
    write_table(path, pq::schema(owned(&TRAFFIC_COLUMNS)), cols, json)
}

/// Reads and validates a traffic table; returns its rows and `extra`.
pub fn read_traffic(path: &Path) -> Result<(Vec<TrafficRow>, Value)> {
    let (batches, obj) = read_table(path, TRAFFIC_KIND, &spec_of(&TRAFFIC_COLUMNS))?;
    let mut rows = Vec::new();
    for batch in &batches {
        let c = Columns { path, batch };
        check_nulls(&c, &TRAFFIC_COLUMNS)?;
        let run = c.get::<UInt32Array>("run", "UInt32")?;
        let s = |n: &str| c.get::<StringArray>(n, "Utf8");
        let u = |n: &str| c.get::<UInt64Array>(n, "UInt64");
        let (side, activity, exchange, robot, sensor) = (
            s("side")?,
            s("activity")?,
            s("exchange")?,
            s("robot")?,
            s("sensor")?,
        );
        let (generation, round, seq) = (u("generation")?, u("round")?, u("upload_seq")?);
        let (requests, up, down) = (u("requests")?, u("bytes_up")?, u("bytes_down")?);
        let so = |a: &StringArray, r: usize| {
            (!arrow_array::Array::is_null(a, r)).then(|| a.value(r).to_string())
        };
        let uo =
            |a: &UInt64Array, r: usize| (!arrow_array::Array::is_null(a, r)).then(|| a.value(r));
        for r in 0..batch.num_rows() {
            let row = TrafficRow {
                run: run.value(r),
                side: side.value(r).to_string(),
                activity: activity.value(r).to_string(),
                exchange: exchange.value(r).to_string(),
                robot: so(robot, r),
                sensor: so(sensor, r),
                generation: uo(generation, r),
                round: uo(round, r),
                upload_seq: uo(seq, r),
                requests: requests.value(r),
                bytes_up: up.value(r),
                bytes_down: down.value(r),
            };
            check_traffic_row(&row).map_err(|d| {
                FormatError::bad_value(path, format!("row {}, column run", rows.len()), d)
            })?;
            rows.push(row);
        }
    }
    Ok((rows, extra_of(obj, &[])))
}

#[cfg(test)]
mod tests {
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
                role: "guide".into(),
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
        }
        assert_eq!(rows, want);
        // The layout before `obstacle_kind`: kinds read as none, training worlds as written.
        let o = dir.path().join("older.parquet");
        let mut cols = eval_arrays(&evals());
        cols.pop();
        let mut columns = owned(&EVAL_COLUMNS);
        columns.extend(owned(&[EVAL_TRAINING_WORLD]));
        let json = table_json(&o, EVAL_KIND, vec![], &Value::Null).unwrap();
        write_table(&o, pq::schema(columns), cols, json).unwrap();
        let mut want = evals();
        for r in &mut want {
            r.obstacle_kind = None;
        }
        assert_eq!(read_eval(&o).unwrap().0, want);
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
}
