//! `fil report`: the paper's tables and figures from a folder of results.
//!
//! The inputs are read and the report is made by [`fil_steps::report`] (Table 1, Table 2, their
//! paired comparisons and spreads, fusion quality, the online generations, communication,
//! diagnostics); this command draws its charts (the error rate by weather, Fig. 11's training
//! curves) as PNG and SVG, writes `report.md` and prints the tables.

use crate::plot::line_chart;
use crate::progress;
use anyhow::{Context, Result};
use clap::Args;
use fil_steps::report::{Inputs, Report};
use std::path::PathBuf;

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

/// Runs `fil report`.
pub fn run(a: &ReportArgs) -> Result<()> {
    let inputs = Inputs::read(&a.inputs)?;
    std::fs::create_dir_all(&a.output)
        .with_context(|| format!("creating {}", a.output.display()))?;
    let report = Report::build(&inputs);
    for chart in &report.charts {
        for name in chart.files() {
            line_chart(
                &a.output.join(&name),
                &chart.title,
                &chart.x_label,
                &chart.y_label,
                &chart.series,
            )?;
        }
    }
    let path = a.output.join("report.md");
    fil_formats::atomic::write_bytes_atomic(&path, report.markdown.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    crate::out::print(&report.printed)?;
    progress::log(format!("report -> {}", path.display()));
    Ok(())
}
