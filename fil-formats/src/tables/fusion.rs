//! The fusion table (`fil fuse-label`): one row per scene, each teacher's prediction, the fused label,
//! the spread and the count of teachers; written and read with their range checks.

use super::*;

pub(super) fn fusion_columns(model_ids: &[String]) -> Vec<(String, DataType, bool)> {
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
/// and label are steering values, finite and in [-1, 1]; the spread (the predictions' range) is
/// finite and in [0, 2]; `n_models` is the number of predictions present.
fn check_fusion_row(r: &FusionRow) -> std::result::Result<(), (&'static str, String)> {
    let steering = |v: f32| v.is_finite() && (-1.0..=1.0).contains(&v);
    for v in r.predictions.iter().flatten() {
        if !steering(*v) {
            return Err((
                "pred",
                format!("prediction {v} is not a finite value in [-1, 1]"),
            ));
        }
    }
    if let Some(v) = r.fused {
        if !steering(v) {
            return Err((
                "label",
                format!("label {v} is not a finite value in [-1, 1]"),
            ));
        }
    }
    if let Some(v) = r.spread {
        if !(v.is_finite() && (0.0..=2.0).contains(&v)) {
            return Err((
                "spread",
                format!("spread {v} is not a finite value in [0, 2]"),
            ));
        }
    }
    let present = r.predictions.iter().flatten().count();
    if r.n_models as usize != present {
        return Err((
            "n_models",
            format!(
                "n_models {} but {present} prediction(s) are present",
                r.n_models
            ),
        ));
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
    let table = read_table(path, FUSION_KIND, &spec)?;
    let mut rows = Vec::new();
    for batch in &table.batches {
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
    let (_, obj) = table.verified(path)?;
    Ok(FusionTable {
        model_ids,
        method,
        rows,
        extra: extra_of(obj, &["model_ids", "method"]),
    })
}
