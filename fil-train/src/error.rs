//! The error type of every fallible `fil-train` function.

use std::path::PathBuf;

use fil_formats::Sensor;

/// Everything that can go wrong while building, training, running or saving a policy.
///
/// Variants that come from a file name it; the message says what is wrong and, where it helps,
/// what would be accepted instead.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Reading or writing an artifact failed (the inner error names the file).
    #[error(transparent)]
    Format(#[from] fil_formats::FormatError),
    /// A tensor operation failed inside candle.
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// The dataset has no image column for the sensor the policy needs.
    #[error("{}: dataset has no `{}` images (it holds: {})", path.display(), sensor, available.join(", "))]
    MissingSensor {
        path: PathBuf,
        sensor: Sensor,
        available: Vec<String>,
    },
    /// The dataset's images do not have the size the policy was built for.
    #[error(
        "{}: `{sensor}` images are {}x{} (HxW) but the model expects {}x{}",
        path.display(), found.0, found.1, expected.0, expected.1
    )]
    InputShape {
        path: PathBuf,
        sensor: Sensor,
        expected: (u32, u32),
        found: (u32, u32),
    },
    /// A raw image handed to inference has the wrong number of bytes.
    #[error("raw `{sensor}` image has {found} bytes, expected {expected} (HxWx{bpp} for {h}x{w})")]
    RawLength {
        sensor: Sensor,
        expected: usize,
        found: usize,
        bpp: usize,
        h: u32,
        w: u32,
    },
    /// Labels were requested from a dataset that was written without them.
    #[error("{}: dataset is unlabelled (no action.steering column); use fused labels or a labelled dataset", path.display())]
    Unlabelled { path: PathBuf },
    /// After matching labels, nothing is left to train on.
    #[error("{}: no labelled rows to train on: {detail}", path.display())]
    NoLabelledRows { path: PathBuf, detail: String },
    /// A model file is valid safetensors with fil metadata, but not a policy this crate can rebuild.
    #[error("{}: not a fil-train policy: {detail}", path.display())]
    NotAPolicy { path: PathBuf, detail: String },
    /// A policy specification cannot be built or is inconsistent.
    #[error("invalid policy spec: {0}")]
    Spec(String),
    /// A training configuration value is out of range.
    #[error("invalid training configuration: {0}")]
    Config(String),
    /// Normalisation parameters are missing or malformed.
    #[error("invalid normalisation: {0}")]
    Normaliser(String),
    /// A fusion rule string could not be parsed.
    #[error("invalid fusion rule `{input}`: {detail} (expected median | mean | trimmed-mean:F with 0<=F<0.5 | weighted:W1,W2,.. | domain-median | abstain[:SCORE,TAU] | crh[:ITERATIONS] | calibrated:SCENES | oracle)")]
    FusionRule { input: String, detail: String },
    /// A robot's domain statistics cannot be fitted or are inconsistent.
    #[error("domain statistics: {0}")]
    Domain(String),
    /// Fusion was given inputs it cannot combine (empty, NaN, wrong weight count).
    #[error("cannot fuse predictions: {0}")]
    Fusion(String),
    /// Training produced a non-finite loss or parameter (a learning rate far too high, say):
    /// it stops, and no model is written.
    #[error("training diverged at epoch {epoch}, step {step}: {detail}; no model was written (lower --lr?)")]
    Diverged {
        epoch: u32,
        step: u64,
        detail: String,
    },
    /// A worker thread or thread pool failed.
    #[error("worker thread failed: {0}")]
    Thread(String),
}
