//! The data-budget ablation (`pipelines/ablation-budget.toml`): Table 2's controllers trained on
//! several amounts of the new robot's data. A row's budget is the `train_rows` its model recorded
//! (the frames of its training data). When Table 2's rows hold two budgets or more, the report shows
//! these sections in place of the pooled Table 2: the error rates against the budget, the transfer
//! gain with the paired test at every budget, the data multiple (how much more data the standard
//! controller needs to match the transferred one at Table 2's budget) and the training curves per
//! budget.

use super::charts::{Chart, Series};
use super::inputs::TrainLog;
use super::tables::{
    in_table2, models_in, p_value, points, select, sensor_label, table2_weathers, weather_columns,
    weather_label,
};
use crate::stats::{compare, failure_rate as rate, Comparison, Pairing};
use fil_formats::{EvalRow, Role, Sensor};
use fil_sim::WeatherKind;
use std::collections::{BTreeMap, BTreeSet};

/// Table 2's budget in the paper pipelines: two 40-second drives, 800 frames. The data multiple is
/// measured against the transferred controller at this budget (at the smallest budget when the
/// rows do not hold it).
pub const TABLE2_FRAMES: u64 = 800;

/// The budgets (frames of training data) of Table 2's controllers among `rows`, ascending; rows of
/// models that record none are not counted.
pub fn budgets(rows: &[EvalRow]) -> Vec<u64> {
    rows.iter()
        .filter(|r| in_table2(r))
        .filter_map(|r| r.train_rows)
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect()
}

/// Whether some sensor's Table 2 controllers were trained on two budgets or more: the ablation.
/// (Each sensor's own dataset may hold a different number of frames: one budget per sensor is
/// Table 2 as before.)
pub fn spans_budgets(rows: &[EvalRow]) -> bool {
    let mut per: BTreeMap<&str, BTreeSet<u64>> = BTreeMap::new();
    for r in rows.iter().filter(|r| in_table2(r)) {
        if let Some(b) = r.train_rows {
            per.entry(r.sensor.as_str()).or_default().insert(b);
        }
    }
    per.values().any(|b| b.len() >= 2)
}

/// The held-out drives of one controller trained on `budget` frames, in `weather` when given.
fn at(
    rows: &[EvalRow],
    role: Role,
    sensor: Sensor,
    budget: u64,
    weather: Option<WeatherKind>,
) -> Vec<&EvalRow> {
    select(rows, role, sensor, weather)
        .into_iter()
        .filter(|r| r.train_rows == Some(budget))
        .collect()
}

/// The budget the data multiple is measured at: [`TABLE2_FRAMES`] when present, else the smallest.
fn reference(budgets: &[u64]) -> Option<u64> {
    budgets
        .contains(&TABLE2_FRAMES)
        .then_some(TABLE2_FRAMES)
        .or_else(|| budgets.first().copied())
}

/// Table 2's layout with a row per sensor, budget and controller.
pub fn budget_table(rows: &[EvalRow]) -> Option<String> {
    if !spans_budgets(rows) {
        return None;
    }
    let budgets = budgets(rows);
    let weathers = table2_weathers(rows);
    let mut s = format!(
        "| Controller | Frames | Models |{} All weathers |\n|---|---|---|{}---|\n",
        weather_columns(&weathers),
        "---|".repeat(weathers.len())
    );
    for sensor in Sensor::ALL {
        for &b in &budgets {
            for (role, who) in [
                (Role::Standard, "Standard"),
                (Role::Transferred, "Transferred"),
            ] {
                let all = at(rows, role, sensor, b, None);
                if all.is_empty() {
                    continue;
                }
                s.push_str(&format!(
                    "| {who} controller for {} images | {b} | {} |",
                    sensor_label(sensor),
                    models_in(&all)
                ));
                for w in &weathers {
                    s.push_str(&format!(
                        " {} |",
                        rate(&at(rows, role, sensor, b, Some(*w)), None).cell()
                    ));
                }
                s.push_str(&format!(" {} |\n", rate(&all, None).cell()));
            }
        }
    }
    Some(s)
}

/// One row of a gain table: the paired comparison of transferred against standard, turned into the
/// gain (standard's failure rate minus transferred's; positive is the paper's claim).
fn gain_row(head: &str, c: &Comparison) -> String {
    let pairs = match &c.pairing {
        Pairing::Unpaired(why) => format!("unpaired: {why}"),
        _ => c.pairs.n().to_string(),
    };
    let test = match &c.pairing {
        Pairing::Unpaired(_) => format!("{} (Fisher)", p_value(c.p)),
        _ => p_value(c.p),
    };
    format!(
        "| {head} | {} | {} | {} | [{}, {}] | {test} | {pairs} | {} |\n",
        c.second.cell(),
        c.first.cell(),
        points(-c.difference),
        points(-c.interval.1),
        points(-c.interval.0),
        c.verdict.label()
    )
}

/// The transfer gain per sensor and budget: the five weathers pooled (`per_weather` false) or one
/// row per weather. Paired challenge by challenge (and by training seed) as Table 2's comparisons.
pub fn gain_table(rows: &[EvalRow], per_weather: bool) -> Option<String> {
    if !spans_budgets(rows) {
        return None;
    }
    let budgets = budgets(rows);
    let scopes: Vec<Option<WeatherKind>> = if per_weather {
        table2_weathers(rows).into_iter().map(Some).collect()
    } else {
        vec![None]
    };
    let mut body = String::new();
    for sensor in Sensor::ALL {
        for &b in &budgets {
            for w in &scopes {
                let c = compare(
                    &at(rows, Role::Transferred, sensor, b, *w),
                    &at(rows, Role::Standard, sensor, b, *w),
                );
                if let Some(c) = c {
                    let weather = w.map_or("all", weather_label);
                    body.push_str(&gain_row(
                        &format!("{} | {b} | {weather}", sensor_label(sensor)),
                        &c,
                    ));
                }
            }
        }
    }
    (!body.is_empty()).then(|| {
        format!(
            "| Sensor | Frames | Weather | Standard | Transferred | Gain (points) | 95% CI (points) | McNemar exact p | Pairs | Verdict |\n|---|---|---|---|---|---|---|---|---|---|\n{body}"
        )
    })
}

/// The budget at which a falling curve of (budget, failure rate) first reaches `target`,
/// interpolated in log budget between the two budgets around the crossing; `Err(largest)` when it
/// never does, `Ok(smallest)` when it starts there.
pub fn crossing(curve: &[(u64, f64)], target: f64) -> Result<f64, u64> {
    let Some(i) = curve.iter().position(|&(_, p)| p <= target) else {
        return Err(curve.last().map_or(0, |&(b, _)| b));
    };
    if i == 0 {
        return Ok(curve[0].0 as f64);
    }
    let ((b0, p0), (b1, p1)) = (curve[i - 1], curve[i]);
    let frac = if p0 > p1 {
        (p0 - target) / (p0 - p1)
    } else {
        1.0
    };
    if frac >= 1.0 {
        return Ok(b1 as f64);
    }
    let (l0, l1) = ((b0 as f64).ln(), (b1 as f64).ln());
    Ok((l0 + frac * (l1 - l0)).exp())
}

/// The data multiple per sensor, five weathers pooled and in normal weather: the transferred
/// controller's failure rate at the reference budget, the budget at which the standard controller
/// first fails as rarely (interpolated in log budget), and that budget over the reference.
pub fn data_multiple(rows: &[EvalRow]) -> Option<String> {
    if !spans_budgets(rows) {
        return None;
    }
    let budgets = budgets(rows);
    let reference = reference(&budgets)?;
    let mut body = String::new();
    for sensor in Sensor::ALL {
        for w in [None, Some(WeatherKind::Clear)] {
            let target = at(rows, Role::Transferred, sensor, reference, w);
            let curve: Vec<(u64, f64)> = budgets
                .iter()
                .filter_map(|&b| {
                    let sel = at(rows, Role::Standard, sensor, b, w);
                    (!sel.is_empty()).then(|| (b, rate(&sel, None).p))
                })
                .collect();
            if target.is_empty() || curve.is_empty() {
                continue;
            }
            let t = rate(&target, None);
            let (reached, multiple) = match crossing(&curve, t.p) {
                Ok(b) if b <= curve[0].0 as f64 => (
                    format!("at the smallest budget, {} frames", curve[0].0),
                    format!("≤ {:.1}×", b / reference as f64),
                ),
                Ok(b) => (
                    format!("{b:.0} frames"),
                    format!("{:.1}×", b / reference as f64),
                ),
                Err(largest) => (
                    format!("not by {largest} frames"),
                    format!("> {:.1}×", largest as f64 / reference as f64),
                ),
            };
            body.push_str(&format!(
                "| {} | {} | {} | {reached} | {multiple} |\n",
                sensor_label(sensor),
                w.map_or("all", weather_label),
                t.cell()
            ));
        }
    }
    (!body.is_empty()).then(|| {
        format!(
            "The standard controller's error rate at each budget against the transferred controller's at \
{reference} frames: the first budget at which the standard one fails as rarely, interpolated in log budget \
between the two budgets around the crossing (error rates are noisy: read it with the table's intervals).\n\n\
| Sensor | Weather | Transferred at {reference} frames | Standard as good | Data multiple |\n|---|---|---|---|---|\n{body}"
        )
    })
}

/// The budget a training log's model was trained on (its document's `train_rows`), for Table 2's
/// controllers.
fn log_budget(l: &TrainLog) -> Option<(Sensor, Role, u64)> {
    let role: Role = l.doc["role"].as_str()?.parse().ok()?;
    if !matches!(role, Role::Standard | Role::Transferred) {
        return None;
    }
    let sensor: Sensor = l.doc["sensor"].as_str()?.parse().ok()?;
    Some((sensor, role, l.doc["train_rows"].as_u64()?))
}

/// Whether the training logs hold some sensor's Table 2 controllers at two budgets or more.
pub fn logs_span_budgets(logs: &[TrainLog]) -> bool {
    let mut per: BTreeMap<Sensor, BTreeSet<u64>> = BTreeMap::new();
    for (sensor, _, b) in logs.iter().filter_map(log_budget) {
        per.entry(sensor).or_default().insert(b);
    }
    per.values().any(|b| b.len() >= 2)
}

/// The mean over training seeds of the first epoch's and the best validation MAE, per sensor,
/// budget and controller: Fig. 11's "lower error starting point" at every budget.
pub fn val_mae_table(logs: &[TrainLog]) -> Option<String> {
    if !logs_span_budgets(logs) {
        return None;
    }
    let mut cells: BTreeMap<(Sensor, u64, bool), Vec<(f64, f64)>> = BTreeMap::new();
    for l in logs {
        let Some((sensor, role, b)) = log_budget(l) else {
            continue;
        };
        let maes: Vec<f64> = l
            .rows
            .iter()
            .map(|r| r.val_mae)
            .filter(|m| m.is_finite())
            .collect();
        let Some(&first) = maes.first() else {
            continue;
        };
        let best = maes.iter().copied().fold(f64::INFINITY, f64::min);
        cells
            .entry((sensor, b, role == Role::Transferred))
            .or_default()
            .push((first, best));
    }
    let mean =
        |v: &[(f64, f64)], f: fn(&(f64, f64)) -> f64| v.iter().map(f).sum::<f64>() / v.len() as f64;
    let mut body = String::new();
    let keys: BTreeSet<(Sensor, u64)> = cells.keys().map(|&(s, b, _)| (s, b)).collect();
    for (s, b) in keys {
        let cell = |transferred: bool| {
            cells
                .get(&(s, b, transferred))
                .map_or("–".to_string(), |v| {
                    format!(
                        "{:.4} / {:.4} ({})",
                        mean(v, |x| x.0),
                        mean(v, |x| x.1),
                        v.len()
                    )
                })
        };
        body.push_str(&format!(
            "| {} | {b} | {} | {} |\n",
            sensor_label(s),
            cell(false),
            cell(true)
        ));
    }
    Some(format!(
        "Validation MAE of the steering, first epoch / best epoch, the mean over training seeds (their \
number in brackets).\n\n| Sensor | Frames | Standard | Transferred |\n|---|---|---|---|\n{body}"
    ))
}

/// Error rate against the budget (on a log2 axis), one line per sensor and controller, in
/// `weather` (all weathers when `None`); `None` with fewer than two budgets.
pub fn budget_chart(rows: &[EvalRow], weather: Option<WeatherKind>) -> Option<Chart> {
    if !spans_budgets(rows) {
        return None;
    }
    let budgets = budgets(rows);
    let mut series = Vec::new();
    for sensor in Sensor::ALL {
        for role in [Role::Standard, Role::Transferred] {
            let points: Vec<(f64, f64)> = budgets
                .iter()
                .filter_map(|&b| {
                    let sel = at(rows, role, sensor, b, weather);
                    (!sel.is_empty()).then(|| ((b as f64).log2(), 100.0 * rate(&sel, None).p))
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
    let (stem, scope) = match weather {
        None => (
            "error-rate-by-budget".to_string(),
            "all weathers".to_string(),
        ),
        Some(w) => (
            format!("error-rate-by-budget-{}", w.name()),
            format!("{} weather", weather_label(w)),
        ),
    };
    (!series.is_empty()).then(|| Chart {
        stem,
        title: format!("Error rate against the new robot's data, {scope}"),
        // Budgets double: a log axis spaces them evenly.
        x_label: format!(
            "log2 of the frames of training data ({})",
            budgets
                .iter()
                .map(|&b| format!("{b} = {:.1}", (b as f64).log2()))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        y_label: "error rate [%]".into(),
        series,
    })
}

/// Fig. 11 at every budget: validation MAE per epoch, standard vs transferred (every training
/// seed), one chart per sensor and budget.
pub fn budget_curves(logs: &[TrainLog]) -> Vec<Chart> {
    let mut groups: BTreeMap<(Sensor, u64), Vec<Series>> = BTreeMap::new();
    for l in logs {
        let Some((sensor, role, b)) = log_budget(l) else {
            continue;
        };
        groups.entry((sensor, b)).or_default().push(Series {
            label: format!("{} ({role})", l.doc["model"].as_str().unwrap_or("?")),
            points: l
                .rows
                .iter()
                .map(|r| (f64::from(r.epoch), r.val_mae))
                .collect(),
        });
    }
    groups
        .into_iter()
        .map(|((sensor, b), series)| Chart {
            stem: format!("fig11-{}-{b}", sensor.name()),
            title: format!(
                "Training process at {b} frames, {} images: standard vs transferred",
                sensor_label(sensor)
            ),
            x_label: "epoch".into(),
            y_label: "validation MAE (steering)".into(),
            series,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::super::testutil::row;
    use super::*;

    /// `n` drives through distinct obstacles of one controller trained on `budget` frames, the
    /// first `failed` of them failed, with training seed 0.
    fn drives(
        role: &str,
        sensor: &str,
        weather: &str,
        budget: u64,
        n: u32,
        failed: u32,
    ) -> Vec<EvalRow> {
        (0..n)
            .map(|i| EvalRow {
                model_id: format!("{role}_{sensor}_b{budget}_s0"),
                challenge_id: i,
                train_rows: Some(budget),
                ..row(role, sensor, weather, "obstacle", i >= failed)
            })
            .collect()
    }

    fn ablation() -> Vec<EvalRow> {
        let mut rows = Vec::new();
        // The standard controller fails 30, 20, 10 of 40 at 400, 800, 1600 frames; the transferred
        // one 10, 4, 2.
        for (b, s, t) in [(400, 30, 10), (800, 20, 4), (1600, 10, 2)] {
            rows.extend(drives("standard", "rgb", "clear", b, 40, s));
            rows.extend(drives("transferred", "rgb", "clear", b, 40, t));
        }
        rows
    }

    #[test]
    fn budgets_come_from_table2s_rows_only() {
        let mut rows = ablation();
        rows.push(EvalRow {
            train_rows: Some(99),
            ..row("guide", "rgb", "clear", "turn", true)
        });
        assert_eq!(budgets(&rows), vec![400, 800, 1600]);
        assert!(budgets(&[row("standard", "rgb", "clear", "turn", true)]).is_empty());
        assert!(budget_table(&drives("standard", "rgb", "clear", 800, 4, 1)).is_none());
        assert!(spans_budgets(&rows));
        // One budget per sensor, each sensor's dataset of its own size: Table 2 as before.
        let mut one_each = drives("standard", "rgb", "clear", 800, 4, 1);
        one_each.extend(drives("transferred", "rgb", "clear", 800, 4, 0));
        one_each.extend(drives("standard", "depth", "clear", 790, 4, 1));
        assert!(!spans_budgets(&one_each));
        assert!(budget_table(&one_each).is_none() && gain_table(&one_each, false).is_none());
    }

    #[test]
    fn the_budget_table_has_a_row_per_budget_and_controller() {
        let t = budget_table(&ablation()).unwrap();
        assert!(
            t.contains("| Standard controller for RGB images | 400 | 1 | 75.0%"),
            "{t}"
        );
        assert!(
            t.contains("| Transferred controller for RGB images | 1600 | 1 | 5.0%"),
            "{t}"
        );
        assert_eq!(t.lines().count(), 2 + 6, "{t}");
    }

    #[test]
    fn the_gain_is_paired_at_every_budget() {
        let t = gain_table(&ablation(), false).unwrap();
        // 800 frames: standard 20/40, transferred 4/40, the 4 among the 20: b = 0, c = 16.
        let line = t
            .lines()
            .find(|l| l.starts_with("| RGB | 800 | all |"))
            .unwrap();
        assert!(line.contains("| 40.0 |"), "{line}");
        assert!(line.contains("holds"), "{line}");
        assert!(
            line.contains(&p_value(crate::stats::mcnemar_exact(0, 16))),
            "{line}"
        );
        let per = gain_table(&ablation(), true).unwrap();
        assert!(per.contains("| RGB | 400 | normal |"), "{per}");
    }

    #[test]
    fn the_crossing_is_interpolated_in_log_budget() {
        let curve = [(400, 0.6), (800, 0.4), (1600, 0.2), (3200, 0.1)];
        // 0.3 lies halfway between 800 and 1600: the geometric mean.
        let b = crossing(&curve, 0.3).unwrap();
        assert!((b - (800.0f64 * 1600.0).sqrt()).abs() < 1e-6, "{b}");
        assert_eq!(crossing(&curve, 0.7), Ok(400.0));
        assert_eq!(crossing(&curve, 0.05), Err(3200));
        // A curve that is flat at the crossing takes the later budget.
        assert_eq!(crossing(&[(400, 0.3), (800, 0.3)], 0.29), Err(800));
        assert_eq!(crossing(&[(400, 0.5), (800, 0.2)], 0.2), Ok(800.0));
    }

    #[test]
    fn the_data_multiple_is_against_table2s_budget() {
        // Transferred at 800: 10 %. Standard: 75, 50, 25 %: never as good by 1600 frames.
        let t = data_multiple(&ablation()).unwrap();
        assert!(t.contains("| RGB | all | 10.0%"), "{t}");
        assert!(t.contains("not by 1600 frames | > 2.0× |"), "{t}");
        // With a standard controller at 3200 frames failing 2 of 40 (5 %): crossing between 1600 and 3200.
        let mut rows = ablation();
        rows.extend(drives("standard", "rgb", "clear", 3200, 40, 2));
        let t = data_multiple(&rows).unwrap();
        let b = crossing(&[(400, 0.75), (800, 0.5), (1600, 0.25), (3200, 0.05)], 0.1).unwrap();
        assert!(
            t.contains(&format!("| {b:.0} frames | {:.1}× |", b / 800.0)),
            "{t}"
        );
    }
}
