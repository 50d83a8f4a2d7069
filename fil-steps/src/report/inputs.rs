//! What a report is made from: every evaluation table, training log, fusion-quality JSON and
//! traffic table under the folders and files named, each read (and checked) once.

use crate::error::{Context, Result};
use crate::stats::DriveTotals;
use fil_formats::{read_eval, read_traffic, read_train_log, EvalRow, TrafficRow, TrainLogRow};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// One training log: its file, its rows and its `fil.table` document (sensor, role, model).
#[derive(Clone, Debug)]
pub struct TrainLog {
    /// The log file.
    pub path: PathBuf,
    /// One row per logged step or epoch.
    pub rows: Vec<TrainLogRow>,
    /// The table's document beyond the rows.
    pub doc: serde_json::Value,
}

/// One fusion-quality file (`*.quality.json`) of `fuse-label --truth` or `cloud serve --truth`.
#[derive(Clone, Debug)]
pub struct Quality {
    /// The file.
    pub path: PathBuf,
    /// Its JSON.
    pub doc: serde_json::Value,
}

impl Quality {
    /// Whether a cloud service scored a published generation (`cloud serve --truth`), rather than
    /// `fuse-label --truth` its labels.
    pub fn is_online(&self) -> bool {
        self.doc.get("generation").is_some()
    }
}

/// One traffic table of `fil robot`, `fil transfer` or `fil cloud serve`.
#[derive(Clone, Debug)]
pub struct Traffic {
    /// The table's file (its folders tell runs apart).
    pub path: PathBuf,
    /// Its rows.
    pub rows: Vec<TrafficRow>,
}

/// Everything read from a report's inputs.
#[derive(Default)]
pub struct Inputs {
    /// Canonical paths already read: a file reached twice (a folder and a file in it, `.` and a
    /// subfolder) is counted once.
    seen: BTreeSet<PathBuf>,
    /// Every evaluation table's rows.
    pub evals: Vec<EvalRow>,
    /// The evaluation tables' drive totals, summed per (model id, weather).
    pub totals: BTreeMap<(String, String), DriveTotals>,
    /// Training logs.
    pub logs: Vec<TrainLog>,
    /// Fusion-quality files.
    pub quality: Vec<Quality>,
    /// Traffic tables.
    pub traffic: Vec<Traffic>,
}

impl Inputs {
    /// Reads the inputs named on the command line, in order: each must exist; a folder is
    /// searched recursively (in name order), a file must be a results file. Fails when nothing
    /// of a report's kinds was found.
    pub fn read(paths: &[PathBuf]) -> Result<Inputs> {
        let mut acc = Inputs::default();
        for p in paths {
            if !p.exists() {
                crate::bail!("{} does not exist", p.display());
            }
            acc.collect(p, true)?;
        }
        if acc.evals.is_empty()
            && acc.logs.is_empty()
            && acc.quality.is_empty()
            && acc.traffic.is_empty()
        {
            crate::bail!(
                "no evaluation tables, training logs, fusion-quality files or traffic tables found in \
                 the inputs"
            );
        }
        Ok(acc)
    }

    /// Reads one input. A file `named` on the command line must be a results file (an evaluation
    /// table, a training log, a traffic table or a `.quality.json`); in a folder, files of other
    /// kinds are passed over. Either way, a `.parquet` file that cannot be read is an error naming
    /// it.
    fn collect(&mut self, path: &Path, named: bool) -> Result<()> {
        if path.is_dir() {
            let mut entries: Vec<PathBuf> = Vec::new();
            for e in
                std::fs::read_dir(path).with_context(|| format!("listing {}", path.display()))?
            {
                entries.push(
                    e.with_context(|| format!("listing {}", path.display()))?
                        .path(),
                );
            }
            entries.sort();
            for e in entries {
                self.collect(&e, false)?;
            }
            return Ok(());
        }
        let canonical =
            std::fs::canonicalize(path).with_context(|| format!("resolving {}", path.display()))?;
        if !self.seen.insert(canonical) {
            return Ok(());
        }
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default();
        if name.ends_with(".quality.json") {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            let doc: serde_json::Value = serde_json::from_str(&text)
                .with_context(|| format!("{}: not valid JSON", path.display()))?;
            self.quality.push(Quality {
                path: path.to_path_buf(),
                doc,
            });
            return Ok(());
        }
        if !name.ends_with(".parquet") {
            if named {
                crate::bail!(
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
                crate::progress::log(format!(
                    "report: skipping {} (a Parquet file without FIL metadata)",
                    path.display()
                ));
                return Ok(());
            }
            Err(e) => {
                return Err(e)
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
                    let e = self.totals.entry(key).or_default();
                    e.interventions += d.interventions;
                    e.distance_m += d.distance_m;
                    e.sim_time_s += d.sim_time_s;
                }
                self.evals.extend(rows);
            }
            "train-log" => {
                let (rows, doc) =
                    read_train_log(path).with_context(|| format!("reading {}", path.display()))?;
                self.logs.push(TrainLog {
                    path: path.to_path_buf(),
                    rows,
                    doc,
                });
            }
            "traffic" => {
                let (rows, _) =
                    read_traffic(path).with_context(|| format!("reading {}", path.display()))?;
                self.traffic.push(Traffic {
                    path: path.to_path_buf(),
                    rows,
                });
            }
            other if named => crate::bail!(
                "{}: a {other} file, not an evaluation table, training log or traffic table",
                path.display()
            ),
            _ => {}
        }
        Ok(())
    }
}
