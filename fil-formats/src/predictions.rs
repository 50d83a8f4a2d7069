//! Prediction tables: a policy's steering for every frame of a dataset (`fil predict`).
//!
//! **Predictions** (`kind = "predictions"`): `scene_id` Utf8, `episode_index` UInt32,
//! `frame_index` UInt32, `timestamp_ns` UInt64 (the frame's identity, as the dataset stores it),
//! `steering` Float32 (the policy's output, finite and in [-1, 1]: the networks end in `tanh`),
//! `expert_steering` Float32 nullable (the dataset's label where it is labelled, null otherwise).
//! One row per frame, in the dataset's row order. The policies predict steering only, so there is
//! no speed column. The `fil.table` document holds the caller's `extra` (model id, model and
//! dataset hashes) and the content hash, as every table does ([`crate::tables`]).

use std::path::Path;
use std::sync::Arc;

use arrow_array::{ArrayRef, Float32Array, StringArray, UInt32Array, UInt64Array};
use arrow_schema::DataType;
use serde_json::Value;

use crate::error::{FormatError, Result};
use crate::pq::{self, Columns};
use crate::tables::{check_nulls, extra_of, owned, read_table, spec_of, table_json, write_table};

/// The `kind` of a prediction table.
pub const PREDICTIONS_KIND: &str = "predictions";

const PREDICTION_COLUMNS: [(&str, DataType, bool); 6] = [
    ("scene_id", DataType::Utf8, false),
    ("episode_index", DataType::UInt32, false),
    ("frame_index", DataType::UInt32, false),
    ("timestamp_ns", DataType::UInt64, false),
    ("steering", DataType::Float32, false),
    ("expert_steering", DataType::Float32, true),
];

/// One frame's prediction.
#[derive(Clone, Debug, PartialEq)]
pub struct PredictionRow {
    /// The frame's scene id.
    pub scene_id: String,
    /// Its episode.
    pub episode_index: u32,
    /// Its frame within the episode.
    pub frame_index: u32,
    /// Its time stamp, ns.
    pub timestamp_ns: u64,
    /// The policy's steering.
    pub steering: f32,
    /// The dataset's steering label, where it has one.
    pub expert_steering: Option<f32>,
}

/// The rule every row obeys (checked by the writer and again by the reader): both steering values
/// finite and in [-1, 1]. `Err`: the column and the rule broken.
fn check_row(r: &PredictionRow) -> std::result::Result<(), (&'static str, String)> {
    let ok = |v: f32| v.is_finite() && (-1.0..=1.0).contains(&v);
    if !ok(r.steering) {
        return Err((
            "steering",
            format!("steering {} is not a finite value in [-1, 1]", r.steering),
        ));
    }
    if let Some(e) = r.expert_steering.filter(|v| !ok(*v)) {
        return Err((
            "expert_steering",
            format!("steering {e} is not a finite value in [-1, 1]"),
        ));
    }
    Ok(())
}

/// Writes a prediction table (columns in the module docs) atomically.
pub fn write_predictions(path: &Path, rows: &[PredictionRow], extra: Value) -> Result<()> {
    for (i, r) in rows.iter().enumerate() {
        check_row(r).map_err(|(col, d)| {
            FormatError::bad_value(path, format!("row {i}, column {col}"), d)
        })?;
    }
    let cols: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|r| r.scene_id.as_str()),
        )),
        Arc::new(UInt32Array::from_iter_values(
            rows.iter().map(|r| r.episode_index),
        )),
        Arc::new(UInt32Array::from_iter_values(
            rows.iter().map(|r| r.frame_index),
        )),
        Arc::new(UInt64Array::from_iter_values(
            rows.iter().map(|r| r.timestamp_ns),
        )),
        Arc::new(Float32Array::from_iter_values(
            rows.iter().map(|r| r.steering),
        )),
        Arc::new(Float32Array::from(
            rows.iter().map(|r| r.expert_steering).collect::<Vec<_>>(),
        )),
    ];
    let json = table_json(path, PREDICTIONS_KIND, vec![], &extra)?;
    write_table(path, pq::schema(owned(&PREDICTION_COLUMNS)), cols, json)
}

/// Reads and validates a prediction table (its columns, every value, then its content hash);
/// returns its rows and `extra`.
pub fn read_predictions(path: &Path) -> Result<(Vec<PredictionRow>, Value)> {
    let table = read_table(path, PREDICTIONS_KIND, &spec_of(&PREDICTION_COLUMNS))?;
    let mut rows = Vec::new();
    for batch in &table.batches {
        let c = Columns { path, batch };
        check_nulls(&c, &PREDICTION_COLUMNS)?;
        let scene = c.get::<StringArray>("scene_id", "Utf8")?;
        let episode = c.get::<UInt32Array>("episode_index", "UInt32")?;
        let frame = c.get::<UInt32Array>("frame_index", "UInt32")?;
        let ts = c.get::<UInt64Array>("timestamp_ns", "UInt64")?;
        let steering = c.get::<Float32Array>("steering", "Float32")?;
        let expert = c.get::<Float32Array>("expert_steering", "Float32")?;
        for r in 0..batch.num_rows() {
            let row = PredictionRow {
                scene_id: scene.value(r).to_string(),
                episode_index: episode.value(r),
                frame_index: frame.value(r),
                timestamp_ns: ts.value(r),
                steering: steering.value(r),
                expert_steering: (!arrow_array::Array::is_null(expert, r)).then(|| expert.value(r)),
            };
            check_row(&row).map_err(|(col, d)| {
                FormatError::bad_value(path, format!("row {}, column {col}", rows.len()), d)
            })?;
            rows.push(row);
        }
    }
    let (_, obj) = table.verified(path)?;
    Ok((rows, extra_of(obj, &[])))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows() -> Vec<PredictionRow> {
        (0..5u32)
            .map(|i| PredictionRow {
                scene_id: format!("s{i}"),
                episode_index: i / 2,
                frame_index: i,
                timestamp_ns: u64::from(i) * 50_000_000,
                steering: i as f32 * 0.1 - 0.2,
                expert_steering: (i % 2 == 0).then_some(i as f32 * -0.1),
            })
            .collect()
    }

    #[test]
    fn round_trips_with_nulls_and_extra() {
        let dir = crate::testutil::TestDir::new("predictions");
        let path = dir.path().join("p.parquet");
        let extra = serde_json::json!({"model_id": "m"});
        write_predictions(&path, &rows(), extra.clone()).unwrap();
        let (back, e) = read_predictions(&path).unwrap();
        assert_eq!(back, rows());
        assert_eq!(e, extra);
        // Deterministic bytes.
        let first = std::fs::read(&path).unwrap();
        write_predictions(&path, &rows(), extra).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), first);
    }

    #[test]
    fn refuses_steering_outside_the_range_naming_the_row() {
        let dir = crate::testutil::TestDir::new("predictions");
        let path = dir.path().join("p.parquet");
        let mut r = rows();
        r[3].steering = 1.5;
        let err = write_predictions(&path, &r, Value::Null)
            .unwrap_err()
            .to_string();
        assert!(err.contains("row 3") && err.contains("steering"), "{err}");
        assert!(!path.exists());
    }
}
