//! `fil fuse-label`: the cloud labels its own scenes from the uploaded private models (knowledge fusion).

use crate::bail;
use crate::error::{Context, Result};
use crate::progress;
use crate::stats::errors;
use clap::Args;
use fil_formats::{FrameReader, FusionRow, FusionTable};
use fil_train::{Clusters, DomainStats, FusionMethod, Policy, SceneStatistics};
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

mod methods;
pub use methods::{fuse_method, fuse_rows, Evidence, Fused};

/// Arguments of `fil fuse-label`.
#[derive(Args, Debug)]
pub struct FuseArgs {
    /// The cloud's (unlabeled) multi-sensor frame dataset.
    #[arg(long)]
    pub data: PathBuf,
    /// Uploaded private models (any number, any sensors, several per sensor allowed).
    #[arg(long, required = true, num_args = 1..)]
    pub models: Vec<PathBuf>,
    /// Fusion method: median (the paper's), mean, trimmed-mean:F, weighted:W1,W2,..;
    /// domain-median (each teacher weighted per scene by how close the scene is to its training
    /// domain: uploads exported with --data), abstain[:SCORE,TAU] (teachers beyond SCORE x their
    /// 99th-percentile domain score abstain; scenes whose others span more than TAU are left out),
    /// crh[:ITERATIONS] (label-free truth discovery per style of scene), calibrated:K (teachers
    /// weighted per style by their error on K labelled scenes of --truth), stacked:K (per style,
    /// the convex combination of the teachers with the least squared error on the same K
    /// labelled scenes: teachers wrong together get no weight), oracle (the withheld truth: the
    /// ceiling, not available to a real cloud).
    #[arg(long, default_value = "median")]
    pub method: FusionMethod,
    /// The clusters of scenes that `crh`, `calibrated` and `stacked` weigh the teachers in:
    /// `style` (the scenes' world styles, which the cloud knows of the scenes it recorded) or
    /// `image:K[:SENSOR+..]` (K clusters of cheap image statistics, k-means seeded by --seed, for
    /// scenes the cloud knows nothing of but their pixels: by default the semantic view's class
    /// shares where the data has one, else every view's colour and depth statistics), or
    /// `drive:K[:SENSOR+..]` (the same of each drive's mean statistics: a drive's scenes, its
    /// `episode_index`, share one cluster).
    #[arg(long, default_value = "style")]
    pub clusters: Clusters,
    /// Withheld ground truth (`fil render --truth-out`) to score the pseudo-labels (and the
    /// labelled scenes of `calibrated` and `stacked`, the labels of `oracle`).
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
    // Each upload's domain statistics, where it carries them (all or none are used).
    let mut stats: Vec<Option<DomainStats>> = Vec::new();
    for (path, _) in &policies {
        stats.push(domain_of(path)?);
    }
    // Features are computed only where a rule reads them: the chosen one, or the scores of the
    // domain rules beside it (with --truth).
    let use_domain =
        stats.iter().all(Option::is_some) && (a.method.needs_domain() || a.truth.is_some());
    if a.method.needs_domain() && !use_domain {
        let missing: Vec<String> = policies
            .iter()
            .zip(&stats)
            .filter(|(_, s)| s.is_none())
            .map(|((p, _), _)| p.display().to_string())
            .collect();
        bail!(
            "--method {} weighs each teacher by the domain statistics of its upload, which {} do(es) \
not carry: export each with `fil export-weights MODEL --data ITS_TRAINING_DATA`",
            a.method,
            missing.join(", ")
        );
    }
    if a.method.needs_truth() && a.truth.is_none() {
        bail!(
            "--method {} needs --truth (the cloud's labelled scenes)",
            a.method
        );
    }
    let meta = reader.read_meta()?;
    let scenes: Vec<String> = meta.iter().map(|(m, _)| m.scene_id.clone()).collect();
    let styles: Vec<String> = meta.iter().map(|(m, _)| m.style.clone()).collect();
    drop(meta);
    let clusters = scene_clusters(&reader, a, &scenes, &styles)?;
    let scene_index: BTreeMap<&str, u64> = scenes
        .iter()
        .enumerate()
        .map(|(i, s)| (s.as_str(), i as u64))
        .collect();
    let mut preds: Vec<BTreeMap<String, f32>> = Vec::new();
    let mut domain: Vec<(DomainStats, BTreeMap<String, f32>)> = Vec::new();
    for (((path, policy), id), st) in policies.iter().zip(&ids).zip(&stats) {
        let context = || {
            format!(
                "running model {id} ({}) on {}",
                path.display(),
                a.data.display()
            )
        };
        let predicted: Vec<(String, f32)> = match st.as_ref().filter(|_| use_domain) {
            Some(st) => {
                let feats = fil_train::predict_dataset_features(policy, &reader, a.batch, st.layer)
                    .with_context(context)?;
                if let Some(f) = feats.iter().find(|f| f.features.len() != st.dim()) {
                    bail!(
                        "{}: its domain statistics describe features of width {}, its layer fc{} gives {} (scene {})",
                        path.display(),
                        st.dim(),
                        st.layer,
                        f.features.len(),
                        f.scene_id
                    );
                }
                let scores = feats
                    .iter()
                    .map(|f| (f.scene_id.clone(), st.score(&f.features)))
                    .collect();
                domain.push((st.clone(), scores));
                feats
                    .into_iter()
                    .map(|f| (f.scene_id, f.steering))
                    .collect()
            }
            None => fil_train::predict_dataset(policy, &reader, a.batch).with_context(context)?,
        };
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
    let truth = match &a.truth {
        Some(t) => Some(read_truth(t, &scenes)?),
        None => None,
    };
    let ev = Evidence {
        scenes: &scenes,
        styles: &styles,
        clusters: &clusters,
        preds: &preds,
        domain: use_domain.then_some(domain.as_slice()),
        truth: truth.as_ref(),
        seed: a.seed,
    };
    let fused = fuse_method(&ev, &a.method)
        .with_context(|| format!("fusing the predictions of {}", ids.join(", ")))?;
    let unlabeled = fused.rows.iter().filter(|r| r.fused.is_none()).count();
    let table = FusionTable {
        model_ids: ids.clone(),
        method: a.method.to_string(),
        rows: fused.rows.clone(),
        extra: serde_json::json!({
            "data": names.map_or_else(|| a.data.display().to_string(), |n| n.data.clone()),
            "dataset_hash": reader.info().content_hash,
            "models": names.map_or_else(
                || a.models.iter().map(|m| m.display().to_string()).collect::<Vec<_>>(),
                |n| n.models.clone(),
            ),
            "missing_predictions": table_missing(&preds, scenes.len()),
            "scenes_without_label": unlabeled,
            "scenes_left_out": fused.left_out,
            "labelled_scenes_used": fused.labelled.len(),
            "teacher_weight_by_style": fused.weights,
            "clusters": a.clusters.to_string(),
            "corrupted": corrupt.iter().map(|(k, v)| format!("{k}:{v:?}")).collect::<Vec<_>>(),
        }),
    };
    let mut outputs = fil_formats::OutputSet::new();
    if let (Some(truth_path), Some(labels)) = (&a.truth, &truth) {
        let mut q = quality(truth_path, labels, &ev, &ids, &a.method, &fused)?;
        q["clusters"] = a.clusters.to_string().into();
        if a.clusters != Clusters::Style {
            // How the image clusters fall across the styles the cloud did not use.
            let mut by: BTreeMap<&str, BTreeMap<&str, u64>> = BTreeMap::new();
            for (c, st) in clusters.iter().zip(&styles) {
                *by.entry(c).or_default().entry(st).or_default() += 1;
            }
            q["scenes_by_cluster_and_style"] = serde_json::to_value(by)?;
        }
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
        "fused {} scenes from {} models by {} ({} scenes without a label, {} of them left out) -> {}",
        scenes.len(),
        ids.len(),
        a.method,
        unlabeled,
        fused.left_out,
        a.output.display()
    ));
    Ok(())
}

/// Each scene's cluster under `--clusters`: its style, or `cK` for the K image clusters (the
/// k-means of the image statistics of each scene or each drive, seeded by `--seed`).
fn scene_clusters(
    reader: &FrameReader,
    a: &FuseArgs,
    scenes: &[String],
    styles: &[String],
) -> Result<Vec<String>> {
    let Clusters::Image { k, per_drive, .. } = a.clusters else {
        return Ok(styles.to_vec());
    };
    let held: Vec<_> = reader.info().images.iter().map(|s| s.sensor).collect();
    let sensors = a
        .clusters
        .sensors(&held)
        .with_context(|| a.data.display().to_string())?;
    let specs: Vec<_> = reader
        .info()
        .images
        .iter()
        .filter(|s| sensors.contains(&s.sensor))
        .cloned()
        .collect();
    let mut stats = Vec::with_capacity(scenes.len());
    let mut drives = Vec::with_capacity(scenes.len());
    for g in 0..reader.num_row_groups() {
        for f in reader
            .read_row_group(g, &sensors)
            .with_context(|| format!("reading {}", a.data.display()))?
        {
            let mut s = SceneStatistics::default();
            for spec in &specs {
                let raw = f.images.get(&spec.sensor).with_context(|| {
                    format!(
                        "{}: scene {} has no {} image",
                        a.data.display(),
                        f.meta.scene_id,
                        spec.sensor
                    )
                })?;
                s.add(spec.sensor, raw, spec.height as usize, spec.width as usize)
                    .with_context(|| format!("{}: scene {}", a.data.display(), f.meta.scene_id))?;
            }
            if scenes.get(stats.len()) != Some(&f.meta.scene_id) {
                bail!(
                    "{}: row {} is scene {}, which its metadata did not list there",
                    a.data.display(),
                    stats.len(),
                    f.meta.scene_id
                );
            }
            stats.push(s);
            drives.push(u64::from(f.meta.episode_index));
        }
    }
    if stats.len() != scenes.len() {
        bail!(
            "{}: {} rows of images for {} scenes",
            a.data.display(),
            stats.len(),
            scenes.len()
        );
    }
    let of = if per_drive {
        let (means, drive_of) = fil_train::group_means(&stats, &drives);
        let c = fil_train::kmeans(&means, k, a.seed).context("clustering the drives' images")?;
        drive_of.into_iter().map(|d| c[d]).collect()
    } else {
        fil_train::kmeans(&stats, k, a.seed).context("clustering the scenes' images")?
    };
    Ok(of.into_iter().map(|c| format!("c{c}")).collect())
}

/// The domain statistics an upload carries (`provenance.domain`), checked; `None` if it has none.
fn domain_of(path: &std::path::Path) -> Result<Option<DomainStats>> {
    let (meta, _) =
        fil_formats::read_model(path).with_context(|| format!("reading {}", path.display()))?;
    let Some(d) = meta.provenance.get("domain") else {
        return Ok(None);
    };
    let stats: DomainStats = serde_json::from_value(d.clone()).with_context(|| {
        format!(
            "{}: provenance.domain is not domain statistics",
            path.display()
        )
    })?;
    stats
        .check()
        .with_context(|| format!("{}: provenance.domain", path.display()))?;
    Ok(Some(stats))
}

/// The withheld labels of `truth` by scene id; at least one of them for a scene of the data.
fn read_truth(truth: &std::path::Path, scenes: &[String]) -> Result<BTreeMap<String, f32>> {
    let t = FrameReader::open(truth).with_context(|| format!("opening {}", truth.display()))?;
    // One full pass first, as for the data: the stored content hash and every label's range.
    t.verify()
        .with_context(|| format!("verifying {}", truth.display()))?;
    let labels: BTreeMap<String, f32> = t
        .read_meta()
        .with_context(|| format!("reading {}", truth.display()))?
        .into_iter()
        .filter_map(|(m, l)| l.map(|l| (m.scene_id, l.steering)))
        .collect();
    if !scenes.iter().any(|s| labels.contains_key(s)) {
        bail!(
            "{}: its labels are for other scenes (none of the data's scene ids)",
            truth.display()
        );
    }
    Ok(labels)
}

/// The fusion methods the quality table scores beside the one chosen: the per-scene rules, CRH,
/// calibration at several budgets and, where the uploads carry domain statistics, the domain rules.
fn scored_methods(domain: bool) -> Vec<FusionMethod> {
    let mut m: Vec<FusionMethod> = [
        "median",
        "mean",
        "trimmed-mean:0.2",
        "crh:10",
        "calibrated:30",
        "calibrated:100",
        "calibrated:300",
        "stacked:30",
        "stacked:100",
        "stacked:300",
    ]
    .iter()
    .filter_map(|s| s.parse().ok())
    .collect();
    if domain {
        m.push(FusionMethod::DomainMedian);
        m.push(FusionMethod::Abstain {
            score: 1.0,
            tau: 0.3,
        });
    }
    m
}

/// MAE, RMSE and count of `(prediction, truth)` pairs, overall and per style.
fn scored(
    pairs: impl Iterator<Item = (usize, f32, f32)>,
    styles: &[String],
) -> (serde_json::Value, BTreeMap<String, f64>) {
    let pairs: Vec<(usize, f32, f32)> = pairs.collect();
    let (mae, rmse, n) = errors(pairs.iter().map(|p| (p.1, p.2)));
    let mut by: BTreeMap<String, Vec<(f32, f32)>> = BTreeMap::new();
    for &(i, p, t) in &pairs {
        by.entry(styles[i].clone()).or_default().push((p, t));
    }
    let by_style = by
        .into_iter()
        .map(|(s, v)| (s, errors(v.into_iter()).0))
        .collect::<BTreeMap<_, _>>();
    (
        serde_json::json!({"mae": mae, "rmse": rmse, "scenes": n}),
        by_style,
    )
}

/// Scores every single model and every fusion method against the withheld ground truth, overall
/// and per style, with the chosen method's teacher weights per style and the scenes it left out.
fn quality(
    truth: &std::path::Path,
    labels: &BTreeMap<String, f32>,
    ev: &Evidence<'_>,
    ids: &[String],
    chosen: &FusionMethod,
    fused: &Fused,
) -> Result<serde_json::Value> {
    let shared = ev.scenes.iter().filter(|s| labels.contains_key(*s)).count();
    let index: BTreeMap<&str, usize> = ev
        .scenes
        .iter()
        .enumerate()
        .map(|(i, s)| (s.as_str(), i))
        .collect();
    let entry = |source: String, kind: &str, pairs: Vec<(usize, f32, f32)>| {
        let (mut v, by_style) = scored(pairs.into_iter(), ev.styles);
        v["source"] = source.into();
        v["kind"] = kind.into();
        v["mae_by_style"] = serde_json::to_value(by_style).unwrap_or_default();
        v
    };
    let mut sources = Vec::new();
    for (id, p) in ids.iter().zip(ev.preds) {
        let pairs = p
            .iter()
            .filter_map(|(s, v)| Some((*index.get(s.as_str())?, *v, *labels.get(s)?)))
            .collect();
        sources.push(entry(id.clone(), "model", pairs));
    }
    let score_rows = |rows: &[FusionRow], skip: &BTreeSet<String>| -> Vec<(usize, f32, f32)> {
        rows.iter()
            .enumerate()
            .filter(|(_, r)| !skip.contains(&r.scene_id))
            .filter_map(|(i, r)| Some((i, r.fused?, *labels.get(&r.scene_id)?)))
            .collect()
    };
    let mut methods = scored_methods(ev.domain.is_some());
    // The chosen method is always scored (the oracle too: its row shows the ceiling is the truth).
    if !methods.contains(chosen) {
        methods.push(chosen.clone());
    }
    for m in methods {
        let f = if &m == chosen {
            None
        } else {
            Some(fuse_method(ev, &m)?)
        };
        let f = f.as_ref().unwrap_or(fused);
        // Calibration scenes are labelled with the truth itself: scored on the others only.
        let mut v = entry(m.to_string(), "fusion", score_rows(&f.rows, &f.labelled));
        v["scenes_left_out"] = f.left_out.into();
        v["teacher_weight_by_style"] = serde_json::to_value(&f.weights)?;
        sources.push(v);
    }
    let mean_label = labels.values().map(|v| f64::from(*v)).sum::<f64>() / labels.len() as f64;
    let pairs = ev
        .scenes
        .iter()
        .enumerate()
        .filter_map(|(i, s)| Some((i, mean_label as f32, *labels.get(s)?)))
        .collect();
    sources.push(entry("predict-the-mean".into(), "baseline", pairs));
    // Where the uploads describe their domains: each teacher's median domain score per style, as
    // a multiple of its own training frames' 90th percentile (about 0.8 on its own domain).
    let mut domain_scores = serde_json::Map::new();
    if let Some(d) = ev.domain {
        for (id, (stats, scores)) in ids.iter().zip(d) {
            let mut by: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
            for (i, s) in ev.scenes.iter().enumerate() {
                if let Some(v) = scores.get(s) {
                    by.entry(ev.styles[i].as_str())
                        .or_default()
                        .push(f64::from(*v) / f64::from(stats.quantiles[1]));
                }
            }
            let med: BTreeMap<&str, f64> = by
                .into_iter()
                .map(|(st, mut v)| {
                    v.sort_by(f64::total_cmp);
                    (st, v[v.len() / 2])
                })
                .collect();
            domain_scores.insert(id.clone(), serde_json::to_value(med)?);
        }
    }
    Ok(serde_json::json!({
        "truth": truth.display().to_string(),
        "domain_score_by_style": domain_scores,
        "scenes_scored": shared,
        "method": chosen.to_string(),
        "teachers": ids,
        "teacher_weight_by_style": fused.weights,
        "scenes_left_out": fused.left_out,
        "sources": sources,
    }))
}

/// The scoring table as aligned text.
fn quality_table(q: &serde_json::Value) -> String {
    let sources: Vec<&serde_json::Value> = q["sources"].as_array().into_iter().flatten().collect();
    let styles: BTreeSet<String> = sources
        .iter()
        .filter_map(|r| r["mae_by_style"].as_object())
        .flat_map(|m| m.keys().cloned())
        .collect();
    let mut s = format!(
        "{:<24} {:<9} {:>8} {:>8} {:>7}",
        "source", "kind", "MAE", "RMSE", "scenes"
    );
    for st in &styles {
        s.push_str(&format!(" {:>11}", st.chars().take(11).collect::<String>()));
    }
    s.push('\n');
    for row in sources {
        s.push_str(&format!(
            "{:<24} {:<9} {:>8.4} {:>8.4} {:>7}",
            row["source"].as_str().unwrap_or(""),
            row["kind"].as_str().unwrap_or(""),
            row["mae"].as_f64().unwrap_or(f64::NAN),
            row["rmse"].as_f64().unwrap_or(f64::NAN),
            row["scenes"].as_u64().unwrap_or(0)
        ));
        for st in &styles {
            s.push_str(&format!(
                " {:>11.4}",
                row["mae_by_style"][st.as_str()]
                    .as_f64()
                    .unwrap_or(f64::NAN)
            ));
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use fil_train::FusionRule;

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
