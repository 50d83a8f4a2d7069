//! End-to-end tests of `fil report`'s statistics: result tables written with fil-formats' writer, the real
//! binary run on them, and the Markdown checked for the paired comparisons, the spread between training
//! seeds and the diagnostics; and `fil report` on the evaluation results of the shared flow
//! (`common::flow`).

use std::path::Path;

use fil_formats::{write_eval, EvalRow};

/// A fresh scratch folder with an empty `results/` inside.
fn scratch(name: &str) -> crate::common::Scratch {
    let dir = crate::common::scratch(name);
    crate::common::mkdir(&dir, "results");
    dir
}

/// Writes `rows` as the evaluation table `dir/results/{name}`.
fn results(dir: &Path, name: &str, rows: &[EvalRow]) {
    write_eval(&dir.join("results").join(name), rows, serde_json::json!({}))
        .unwrap_or_else(|e| panic!("writing {name}: {e}"));
}

/// Runs `fil report results -o report` in `dir` and returns report.md.
fn report(dir: &Path) -> String {
    crate::common::ok(dir, &["report", "results", "-o", "report"]);
    std::fs::read_to_string(dir.join("report/report.md")).expect("report.md")
}

/// One judged challenge: `fails` decides from the challenge id whether it failed.
#[allow(clippy::too_many_arguments)]
fn row(
    model: &str,
    role: &str,
    sensor: &str,
    weather: &str,
    kind: &str,
    id: u32,
    failed: bool,
    reason: &str,
) -> EvalRow {
    EvalRow {
        model_id: model.into(),
        sensor: sensor.into(),
        role: role.parse().expect("a role"),
        style: "town".into(),
        seed: 100,
        weather: weather.into(),
        lap: 0,
        challenge_kind: kind.into(),
        challenge_id: id,
        passed: !failed,
        failure_reason: failed.then(|| reason.to_string()),
        distance_m: 12.0,
        training_world: false,
        obstacle_kind: None,
        train_rows: None,
    }
}

/// The line of `md` that starts with `prefix` (fails the test when there is none).
fn line<'a>(md: &'a str, prefix: &str) -> &'a str {
    md.lines()
        .find(|l| l.starts_with(prefix))
        .unwrap_or_else(|| panic!("no line starting with {prefix:?} in:\n{md}"))
}

const HEADER: &str = "| Direction | Difference (points) | 95% CI (points) | Wilson intervals separate | McNemar exact p | Discordant b / c | Pairs | Verdict |";

#[test]
fn report_tests_the_papers_claims_on_paired_drives() {
    let dir = scratch("report-paired");
    // Table 1: on 40 obstacles the cloud fails ids 0..3, local ids 0..15 (b = 0, c = 12); on 20 turns both
    // fail the same five. Local rows are written in reverse order: pairing goes by challenge, not position.
    let mut t1 = Vec::new();
    for id in 0..40 {
        t1.push(row(
            "cloud_rgb",
            "guide",
            "rgb",
            "clear",
            "obstacle",
            id,
            id < 3,
            "collision",
        ));
    }
    for id in (0..40).rev() {
        t1.push(row(
            "local_rgb",
            "private",
            "rgb",
            "clear",
            "obstacle",
            id,
            id < 15,
            "collision",
        ));
    }
    for id in 40..60 {
        for (m, role) in [("cloud_rgb", "guide"), ("local_rgb", "private")] {
            t1.push(row(
                m,
                role,
                "rgb",
                "clear",
                "turn",
                id,
                id < 45,
                "off-road",
            ));
        }
    }
    results(&dir, "table1.parquet", &t1);

    // Table 2: two training seeds per controller. In fog the transferred models fail 30 and 20 of 30
    // straights, the standard ones none; in clear weather nobody fails.
    let mut t2 = Vec::new();
    for s in 0..2u32 {
        for id in 0..30 {
            for (role, fails) in [("transferred", id < 30 - 10 * s), ("standard", false)] {
                let model = format!("{role}_depth_s{s}");
                t2.push(row(
                    &model,
                    role,
                    "depth",
                    "fog",
                    "straight",
                    id,
                    fails,
                    "lane-departure",
                ));
                t2.push(row(
                    &model, role, "depth", "clear", "straight", id, false, "",
                ));
            }
        }
    }
    results(&dir, "table2.parquet", &t2);

    let md = report(&dir);
    // The existing tables are still there.
    assert!(
        md.contains("## Table 1: local policies vs cloud policies"),
        "{md}"
    );
    assert!(md.contains("## Table 2: standard vs transferred"), "{md}");

    // Table 1's comparison: Δ = 3/40 − 15/40, paired Newcombe interval, McNemar 2/4096.
    assert!(
        md.contains("## Paired comparisons for Table 1: cloud vs local\n\n"),
        "{md}"
    );
    assert!(md.contains(HEADER), "{md}");
    assert_eq!(
        line(&md, "| cloud < local, RGB, hit the obstacle |"),
        "| cloud < local, RGB, hit the obstacle | -30.0 | [-44.4, -15.6] | yes | 4.9e-4 | 0 / 12 | 40 | holds |"
    );
    let turns = line(&md, "| cloud < local, RGB, miss turns |");
    assert!(
        turns.starts_with("| cloud < local, RGB, miss turns | 0.0 | [")
            && turns.ends_with("| no | 1.0000 | 0 / 0 | 20 | not shown |"),
        "{turns}"
    );
    assert!(
        !md.contains("mistakes in straight |"),
        "no straights were driven:\n{md}"
    );

    // Table 2's comparison: paired by seed suffix, the opposite of the claim.
    let fog = line(&md, "| transferred < standard, depth, fog |");
    assert!(
        fog.starts_with("| transferred < standard, depth, fog | 83.3 | [")
            && fog.ends_with("| yes | 1.8e-15 | 50 / 0 | 60 (by seed suffix) | reversed |"),
        "{fog}"
    );
    let clear = line(&md, "| transferred < standard, depth, normal |");
    assert!(clear.ends_with("| not shown |"), "{clear}");

    // Spread between training seeds: only Table 2 has controllers of several models.
    assert!(
        !md.contains("## Spread between training seeds, Table 1"),
        "{md}"
    );
    assert!(
        md.contains("## Spread between training seeds, Table 2"),
        "{md}"
    );
    assert_eq!(
        line(&md, "| Transferred controller for depth images | 2 |"),
        "| Transferred controller for depth images | 2 | 0.0–0.0% | 66.7–100.0% |"
    );

    // Diagnostics: per style and per reason for every model.
    assert!(
        md.contains("## Diagnostics: failure rate by world style"),
        "{md}"
    );
    assert!(md.contains("| Model | Role | Sensor | town |"), "{md}");
    assert!(md.contains("## Diagnostics: failures by reason"), "{md}");
    assert_eq!(
        line(&md, "| local_rgb | private | rgb | 60 |"),
        "| local_rgb | private | rgb | 60 | 33.3% (20) | 25.0% (15) | 8.3% (5) | 0.0% (0) | 0.0% (0) |"
    );
    assert!(
        md.contains("| transferred_depth_s1 | transferred | depth | 60 | 33.3% (20) | 0.0% (0) | 0.0% (0) | 33.3% (20) | 0.0% (0) |"),
        "{md}"
    );

    // No row marks a training world: no memorisation table.
    assert!(!md.contains("## Diagnostics: memorisation"), "{md}");

    // The same inputs give the same bytes.
    let again = report(&dir);
    assert_eq!(md, again, "the report is not deterministic");
}

#[test]
fn report_says_when_drives_cannot_be_paired() {
    let dir = scratch("report-unpaired");
    // Two local models without seed suffixes drive the same challenges: they cannot be told apart from
    // the cloud's one model, so the comparison falls back to Fisher's test on all rows.
    let mut rows = Vec::new();
    for id in 0..20 {
        rows.push(row(
            "cloud_rgb",
            "guide",
            "rgb",
            "clear",
            "turn",
            id,
            false,
            "",
        ));
        for m in ["local_rgb_a", "local_rgb_b"] {
            rows.push(row(
                m,
                "private",
                "rgb",
                "clear",
                "turn",
                id,
                id < 10,
                "timeout",
            ));
        }
    }
    results(&dir, "t1.parquet", &rows);
    let md = report(&dir);
    let turns = line(&md, "| cloud < local, RGB, miss turns |");
    assert!(
        turns.starts_with("| cloud < local, RGB, miss turns | -50.0 | [")
            && turns.contains("(Fisher, unpaired) | – | unpaired: ")
            && turns.ends_with("(20 + 40 rows) | holds |"),
        "{turns}"
    );
    assert_eq!(
        line(&md, "| Local controller for RGB images | 2 |"),
        "| Local controller for RGB images | 2 | – | 50.0–50.0% | – |"
    );
}

#[test]
fn report_shows_memorisation_when_rows_mark_training_worlds() {
    let dir = scratch("report-memorisation");
    // World seed 7 is local_rgb's training world (all 10 turns passed), seed 8 a held-out world of the
    // same style (4 of 10 passed).
    let mut rows = Vec::new();
    for id in 0..10 {
        for (seed, training, failed) in [(7, true, false), (8, false, id >= 4)] {
            let mut r = row(
                "local_rgb",
                "private",
                "rgb",
                "clear",
                "turn",
                id,
                failed,
                "off-road",
            );
            r.seed = seed;
            r.training_world = training;
            rows.push(r);
        }
    }
    results(&dir, "t1.parquet", &rows);
    let md = report(&dir);
    assert!(md.contains("## Diagnostics: memorisation"), "{md}");
    assert_eq!(
        line(&md, "| local_rgb | private | rgb | town |"),
        "| local_rgb | private | rgb | town | 100.0% [72.2, 100.0] (10/10) | 40.0% [16.8, 68.7] (4/10) | 60.0 |"
    );
}

// ---------------------------------------------------------------------------------------------------------
// On the shared flow's results

#[test]
fn report_without_table1_results_has_no_table1() {
    let d = crate::common::flow::flow();
    let only = crate::common::scratch("e2e-report-table2");
    std::fs::copy(
        d.join("results/table2.parquet"),
        only.join("table2.parquet"),
    )
    .expect("copy");
    crate::common::ok(&only, &["report", "table2.parquet", "-o", "report"]);
    let md = String::from_utf8(crate::common::read(&only.join("report/report.md"))).expect("UTF-8");
    assert!(md.contains("## Table 2"), "{md}");
    assert!(
        !md.contains("## Table 1"),
        "Table 1 without private/guide results:\n{md}"
    );
}

/// `fil report DIR DIR/file` (or `.` and a subfolder) counts each results file once.
#[test]
fn report_counts_each_results_file_once() {
    let d = crate::common::flow::flow();
    let once = crate::common::scratch("e2e-report-once");
    crate::common::ok(
        d,
        &["report", "results", "-o", &once.join("r").to_string_lossy()],
    );
    crate::common::ok(
        d,
        &[
            "report",
            "results",
            "results/table2.parquet",
            "-o",
            &once.join("r2").to_string_lossy(),
        ],
    );
    let a = std::fs::read_to_string(once.join("r/report.md")).expect("report");
    let b = std::fs::read_to_string(once.join("r2/report.md")).expect("report");
    assert_eq!(a, b, "naming a results file twice changed the counts");
}

/// A training log of `model` (role and sensor from its name, `{role}_{sensor}_b{budget}_s0`) with
/// the budget in its document, as `fil transfer` writes it.
fn budget_log(dir: &Path, role: &str, budget: u64, first_mae: f64) {
    let rows: Vec<fil_formats::TrainLogRow> = (0..3)
        .map(|e| fil_formats::TrainLogRow {
            epoch: e + 1,
            step: u64::from(e + 1) * 10,
            samples_seen: u64::from(e + 1) * 320,
            train_loss: 0.1,
            val_loss: 0.05,
            val_mae: first_mae - 0.01 * f64::from(e),
            val_mae_obstacle: 0.2,
            val_mae_turn: 0.1,
            val_mae_straight: 0.05,
            wall_s: 1.0,
        })
        .collect();
    let model = format!("{role}_rgb_b{budget}_s0");
    fil_formats::write_train_log(
        &dir.join(format!("results/{model}.log.parquet")),
        &rows,
        serde_json::json!({"model": model, "role": role, "sensor": "rgb", "train_rows": budget}),
    )
    .expect("train log");
}

#[test]
fn report_shows_table2_by_data_budget() {
    let dir = scratch("report-budget");
    // At 400, 800 and 1600 frames the standard controller fails 30, 20, 10 of 40 obstacles in clear
    // weather, the transferred one 10, 4, 2 (among the standard one's failures).
    let mut rows = Vec::new();
    for (budget, standard, transferred) in [(400u64, 30, 10), (800, 20, 4), (1600, 10, 2)] {
        for (role, failed) in [("standard", standard), ("transferred", transferred)] {
            for id in 0..40 {
                rows.push(EvalRow {
                    style: "neighborhood".into(),
                    train_rows: Some(budget),
                    ..row(
                        &format!("{role}_rgb_b{budget}_s0"),
                        role,
                        "rgb",
                        "clear",
                        "obstacle",
                        id,
                        id < failed,
                        "collision",
                    )
                });
            }
            budget_log(
                &dir,
                role,
                budget,
                if role == "standard" { 0.15 } else { 0.07 },
            );
        }
    }
    results(&dir, "budget.parquet", &rows);
    let md = report(&dir);
    // The pooled Table 2 would mix the budgets: the budget sections stand in its place.
    assert!(!md.contains("## Table 2: standard vs transferred"), "{md}");
    assert!(md.contains("## Table 2 by data budget"), "{md}");
    assert!(
        line(&md, "| Standard controller for RGB images | 800 | 1 |").contains("50.0%"),
        "{md}"
    );
    // The gain at 800 frames: 50 % against 10 %, b = 0, c = 16.
    let gain = line(&md, "| RGB | 800 | all |");
    assert!(
        gain.contains("| 40.0 |") && gain.contains("holds"),
        "{gain}"
    );
    // The standard controller never reaches the transferred one's 10 % at 800 frames by 1600.
    assert!(
        line(&md, "| RGB | all | 10.0%").contains("not by 1600 frames | > 2.0× |"),
        "{md}"
    );
    assert!(line(
        &md,
        "| RGB | 400 | 0.1500 / 0.1300 (1) | 0.0700 / 0.0500 (1) |"
    )
    .ends_with('|'));
    for chart in [
        "error-rate-by-budget",
        "error-rate-by-budget-clear",
        "fig11-rgb-400",
        "fig11-rgb-1600",
    ] {
        for ext in ["png", "svg"] {
            let f = dir.join(format!("report/{chart}.{ext}"));
            assert!(f.is_file(), "{} is missing", f.display());
        }
        assert!(md.contains(&format!("({chart}.png)")), "{md}");
    }
    // One budget is Table 2 as before.
    let one = scratch("report-one-budget");
    let at800: Vec<EvalRow> = rows
        .into_iter()
        .filter(|r| r.train_rows == Some(800))
        .collect();
    results(&one, "t2.parquet", &at800);
    let md = report(&one);
    assert!(md.contains("## Table 2: standard vs transferred"), "{md}");
    assert!(!md.contains("by data budget"), "{md}");
}
