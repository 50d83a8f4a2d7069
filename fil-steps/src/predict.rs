//! `fil predict`: a policy's steering for every frame of a dataset, as a Parquet table.
//!
//! The batches are the ones `evaluate --data` runs ([`fil_train::predict_dataset`]: row group by
//! row group, `--batch` rows at a time), so a frame's prediction is the one the offline metrics
//! score. The table ([`fil_formats::predictions`]) keeps each frame's identity and, where the
//! dataset is labelled, its expert steering beside the prediction; its metadata names the model
//! and the dataset by their hashes.

use std::path::PathBuf;

use clap::Args;
use fil_formats::{file_sha256, write_predictions, FrameReader, PredictionRow};
use fil_train::Policy;

use crate::bail;
use crate::error::{Context, Result};
use crate::progress;

/// Arguments of `fil predict`.
#[derive(Args, Debug, Clone)]
pub struct PredictArgs {
    /// The policy (.safetensors: a private, guide, transferred or standard model, or an upload).
    #[arg(long)]
    pub model: PathBuf,
    /// The frames (a dataset holding the model's sensor at its input size; labels optional).
    #[arg(long)]
    pub data: PathBuf,
    /// Inference batch size (the predictions do not depend on it).
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Worker threads (0 = all cores; the predictions do not depend on it).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Seed (accepted for uniformity; inference is deterministic without randomness).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output table (.parquet).
    #[arg(short, long)]
    pub output: PathBuf,
}

/// What [`predict`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct PredictSummary {
    /// Frames predicted.
    pub frames: usize,
    /// Mean absolute error against the dataset's labels, where it is labelled.
    pub mae: Option<f64>,
}

/// Runs `fil predict`: checks the output path, the model and the dataset (its stored content hash
/// and every value) before anything is written, then writes the table atomically.
pub fn predict(a: &PredictArgs) -> Result<PredictSummary> {
    if a.batch == 0 {
        bail!("--batch must be at least 1");
    }
    fil_formats::check_writable(&a.output)
        .with_context(|| format!("output {}", a.output.display()))?;
    let (policy, meta) =
        Policy::load(&a.model).with_context(|| format!("loading {}", a.model.display()))?;
    let model_sha256 =
        file_sha256(&a.model).with_context(|| format!("reading {}", a.model.display()))?;
    let reader =
        FrameReader::open(&a.data).with_context(|| format!("opening {}", a.data.display()))?;
    reader
        .verify()
        .with_context(|| format!("verifying {}", a.data.display()))?;
    fil_train::check_dataset(policy.spec(), &reader)
        .with_context(|| format!("{} for {}", a.data.display(), a.model.display()))?;
    let frames = reader
        .read_meta()
        .with_context(|| format!("reading {}", a.data.display()))?;
    progress::log(format!(
        "predicting {} frames of {} with {} ({})",
        frames.len(),
        a.data.display(),
        meta.model_id,
        meta.sensor
    ));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads)
        .build()?;
    let preds = pool
        .install(|| fil_train::predict_dataset(&policy, &reader, a.batch))
        .with_context(|| format!("running {} on {}", meta.model_id, a.data.display()))?;
    if preds.len() != frames.len() {
        bail!(
            "{}: {} predictions for {} frames",
            a.data.display(),
            preds.len(),
            frames.len()
        );
    }
    let mut rows = Vec::with_capacity(frames.len());
    for ((scene, steering), (m, labels)) in preds.into_iter().zip(frames) {
        if scene != m.scene_id {
            bail!(
                "{}: predictions out of row order ({scene} where {} was read)",
                a.data.display(),
                m.scene_id
            );
        }
        rows.push(PredictionRow {
            scene_id: m.scene_id,
            episode_index: m.episode_index,
            frame_index: m.frame_index,
            timestamp_ns: m.timestamp_ns,
            steering,
            expert_steering: labels.map(|l| l.steering),
        });
    }
    let extra = serde_json::json!({
        "model_id": meta.model_id,
        "model_role": meta.role.to_string(),
        "sensor": meta.sensor.name(),
        "model_sha256": model_sha256,
        "dataset_content_hash": reader.info().content_hash,
    });
    write_predictions(&a.output, &rows, extra)
        .with_context(|| format!("writing {}", a.output.display()))?;
    let labelled: Vec<(f32, f32)> = rows
        .iter()
        .filter_map(|r| r.expert_steering.map(|e| (r.steering, e)))
        .collect();
    let mae = (!labelled.is_empty()).then(|| crate::stats::errors(labelled.iter().copied()).0);
    let summary = PredictSummary {
        frames: rows.len(),
        mae,
    };
    progress::print(match summary.mae {
        Some(mae) => format!(
            "{}: {} frames, MAE {mae:.4} against the labels",
            a.output.display(),
            summary.frames
        ),
        None => format!("{}: {} frames", a.output.display(), summary.frames),
    });
    Ok(summary)
}
