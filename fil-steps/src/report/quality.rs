//! The fusion sections: the quality of the cloud's pseudo-labels as `fil fuse-label --truth`
//! scored them (every source, per style, each teacher's weight), and, from a cloud service's
//! `cloud serve --truth` scores, every published generation's fused labels and guide.

use super::Quality;
use std::collections::BTreeSet;
use std::path::Path;

/// The fusion section's tables, one per quality file (`fuse-label --truth`).
pub fn quality_tables(q: &[Quality]) -> String {
    let mut s = String::new();
    for Quality { path, doc: v } in q {
        let sources: Vec<&serde_json::Value> =
            v["sources"].as_array().into_iter().flatten().collect();
        let styles: BTreeSet<String> = sources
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
        if let Some(by) = v["scenes_by_cluster_and_style"].as_object() {
            s.push_str(&cluster_table(
                v["clusters"].as_str().unwrap_or(""),
                by,
                &styles,
            ));
        }
        s.push('\n');
    }
    s
}

/// Where the image clusters of `--clusters image:K` or `drive:K` fell: scenes per cluster and
/// style, and each cluster's purity (the share of its largest style).
fn cluster_table(
    clusters: &str,
    by: &serde_json::Map<String, serde_json::Value>,
    styles: &BTreeSet<String>,
) -> String {
    let mut s = format!(
        "\nThe clusters of `--clusters {clusters}` (per-cluster rules weigh the teachers in them): scenes per cluster and style, and the share of its largest style:\n\n| Cluster |"
    );
    for st in styles {
        s.push_str(&format!(" {st} |"));
    }
    s.push_str(" largest style |\n|---|");
    s.push_str(&"---|".repeat(styles.len() + 1));
    s.push('\n');
    let (mut most, mut all) = (0u64, 0u64);
    for (c, counts) in by {
        let n = |st: &str| counts[st].as_u64().unwrap_or(0);
        let total: u64 = styles.iter().map(|st| n(st)).sum();
        let top = styles.iter().map(|st| n(st)).max().unwrap_or(0);
        (most, all) = (most + top, all + total);
        s.push_str(&format!("| {c} |"));
        for st in styles {
            s.push_str(&format!(" {} |", n(st)));
        }
        s.push_str(&format!(
            " {:.0} % |\n",
            100.0 * top as f64 / total.max(1) as f64
        ));
    }
    s.push_str(&format!(
        "\nPurity over every scene: {:.1} %.\n",
        100.0 * most as f64 / all.max(1) as f64
    ));
    s
}

/// The online section: every published generation a cloud service scored against its withheld
/// labels, per run (the service's working folder), sensor and generation.
pub fn generations_table(q: &[Quality]) -> Option<String> {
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
        .map(|Quality { path, doc: v }| {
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
