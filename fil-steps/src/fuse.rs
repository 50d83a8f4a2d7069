//! `fil fuse-label`: the cloud labels its own scenes from the uploaded private models (knowledge fusion).

use crate::bail;
use crate::error::{Context, Result};
use crate::progress;
use crate::stats::errors;
use clap::Args;
use fil_formats::{FrameReader, FusionRow, FusionTable};
use fil_train::{fuse, spread, FusionRule, Policy};
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

/// Arguments of `fil fuse-label`.
#[derive(Args, Debug)]
pub struct FuseArgs {
    /// The cloud's (unlabeled) multi-sensor frame dataset.
    #[arg(long)]
    pub data: PathBuf,
    /// Uploaded private models (any number, any sensors, several per sensor allowed).
    #[arg(long, required = true, num_args = 1..)]
    pub models: Vec<PathBuf>,
    /// Fusion rule: median (the paper's), mean, trimmed-mean:F, weighted:W1,W2,...
    #[arg(long, default_value = "median")]
    pub method: FusionRule,
    /// Withheld ground truth (`fil render --truth-out`) to score the pseudo-labels.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Where to save the scoring table as JSON (default: beside the output, `<out>.quality.json`).
    #[arg(long)]
    pub quality_json: Option<PathBuf>,
    /// Corrupt one upload to study robustness: MODEL_ID:constant|flip|noise.
    #[arg(long)]
    pub corrupt: Vec<String>,
    /// Inference batch size.
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Seed (of the `noise` corruption).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output fused labels (.parquet).
    #[arg(short, long)]
    pub output: PathBuf,
}

/// How an upload is corrupted before fusion (robustness study).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Corruption {
    /// Always outputs +1 (a stuck model).
    Constant,
    /// Sign-flipped outputs (an adversarial model).
    Flip,
    /// Outputs replaced by seeded uniform noise in [-1, 1].
    Noise,
}

impl Corruption {
    /// Applies the corruption to one prediction; `k` keys the noise.
    pub fn apply(self, v: f32, seed: u64, k: u64) -> f32 {
        match self {
            Corruption::Constant => 1.0,
            Corruption::Flip => -v,
            Corruption::Noise => {
                let mut x = seed ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xA076_1D64_78BD_642F;
                x ^= x >> 30;
                x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
                x ^= x >> 27;
                x = x.wrapping_mul(0x94D0_49BB_1331_11EB);
                x ^= x >> 31;
                ((x >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            }
        }
    }
}

fn parse_corruptions(items: &[String], ids: &[String]) -> Result<BTreeMap<String, Corruption>> {
    let mut out = BTreeMap::new();
    for item in items {
        let (id, kind) = item
            .rsplit_once(':')
            .with_context(|| format!("--corrupt `{item}` is not MODEL_ID:KIND"))?;
        if !ids.iter().any(|i| i == id) {
            bail!(
                "--corrupt names model `{id}`, which is not among the models ({})",
                ids.join(", ")
            );
        }
        let c = match kind {
            "constant" => Corruption::Constant,
            "flip" => Corruption::Flip,
            "noise" => Corruption::Noise,
            k => bail!("--corrupt kind `{k}` is not constant, flip or noise"),
        };
        out.insert(id.to_string(), c);
    }
    Ok(out)
}

/// Fuses per-model predictions (None = the model could not see that scene) with `rule`.
pub fn fuse_rows(
    scenes: &[String],
    preds: &[BTreeMap<String, f32>],
    rule: &FusionRule,
) -> Result<Vec<FusionRow>> {
    let mut rows = Vec::with_capacity(scenes.len());
    for scene in scenes {
        let predictions: Vec<Option<f32>> = preds.iter().map(|p| p.get(scene).copied()).collect();
        let present: Vec<f32> = predictions.iter().flatten().copied().collect();
        let (fused, spread) = if present.is_empty() {
            (None, None)
        } else {
            let f = fuse(&present, rule).with_context(|| format!("fusing scene {scene}"))?;
            let s = spread(&present).with_context(|| format!("fusing scene {scene}"))?;
            (Some(f), Some(s))
        };
        rows.push(FusionRow {
            scene_id: scene.clone(),
            predictions,
            fused,
            spread,
            n_models: present.len() as u32,
        });
    }
    Ok(rows)
}

/// Scene × model predictions that are absent (a model produced no output for that scene).
fn table_missing(preds: &[BTreeMap<String, f32>], scenes: usize) -> usize {
    preds.iter().map(|p| scenes.saturating_sub(p.len())).sum()
}

/// Where the scoring table goes: `--quality-json`, or `<out>.quality.json` beside the output.
fn quality_path(a: &FuseArgs) -> PathBuf {
    a.quality_json.clone().unwrap_or_else(|| {
        let stem = a
            .output
            .file_stem()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_default();
        a.output.with_file_name(format!("{stem}.quality.json"))
    })
}

/// What a fusion table's metadata records as the names of its inputs (`data`, `models`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct InputNames {
    /// The cloud's dataset.
    pub data: String,
    /// The models, in `--models` order.
    pub models: Vec<String>,
}

impl InputNames {
    /// The names a fusion table records (its metadata's `data` and `models`), if it records both.
    pub fn of(table: &FusionTable) -> Option<InputNames> {
        let data = table.extra.get("data")?.as_str()?.to_string();
        let models = table
            .extra
            .get("models")?
            .as_array()?
            .iter()
            .map(|m| m.as_str().map(str::to_string))
            .collect::<Option<Vec<_>>>()?;
        Some(InputNames { data, models })
    }
}

/// Runs `fil fuse-label`.
///
/// The outputs (the fused labels and, with `--truth`, the quality JSON) are checked before any
/// work and committed together: both files or neither.
pub fn run(a: &FuseArgs) -> Result<()> {
    fuse_named(a, None)
}

/// [`run`], recording `names` as the inputs' names in the labels' metadata instead of the paths
/// given (`fil cloud replay` rebuilds labels the cloud fused from files in its own folders).
pub fn fuse_named(a: &FuseArgs, names: Option<&InputNames>) -> Result<()> {
    if let Some(n) = names {
        if n.models.len() != a.models.len() {
            bail!(
                "{} model names for {} models",
                n.models.len(),
                a.models.len()
            );
        }
    }
    fil_formats::check_writable(&a.output)
        .with_context(|| format!("output {}", a.output.display()))?;
    if a.truth.is_some() {
        let q = quality_path(a);
        fil_formats::check_writable(&q).with_context(|| format!("output {}", q.display()))?;
    }
    let reader =
        FrameReader::open(&a.data).with_context(|| format!("opening {}", a.data.display()))?;
    // One full pass: the stored content hash and every value of the cloud's scenes.
    reader
        .verify()
        .with_context(|| format!("verifying {}", a.data.display()))?;
    let present: BTreeSet<_> = reader.info().images.iter().map(|s| s.sensor).collect();
    let mut policies = Vec::new();
    let mut ids: Vec<String> = Vec::new();
    for m in &a.models {
        let (policy, meta) = Policy::load(m).with_context(|| format!("loading {}", m.display()))?;
        if ids.contains(&meta.model_id) {
            bail!(
                "{}: model id `{}` is used by two of the given models",
                m.display(),
                meta.model_id
            );
        }
        ids.push(meta.model_id.clone());
        policies.push((m.clone(), policy));
    }
    for ((path, policy), id) in policies.iter().zip(&ids) {
        if !present.contains(&policy.sensor()) {
            bail!(
                "{}: model {id} reads {} images, which {} does not hold (it holds: {})",
                path.display(),
                policy.sensor(),
                a.data.display(),
                present
                    .iter()
                    .map(|s| s.name())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
    }
    let corrupt = parse_corruptions(&a.corrupt, &ids)?;
    let scenes: Vec<String> = reader
        .read_meta()?
        .into_iter()
        .map(|(m, _)| m.scene_id)
        .collect();
    let scene_index: BTreeMap<&str, u64> = scenes
        .iter()
        .enumerate()
        .map(|(i, s)| (s.as_str(), i as u64))
        .collect();
    let mut preds: Vec<BTreeMap<String, f32>> = Vec::new();
    for ((path, policy), id) in policies.iter().zip(&ids) {
        let predicted =
            fil_train::predict_dataset(policy, &reader, a.batch).with_context(|| {
                format!(
                    "running model {id} ({}) on {}",
                    path.display(),
                    a.data.display()
                )
            })?;
        if let Some((scene, v)) = predicted.iter().find(|(_, v)| !v.is_finite()) {
            bail!(
                "{}: model {id} predicts the non-finite steering {v} for scene {scene} of {}",
                path.display(),
                a.data.display()
            );
        }
        let mut p: BTreeMap<String, f32> = predicted.into_iter().collect();
        if let Some(c) = corrupt.get(id) {
            for (scene, v) in p.iter_mut() {
                *v = c.apply(
                    *v,
                    a.seed,
                    scene_index.get(scene.as_str()).copied().unwrap_or(0),
                );
            }
        }
        preds.push(p);
    }
    let rows = fuse_rows(&scenes, &preds, &a.method)
        .with_context(|| format!("fusing the predictions of {}", ids.join(", ")))?;
    let unlabeled = rows.iter().filter(|r| r.fused.is_none()).count();
    let table = FusionTable {
        model_ids: ids.clone(),
        method: a.method.to_string(),
        rows,
        extra: serde_json::json!({
            "data": names.map_or_else(|| a.data.display().to_string(), |n| n.data.clone()),
            "dataset_hash": reader.info().content_hash,
            "models": names.map_or_else(
                || a.models.iter().map(|m| m.display().to_string()).collect::<Vec<_>>(),
                |n| n.models.clone(),
            ),
            "missing_predictions": table_missing(&preds, scenes.len()),
            "scenes_without_label": unlabeled,
            "corrupted": corrupt.iter().map(|(k, v)| format!("{k}:{v:?}")).collect::<Vec<_>>(),
        }),
    };
    let mut outputs = fil_formats::OutputSet::new();
    if let Some(truth) = &a.truth {
        let q = quality(truth, &scenes, &ids, &preds)?;
        let qpath = quality_path(a);
        let text = serde_json::to_string_pretty(&q)? + "\n";
        let staged = outputs
            .stage(&qpath)
            .with_context(|| format!("writing {}", qpath.display()))?;
        fil_formats::atomic::write_bytes_atomic(&staged, text.as_bytes())
            .with_context(|| format!("writing {}", qpath.display()))?;
        progress::print(quality_table(&q));
    }
    let staged = outputs
        .stage(&a.output)
        .with_context(|| format!("writing {}", a.output.display()))?;
    fil_formats::write_fusion(&staged, &table)
        .with_context(|| format!("writing {}", a.output.display()))?;
    outputs
        .commit()
        .with_context(|| format!("writing {}", a.output.display()))?;
    progress::log(format!(
        "fused {} scenes from {} models by {} ({} scenes without any prediction) -> {}",
        scenes.len(),
        ids.len(),
        a.method,
        unlabeled,
        a.output.display()
    ));
    Ok(())
}

/// Scores every single model and every fusion rule against the withheld ground truth.
fn quality(
    truth: &std::path::Path,
    scenes: &[String],
    ids: &[String],
    preds: &[BTreeMap<String, f32>],
) -> Result<serde_json::Value> {
    let t = FrameReader::open(truth).with_context(|| format!("opening {}", truth.display()))?;
    let labels: BTreeMap<String, f32> = t
        .read_meta()?
        .into_iter()
        .filter_map(|(m, l)| l.map(|l| (m.scene_id, l.steering)))
        .collect();
    let shared = scenes.iter().filter(|s| labels.contains_key(*s)).count();
    if shared == 0 {
        bail!(
            "{}: its labels are for other scenes (none of the data's scene ids)",
            truth.display()
        );
    }
    let mut sources = Vec::new();
    for (id, p) in ids.iter().zip(preds) {
        let (mae, rmse, n) = errors(
            p.iter()
                .filter_map(|(s, v)| labels.get(s).map(|t| (*v, *t))),
        );
        sources.push(serde_json::json!({"source": id, "kind": "model", "mae": mae, "rmse": rmse, "scenes": n}));
    }
    let rules = ["median", "mean", "trimmed-mean:0.2"];
    for r in rules {
        let rule: FusionRule = r.parse().map_err(crate::StepError::msg)?;
        let rows = fuse_rows(scenes, preds, &rule)?;
        let (mae, rmse, n) = errors(rows.iter().filter_map(|row| {
            row.fused
                .and_then(|f| labels.get(&row.scene_id).map(|t| (f, *t)))
        }));
        sources.push(serde_json::json!({"source": r, "kind": "fusion", "mae": mae, "rmse": rmse, "scenes": n}));
    }
    let mean_label = labels.values().map(|v| f64::from(*v)).sum::<f64>() / labels.len() as f64;
    let (mae, rmse, n) = errors(labels.values().map(|t| (mean_label as f32, *t)));
    sources.push(serde_json::json!({"source": "predict-the-mean", "kind": "baseline", "mae": mae, "rmse": rmse, "scenes": n}));
    Ok(
        serde_json::json!({"truth": truth.display().to_string(), "scenes_scored": shared, "sources": sources}),
    )
}

/// The scoring table as aligned text.
fn quality_table(q: &serde_json::Value) -> String {
    let mut s = format!(
        "{:<24} {:<9} {:>8} {:>8} {:>7}\n",
        "source", "kind", "MAE", "RMSE", "scenes"
    );
    for row in q["sources"].as_array().into_iter().flatten() {
        s.push_str(&format!(
            "{:<24} {:<9} {:>8.4} {:>8.4} {:>7}\n",
            row["source"].as_str().unwrap_or(""),
            row["kind"].as_str().unwrap_or(""),
            row["mae"].as_f64().unwrap_or(f64::NAN),
            row["rmse"].as_f64().unwrap_or(f64::NAN),
            row["scenes"].as_u64().unwrap_or(0)
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_count_missing_models() {
        let scenes = vec!["a".to_string(), "b".to_string()];
        let p1: BTreeMap<String, f32> = [("a".to_string(), 0.1), ("b".to_string(), 0.3)].into();
        let p2: BTreeMap<String, f32> = [("a".to_string(), 0.5)].into();
        let p3: BTreeMap<String, f32> = [("a".to_string(), 0.2)].into();
        let rows = fuse_rows(&scenes, &[p1, p2, p3], &FusionRule::Median).unwrap();
        assert_eq!(rows[0].n_models, 3);
        assert!((rows[0].fused.unwrap() - 0.2).abs() < 1e-6);
        assert!((rows[0].spread.unwrap() - 0.4).abs() < 1e-6);
        assert_eq!(rows[1].n_models, 1);
        assert_eq!(rows[1].predictions, vec![Some(0.3), None, None]);
    }

    #[test]
    fn corruption_kinds() {
        assert_eq!(Corruption::Flip.apply(0.3, 0, 0), -0.3);
        assert_eq!(Corruption::Constant.apply(-0.3, 0, 0), 1.0);
        let n = Corruption::Noise.apply(0.0, 1, 2);
        assert!((-1.0..=1.0).contains(&n));
        assert_eq!(n, Corruption::Noise.apply(0.0, 1, 2));
        assert_ne!(n, Corruption::Noise.apply(0.0, 1, 3));
    }
}
