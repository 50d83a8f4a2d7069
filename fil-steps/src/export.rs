//! `fil export-weights`: the "parameters transmitting" step — what leaves the robot.

use crate::bail;
use crate::error::{Context, Result};
use crate::progress;
use clap::{Args, ValueEnum};
use fil_formats::{model_hash, read_model_integrity, write_model, FrameReader, StoreDtype};
use fil_train::Policy;
use std::path::PathBuf;

/// Storage precision of an upload.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Dtype {
    /// 32-bit floats (bit-exact parameters).
    F32,
    /// 16-bit floats (half the bytes).
    F16,
}

/// Arguments of `fil export-weights`.
#[derive(Args, Debug, Clone)]
pub struct ExportArgs {
    /// The robot's private model.
    pub model: PathBuf,
    /// The private dataset it was trained on: the upload then carries the domain statistics of
    /// the model's features over it (`provenance.domain`: mean, PCA basis, score quantiles; a few
    /// KB, never a frame), which `fuse-label --method domain-median|abstain` weight teachers by;
    /// and the bytes that stay home are reported.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// The hidden fully connected layer whose output describes the domain (`fc0` is the first).
    #[arg(long, default_value_t = 0)]
    pub domain_layer: usize,
    /// Principal directions kept in the domain statistics.
    #[arg(long, default_value_t = fil_train::domain::DEFAULT_DIRECTIONS)]
    pub domain_directions: usize,
    /// Send no domain statistics, even with `--data` (the paper's upload: parameters only).
    #[arg(long)]
    pub no_domain: bool,
    /// Inference batch size (domain statistics).
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Storage precision.
    #[arg(long, value_enum, default_value = "f32")]
    pub dtype: Dtype,
    /// Seed (accepted for uniformity; export is deterministic without randomness).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Export a model that carries no stored hashes (written by an older fil), whose weights
    /// therefore cannot be verified (the CLI's global `--no-verify`, which also stops the hash
    /// checks of every read: see `fil_formats::hash::skip_hash_checks`).
    #[arg(skip)]
    pub no_verify: bool,
    /// Output upload (.safetensors).
    #[arg(short, long)]
    pub output: PathBuf,
}

/// Runs `fil export-weights`.
///
/// Everything that can fail is checked before the upload is written: the output path, the
/// `--data` file, and the model itself (its stored hashes, every value finite).
pub fn run(a: &ExportArgs) -> Result<()> {
    fil_formats::check_writable(&a.output)
        .with_context(|| format!("output {}", a.output.display()))?;
    let home = match &a.data {
        Some(d) => Some(
            std::fs::metadata(d)
                .with_context(|| format!("reading {}", d.display()))?
                .len(),
        ),
        None => None,
    };
    let (mut meta, tensors, integrity) =
        read_model_integrity(&a.model).with_context(|| format!("reading {}", a.model.display()))?;
    if integrity.is_none() {
        if !a.no_verify {
            bail!(
                "{}: the model stores no model_hash (written by an older fil), so its weights cannot be \
verified; retrain it, or pass --no-verify to export it unverified",
                a.model.display()
            );
        }
        progress::log(format!(
            "--no-verify: exporting {} without checking its weights against a stored hash",
            a.model.display()
        ));
    }
    // read_model has already refused tensors that are not declared parameters; refuse the reverse too.
    for (name, shape) in &meta.params {
        match tensors.iter().find(|t| &t.name == name) {
            Some(t) if &t.shape == shape => {}
            _ => bail!(
                "{}: declared parameter `{name}` is missing or has another shape",
                a.model.display()
            ),
        }
    }
    let domain = match (&a.data, a.no_domain) {
        (Some(d), false) => Some(domain_stats(a, d)?),
        _ => None,
    };
    let hash = model_hash(&tensors);
    let dtype = match a.dtype {
        Dtype::F32 => StoreDtype::F32,
        Dtype::F16 => StoreDtype::F16,
    };
    if let serde_json::Value::Object(p) = &mut meta.provenance {
        p.insert(
            "export".into(),
            serde_json::json!({"content_hash": hash, "dtype": format!("{:?}", a.dtype).to_lowercase()}),
        );
        if let Some(d) = &domain {
            p.insert("domain".into(), serde_json::to_value(d)?);
        }
    }
    write_model(&a.output, &meta, &tensors, dtype)
        .with_context(|| format!("writing {}", a.output.display()))?;
    let sent = std::fs::metadata(&a.output).map(|m| m.len()).unwrap_or(0);
    let params: usize = tensors.iter().map(|t| t.data.len()).sum();
    let mut line = format!(
        "upload {}: {} tensors, {} parameters, {} bytes ({:?}), content hash {}",
        meta.model_id,
        tensors.len(),
        params,
        sent,
        a.dtype,
        &hash[..16.min(hash.len())]
    );
    if let Some(d) = &domain {
        line.push_str(&format!(
            "; domain statistics of fc{} over {} frames ({} directions, score quantiles {:.2}/{:.2}/{:.2})",
            d.layer, d.frames, d.basis.len(), d.quantiles[0], d.quantiles[1], d.quantiles[2]
        ));
    }
    if let Some(home) = home {
        line.push_str(&format!(
            "; private data staying home: {} bytes ({:.1}x the upload)",
            home,
            home as f64 / sent.max(1) as f64
        ));
    }
    progress::print(&line);
    progress::log(format!("-> {}", a.output.display()));
    Ok(())
}

/// The domain statistics of the model's features over its own training data.
fn domain_stats(a: &ExportArgs, data: &std::path::Path) -> Result<fil_train::DomainStats> {
    let (policy, _) =
        Policy::load(&a.model).with_context(|| format!("loading {}", a.model.display()))?;
    let reader = FrameReader::open(data).with_context(|| format!("opening {}", data.display()))?;
    reader
        .verify()
        .with_context(|| format!("verifying {}", data.display()))?;
    let feats = fil_train::predict_dataset_features(&policy, &reader, a.batch, a.domain_layer)
        .with_context(|| {
            format!(
                "running {} on its training data {}",
                a.model.display(),
                data.display()
            )
        })?;
    let dim = feats.first().map_or(0, |f| f.features.len());
    let flat: Vec<f32> = feats
        .iter()
        .flat_map(|f| f.features.iter().copied())
        .collect();
    fil_train::DomainStats::fit(&flat, dim, a.domain_directions, a.domain_layer).with_context(
        || {
            format!(
                "describing the domain of {} on {}",
                a.model.display(),
                data.display()
            )
        },
    )
}
