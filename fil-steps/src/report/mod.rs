//! `fil report`: the paper's tables and figures from a folder of results, as Markdown and charts
//! for the front end to draw.
//!
//! [`Inputs::read`] reads every evaluation table, training log, fusion-quality JSON and traffic
//! table under the inputs; [`Report::build`] makes `report.md` from them (Table 1: local vs cloud
//! controllers; Table 2: standard vs transferred controllers by weather; fusion quality;
//! communication with the exchange), the part of it printed to stdout, and the charts (the error
//! rate by weather, Fig. 11's training curves) that `report.md` shows as PNG files.
//!
//! Each table is followed by the statistics of the paper's claims (cloud fails less than local,
//! transferred less than standard): the two controllers drove the same challenges, so their
//! outcomes are paired and compared with McNemar's exact test and Newcombe's paired interval; and,
//! when a controller pools several trained models (training seeds), the spread of the per-model
//! failure rates. Diagnostics follow: failure rates per world style, failures per reason, obstacles
//! hit per kind, and pass rates on a model's own training worlds against held-out worlds of the same
//! styles.
//!
//! The modules: [`inputs`] (what is read), [`tables`] (Tables 1 and 2, which rows a cell holds,
//! the comparisons and spreads), [`budget`] (Table 2 at several data budgets, in place of the
//! pooled Table 2), [`diagnostics`], [`quality`] (the fusion and online sections),
//! [`communication`] (traffic sums), [`charts`] (the charts as data).

pub mod budget;
pub mod charts;
pub mod communication;
pub mod diagnostics;
pub mod inputs;
pub mod quality;
pub mod tables;

pub use charts::{Chart, Series};
pub use inputs::{Inputs, Quality, Traffic, TrainLog};

use crate::evaluate::summary_table;
use crate::stats::summarise;

/// A report: `report.md`, what of it goes to stdout, and the charts it shows.
#[derive(Clone, Debug)]
pub struct Report {
    /// The text of `report.md`.
    pub markdown: String,
    /// The sections printed to stdout: the tables, their comparisons, fusion, online and
    /// communication sections (not the spreads, diagnostics or charts).
    pub printed: String,
    /// The charts to draw into the report's folder (each as [`Chart::files`]), in order.
    pub charts: Vec<Chart>,
}

impl Report {
    /// The report of `inputs`.
    pub fn build(inputs: &Inputs) -> Report {
        let evals = &inputs.evals;
        let mut md = String::from("# FIL report\n\n");
        md.push_str(
            "Cells are failure rates with 95% Wilson intervals and the counts they come from.\n\n",
        );
        let mut printed = String::new();
        let mut both = |md: &mut String, block: String| {
            md.push_str(&block);
            printed.push_str(&block);
        };
        if let Some(t) = tables::table1(evals) {
            both(
                &mut md,
                format!("## Table 1: local policies vs cloud policies\n\n{t}\n"),
            );
            if let Some(t) = tables::table1_comparisons(evals) {
                both(
                    &mut md,
                    format!(
                        "## Paired comparisons for Table 1: cloud vs local\n\n{}{t}\n",
                        tables::COMPARISON_LEGEND
                    ),
                );
            }
            if let Some(t) = tables::table1_by_style(evals) {
                md.push_str(&format!(
                    "## Paired comparisons for Table 1 by world style\n\nThe same claim in each style the \
controllers drove, the challenge kinds pooled: where the cloud controllers win and where they lose.\n\n{}{t}\n",
                    tables::COMPARISON_LEGEND
                ));
            }
            if let Some(t) = tables::table1_spread(evals) {
                md.push_str(&format!(
                    "## Spread between training seeds, Table 1\n\nFor controllers pooled from several models: \
the lowest and highest failure rate of a single model in each cell.\n\n{t}\n"
                ));
            }
        }
        let by_budget = budget::spans_budgets(evals);
        if by_budget {
            if let Some(t) = budget::budget_table(evals) {
                both(
                    &mut md,
                    format!(
                        "## Table 2 by data budget: standard vs transferred controllers\n\nTable 2's \
controllers trained on several amounts of the new robot's data (*Frames*: the frames of a model's \
training data), every training seed of a cell pooled.\n\n{t}\n"
                    ),
                );
            }
            if let Some(t) = budget::gain_table(evals, false) {
                both(
                    &mut md,
                    format!(
                        "## Transfer gain by data budget\n\n*Gain*: the standard controller's error rate \
minus the transferred one's, in points (positive is the paper's claim), on the challenges both drove, the \
five weathers pooled; its 95% interval, McNemar's exact p and the verdict as in Table 2's comparisons.\n\n{t}\n"
                    ),
                );
            }
            if let Some(t) = budget::data_multiple(evals) {
                both(&mut md, format!("## Data multiple\n\n{t}\n"));
            }
            if let Some(t) = budget::gain_table(evals, true) {
                md.push_str(&format!(
                    "## Transfer gain by data budget and weather\n\n{t}\n"
                ));
            }
            if let Some(t) = budget::val_mae_table(&inputs.logs) {
                md.push_str(&format!("## Validation MAE by data budget\n\n{t}\n"));
            }
        } else if let Some(t) = tables::table2(evals) {
            both(
                &mut md,
                format!(
                    "## Table 2: standard vs transferred controllers in five weathers\n\n{t}\n"
                ),
            );
            if let Some(t) = tables::table2_comparisons(evals) {
                both(
                    &mut md,
                    format!(
                        "## Paired comparisons for Table 2: transferred vs standard\n\n{}{t}\n",
                        tables::COMPARISON_LEGEND
                    ),
                );
            }
            if let Some(t) = tables::table2_spread(evals) {
                md.push_str(&format!(
                    "## Spread between training seeds, Table 2\n\nFor controllers pooled from several models: \
the lowest and highest error rate of a single model in each cell.\n\n{t}\n"
                ));
            }
        }
        // A cloud service's scores of its published generations (`cloud serve --truth`) get a
        // section of their own; those of `fuse-label --truth` are the fusion section.
        let (online, offline): (Vec<Quality>, Vec<Quality>) =
            inputs.quality.iter().cloned().partition(Quality::is_online);
        if !offline.is_empty() {
            both(
                &mut md,
                format!(
                    "## Knowledge fusion: quality of the cloud's pseudo-labels\n\n{}",
                    quality::quality_tables(&offline)
                ),
            );
        }
        if let Some(block) = quality::generations_table(&online) {
            both(&mut md, block);
        }
        if !evals.is_empty() {
            let summary = summarise(evals, &inputs.totals);
            md.push_str("## All controllers by weather\n\n```\n");
            md.push_str(&summary_table(&summary));
            md.push_str("```\n\n");
            md.push_str(&diagnostics::diagnostics(evals, |r| r.training_world));
        }
        let mut charts = Vec::new();
        if by_budget {
            for c in [None, Some(fil_sim::WeatherKind::Clear)]
                .into_iter()
                .filter_map(|w| budget::budget_chart(evals, w))
            {
                let png = c.png();
                md.push_str(&format!("## {}\n\n![{png}]({png})\n\n", c.title));
                charts.push(c);
            }
        } else if let Some(c) = charts::weather_chart(evals) {
            let png = c.png();
            md.push_str(&format!("## Error rate by weather\n\n![{png}]({png})\n\n"));
            charts.push(c);
        }
        if let Some(t) = communication::communication(&inputs.traffic) {
            both(&mut md, format!("## Communication\n\n{t}"));
        }
        let curves = if budget::logs_span_budgets(&inputs.logs) {
            budget::budget_curves(&inputs.logs)
        } else {
            charts::curves(&inputs.logs)
        };
        if !curves.is_empty() {
            md.push_str("## Fig. 11: training process, standard vs transferred\n\n");
            for c in &curves {
                let png = c.png();
                md.push_str(&format!("![{png}]({png})\n\n"));
            }
        }
        charts.extend(curves);
        Report {
            markdown: md,
            printed,
            charts,
        }
    }
}

/// Rows for the report's unit tests.
#[cfg(test)]
pub(crate) mod testutil {
    use fil_formats::EvalRow;

    /// A held-out drive of `{role}_{sensor}` through one challenge in a neighborhood world.
    pub fn row(role: &str, sensor: &str, weather: &str, kind: &str, passed: bool) -> EvalRow {
        EvalRow {
            model_id: format!("{role}_{sensor}"),
            sensor: sensor.into(),
            role: role.parse().expect("a role"),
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
            train_rows: None,
        }
    }
}
