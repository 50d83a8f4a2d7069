//! `fil report`: the paper's tables and figures from a folder of results.
//!
//! Reads every evaluation table, training log, fusion-quality JSON and traffic table under the input
//! folder and writes `report.md` (Table 1: local vs cloud controllers; Table 2: standard vs
//! transferred controllers by weather; fusion quality; communication with the exchange) plus
//! training-curve charts (Fig. 11) as PNG and SVG.
//!
//! Each table is followed by the statistics of the paper's claims (cloud fails less than local,
//! transferred less than standard): the two controllers drove the same challenges, so their outcomes are
//! paired and compared with McNemar's exact test and Newcombe's paired interval; and, when a controller
//! pools several trained models (training seeds), the spread of the per-model failure rates. Diagnostics
//! follow: failure rates per world style, failures per reason, and pass rates on a model's own training
//! worlds against held-out worlds of the same styles.

use crate::plot::{line_chart, Series};
use crate::progress;
use anyhow::{bail, Context, Result};
use clap::Args;
use fil_formats::{read_eval, read_traffic, read_train_log, EvalRow, TrafficRow, TrainLogRow};
use fil_steps::stats::{
    compare, failure_rate as rate, seed_spread, Comparison, DriveTotals, Pairing, Rate,
};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Arguments of `fil report`.
#[derive(Args, Debug)]
pub struct ReportArgs {
    /// Folders (searched recursively) or files holding results.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Output folder.
    #[arg(short, long)]
    pub output: PathBuf,
}

const WEATHERS: [&str; 5] = ["clear", "rain", "snow", "fog", "dust"];
const SENSORS: [(&str, &str); 3] = [
    ("rgb", "RGB"),
    ("depth", "depth"),
    ("semantic", "segmentation"),
];

#[derive(Default)]
struct Inputs {
    /// Canonical paths already read: a file reached twice (a folder and a file in it, `.` and a
    /// subfolder) is counted once.
    seen: std::collections::BTreeSet<PathBuf>,
    evals: Vec<EvalRow>,
    totals: BTreeMap<(String, String), DriveTotals>,
    logs: Vec<(PathBuf, Vec<TrainLogRow>, serde_json::Value)>,
    quality: Vec<(PathBuf, serde_json::Value)>,
    traffic: Vec<(PathBuf, Vec<TrafficRow>)>,
}

/// Reads one input named on the command line. A file named there must be a results file (an
/// evaluation table, a training log, a traffic table or a `.quality.json`); in a folder, files of
/// other kinds are
/// passed over. Either way, a `.parquet` file that cannot be read is an error naming it.
fn collect(path: &Path, acc: &mut Inputs) -> Result<()> {
    collect_in(path, acc, true)
}

fn collect_in(path: &Path, acc: &mut Inputs, named: bool) -> Result<()> {
    if path.is_dir() {
        let mut entries: Vec<PathBuf> = Vec::new();
        for e in std::fs::read_dir(path).with_context(|| format!("listing {}", path.display()))? {
            entries.push(
                e.with_context(|| format!("listing {}", path.display()))?
                    .path(),
            );
        }
        entries.sort();
        for e in entries {
            collect_in(&e, acc, false)?;
        }
        return Ok(());
    }
    let canonical =
        std::fs::canonicalize(path).with_context(|| format!("resolving {}", path.display()))?;
    if !acc.seen.insert(canonical) {
        return Ok(());
    }
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    if name.ends_with(".quality.json") {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let v: serde_json::Value = serde_json::from_str(&text)
            .with_context(|| format!("{}: not valid JSON", path.display()))?;
        acc.quality.push((path.to_path_buf(), v));
        return Ok(());
    }
    if !name.ends_with(".parquet") {
        if named {
            bail!(
                "{}: not a results file (expected an evaluation table, training log or traffic table, \
.parquet, or a fusion-quality .quality.json)",
                path.display()
            );
        }
        return Ok(());
    }
    let kind = match fil_formats::inspect(path) {
        Ok(i) => i.kind,
        // A Parquet file of some other tool, in a folder: not ours, and not a results file.
        Err(fil_formats::FormatError::NoMetadata { .. }) if !named => {
            progress::log(format!(
                "report: skipping {} (a Parquet file without FIL metadata)",
                path.display()
            ));
            return Ok(());
        }
        Err(e) => {
            return Err(anyhow::Error::new(e))
                .with_context(|| format!("{}: unreadable results input", path.display()))
        }
    };
    match kind.as_str() {
        "eval" => {
            let (rows, extra) =
                read_eval(path).with_context(|| format!("reading {}", path.display()))?;
            for t in extra["totals"].as_array().into_iter().flatten() {
                let key = (
                    t["model_id"].as_str().unwrap_or_default().to_string(),
                    t["weather"].as_str().unwrap_or_default().to_string(),
                );
                let d: DriveTotals =
                    serde_json::from_value(t["totals"].clone()).unwrap_or_default();
                let e = acc.totals.entry(key).or_default();
                e.interventions += d.interventions;
                e.distance_m += d.distance_m;
                e.sim_time_s += d.sim_time_s;
            }
            acc.evals.extend(rows);
        }
        "train-log" => {
            let (rows, extra) =
                read_train_log(path).with_context(|| format!("reading {}", path.display()))?;
            acc.logs.push((path.to_path_buf(), rows, extra));
        }
        "traffic" => {
            let (rows, _) =
                read_traffic(path).with_context(|| format!("reading {}", path.display()))?;
            acc.traffic.push((path.to_path_buf(), rows));
        }
        other if named => bail!(
            "{}: a {other} file, not an evaluation table, training log or traffic table",
            path.display()
        ),
        _ => {}
    }
    Ok(())
}

fn weather_kind(w: &str) -> &str {
    w.split(':').next().unwrap_or(w)
}

/// The held-out drives of one controller (rows on its own training worlds are left to the
/// memorisation table: the paper's tables measure new worlds).
fn select<'a>(
    rows: &'a [EvalRow],
    role: &str,
    sensor: &str,
    weather: Option<&str>,
) -> Vec<&'a EvalRow> {
    rows.iter()
        .filter(|r| {
            !r.training_world
                && r.role == role
                && r.sensor == sensor
                && weather.is_none_or(|w| weather_kind(&r.weather) == w)
        })
        .collect()
}

/// The rows of one Table 1 controller: its clear-weather drives when it has any, else all of them.
fn table1_rows<'a>(rows: &'a [EvalRow], role: &str, sensor: &str) -> Vec<&'a EvalRow> {
    let clear = select(rows, role, sensor, Some("clear"));
    if clear.is_empty() {
        select(rows, role, sensor, None)
    } else {
        clear
    }
}

/// Challenge kinds of Table 1: the value in the rows and the column's name.
const KINDS: [(&str, &str); 3] = [
    ("obstacle", "hit the obstacle"),
    ("turn", "miss turns"),
    ("straight", "mistakes in straight"),
];

/// The weathers of Table 2 that some standard or transferred controller drove in.
fn table2_weathers(rows: &[EvalRow]) -> Vec<&'static str> {
    WEATHERS
        .iter()
        .copied()
        .filter(|w| {
            rows.iter().any(|r| {
                weather_kind(&r.weather) == *w && (r.role == "standard" || r.role == "transferred")
            })
        })
        .collect()
}

/// Table 2's name for a weather ("normal" for clear).
fn weather_label(w: &str) -> &str {
    if w == "clear" {
        "normal"
    } else {
        w
    }
}

/// Table 1: local (private) vs cloud (guide) controllers per sensor, in clear weather when present.
fn table1(rows: &[EvalRow]) -> Option<String> {
    let has = |role: &str| rows.iter().any(|r| r.role == role);
    if !has("private") && !has("guide") {
        return None;
    }
    let mut s = String::from(
        "| Controller | Hit the obstacle | Miss turns | Mistakes in straight |\n|---|---|---|---|\n",
    );
    for (sensor, label) in SENSORS {
        for (role, who) in [("private", "Local"), ("guide", "Cloud")] {
            let sel = table1_rows(rows, role, sensor);
            if sel.is_empty() {
                continue;
            }
            s.push_str(&format!(
                "| {who} controller for {label} images | {} | {} | {} |\n",
                rate(&sel, Some("obstacle")).cell(),
                rate(&sel, Some("turn")).cell(),
                rate(&sel, Some("straight")).cell()
            ));
        }
    }
    Some(s)
}

/// Table 2: standard vs transferred controllers per sensor, error rate by weather.
fn table2(rows: &[EvalRow]) -> Option<String> {
    if !rows
        .iter()
        .any(|r| r.role == "transferred" || r.role == "standard")
    {
        return None;
    }
    let weathers = table2_weathers(rows);
    let mut s = String::from("| Controller |");
    for w in &weathers {
        s.push_str(&format!(" Error rate in {} |", weather_label(w)));
    }
    s.push_str(&format!("\n|---|{}\n", "---|".repeat(weathers.len())));
    for (sensor, label) in SENSORS {
        for (role, who) in [("standard", "Standard"), ("transferred", "Transferred")] {
            if select(rows, role, sensor, None).is_empty() {
                continue;
            }
            s.push_str(&format!("| {who} controller for {label} images |"));
            for w in &weathers {
                s.push_str(&format!(
                    " {} |",
                    rate(&select(rows, role, sensor, Some(w)), None).cell()
                ));
            }
            s.push('\n');
        }
    }
    Some(s)
}

/// What the columns of a comparison table mean.
const COMPARISON_LEGEND: &str = "Each row tests one claim of the paper: the first-named controller fails \
less often. *Difference* is its failure rate minus the other's, in percentage points (negative is the \
claimed direction), over the challenges both drove: the same style, world seed, weather, lap and \
challenge (several models of one controller, i.e. training seeds, are matched by the `_sN` suffix of \
their ids). *95% CI* is Newcombe's hybrid score interval for paired proportions (method 10, with the \
phi correlation of the pairs). *Wilson intervals separate* says whether the two controllers' 95% \
Wilson intervals are disjoint. *McNemar exact p* is the two-sided binomial test on the discordant pairs \
b (only the first-named failed) and c (only the other failed). *Verdict*: holds (negative difference, \
p < 0.05), reversed (positive difference, p < 0.05), not shown otherwise. A row marked unpaired could \
not be matched challenge by challenge: it uses all rows of both controllers, Fisher's exact test and \
Newcombe's interval for independent proportions.\n\n";

/// "-12.3" (percentage points, one decimal).
fn points(x: f64) -> String {
    format!("{:.1}", 100.0 * x)
}

/// A p-value: four decimals, or two significant digits below 0.001.
fn p_value(p: f64) -> String {
    if p >= 1e-3 {
        format!("{p:.4}")
    } else {
        format!("{p:.1e}")
    }
}

/// One row of a comparison table.
fn comparison_row(direction: &str, c: &Comparison) -> String {
    let (test, discordant, pairs) = match &c.pairing {
        Pairing::Unpaired(why) => (
            format!("{} (Fisher, unpaired)", p_value(c.p)),
            "–".to_string(),
            format!("unpaired: {why} ({} + {} rows)", c.first.n, c.second.n),
        ),
        how => {
            let mut pairs = c.pairs.n().to_string();
            if *how == Pairing::ByChallengeAndSeed {
                pairs.push_str(" (by seed suffix)");
            }
            if c.unmatched > 0 {
                pairs.push_str(&format!(", {} unmatched rows left out", c.unmatched));
            }
            (
                p_value(c.p),
                format!("{} / {}", c.pairs.first_only, c.pairs.second_only),
                pairs,
            )
        }
    };
    format!(
        "| {direction} | {} | [{}, {}] | {} | {test} | {discordant} | {pairs} | {} |\n",
        points(c.difference),
        points(c.interval.0),
        points(c.interval.1),
        if c.separate { "yes" } else { "no" },
        c.verdict.label()
    )
}

/// A comparison table from (direction, comparison) rows; `None` when there is none.
fn comparison_table(rows: &[(String, Comparison)]) -> Option<String> {
    if rows.is_empty() {
        return None;
    }
    let mut s = String::from(
        "| Direction | Difference (points) | 95% CI (points) | Wilson intervals separate | McNemar exact p | Discordant b / c | Pairs | Verdict |\n|---|---|---|---|---|---|---|---|\n",
    );
    for (direction, c) in rows {
        s.push_str(&comparison_row(direction, c));
    }
    Some(s)
}

/// The rows of one challenge kind.
fn of_kind<'a>(sel: &[&'a EvalRow], kind: &str) -> Vec<&'a EvalRow> {
    sel.iter()
        .copied()
        .filter(|r| r.challenge_kind == kind)
        .collect()
}

/// Table 1's claim, per sensor and challenge kind: the cloud controller fails less than the local one.
fn table1_comparisons(rows: &[EvalRow]) -> Option<String> {
    let mut out = Vec::new();
    for (sensor, label) in SENSORS {
        let (cloud, local) = (
            table1_rows(rows, "guide", sensor),
            table1_rows(rows, "private", sensor),
        );
        for (kind, name) in KINDS {
            if let Some(c) = compare(&of_kind(&cloud, kind), &of_kind(&local, kind)) {
                out.push((format!("cloud < local, {label}, {name}"), c));
            }
        }
    }
    comparison_table(&out)
}

/// Table 2's claim, per sensor and weather: the transferred controller fails less than the standard one.
fn table2_comparisons(rows: &[EvalRow]) -> Option<String> {
    let mut out = Vec::new();
    for (sensor, label) in SENSORS {
        for w in table2_weathers(rows) {
            let c = compare(
                &select(rows, "transferred", sensor, Some(w)),
                &select(rows, "standard", sensor, Some(w)),
            );
            if let Some(c) = c {
                out.push((
                    format!("transferred < standard, {label}, {}", weather_label(w)),
                    c,
                ));
            }
        }
    }
    comparison_table(&out)
}

/// "31.6–45.9%": the lowest and highest per-model failure rate of a cell, "–" with fewer than two models.
fn spread_cell(sel: &[&EvalRow]) -> String {
    match seed_spread(sel) {
        Some((lo, hi, _)) => format!("{:.1}–{:.1}%", 100.0 * lo, 100.0 * hi),
        None => "–".to_string(),
    }
}

/// Number of distinct models among rows.
fn models_in(sel: &[&EvalRow]) -> usize {
    sel.iter()
        .map(|r| r.model_id.as_str())
        .collect::<std::collections::BTreeSet<_>>()
        .len()
}

/// Table 1's layout with the min–max of the per-model failure rates, for controllers of several models.
fn table1_spread(rows: &[EvalRow]) -> Option<String> {
    let mut body = String::new();
    for (sensor, label) in SENSORS {
        for (role, who) in [("private", "Local"), ("guide", "Cloud")] {
            let sel = table1_rows(rows, role, sensor);
            if models_in(&sel) < 2 {
                continue;
            }
            body.push_str(&format!(
                "| {who} controller for {label} images | {} |",
                models_in(&sel)
            ));
            for (kind, _) in KINDS {
                body.push_str(&format!(" {} |", spread_cell(&of_kind(&sel, kind))));
            }
            body.push('\n');
        }
    }
    (!body.is_empty()).then(|| {
        format!(
            "| Controller | Models | Hit the obstacle | Miss turns | Mistakes in straight |\n|---|---|---|---|---|\n{body}"
        )
    })
}

/// Table 2's layout with the min–max of the per-model error rates, for controllers of several models.
fn table2_spread(rows: &[EvalRow]) -> Option<String> {
    let weathers = table2_weathers(rows);
    let mut body = String::new();
    for (sensor, label) in SENSORS {
        for (role, who) in [("standard", "Standard"), ("transferred", "Transferred")] {
            let all = select(rows, role, sensor, None);
            if models_in(&all) < 2 {
                continue;
            }
            body.push_str(&format!(
                "| {who} controller for {label} images | {} |",
                models_in(&all)
            ));
            for w in &weathers {
                body.push_str(&format!(
                    " {} |",
                    spread_cell(&select(rows, role, sensor, Some(w)))
                ));
            }
            body.push('\n');
        }
    }
    (!body.is_empty()).then(|| {
        let mut head = String::from("| Controller | Models |");
        for w in &weathers {
            head.push_str(&format!(" Error rate in {} |", weather_label(w)));
        }
        format!("{head}\n|---|---|{}\n{body}", "---|".repeat(weathers.len()))
    })
}

/// Rows grouped by model id (sorted), with the role and sensor of the model's first row.
fn by_model(rows: &[EvalRow]) -> BTreeMap<&str, Vec<&EvalRow>> {
    let mut m: BTreeMap<&str, Vec<&EvalRow>> = BTreeMap::new();
    for r in rows {
        m.entry(&r.model_id).or_default().push(r);
    }
    m
}

/// Failure rate of every model per world style.
fn style_table(rows: &[EvalRow]) -> Option<String> {
    if rows.is_empty() {
        return None;
    }
    let styles: std::collections::BTreeSet<&str> = rows.iter().map(|r| r.style.as_str()).collect();
    let mut s = String::from("| Model | Role | Sensor |");
    for st in &styles {
        s.push_str(&format!(" {st} |"));
    }
    s.push_str(&format!("\n|---|---|---|{}\n", "---|".repeat(styles.len())));
    for (model, rs) in by_model(rows) {
        s.push_str(&format!("| {model} | {} | {} |", rs[0].role, rs[0].sensor));
        for st in &styles {
            let sel: Vec<&EvalRow> = rs.iter().copied().filter(|r| r.style == *st).collect();
            s.push_str(&format!(" {} |", rate(&sel, None).cell()));
        }
        s.push('\n');
    }
    Some(s)
}

/// Obstacle kinds, in the order of the obstacle table.
const OBSTACLE_KINDS: [&str; 4] = ["car", "pedestrian", "cones", "barrier"];

/// Every model's obstacle challenges failed per kind of obstacle (rows that name one).
fn obstacle_table(rows: &[EvalRow]) -> Option<String> {
    let named: Vec<EvalRow> = rows
        .iter()
        .filter(|r| r.challenge_kind == "obstacle" && r.obstacle_kind.is_some())
        .cloned()
        .collect();
    if named.is_empty() {
        return None;
    }
    let mut kinds: Vec<&str> = OBSTACLE_KINDS.to_vec();
    let extra: std::collections::BTreeSet<&str> = named
        .iter()
        .filter_map(|r| r.obstacle_kind.as_deref())
        .filter(|k| !OBSTACLE_KINDS.contains(k))
        .collect();
    kinds.extend(extra);
    kinds.retain(|k| named.iter().any(|r| r.obstacle_kind.as_deref() == Some(*k)));
    let mut s = String::from("| Model | Role | Sensor |");
    for k in &kinds {
        s.push_str(&format!(" {k} |"));
    }
    s.push_str(&format!("\n|---|---|---|{}\n", "---|".repeat(kinds.len())));
    for (model, rs) in by_model(&named) {
        s.push_str(&format!("| {model} | {} | {} |", rs[0].role, rs[0].sensor));
        for k in &kinds {
            let sel: Vec<&EvalRow> = rs
                .iter()
                .copied()
                .filter(|r| r.obstacle_kind.as_deref() == Some(*k))
                .collect();
            s.push_str(&format!(" {} |", rate(&sel, None).cell()));
        }
        s.push('\n');
    }
    Some(s)
}

/// The judge's failure reasons, in the order of the reasons table.
const REASONS: [&str; 4] = ["collision", "off-road", "lane-departure", "timeout"];

/// Failures of every model per reason, as shares of all its challenges.
fn reason_table(rows: &[EvalRow]) -> Option<String> {
    if rows.is_empty() {
        return None;
    }
    // Reasons beyond the judge's four (from other builds), then failures that give none.
    let mut reasons: Vec<&str> = REASONS.to_vec();
    let extra: std::collections::BTreeSet<&str> = rows
        .iter()
        .filter(|r| !r.passed)
        .filter_map(|r| r.failure_reason.as_deref())
        .filter(|x| !REASONS.contains(x))
        .collect();
    reasons.extend(extra);
    let unstated = rows.iter().any(|r| !r.passed && r.failure_reason.is_none());
    let mut s = String::from("| Model | Role | Sensor | Challenges | Failed |");
    for r in &reasons {
        s.push_str(&format!(" {r} |"));
    }
    if unstated {
        s.push_str(" no reason given |");
    }
    let cols = reasons.len() + usize::from(unstated);
    s.push_str(&format!("\n|---|---|---|---|---|{}\n", "---|".repeat(cols)));
    let share = |k: usize, n: usize| format!("{:.1}% ({k})", 100.0 * k as f64 / n as f64);
    for (model, rs) in by_model(rows) {
        let n = rs.len();
        let failed: Vec<&&EvalRow> = rs.iter().filter(|r| !r.passed).collect();
        s.push_str(&format!(
            "| {model} | {} | {} | {n} | {} |",
            rs[0].role,
            rs[0].sensor,
            share(failed.len(), n)
        ));
        for reason in &reasons {
            let k = failed
                .iter()
                .filter(|r| r.failure_reason.as_deref() == Some(*reason))
                .count();
            s.push_str(&format!(" {} |", share(k, n)));
        }
        if unstated {
            let k = failed.iter().filter(|r| r.failure_reason.is_none()).count();
            s.push_str(&format!(" {} |", share(k, n)));
        }
        s.push('\n');
    }
    Some(s)
}

/// Pass rates of every model on its own training worlds (`is_training`) against held-out worlds of the
/// same styles; `None` when no row is a training world.
fn memorisation_table(rows: &[EvalRow], is_training: impl Fn(&EvalRow) -> bool) -> Option<String> {
    let mut body = String::new();
    for (model, rs) in by_model(rows) {
        let (train, rest): (Vec<&EvalRow>, Vec<&EvalRow>) =
            rs.iter().copied().partition(|r| is_training(r));
        if train.is_empty() {
            continue;
        }
        let styles: std::collections::BTreeSet<&str> =
            train.iter().map(|r| r.style.as_str()).collect();
        let held: Vec<&EvalRow> = rest
            .into_iter()
            .filter(|r| styles.contains(r.style.as_str()))
            .collect();
        let pass = |sel: &[&EvalRow]| {
            Rate::new(
                sel.iter().filter(|r| r.passed).count() as u64,
                sel.len() as u64,
            )
        };
        let (t, h) = (pass(&train), pass(&held));
        let gap = if h.n > 0 {
            points(t.p - h.p)
        } else {
            "–".to_string()
        };
        body.push_str(&format!(
            "| {model} | {} | {} | {} | {} | {} | {gap} |\n",
            rs[0].role,
            rs[0].sensor,
            styles.into_iter().collect::<Vec<_>>().join(", "),
            t.cell(),
            h.cell()
        ));
    }
    (!body.is_empty()).then(|| {
        format!(
            "| Model | Role | Sensor | Styles | Pass rate on training worlds | Pass rate on held-out worlds | Gap (points) |\n|---|---|---|---|---|---|---|\n{body}"
        )
    })
}

/// The diagnostics section: failure rates per style, failures per reason, memorisation.
fn diagnostics(rows: &[EvalRow], is_training: impl Fn(&EvalRow) -> bool) -> String {
    let mut md = String::new();
    if let Some(t) = style_table(rows) {
        md.push_str(&format!(
            "## Diagnostics: failure rate by world style\n\nEvery model's failed challenges over all its \
challenges in each world style (all weathers), with 95% Wilson intervals.\n\n{t}\n"
        ));
    }
    if let Some(t) = reason_table(rows) {
        md.push_str(&format!(
            "## Diagnostics: failures by reason\n\nShare of every model's challenges failed for each reason \
the judge gives (the count in brackets); the reasons of a row add up to its failed share.\n\n{t}\n"
        ));
    }
    if let Some(t) = obstacle_table(rows) {
        md.push_str(&format!(
            "## Diagnostics: obstacles hit by kind\n\nEvery model's obstacle challenges failed for each kind of \
obstacle in the lane (all styles and weathers), with 95% Wilson intervals.\n\n{t}\n"
        ));
    }
    if let Some(t) = memorisation_table(rows, is_training) {
        md.push_str(&format!(
            "## Diagnostics: memorisation\n\nPass rates (95% Wilson intervals, passes/challenges) on the worlds \
a model was trained on against held-out worlds of the same styles; the gap is training minus held-out, \
in points. A large positive gap means the model learnt its worlds rather than driving.\n\n{t}\n"
        ));
    }
    md
}

fn quality_tables(q: &[(PathBuf, serde_json::Value)]) -> String {
    let mut s = String::new();
    for (path, v) in q {
        let sources: Vec<&serde_json::Value> =
            v["sources"].as_array().into_iter().flatten().collect();
        let styles: std::collections::BTreeSet<String> = sources
            .iter()
            .filter_map(|r| r["mae_by_style"].as_object())
            .flat_map(|m| m.keys().cloned())
            .collect();
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default();
        s.push_str(&format!(
            "Pseudo-labels of `{name}` (method `{}`) scored against withheld ground truth ({} scenes; MAE per style of scene beside the whole):\n\n| Source | Kind | MAE | RMSE | Scenes |",
            v["method"].as_str().unwrap_or("median"),
            v["scenes_scored"]
        ));
        for st in &styles {
            s.push_str(&format!(" {st} |"));
        }
        s.push_str("\n|---|---|---|---|---|");
        s.push_str(&"---|".repeat(styles.len()));
        s.push('\n');
        for r in &sources {
            s.push_str(&format!(
                "| {} | {} | {:.4} | {:.4} | {} |",
                r["source"].as_str().unwrap_or(""),
                r["kind"].as_str().unwrap_or(""),
                r["mae"].as_f64().unwrap_or(f64::NAN),
                r["rmse"].as_f64().unwrap_or(f64::NAN),
                r["scenes"]
            ));
            for st in &styles {
                s.push_str(
                    &r["mae_by_style"][st.as_str()]
                        .as_f64()
                        .map_or(" - |".to_string(), |x| format!(" {x:.4} |")),
                );
            }
            s.push('\n');
        }
        // The chosen method's weights: each teacher's mean share per style.
        if let (Some(w), Some(teachers)) = (
            v["teacher_weight_by_style"].as_object(),
            v["teachers"].as_array(),
        ) {
            if !w.is_empty() {
                s.push_str(&format!(
                    "\nEach teacher's mean share of the weight under `{}`, per style ({} scenes left out):\n\n| Style |",
                    v["method"].as_str().unwrap_or(""),
                    v["scenes_left_out"]
                ));
                for t in teachers {
                    s.push_str(&format!(" {} |", t.as_str().unwrap_or("")));
                }
                s.push_str("\n|---|");
                s.push_str(&"---|".repeat(teachers.len()));
                s.push('\n');
                for (st, ws) in w {
                    s.push_str(&format!("| {st} |"));
                    for x in ws.as_array().into_iter().flatten() {
                        s.push_str(&format!(" {:.2} |", x.as_f64().unwrap_or(f64::NAN)));
                    }
                    s.push('\n');
                }
            }
        }
        s.push('\n');
    }
    s
}

/// The online section: every published generation a cloud service scored against its withheld
/// labels, per run (the service's working folder), sensor and generation.
fn generations_table(q: &[(PathBuf, serde_json::Value)]) -> Option<String> {
    if q.is_empty() {
        return None;
    }
    let mae_of = |v: &serde_json::Value, kind: &str, source: Option<&str>| {
        v["sources"]
            .as_array()
            .into_iter()
            .flatten()
            .find(|r| r["kind"] == kind && source.is_none_or(|s| r["source"] == s))
            .and_then(|r| r["mae"].as_f64())
            .map_or("-".to_string(), |x| format!("{x:.4}"))
    };
    let mut rows: Vec<(String, String, u64, String)> = q
        .iter()
        .map(|(path, v)| {
            // <run>/<work>/quality/<sensor>-g<N>.quality.json
            let work = path.parent().and_then(Path::parent);
            let run = work
                .map(|w| {
                    w.iter()
                        .rev()
                        .take(2)
                        .collect::<Vec<_>>()
                        .into_iter()
                        .rev()
                        .map(|c| c.to_string_lossy().into_owned())
                        .collect::<Vec<_>>()
                        .join("/")
                })
                .unwrap_or_default();
            let line = format!(
                "| {run} | {} | {} | {} | {} | {} | {} |\n",
                v["sensor"].as_str().unwrap_or(""),
                v["generation"],
                v["uploads"],
                mae_of(v, "fusion", Some("median")),
                mae_of(v, "guide", None),
                mae_of(v, "baseline", None)
            );
            (
                run,
                v["sensor"].as_str().unwrap_or("").to_string(),
                v["generation"].as_u64().unwrap_or(0),
                line,
            )
        })
        .collect();
    rows.sort();
    let mut s = String::from(
        "## Online FIL: guides per generation\n\nEach generation a cloud service published \
(`fil cloud serve --truth`), scored on the cloud's scenes against their withheld labels: the \
median-fused labels it was trained on, the guide's own steering, and predicting the mean label.\n\n\
| Run | Sensor | Generation | Uploads fused | Fused labels MAE | Guide MAE | Predict-the-mean MAE |\n\
|---|---|---|---|---|---|---|\n",
    );
    for (_, _, _, line) in rows {
        s.push_str(&line);
    }
    s.push('\n');
    Some(s)
}

/// Requests and bytes, summed.
#[derive(Clone, Copy, Default)]
struct Sum {
    requests: u64,
    up: u64,
    down: u64,
}

impl Sum {
    fn add(&mut self, r: &TrafficRow) {
        self.requests += r.requests;
        self.up += r.bytes_up;
        self.down += r.bytes_down;
    }

    fn cells(&self) -> String {
        format!("{} | {} | {}", self.requests, self.up, self.down)
    }
}

/// The communication section: traffic with the exchange per robot, per generation and in all,
/// from the traffic tables of `fil robot` and `fil cloud serve` runs.
fn communication(tables: &[(PathBuf, Vec<TrafficRow>)]) -> Option<String> {
    if tables.is_empty() {
        return None;
    }
    let runs: usize = tables
        .iter()
        .map(|(_, r)| {
            r.iter()
                .map(|x| x.run)
                .collect::<std::collections::BTreeSet<_>>()
                .len()
        })
        .sum();
    let mut s = format!(
        "Traffic with the exchange as `fil robot` and `fil cloud serve` counted it ({} traffic \
tables, {runs} runs): requests sent, payload bytes written (up) and read (down). A robot's own rows \
are its uploads and guide fetches; the cloud's rows for a robot are its reviews of that robot's \
uploads; a generation's cloud rows are its publication (guide and manifest), its robot rows the \
robots' fetches of its guide.\n\n",
        tables.len()
    );
    // Tables from several runs (e.g. one exchange per update frequency q: `online-q1/rgb/`,
    // `online-q2/cloud/`) are told apart by the folder above each table's own.
    let folder = |p: &Path| {
        p.parent()
            .and_then(Path::parent)
            .and_then(Path::file_name)
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let folders: std::collections::BTreeSet<String> =
        tables.iter().map(|(p, _)| folder(p)).collect();
    let multi = folders.len() > 1;
    let label = |p: &Path, x: String| {
        if multi {
            format!("{}: {x}", folder(p))
        } else {
            x
        }
    };
    let mut robots: BTreeMap<(String, &str), Sum> = BTreeMap::new();
    let mut generations: BTreeMap<(String, &str), Sum> = BTreeMap::new();
    let mut per_folder: BTreeMap<(String, &str), Sum> = BTreeMap::new();
    let mut totals: BTreeMap<&str, Sum> = BTreeMap::new();
    let mut all = Sum::default();
    for (path, table) in tables {
        for r in table {
            if let Some(robot) = &r.robot {
                robots
                    .entry((label(path, robot.clone()), r.side.as_str()))
                    .or_default()
                    .add(r);
            }
            if let (Some(sensor), Some(g)) = (&r.sensor, r.generation) {
                generations
                    .entry((label(path, format!("{sensor}/{g:04}")), r.side.as_str()))
                    .or_default()
                    .add(r);
            }
            per_folder
                .entry((folder(path), r.side.as_str()))
                .or_default()
                .add(r);
            totals.entry(r.side.as_str()).or_default().add(r);
            all.add(r);
        }
    }
    if !robots.is_empty() {
        s.push_str("| Robot | Side | Requests | Bytes up | Bytes down |\n|---|---|---|---|---|\n");
        for ((robot, side), sum) in &robots {
            s.push_str(&format!("| {robot} | {side} | {} |\n", sum.cells()));
        }
        s.push('\n');
    }
    if !generations.is_empty() {
        s.push_str(
            "| Generation | Side | Requests | Bytes up | Bytes down |\n|---|---|---|---|---|\n",
        );
        for ((g, side), sum) in &generations {
            // Sorted with padded numbers, shown without the padding.
            let shown = g.rsplit_once('/').map_or(g.clone(), |(a, n)| {
                format!("{a}/{}", n.trim_start_matches('0'))
            });
            s.push_str(&format!("| {shown} | {side} | {} |\n", sum.cells()));
        }
        s.push('\n');
    }
    if multi {
        s.push_str("| Run | Side | Requests | Bytes up | Bytes down |\n|---|---|---|---|---|\n");
        for ((f, side), sum) in &per_folder {
            s.push_str(&format!("| {f} | {side} | {} |\n", sum.cells()));
        }
        s.push('\n');
    }
    s.push_str("| Total | Requests | Bytes up | Bytes down |\n|---|---|---|---|\n");
    for (side, sum) in &totals {
        s.push_str(&format!("| {side} | {} |\n", sum.cells()));
    }
    s.push_str(&format!("| all | {} |\n\n", all.cells()));
    Some(s)
}

/// Fig. 11: validation MAE against samples seen, standard vs transferred, one chart per sensor.
fn curves(
    logs: &[(PathBuf, Vec<TrainLogRow>, serde_json::Value)],
    out: &Path,
) -> Result<Vec<String>> {
    let mut made = Vec::new();
    for (sensor, label) in SENSORS {
        let series: Vec<Series> = logs
            .iter()
            .filter(|(_, _, x)| x["sensor"] == sensor)
            .filter(|(_, _, x)| matches!(x["role"].as_str(), Some("standard" | "transferred")))
            .map(|(_, rows, x)| Series {
                label: format!(
                    "{} ({})",
                    x["model"].as_str().unwrap_or("?"),
                    x["role"].as_str().unwrap_or("?")
                ),
                points: rows
                    .iter()
                    .map(|r| (r.samples_seen as f64, r.val_mae))
                    .collect(),
            })
            .collect();
        if series.is_empty() {
            continue;
        }
        for ext in ["png", "svg"] {
            let name = format!("fig11-{sensor}.{ext}");
            line_chart(
                &out.join(&name),
                &format!("Training process, {label} images: standard vs transferred"),
                "training samples seen",
                "validation MAE (steering)",
                &series,
            )?;
            made.push(name);
        }
    }
    Ok(made)
}

/// Error rate by weather for every controller of Table 2 (x: 0 clear, 1 rain, 2 snow, 3 fog, 4 dust).
fn weather_chart(rows: &[EvalRow], out: &Path) -> Result<Vec<String>> {
    let mut series = Vec::new();
    for (sensor, label) in SENSORS {
        for role in ["standard", "transferred"] {
            let points: Vec<(f64, f64)> = WEATHERS
                .iter()
                .enumerate()
                .filter_map(|(i, w)| {
                    let sel = select(rows, role, sensor, Some(w));
                    (!sel.is_empty()).then(|| (i as f64, 100.0 * rate(&sel, None).p))
                })
                .collect();
            if !points.is_empty() {
                series.push(Series {
                    label: format!("{role} {label}"),
                    points,
                });
            }
        }
    }
    if series.is_empty() {
        return Ok(Vec::new());
    }
    let mut made = Vec::new();
    for ext in ["png", "svg"] {
        let name = format!("error-rate-by-weather.{ext}");
        line_chart(
            &out.join(&name),
            "Error rate by weather (0 clear, 1 rain, 2 snow, 3 fog, 4 dust)",
            "weather",
            "error rate [%]",
            &series,
        )?;
        made.push(name);
    }
    Ok(made)
}

/// Runs `fil report`.
pub fn run(a: &ReportArgs) -> Result<()> {
    let mut acc = Inputs::default();
    for p in &a.inputs {
        if !p.exists() {
            bail!("{} does not exist", p.display());
        }
        collect(p, &mut acc)?;
    }
    if acc.evals.is_empty()
        && acc.logs.is_empty()
        && acc.quality.is_empty()
        && acc.traffic.is_empty()
    {
        bail!(
            "no evaluation tables, training logs, fusion-quality files or traffic tables found in \
             the inputs"
        );
    }
    std::fs::create_dir_all(&a.output)
        .with_context(|| format!("creating {}", a.output.display()))?;
    let mut md = String::from("# FIL report\n\n");
    md.push_str(
        "Cells are failure rates with 95% Wilson intervals and the counts they come from.\n\n",
    );
    let mut printed = String::new();
    if let Some(t) = table1(&acc.evals) {
        let block = format!("## Table 1: local policies vs cloud policies\n\n{t}\n");
        md.push_str(&block);
        printed.push_str(&block);
        if let Some(t) = table1_comparisons(&acc.evals) {
            let block = format!(
                "## Paired comparisons for Table 1: cloud vs local\n\n{COMPARISON_LEGEND}{t}\n"
            );
            md.push_str(&block);
            printed.push_str(&block);
        }
        if let Some(t) = table1_spread(&acc.evals) {
            md.push_str(&format!(
                "## Spread between training seeds, Table 1\n\nFor controllers pooled from several models: \
the lowest and highest failure rate of a single model in each cell.\n\n{t}\n"
            ));
        }
    }
    if let Some(t) = table2(&acc.evals) {
        let block =
            format!("## Table 2: standard vs transferred controllers in five weathers\n\n{t}\n");
        md.push_str(&block);
        printed.push_str(&block);
        if let Some(t) = table2_comparisons(&acc.evals) {
            let block = format!(
                "## Paired comparisons for Table 2: transferred vs standard\n\n{COMPARISON_LEGEND}{t}\n"
            );
            md.push_str(&block);
            printed.push_str(&block);
        }
        if let Some(t) = table2_spread(&acc.evals) {
            md.push_str(&format!(
                "## Spread between training seeds, Table 2\n\nFor controllers pooled from several models: \
the lowest and highest error rate of a single model in each cell.\n\n{t}\n"
            ));
        }
    }
    // A cloud service's scores of its published generations (`cloud serve --truth`) get a
    // section of their own; those of `fuse-label --truth` are the fusion section.
    let (online, offline): (Vec<_>, Vec<_>) = acc
        .quality
        .iter()
        .cloned()
        .partition(|(_, v)| v.get("generation").is_some());
    if !offline.is_empty() {
        let block = format!(
            "## Knowledge fusion: quality of the cloud's pseudo-labels\n\n{}",
            quality_tables(&offline)
        );
        md.push_str(&block);
        printed.push_str(&block);
    }
    if let Some(block) = generations_table(&online) {
        md.push_str(&block);
        printed.push_str(&block);
    }
    if !acc.evals.is_empty() {
        let summary = fil_steps::stats::summarise(&acc.evals, &acc.totals);
        md.push_str("## All controllers by weather\n\n```\n");
        md.push_str(&fil_steps::evaluate::summary_table(&summary));
        md.push_str("```\n\n");
        md.push_str(&diagnostics(&acc.evals, |r| r.training_world));
    }
    for c in weather_chart(&acc.evals, &a.output)?
        .iter()
        .filter(|c| c.ends_with(".png"))
    {
        md.push_str(&format!("## Error rate by weather\n\n![{c}]({c})\n\n"));
    }
    if let Some(t) = communication(&acc.traffic) {
        let block = format!("## Communication\n\n{t}");
        md.push_str(&block);
        printed.push_str(&block);
    }
    let charts = curves(&acc.logs, &a.output)?;
    if !charts.is_empty() {
        md.push_str("## Fig. 11: training process, standard vs transferred\n\n");
        for c in charts.iter().filter(|c| c.ends_with(".png")) {
            md.push_str(&format!("![{c}]({c})\n\n"));
        }
    }
    let path = a.output.join("report.md");
    fil_formats::atomic::write_bytes_atomic(&path, md.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    crate::out::print(&printed)?;
    progress::log(format!("report -> {}", path.display()));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(role: &str, sensor: &str, weather: &str, kind: &str, passed: bool) -> EvalRow {
        EvalRow {
            model_id: format!("{role}_{sensor}"),
            sensor: sensor.into(),
            role: role.into(),
            style: "neighborhood".into(),
            seed: 1,
            weather: weather.into(),
            lap: 0,
            challenge_kind: kind.into(),
            challenge_id: 0,
            passed,
            failure_reason: None,
            distance_m: 10.0,
            training_world: false,
            obstacle_kind: (kind == "obstacle").then(|| "cones".into()),
        }
    }

    #[test]
    fn tables_hold_the_paper_layout() {
        let rows = vec![
            row("private", "rgb", "clear", "turn", false),
            row("private", "rgb", "clear", "turn", true),
            row("guide", "rgb", "clear", "turn", true),
            row("standard", "depth", "fog", "obstacle", false),
            row("transferred", "depth", "fog", "obstacle", true),
        ];
        let t1 = table1(&rows).unwrap();
        assert!(
            t1.contains("| Local controller for RGB images | – (0/0) | 50.0%"),
            "{t1}"
        );
        // A drive on the controller's own training world stays out of the table.
        let mut with_train = rows.clone();
        with_train.push(EvalRow {
            training_world: true,
            ..row("private", "rgb", "clear", "turn", false)
        });
        assert_eq!(table1(&with_train).unwrap(), t1);
        assert!(
            t1.contains("| Cloud controller for RGB images | – (0/0) | 0.0%"),
            "{t1}"
        );
        let t2 = table2(&rows).unwrap();
        assert!(t2.contains("Error rate in fog"), "{t2}");
        assert!(
            t2.contains("| Standard controller for depth images | 100.0%"),
            "{t2}"
        );
        assert!(
            t2.contains("| Transferred controller for depth images | 0.0%"),
            "{t2}"
        );
        assert!(table2(&rows[..3]).is_none());
    }

    #[test]
    fn comparisons_pair_the_controllers_and_give_verdicts() {
        // Cloud fails none of 12 turns, local fails 10 of them (b = 0, c = 10): holds. Obstacles: both fail
        // the same two: not shown.
        let mut rows = Vec::new();
        for id in 0..12 {
            let mut c = row("guide", "rgb", "clear", "turn", true);
            let mut l = row("private", "rgb", "clear", "turn", id >= 10);
            c.challenge_id = id;
            l.challenge_id = id;
            rows.extend([c, l]);
        }
        for id in 20..24 {
            for role in ["guide", "private"] {
                let mut r = row(role, "rgb", "clear", "obstacle", id >= 22);
                r.challenge_id = id;
                rows.push(r);
            }
        }
        // Rain drives are not Table 1's: they must not change its comparison.
        let mut wet = row("guide", "rgb", "rain", "turn", false);
        wet.challenge_id = 0;
        rows.push(wet);
        let t = table1_comparisons(&rows).unwrap();
        let line = |prefix: &str| t.lines().find(|l| l.starts_with(prefix)).unwrap_or("");
        assert_eq!(
            line("| cloud < local, RGB, miss turns |"),
            format!(
                "| cloud < local, RGB, miss turns | -83.3 | [{}, {}] | yes | 0.0020 | 0 / 10 | 12 | holds |",
                points(compare_turns(&rows).interval.0),
                points(compare_turns(&rows).interval.1)
            )
        );
        assert!(line("| cloud < local, RGB, hit the obstacle |")
            .ends_with("| 1.0000 | 0 / 0 | 4 | not shown |"));
        assert!(table2_comparisons(&rows).is_none());
        assert!(table1_spread(&rows).is_none());
    }

    fn compare_turns(rows: &[EvalRow]) -> Comparison {
        let of = |role| of_kind(&table1_rows(rows, role, "rgb"), "turn");
        compare(&of("guide"), &of("private")).unwrap()
    }

    #[test]
    fn memorisation_compares_training_and_held_out_worlds_of_the_same_style() {
        let mut rows = Vec::new();
        for i in 0..10 {
            // Seed 1 is a training world (all passed), seed 2 held out (half passed), and the city
            // world is another style (all failed): it must not count as held out.
            for (seed, style, passed) in [
                (1, "neighborhood", true),
                (2, "neighborhood", i < 5),
                (3, "city", false),
            ] {
                let mut r = row("private", "rgb", "clear", "turn", passed);
                (r.seed, r.style, r.challenge_id) = (seed, style.into(), i);
                rows.push(r);
            }
            rows.push(row("guide", "rgb", "clear", "turn", true));
        }
        let t = memorisation_table(&rows, |r| r.role == "private" && r.seed == 1).unwrap();
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 3, "{t}");
        assert_eq!(
            lines[2],
            "| private_rgb | private | rgb | neighborhood | 100.0% [72.2, 100.0] (10/10) | 50.0% [23.7, 76.3] (5/10) | 50.0 |"
        );
        assert!(memorisation_table(&rows, |_| false).is_none());
        let d = diagnostics(&rows, |r| r.seed == 1);
        assert!(d.contains("## Diagnostics: memorisation"), "{d}");
        assert!(!diagnostics(&rows, |_| false).contains("memorisation"));
    }

    #[test]
    fn reasons_table_counts_every_failure_once() {
        let mut rows = vec![
            row("private", "rgb", "clear", "turn", false),
            row("private", "rgb", "clear", "turn", true),
            row("private", "rgb", "clear", "straight", false),
            row("private", "rgb", "clear", "obstacle", false),
        ];
        rows[0].failure_reason = Some("off-road".into());
        rows[2].failure_reason = Some("stalled".into());
        let t = reason_table(&rows).unwrap();
        assert!(t.starts_with(
            "| Model | Role | Sensor | Challenges | Failed | collision | off-road | lane-departure | timeout | stalled | no reason given |"
        ), "{t}");
        assert!(t.contains(
            "| private_rgb | private | rgb | 4 | 75.0% (3) | 0.0% (0) | 25.0% (1) | 0.0% (0) | 0.0% (0) | 25.0% (1) | 25.0% (1) |"
        ), "{t}");
        let st = style_table(&rows).unwrap();
        assert!(
            st.contains("| private_rgb | private | rgb | 75.0% ["),
            "{st}"
        );
    }

    #[test]
    fn obstacle_table_splits_obstacles_by_kind() {
        let mut rows = vec![
            row("private", "rgb", "clear", "obstacle", false),
            row("private", "rgb", "clear", "obstacle", true),
            row("private", "rgb", "clear", "obstacle", true),
            row("private", "rgb", "clear", "turn", false),
        ];
        rows[2].obstacle_kind = Some("car".into());
        let t = obstacle_table(&rows).unwrap();
        // Only the kinds that occur, in the fixed order; turns stay out.
        assert!(
            t.starts_with("| Model | Role | Sensor | car | cones |"),
            "{t}"
        );
        assert!(
            t.contains("| private_rgb | private | rgb | 0.0% [0.0, 79.3] (0/1) | 50.0% ["),
            "{t}"
        );
        // Tables from before the column name no kind: no table.
        for r in &mut rows {
            r.obstacle_kind = None;
        }
        assert!(obstacle_table(&rows).is_none());
    }

    #[test]
    fn communication_sums_per_robot_generation_and_side() {
        let t =
            |side: &str, activity: &str, robot: Option<&str>, g: Option<u64>, n: u64| TrafficRow {
                run: 1,
                side: side.into(),
                activity: activity.into(),
                exchange: "ex".into(),
                robot: robot.map(str::to_string),
                sensor: Some("rgb".into()),
                generation: g,
                round: None,
                upload_seq: None,
                requests: n,
                bytes_up: 10 * n,
                bytes_down: 100 * n,
            };
        let robot = vec![
            t("robot", "upload", Some("a"), None, 1),
            t("robot", "guide", Some("a"), Some(2), 2),
        ];
        let cloud = vec![
            t("cloud", "review", Some("a"), None, 3),
            t("cloud", "publish", None, Some(2), 4),
            t("cloud", "publish", None, Some(10), 5),
            t("cloud", "poll", None, None, 6),
        ];
        let s = communication(&[("r.parquet".into(), robot), ("c.parquet".into(), cloud)]).unwrap();
        for line in [
            "(2 traffic tables, 2 runs)",
            "| a | cloud | 3 | 30 | 300 |",
            "| a | robot | 3 | 30 | 300 |",
            "| rgb/2 | cloud | 4 | 40 | 400 |",
            "| rgb/2 | robot | 2 | 20 | 200 |",
            "| cloud | 18 | 180 | 1800 |",
            "| robot | 3 | 30 | 300 |",
            "| all | 21 | 210 | 2100 |",
        ] {
            assert!(s.contains(line), "no `{line}` in:\n{s}");
        }
        // Generations in numeric order.
        assert!(s.find("rgb/2 | cloud") < s.find("rgb/10 | cloud"), "{s}");
        assert!(communication(&[]).is_none());
    }
}
