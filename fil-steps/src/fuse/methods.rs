//! The fusion methods of `fil fuse-label`: a per-scene rule over every scene ([`fuse_rows`]),
//! and the methods that weigh each teacher by evidence beyond one scene's predictions
//! ([`fuse_method`]: domain statistics, the other scenes of a cluster, labelled scenes, the
//! withheld truth), from the [`Evidence`] the command gathered.

use crate::error::{Context, Result};
use fil_formats::FusionRow;
use fil_train::{fuse, spread, weighted_median, DomainStats, FusionMethod, FusionRule};
use std::collections::{BTreeMap, BTreeSet};

/// Fuses per-model predictions (None = the model could not see that scene) with `rule`.
pub fn fuse_rows(
    scenes: &[String],
    preds: &[BTreeMap<String, f32>],
    rule: &FusionRule,
) -> Result<Vec<FusionRow>> {
    rows_from(scenes, preds, |_, present| {
        fuse(&present.iter().map(|p| p.1).collect::<Vec<_>>(), rule).map(Some)
    })
}

/// One fusion row per scene: `label(scene index, [(teacher, prediction)])` gives the label of a
/// scene some teacher predicted (`None`: left out); the spread and count are of every prediction.
fn rows_from(
    scenes: &[String],
    preds: &[BTreeMap<String, f32>],
    mut label: impl FnMut(
        usize,
        &[(usize, f32)],
    ) -> std::result::Result<Option<f32>, fil_train::TrainError>,
) -> Result<Vec<FusionRow>> {
    let mut rows = Vec::with_capacity(scenes.len());
    for (i, scene) in scenes.iter().enumerate() {
        let predictions: Vec<Option<f32>> = preds.iter().map(|p| p.get(scene).copied()).collect();
        let present: Vec<(usize, f32)> = predictions
            .iter()
            .enumerate()
            .filter_map(|(k, p)| p.map(|p| (k, p)))
            .collect();
        let (fused, spread) = if present.is_empty() {
            (None, None)
        } else {
            let values: Vec<f32> = present.iter().map(|p| p.1).collect();
            let s = spread(&values).with_context(|| format!("fusing scene {scene}"))?;
            let f = label(i, &present).with_context(|| format!("fusing scene {scene}"))?;
            (f, Some(s))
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

/// What the cloud knows about its scenes and teachers when it fuses.
pub struct Evidence<'a> {
    /// Scene ids, in the dataset's row order.
    pub scenes: &'a [String],
    /// Each scene's style (the cloud recorded its own scenes: the rows of the per-style scores).
    pub styles: &'a [String],
    /// Each scene's cluster, in which `crh`, `calibrated` and `stacked` weigh the teachers: its
    /// style, or a cluster of image statistics (`--clusters`).
    pub clusters: &'a [String],
    /// Each teacher's predictions by scene.
    pub preds: &'a [BTreeMap<String, f32>],
    /// Each teacher's domain statistics and its domain score of each scene (uploads with them).
    pub domain: Option<&'a [(DomainStats, BTreeMap<String, f32>)]>,
    /// The withheld truth by scene, where given.
    pub truth: Option<&'a BTreeMap<String, f32>>,
    /// Seed (the choice of the calibration scenes).
    pub seed: u64,
}

/// Labels fused by a [`FusionMethod`], with what each teacher weighed.
pub struct Fused {
    /// One row per scene.
    pub rows: Vec<FusionRow>,
    /// Per style, each teacher's mean share of the weight over the style's labelled scenes
    /// (for the per-scene rules, an equal share of the teachers present).
    pub weights: BTreeMap<String, Vec<f64>>,
    /// Scenes some teacher predicted that were left without a label (abstention).
    pub left_out: usize,
    /// Scenes of the truth the method used as labelled (calibration), by id.
    pub labelled: BTreeSet<String>,
}

/// Fuses the evidence by `method`.
pub fn fuse_method(ev: &Evidence<'_>, method: &FusionMethod) -> Result<Fused> {
    let teachers = ev.preds.len();
    let clusters: Vec<String> = ev
        .clusters
        .iter()
        .cloned()
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let cluster_of: Vec<usize> = ev
        .clusters
        .iter()
        .map(|s| clusters.iter().position(|c| c == s).unwrap_or(0))
        .collect();
    // Per scene: each teacher's weight (None: the rule weighs the teachers present equally).
    let mut scene_weights: Vec<Option<Vec<f64>>> = vec![None; ev.scenes.len()];
    let mut labelled = BTreeSet::new();
    let domain = |what: &str| {
        ev.domain.with_context(|| {
            format!(
                "--method {what} weighs each teacher by its domain statistics, which these uploads \
do not carry: export each with `fil export-weights MODEL --data ITS_TRAINING_DATA`"
            )
        })
    };
    let truth = |what: &str| {
        ev.truth
            .with_context(|| format!("--method {what} needs --truth (the cloud's labelled scenes)"))
    };
    let rows = match method {
        FusionMethod::Rule(rule) => fuse_rows(ev.scenes, ev.preds, rule)?,
        FusionMethod::DomainMedian | FusionMethod::Abstain { .. } => {
            let d = domain(&method.to_string())?;
            let (limit, tau) = match method {
                FusionMethod::Abstain { score, tau } => (Some(*score), *tau),
                _ => (None, f64::INFINITY),
            };
            rows_from(ev.scenes, ev.preds, |i, present| {
                let scene = &ev.scenes[i];
                let mut w = vec![0.0; teachers];
                let (mut vals, mut ws) = (Vec::new(), Vec::new());
                for &(k, v) in present {
                    let (stats, scores) = &d[k];
                    let s = scores.get(scene).copied().unwrap_or(f32::INFINITY);
                    if let Some(limit) = limit {
                        if f64::from(s) > limit * f64::from(stats.quantiles[2]) {
                            continue;
                        }
                    }
                    // Floored so that a scene every teacher finds strange still gets the
                    // least strange one's label.
                    w[k] = stats.weight(s).max(1e-300);
                    vals.push(v);
                    ws.push(w[k]);
                }
                if vals.is_empty() {
                    return Ok(None);
                }
                let (lo, hi) = vals
                    .iter()
                    .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| {
                        (l.min(v), h.max(v))
                    });
                if f64::from(hi - lo) > tau {
                    return Ok(None);
                }
                scene_weights[i] = Some(w);
                weighted_median(&vals, &ws).map(Some)
            })?
        }
        FusionMethod::Crh { iterations } => {
            let table: Vec<Vec<Option<f32>>> = ev
                .scenes
                .iter()
                .map(|s| ev.preds.iter().map(|p| p.get(s).copied()).collect())
                .collect();
            let out = fil_train::crh(&table, &cluster_of, clusters.len(), *iterations)
                .context("truth discovery (crh)")?;
            for (i, c) in cluster_of.iter().enumerate() {
                scene_weights[i] = Some(
                    (0..teachers)
                        .map(|k| {
                            if table[i][k].is_some() {
                                out.weights[*c][k]
                            } else {
                                0.0
                            }
                        })
                        .collect(),
                );
            }
            rows_from(ev.scenes, ev.preds, |i, _| Ok(out.labels[i]))?
        }
        FusionMethod::Calibrated { scenes: k } => {
            let t = truth(&method.to_string())?;
            labelled = calibration_scenes(ev.scenes, t, *k, ev.seed);
            // Each teacher's mean squared error per cluster on the labelled scenes, and overall
            // (for a cluster with fewer than 3 of them); the label of an unlabelled scene is the
            // inverse-error weighted mean (the least-variance combination of independent errors).
            let mut err = vec![vec![(0f64, 0u64); teachers]; clusters.len() + 1];
            for (i, scene) in ev.scenes.iter().enumerate() {
                if !labelled.contains(scene) {
                    continue;
                }
                let y = t[scene];
                for (k, p) in ev.preds.iter().enumerate() {
                    if let Some(v) = p.get(scene) {
                        for c in [cluster_of[i], clusters.len()] {
                            err[c][k].0 += f64::from(v - y).powi(2);
                            err[c][k].1 += 1;
                        }
                    }
                }
            }
            let weight_of = |c: usize, k: usize| -> f64 {
                let (s, n) = if err[c][k].1 >= 3 {
                    err[c][k]
                } else {
                    err[clusters.len()][k]
                };
                if n == 0 {
                    1.0
                } else {
                    1.0 / (s / n as f64 + 1e-4)
                }
            };
            labelled_rows(ev, t, &labelled, &cluster_of, &mut scene_weights, weight_of)?
        }
        FusionMethod::Stacked { scenes: k } => {
            let t = truth(&method.to_string())?;
            labelled = calibration_scenes(ev.scenes, t, *k, ev.seed);
            // Per cluster, the convex weights of least squared error on its labelled scenes
            // that every teacher predicted (all of them where a cluster has fewer than 3 such).
            let mut rows: Vec<(Vec<Vec<f64>>, Vec<f64>)> =
                vec![(Vec::new(), Vec::new()); clusters.len() + 1];
            for (i, scene) in ev.scenes.iter().enumerate() {
                if !labelled.contains(scene) {
                    continue;
                }
                let x: Option<Vec<f64>> = ev
                    .preds
                    .iter()
                    .map(|p| p.get(scene).map(|&v| f64::from(v)))
                    .collect();
                if let Some(x) = x {
                    for c in [cluster_of[i], clusters.len()] {
                        rows[c].0.push(x.clone());
                        rows[c].1.push(f64::from(t[scene]));
                    }
                }
            }
            let overall =
                fil_train::simplex_least_squares(&rows[clusters.len()].0, &rows[clusters.len()].1)
                    .context("stacking the teachers")?;
            let mut by_cluster = Vec::with_capacity(clusters.len());
            for (x, y) in &rows[..clusters.len()] {
                by_cluster.push(if x.len() >= 3 {
                    fil_train::simplex_least_squares(x, y).context("stacking the teachers")?
                } else {
                    overall.clone()
                });
            }
            labelled_rows(ev, t, &labelled, &cluster_of, &mut scene_weights, |c, k| {
                by_cluster[c][k]
            })?
        }
        FusionMethod::Oracle => {
            let t = truth("oracle")?;
            rows_from(ev.scenes, ev.preds, |i, _| {
                Ok(t.get(&ev.scenes[i]).copied())
            })?
        }
    };
    // Mean share of the weight per style, over the scenes that got a label.
    let mut weights: BTreeMap<String, (Vec<f64>, u64)> = BTreeMap::new();
    for (i, row) in rows.iter().enumerate() {
        if row.fused.is_none() {
            continue;
        }
        let w = scene_weights[i].clone().unwrap_or_else(|| {
            row.predictions
                .iter()
                .map(|p| if p.is_some() { 1.0 } else { 0.0 })
                .collect()
        });
        let total: f64 = w.iter().sum();
        if total <= 0.0 {
            continue;
        }
        let e = weights
            .entry(ev.styles[i].clone())
            .or_insert_with(|| (vec![0.0; teachers], 0));
        for (acc, x) in e.0.iter_mut().zip(&w) {
            *acc += x / total;
        }
        e.1 += 1;
    }
    let weights = weights
        .into_iter()
        .map(|(s, (w, n))| (s, w.into_iter().map(|x| x / n.max(1) as f64).collect()))
        .collect();
    let left_out = rows
        .iter()
        .filter(|r| r.n_models > 0 && r.fused.is_none())
        .count();
    Ok(Fused {
        rows,
        weights,
        left_out,
        labelled,
    })
}

/// The rows of the methods that learn from labelled scenes (`calibrated`, `stacked`): a labelled
/// scene keeps its truth (and equal weights in the per-style shares); another scene gets the
/// weighted mean of its teachers' predictions, each weighted by `weight(cluster, teacher)`, equal
/// weights among them where every one got none. Each scene's weights go to `scene_weights`.
fn labelled_rows(
    ev: &Evidence<'_>,
    truth: &BTreeMap<String, f32>,
    labelled: &BTreeSet<String>,
    cluster_of: &[usize],
    scene_weights: &mut [Option<Vec<f64>>],
    weight: impl Fn(usize, usize) -> f64,
) -> Result<Vec<FusionRow>> {
    let teachers = ev.preds.len();
    rows_from(ev.scenes, ev.preds, |i, present| {
        let scene = &ev.scenes[i];
        if labelled.contains(scene) {
            scene_weights[i] = Some(vec![1.0 / teachers as f64; teachers]);
            return Ok(Some(truth[scene]));
        }
        let mut w = vec![0.0; teachers];
        for &(k, _) in present {
            w[k] = weight(cluster_of[i], k);
        }
        if present.iter().all(|&(k, _)| w[k] <= 0.0) {
            for &(k, _) in present {
                w[k] = 1.0;
            }
        }
        let vals: Vec<f32> = present.iter().map(|p| p.1).collect();
        let ws: Vec<f64> = present.iter().map(|&(k, _)| w[k]).collect();
        scene_weights[i] = Some(w);
        fil_train::weighted_mean(&vals, &ws).map(Some)
    })
}

/// The `k` labelled scenes of the calibration set: the scenes with a withheld label, ordered by a
/// hash of the seed and the scene id (a seeded, style-blind sample), the first `k`.
fn calibration_scenes(
    scenes: &[String],
    truth: &BTreeMap<String, f32>,
    k: usize,
    seed: u64,
) -> BTreeSet<String> {
    let mut keyed: Vec<(String, &String)> = scenes
        .iter()
        .filter(|s| truth.contains_key(*s))
        .map(|s| {
            (
                fil_formats::hash::sha256_hex(format!("{seed}:{s}").as_bytes()),
                s,
            )
        })
        .collect();
    keyed.sort();
    keyed.into_iter().take(k).map(|(_, s)| s.clone()).collect()
}
