//! The communication section: the traffic with the exchange that `fil robot` and `fil cloud
//! serve` booked in their traffic tables, summed per robot and side, per generation and side,
//! per run folder (with tables from several) and in all.

use super::Traffic;
use fil_formats::TrafficRow;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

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
pub fn communication(tables: &[Traffic]) -> Option<String> {
    if tables.is_empty() {
        return None;
    }
    let runs: usize = tables
        .iter()
        .map(|t| t.rows.iter().map(|x| x.run).collect::<BTreeSet<_>>().len())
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
    let folders: BTreeSet<String> = tables.iter().map(|t| folder(&t.path)).collect();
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
    for Traffic { path, rows: table } in tables {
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

#[cfg(test)]
mod tests {
    use super::*;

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
        let tables = [
            Traffic {
                path: "r.parquet".into(),
                rows: robot,
            },
            Traffic {
                path: "c.parquet".into(),
                rows: cloud,
            },
        ];
        let s = communication(&tables).unwrap();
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
