//! The paper's two tables and the statistics of their claims: which rows each controller's cell
//! holds (held-out worlds only; Table 1 in clear weather when it drove there), Table 1 (local vs
//! cloud, per challenge kind), Table 2 (standard vs transferred, per weather), the paired
//! comparisons of the claims ("guide" fails less than "private", "transferred" less than
//! "standard") and the spread between training seeds.

use crate::stats::{compare, failure_rate as rate, seed_spread, Comparison, Pairing};
use fil_formats::{EvalRow, Role, Sensor};
use fil_sim::{ChallengeKind, Style, WeatherKind};
use std::collections::BTreeSet;

/// The paper's name of a sensor's images in the tables' rows.
pub fn sensor_label(sensor: Sensor) -> &'static str {
    match sensor {
        Sensor::Rgb => "RGB",
        Sensor::Depth => "depth",
        Sensor::Semantic => "segmentation",
    }
}

/// The kind of a row's weather label (`fog` of `fog:0.7`); `None` for a kind fil does not know.
pub fn weather_kind(label: &str) -> Option<WeatherKind> {
    let kind = label.split(':').next().unwrap_or(label);
    WeatherKind::ALL.into_iter().find(|k| k.name() == kind)
}

/// Whether a row is a drive of a controller of `role`.
pub fn is(r: &EvalRow, role: Role) -> bool {
    r.role == role
}

/// The held-out drives of one controller (rows on its own training worlds are left to the
/// memorisation table: the paper's tables measure new worlds), in `weather` when given.
pub fn select(
    rows: &[EvalRow],
    role: Role,
    sensor: Sensor,
    weather: Option<WeatherKind>,
) -> Vec<&EvalRow> {
    rows.iter()
        .filter(|r| {
            !r.training_world
                && is(r, role)
                && r.sensor == sensor.name()
                && weather.is_none_or(|w| weather_kind(&r.weather) == Some(w))
        })
        .collect()
}

/// The rows of one Table 1 controller: its clear-weather drives when it has any, else all of them.
pub fn table1_rows(rows: &[EvalRow], role: Role, sensor: Sensor) -> Vec<&EvalRow> {
    let clear = select(rows, role, sensor, Some(WeatherKind::Clear));
    if clear.is_empty() {
        select(rows, role, sensor, None)
    } else {
        clear
    }
}

/// Challenge kinds of Table 1, with the column's name.
pub const KINDS: [(ChallengeKind, &str); 3] = [
    (ChallengeKind::Obstacle, "hit the obstacle"),
    (ChallengeKind::Turn, "miss turns"),
    (ChallengeKind::Straight, "mistakes in straight"),
];

/// Table 1's controllers: the local one, then the cloud one, with the word of their rows.
const TABLE1_ROLES: [(Role, &str); 2] = [(Role::Private, "Local"), (Role::Guide, "Cloud")];

/// Table 2's controllers: the baseline, then the transferred one, with the word of their rows.
const TABLE2_ROLES: [(Role, &str); 2] = [
    (Role::Standard, "Standard"),
    (Role::Transferred, "Transferred"),
];

/// Whether a row is one of Table 2's (a standard or transferred controller's).
pub fn in_table2(r: &EvalRow) -> bool {
    is(r, Role::Standard) || is(r, Role::Transferred)
}

/// The weathers of Table 2 that some standard or transferred controller drove in.
pub fn table2_weathers(rows: &[EvalRow]) -> Vec<WeatherKind> {
    WeatherKind::ALL
        .into_iter()
        .filter(|w| {
            rows.iter()
                .any(|r| weather_kind(&r.weather) == Some(*w) && in_table2(r))
        })
        .collect()
}

/// Table 2's weather columns: " Error rate in normal | Error rate in rain | ...".
pub fn weather_columns(weathers: &[WeatherKind]) -> String {
    weathers
        .iter()
        .map(|w| format!(" Error rate in {} |", weather_label(*w)))
        .collect()
}

/// Table 2's name for a weather ("normal" for clear).
pub fn weather_label(w: WeatherKind) -> &'static str {
    if w == WeatherKind::Clear {
        "normal"
    } else {
        w.name()
    }
}

/// Table 1: local (private) vs cloud (guide) controllers per sensor, in clear weather when present.
pub fn table1(rows: &[EvalRow]) -> Option<String> {
    let has = |role: Role| rows.iter().any(|r| is(r, role));
    if !has(Role::Private) && !has(Role::Guide) {
        return None;
    }
    let mut s = String::from(
        "| Controller | Hit the obstacle | Miss turns | Mistakes in straight |\n|---|---|---|---|\n",
    );
    for sensor in Sensor::ALL {
        for (role, who) in TABLE1_ROLES {
            let sel = table1_rows(rows, role, sensor);
            if sel.is_empty() {
                continue;
            }
            s.push_str(&format!(
                "| {who} controller for {} images |",
                sensor_label(sensor)
            ));
            for (kind, _) in KINDS {
                s.push_str(&format!(" {} |", rate(&sel, Some(kind.name())).cell()));
            }
            s.push('\n');
        }
    }
    Some(s)
}

/// Table 2: standard vs transferred controllers per sensor, error rate by weather.
pub fn table2(rows: &[EvalRow]) -> Option<String> {
    if !rows.iter().any(in_table2) {
        return None;
    }
    let weathers = table2_weathers(rows);
    let mut s = format!(
        "| Controller |{}\n|---|{}\n",
        weather_columns(&weathers),
        "---|".repeat(weathers.len())
    );
    for sensor in Sensor::ALL {
        for (role, who) in TABLE2_ROLES {
            if select(rows, role, sensor, None).is_empty() {
                continue;
            }
            s.push_str(&format!(
                "| {who} controller for {} images |",
                sensor_label(sensor)
            ));
            for w in &weathers {
                s.push_str(&format!(
                    " {} |",
                    rate(&select(rows, role, sensor, Some(*w)), None).cell()
                ));
            }
            s.push('\n');
        }
    }
    Some(s)
}

/// What the columns of a comparison table mean.
pub const COMPARISON_LEGEND: &str = "Each row tests one claim of the paper: the first-named controller fails \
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
pub fn points(x: f64) -> String {
    format!("{:.1}", 100.0 * x)
}

/// A p-value: four decimals, or two significant digits below 0.001.
pub fn p_value(p: f64) -> String {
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
pub fn of_kind<'a>(sel: &[&'a EvalRow], kind: ChallengeKind) -> Vec<&'a EvalRow> {
    sel.iter()
        .copied()
        .filter(|r| r.challenge_kind == kind.name())
        .collect()
}

/// Table 1's claim, per sensor and challenge kind: the cloud controller fails less than the local one.
pub fn table1_comparisons(rows: &[EvalRow]) -> Option<String> {
    let mut out = Vec::new();
    for sensor in Sensor::ALL {
        let (cloud, local) = (
            table1_rows(rows, Role::Guide, sensor),
            table1_rows(rows, Role::Private, sensor),
        );
        for (kind, name) in KINDS {
            if let Some(c) = compare(&of_kind(&cloud, kind), &of_kind(&local, kind)) {
                out.push((
                    format!("cloud < local, {}, {name}", sensor_label(sensor)),
                    c,
                ));
            }
        }
    }
    comparison_table(&out)
}

/// The rows of one world style.
fn in_style<'a>(sel: &[&'a EvalRow], style: &str) -> Vec<&'a EvalRow> {
    sel.iter().copied().filter(|r| r.style == style).collect()
}

/// Table 1's claim per world style of the drives (the challenge kinds pooled), when the drives
/// cover several styles: where the cloud controllers win and where they lose (the paper-scale
/// runs' countryside, no robot's style, is where the median's guides lose). Styles in the
/// simulator's order, then any other name in the rows; paired as [`table1_comparisons`] pairs.
pub fn table1_by_style(rows: &[EvalRow]) -> Option<String> {
    // The styles Table 1's controllers drove (Table 2's neighborhood drives are not a second style).
    let present: BTreeSet<&str> = rows
        .iter()
        .filter(|r| is(r, Role::Guide) || is(r, Role::Private))
        .map(|r| r.style.as_str())
        .collect();
    let mut styles: Vec<&str> = Style::ALL
        .iter()
        .map(|s| s.name())
        .filter(|n| present.contains(n))
        .collect();
    let others: Vec<&str> = present
        .iter()
        .copied()
        .filter(|n| !styles.contains(n))
        .collect();
    styles.extend(others);
    if styles.len() < 2 {
        return None;
    }
    let mut out = Vec::new();
    for sensor in Sensor::ALL {
        let (cloud, local) = (
            table1_rows(rows, Role::Guide, sensor),
            table1_rows(rows, Role::Private, sensor),
        );
        for style in &styles {
            if let Some(c) = compare(&in_style(&cloud, style), &in_style(&local, style)) {
                out.push((
                    format!("cloud < local, {}, {style}", sensor_label(sensor)),
                    c,
                ));
            }
        }
    }
    comparison_table(&out)
}

/// Table 2's claim, per sensor and weather: the transferred controller fails less than the standard one.
pub fn table2_comparisons(rows: &[EvalRow]) -> Option<String> {
    let mut out = Vec::new();
    for sensor in Sensor::ALL {
        for w in table2_weathers(rows) {
            let c = compare(
                &select(rows, Role::Transferred, sensor, Some(w)),
                &select(rows, Role::Standard, sensor, Some(w)),
            );
            if let Some(c) = c {
                out.push((
                    format!(
                        "transferred < standard, {}, {}",
                        sensor_label(sensor),
                        weather_label(w)
                    ),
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
pub fn models_in(sel: &[&EvalRow]) -> usize {
    sel.iter()
        .map(|r| r.model_id.as_str())
        .collect::<BTreeSet<_>>()
        .len()
}

/// Table 1's layout with the min–max of the per-model failure rates, for controllers of several models.
pub fn table1_spread(rows: &[EvalRow]) -> Option<String> {
    let mut body = String::new();
    for sensor in Sensor::ALL {
        for (role, who) in TABLE1_ROLES {
            let sel = table1_rows(rows, role, sensor);
            if models_in(&sel) < 2 {
                continue;
            }
            body.push_str(&format!(
                "| {who} controller for {} images | {} |",
                sensor_label(sensor),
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
pub fn table2_spread(rows: &[EvalRow]) -> Option<String> {
    let weathers = table2_weathers(rows);
    let mut body = String::new();
    for sensor in Sensor::ALL {
        for (role, who) in TABLE2_ROLES {
            let all = select(rows, role, sensor, None);
            if models_in(&all) < 2 {
                continue;
            }
            body.push_str(&format!(
                "| {who} controller for {} images | {} |",
                sensor_label(sensor),
                models_in(&all)
            ));
            for w in &weathers {
                body.push_str(&format!(
                    " {} |",
                    spread_cell(&select(rows, role, sensor, Some(*w)))
                ));
            }
            body.push('\n');
        }
    }
    (!body.is_empty()).then(|| {
        format!(
            "| Controller | Models |{}\n|---|---|{}\n{body}",
            weather_columns(&weathers),
            "---|".repeat(weathers.len())
        )
    })
}

#[cfg(test)]
mod tests {
    use super::super::testutil::row;
    use super::*;

    #[test]
    fn tables_hold_the_papers_layout() {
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
    fn a_weather_label_names_its_kind() {
        assert_eq!(weather_kind("fog:0.7"), Some(WeatherKind::Fog));
        assert_eq!(weather_kind("clear"), Some(WeatherKind::Clear));
        assert_eq!(weather_kind("hail:1"), None);
        assert_eq!(weather_label(WeatherKind::Clear), "normal");
        assert_eq!(weather_label(WeatherKind::Dust), "dust");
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
        let line = |prefix: &str| line_of(&t, prefix);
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

    #[test]
    fn table1_by_style_splits_the_claim_where_the_drives_were() {
        // Town: cloud fails none of 8 challenges, local all 8 (holds). Countryside: cloud fails
        // all 8, local none (reversed). Pooled, the two cancel.
        let mut rows = Vec::new();
        for (style, cloud_passes) in [("town", true), ("countryside", false)] {
            for id in 0..8 {
                let kind = ["turn", "obstacle", "straight", "turn"][id % 4];
                for (role, passed) in [("guide", cloud_passes), ("private", !cloud_passes)] {
                    let mut r = row(role, "depth", "clear", kind, passed);
                    r.style = style.into();
                    r.challenge_id = id as u32;
                    rows.push(r);
                }
            }
        }
        let t = table1_by_style(&rows).unwrap();
        let line = |prefix: &str| line_of(&t, prefix);
        let town = line("| cloud < local, depth, town |");
        let country = line("| cloud < local, depth, countryside |");
        assert!(
            town.contains("| -100.0 |")
                && town.contains("| 0 / 8 | 8 |")
                && town.ends_with("| holds |"),
            "{t}"
        );
        assert!(
            country.contains("| 100.0 |")
                && country.contains("| 8 / 0 | 8 |")
                && country.ends_with("| reversed |"),
            "{t}"
        );
        // The simulator's order: town before countryside; no RGB rows, no RGB lines.
        assert!(t.find("town").unwrap() < t.find("countryside").unwrap());
        assert!(!t.contains("RGB"));
        // One style: nothing to split.
        let mut town_only: Vec<EvalRow> =
            rows.iter().filter(|r| r.style == "town").cloned().collect();
        assert!(table1_by_style(&town_only).is_none());
        // Table 2's drives in another style do not make a second style of Table 1.
        town_only.push(row("transferred", "depth", "fog", "turn", true));
        assert!(table1_by_style(&town_only).is_none());
    }

    /// The table's line starting with `prefix`, or "" when there is none.
    fn line_of<'a>(t: &'a str, prefix: &str) -> &'a str {
        t.lines().find(|l| l.starts_with(prefix)).unwrap_or("")
    }

    fn compare_turns(rows: &[EvalRow]) -> Comparison {
        let of = |role| of_kind(&table1_rows(rows, role, Sensor::Rgb), ChallengeKind::Turn);
        compare(&of(Role::Guide), &of(Role::Private)).unwrap()
    }
}
