//! The exchange traffic table (`fil robot`, `fil cloud serve`): requests and bytes per kind of
//! request; written and read.

use super::*;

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
    let table = read_table(path, TRAFFIC_KIND, &spec_of(&TRAFFIC_COLUMNS))?;
    let mut rows = Vec::new();
    for batch in &table.batches {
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
    let (_, obj) = table.verified(path)?;
    Ok((rows, extra_of(obj, &[])))
}
