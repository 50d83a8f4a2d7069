//! The diagnostics section: every model's failure rate per world style, its failures per reason
//! the judge gives, its obstacles hit per kind of obstacle, and its pass rates on its own
//! training worlds against held-out worlds of the same styles (memorisation).

use super::tables::points;
use crate::evaluate::obstacle_name;
use crate::stats::{failure_rate as rate, Rate};
use fil_formats::EvalRow;
use fil_sim::{ChallengeKind, ObstacleKind};
use std::collections::{BTreeMap, BTreeSet};

/// Rows grouped by model id (sorted); each table takes the role and sensor of a model's first row.
fn by_model(rows: &[EvalRow]) -> BTreeMap<&str, Vec<&EvalRow>> {
    let mut m: BTreeMap<&str, Vec<&EvalRow>> = BTreeMap::new();
    for r in rows {
        m.entry(&r.model_id).or_default().push(r);
    }
    m
}

/// Failure rate of every model per world style.
pub fn style_table(rows: &[EvalRow]) -> Option<String> {
    if rows.is_empty() {
        return None;
    }
    let styles: BTreeSet<&str> = rows.iter().map(|r| r.style.as_str()).collect();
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
const OBSTACLE_KINDS: [ObstacleKind; 4] = [
    ObstacleKind::Car,
    ObstacleKind::Pedestrian,
    ObstacleKind::Cones,
    ObstacleKind::Barrier,
];

/// Every model's obstacle challenges failed per kind of obstacle (rows that name one).
pub fn obstacle_table(rows: &[EvalRow]) -> Option<String> {
    let named: Vec<EvalRow> = rows
        .iter()
        .filter(|r| r.challenge_kind == ChallengeKind::Obstacle.name() && r.obstacle_kind.is_some())
        .cloned()
        .collect();
    if named.is_empty() {
        return None;
    }
    // The simulator's kinds in their order, then kinds of other builds in name order.
    let known: Vec<String> = OBSTACLE_KINDS.into_iter().map(obstacle_name).collect();
    let mut kinds: Vec<&str> = known.iter().map(String::as_str).collect();
    let extra: BTreeSet<&str> = named
        .iter()
        .filter_map(|r| r.obstacle_kind.as_deref())
        .filter(|k| !known.iter().any(|n| n == k))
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
pub fn reason_table(rows: &[EvalRow]) -> Option<String> {
    if rows.is_empty() {
        return None;
    }
    // Reasons beyond the judge's four (from other builds), then failures that give none.
    let mut reasons: Vec<&str> = REASONS.to_vec();
    let extra: BTreeSet<&str> = rows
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
pub fn memorisation_table(
    rows: &[EvalRow],
    is_training: impl Fn(&EvalRow) -> bool,
) -> Option<String> {
    let mut body = String::new();
    for (model, rs) in by_model(rows) {
        let (train, rest): (Vec<&EvalRow>, Vec<&EvalRow>) =
            rs.iter().copied().partition(|r| is_training(r));
        if train.is_empty() {
            continue;
        }
        let styles: BTreeSet<&str> = train.iter().map(|r| r.style.as_str()).collect();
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

/// The diagnostics section: failure rates per style, failures per reason, obstacles hit per kind,
/// memorisation (rows for which `is_training` holds are drives on the model's own training worlds).
pub fn diagnostics(rows: &[EvalRow], is_training: impl Fn(&EvalRow) -> bool) -> String {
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

#[cfg(test)]
mod tests {
    use super::super::testutil::row;
    use super::*;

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
        let t = memorisation_table(&rows, |r| {
            r.role == fil_formats::Role::Private && r.seed == 1
        })
        .unwrap();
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
        // A kind of another build comes after the simulator's.
        rows[1].obstacle_kind = Some("animal".into());
        assert!(obstacle_table(&rows)
            .unwrap()
            .starts_with("| Model | Role | Sensor | car | cones | animal |"));
        // Tables from before the column name no kind: no table.
        for r in &mut rows {
            r.obstacle_kind = None;
        }
        assert!(obstacle_table(&rows).is_none());
    }
}
