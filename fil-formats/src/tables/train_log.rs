//! The training log (`train-local`, `train-guide`, `transfer`): one row per epoch; written and read.

use super::*;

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

/// The rules every training-log row obeys (checked by the writer and again by the reader): each
/// loss and MAE is >= 0 or NaN (nothing to measure: no training batch, no validation frame of that
/// kind), never infinite or negative; `wall_s` is finite and >= 0. `Err`: the column and the rule.
fn check_train_log_row(r: &TrainLogRow) -> std::result::Result<(), (&'static str, String)> {
    for (name, v) in [
        ("train_loss", r.train_loss),
        ("val_loss", r.val_loss),
        ("val_mae", r.val_mae),
        ("val_mae_obstacle", r.val_mae_obstacle),
        ("val_mae_turn", r.val_mae_turn),
        ("val_mae_straight", r.val_mae_straight),
    ] {
        if !(v.is_nan() || (v.is_finite() && v >= 0.0)) {
            return Err((name, format!("{v} is neither a finite value >= 0 nor NaN")));
        }
    }
    if !(r.wall_s.is_finite() && r.wall_s >= 0.0) {
        return Err(("wall_s", format!("{} is not a finite value >= 0", r.wall_s)));
    }
    Ok(())
}

/// Writes a training log (columns in the module docs).
pub fn write_train_log(path: &Path, rows: &[TrainLogRow], extra: Value) -> Result<()> {
    for (i, r) in rows.iter().enumerate() {
        check_train_log_row(r).map_err(|(col, d)| {
            FormatError::bad_value(path, format!("row {i}, column {col}"), d)
        })?;
    }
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
    let table = read_table(path, TRAIN_LOG_KIND, &spec_of(&TRAIN_LOG_COLUMNS))?;
    let mut rows = Vec::new();
    for batch in &table.batches {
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
            let row = TrainLogRow {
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
            };
            check_train_log_row(&row).map_err(|(col, d)| {
                FormatError::bad_value(path, format!("row {}, column {col}", rows.len()), d)
            })?;
            rows.push(row);
        }
    }
    let (_, obj) = table.verified(path)?;
    Ok((rows, extra_of(obj, &[])))
}
