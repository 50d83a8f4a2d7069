//! The report's charts as data, for a front end to draw: the error rate by weather of Table 2's
//! controllers, and Fig. 11's training curves (validation MAE against samples seen, standard vs
//! transferred, one chart per sensor).

use super::inputs::TrainLog;
use super::tables::{select, sensor_label};
use crate::stats::failure_rate as rate;
use fil_formats::{EvalRow, Role, Sensor};
use fil_sim::WeatherKind;

/// One named series of (x, y) points.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Points in x order.
    pub points: Vec<(f64, f64)>,
}

/// A line chart, drawn as `{stem}.png` and `{stem}.svg` in the report's folder.
#[derive(Clone, Debug, PartialEq)]
pub struct Chart {
    /// The files' name without the extension.
    pub stem: String,
    /// Title above the chart.
    pub title: String,
    /// The x axis' label.
    pub x_label: String,
    /// The y axis' label.
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
}

impl Chart {
    /// The chart's files, PNG first.
    pub fn files(&self) -> [String; 2] {
        ["png", "svg"].map(|ext| format!("{}.{ext}", self.stem))
    }

    /// The PNG file, the one `report.md` shows.
    pub fn png(&self) -> String {
        format!("{}.png", self.stem)
    }
}

/// Error rate by weather for every controller of Table 2 (x: 0 clear, 1 rain, 2 snow, 3 fog,
/// 4 dust); `None` when no standard or transferred controller drove.
pub fn weather_chart(rows: &[EvalRow]) -> Option<Chart> {
    let mut series = Vec::new();
    for sensor in Sensor::ALL {
        for role in [Role::Standard, Role::Transferred] {
            let points: Vec<(f64, f64)> = WeatherKind::ALL
                .into_iter()
                .enumerate()
                .filter_map(|(i, w)| {
                    let sel = select(rows, role, sensor, Some(w));
                    (!sel.is_empty()).then(|| (i as f64, 100.0 * rate(&sel, None).p))
                })
                .collect();
            if !points.is_empty() {
                series.push(Series {
                    label: format!("{role} {}", sensor_label(sensor)),
                    points,
                });
            }
        }
    }
    (!series.is_empty()).then(|| Chart {
        stem: "error-rate-by-weather".into(),
        title: "Error rate by weather (0 clear, 1 rain, 2 snow, 3 fog, 4 dust)".into(),
        x_label: "weather".into(),
        y_label: "error rate [%]".into(),
        series,
    })
}

/// Fig. 11: validation MAE against samples seen, standard vs transferred, one chart per sensor
/// that has a log of either.
pub fn curves(logs: &[TrainLog]) -> Vec<Chart> {
    let mut charts = Vec::new();
    for sensor in Sensor::ALL {
        let series: Vec<Series> = logs
            .iter()
            .filter(|l| l.doc["sensor"] == sensor.name())
            .filter(|l| {
                matches!(
                    l.doc["role"].as_str().and_then(|r| r.parse().ok()),
                    Some(Role::Standard | Role::Transferred)
                )
            })
            .map(|l| Series {
                label: format!(
                    "{} ({})",
                    l.doc["model"].as_str().unwrap_or("?"),
                    l.doc["role"].as_str().unwrap_or("?")
                ),
                points: l
                    .rows
                    .iter()
                    .map(|r| (r.samples_seen as f64, r.val_mae))
                    .collect(),
            })
            .collect();
        if series.is_empty() {
            continue;
        }
        charts.push(Chart {
            stem: format!("fig11-{}", sensor.name()),
            title: format!(
                "Training process, {} images: standard vs transferred",
                sensor_label(sensor)
            ),
            x_label: "training samples seen".into(),
            y_label: "validation MAE (steering)".into(),
            series,
        });
    }
    charts
}
