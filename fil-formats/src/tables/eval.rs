//! The evaluation table (`fil evaluate`): one row per challenge driven; written and read.

use super::*;

pub(super) const EVAL_COLUMNS: [(&str, DataType, bool); 12] = [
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
pub(super) const EVAL_TRAINING_WORLD: (&str, DataType, bool) =
    ("training_world", DataType::Boolean, false);
/// The second added column: what stood in the lane of an obstacle challenge (optional on read).
pub(super) const EVAL_OBSTACLE_KIND: (&str, DataType, bool) =
    ("obstacle_kind", DataType::Utf8, true);
/// The third: how many frames the model's training data held (optional on read).
pub(super) const EVAL_TRAIN_ROWS: (&str, DataType, bool) = ("train_rows", DataType::UInt64, true);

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
    columns.extend(owned(&[
        EVAL_TRAINING_WORLD,
        EVAL_OBSTACLE_KIND,
        EVAL_TRAIN_ROWS,
    ]));
    write_table(path, pq::schema(columns), eval_arrays(rows), json)
}

/// The arrays of an evaluation table, in column order ([`EVAL_COLUMNS`], then `training_world`,
/// `obstacle_kind` and `train_rows`).
pub(super) fn eval_arrays(rows: &[EvalRow]) -> Vec<ArrayRef> {
    let s = |f: fn(&EvalRow) -> &str| -> ArrayRef {
        Arc::new(StringArray::from_iter_values(rows.iter().map(f)))
    };
    vec![
        s(|r| &r.model_id),
        s(|r| &r.sensor),
        s(|r| r.role.name()),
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
        Arc::new(UInt64Array::from(
            rows.iter().map(|r| r.train_rows).collect::<Vec<_>>(),
        )),
    ]
}

/// Reads and validates an evaluation table; returns its rows and `extra`.
pub fn read_eval(path: &Path) -> Result<(Vec<EvalRow>, Value)> {
    let table = read_table(path, EVAL_KIND, &spec_of(&EVAL_COLUMNS))?;
    let mut rows = Vec::new();
    for batch in &table.batches {
        let c = Columns { path, batch };
        check_nulls(&c, &EVAL_COLUMNS)?;
        let training_world = c.optional::<BooleanArray>(&EVAL_TRAINING_WORLD, "Boolean")?;
        let obstacle_kind = c.optional::<StringArray>(&EVAL_OBSTACLE_KIND, "Utf8")?;
        let train_rows = c.optional::<UInt64Array>(&EVAL_TRAIN_ROWS, "UInt64")?;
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
            let role: Role = role.value(r).parse().map_err(|e: ParseRoleError| {
                FormatError::bad_value(path, format!("row {}, column role", rows.len()), e)
            })?;
            rows.push(EvalRow {
                model_id: model.value(r).to_string(),
                sensor: sensor.value(r).to_string(),
                role,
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
                train_rows: train_rows
                    .filter(|a| !arrow_array::Array::is_null(*a, r))
                    .map(|a| a.value(r)),
            });
        }
    }
    let (_, obj) = table.verified(path)?;
    Ok((rows, extra_of(obj, &[])))
}
