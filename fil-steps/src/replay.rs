//! `fil cloud replay`: rebuilds a published guide generation from its manifest alone and checks
//! that the rebuilt guide is the published one, byte for byte (determinism of the cloud).
//!
//! The manifest names everything the cloud used: the uploads fused (each fetched by its upload
//! manifest, its blob checked against the hash the generation recorded), the fusion rule, the
//! cloud's dataset (by content hash: `--data` must be that dataset), the training settings and the
//! fused labels. The replay reruns the fusion and the guide training through the same code as
//! `fil cloud serve` ([`crate::generation`]); the rebuilt labels must be the stored
//! fused-labels blob and the rebuilt guide must hash to the manifest's guide. The labels' metadata
//! names the cloud's local files (its `--data` and working folder); those names are taken over
//! from the stored labels, since they name files, not content.
//!
//! Training is bitwise reproducible for the same thread count: a generation trained with
//! `--threads 0` (every core) replays identically on a machine with as many cores. A guide file
//! also records the version of fil that trained it.
//!
//! Nothing is written on failure: the work happens in a temporary folder (or `--work`), and
//! `-o` receives the guide only when it is identical.

use std::path::PathBuf;

use crate::bail;
use crate::error::{Context, Result};
use clap::Args;
use fil_exchange::Exchange;
use fil_formats::{FrameReader, Sensor};
use fil_train::FusionRule;

use crate::fuse::InputNames;
use crate::generation::{self, GuideSettings};
use crate::progress;
use crate::FIL_VERSION;

/// Largest upload or fused-labels blob a replay downloads, in bytes.
const MAX_BLOB_BYTES: u64 = 1 << 30;

/// Arguments of `fil cloud replay`.
#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// The exchange (as for `fil cloud serve`).
    #[arg(long)]
    pub exchange: String,
    /// The generation to rebuild (1, 2, ...).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub generation: u64,
    /// The generation's sensor.
    #[arg(long)]
    pub sensor: Sensor,
    /// The cloud's own dataset: its content hash must be the manifest's `cloud_data_hash`.
    #[arg(long)]
    pub data: PathBuf,
    /// Inference batch size of the fusion (as the cloud's `--batch`).
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Working folder for the fetched uploads and the rebuilt labels and guide (kept). Default: a
    /// temporary folder, removed at the end.
    #[arg(long)]
    pub work: Option<PathBuf>,
    /// Where to write the rebuilt guide (only when it is identical to the published one).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
}

/// Runs `fil cloud replay`.
pub fn run(a: &ReplayArgs) -> Result<()> {
    let sensor = a.sensor.name();
    let what = format!("{sensor}/{}", a.generation);
    if let Some(o) = &a.output {
        fil_formats::check_writable(o).with_context(|| format!("output {}", o.display()))?;
    }
    let data_hash = FrameReader::open(&a.data)
        .with_context(|| format!("opening {}", a.data.display()))?
        .info()
        .content_hash
        .clone();
    let ex = Exchange::open(&a.exchange)
        .with_context(|| format!("opening the exchange {}", a.exchange))?;
    let g = ex
        .generation(sensor, a.generation)
        .with_context(|| format!("reading generation {what} of {}", a.exchange))?;
    if g.cloud_data_hash != data_hash {
        bail!(
            "--data {} is not the cloud dataset generation {what} was built from: its content hash \
             is {data_hash}, the manifest's cloud_data_hash is {}",
            a.data.display(),
            g.cloud_data_hash
        );
    }
    let settings = GuideSettings::from_json(&g.train)
        .with_context(|| format!("generation {what}: its training settings"))?;
    let rule: FusionRule = g
        .fusion
        .parse()
        .with_context(|| format!("generation {what}: its fusion rule `{}`", g.fusion))?;
    let mut notes = String::new();
    if g.fil_version != FIL_VERSION {
        notes.push_str(&format!(
            "; fil {} built the generation, this is fil {FIL_VERSION} (a guide file records the \
             version that trained it)",
            g.fil_version
        ));
    }
    if settings.opts.threads == 0 {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        notes.push_str(&format!(
            "; the guide was trained with --threads 0 (every core): it replays identically on a \
             machine with as many cores as the cloud's (this one has {cores})"
        ));
    }

    let temp = match &a.work {
        Some(_) => None,
        None => Some(
            tempfile::Builder::new()
                .prefix("fil-replay-")
                .tempdir()
                .context("creating a temporary working folder")?,
        ),
    };
    let work = match (&a.work, &temp) {
        (Some(w), _) => {
            std::fs::create_dir_all(w)
                .with_context(|| format!("creating the working folder {}", w.display()))?;
            w.clone()
        }
        (None, Some(t)) => t.path().to_path_buf(),
        (None, None) => bail!("no working folder"),
    };

    // The uploads, as the cloud fused them (the manifest's order).
    let mut models = Vec::new();
    for input in &g.uploads {
        let (m, _) = ex
            .upload(&input.upload)
            .with_context(|| format!("reading upload {} of generation {what}", input.upload))?;
        if m.blob.sha256 != input.sha256 {
            bail!(
                "upload {}: its manifest names blob {}, but generation {what} fused blob {}",
                input.upload,
                m.blob.sha256,
                input.sha256
            );
        }
        models.push(
            generation::fetch_upload(&ex, &m.blob, &work, MAX_BLOB_BYTES)
                .with_context(|| format!("downloading upload {}", input.upload))?,
        );
    }

    // The stored labels: the reference, and the names of the cloud's files they record.
    let stored = ex
        .get_blob(&g.fused_labels, MAX_BLOB_BYTES)
        .with_context(|| format!("downloading the fused labels of generation {what}"))?;
    let stored_path = work.join(format!(
        "fused-stored-{}.parquet",
        &g.fused_labels.sha256[..16]
    ));
    fil_formats::write_bytes_atomic(&stored_path, &stored)
        .with_context(|| format!("writing {}", stored_path.display()))?;
    let table = fil_formats::read_fusion(&stored_path).with_context(|| {
        format!(
            "generation {what}: its fused labels (blob {})",
            g.fused_labels.sha256
        )
    })?;
    let names = InputNames::of(&table).with_context(|| {
        format!(
            "generation {what}: its fused labels (blob {}) record no names of their inputs",
            g.fused_labels.sha256
        )
    })?;
    if names.models.len() != models.len() {
        bail!(
            "generation {what}: its fused labels (blob {}) fuse {} models, but its manifest lists \
             {} uploads",
            g.fused_labels.sha256,
            names.models.len(),
            models.len()
        );
    }

    let tag = generation::tag(&g.uploads, &g.cloud_data_hash)?;
    let fused = work.join(format!("fused-{tag}.parquet"));
    generation::fuse_uploads(
        &a.data,
        models,
        rule,
        a.batch,
        settings.opts.seed,
        &fused,
        Some(&names),
        None,
    )?;
    let fused_sha =
        fil_formats::file_sha256(&fused).with_context(|| format!("hashing {}", fused.display()))?;
    if fused_sha != g.fused_labels.sha256 {
        bail!(
            "replayed {what} differs: the rebuilt fused labels have sha256 {fused_sha}, the \
             manifest's fused labels {}{notes}",
            g.fused_labels.sha256
        );
    }
    progress::log(format!(
        "replay {what}: fused labels identical (sha256 {fused_sha})"
    ));

    let guide = work.join(format!("guide-{sensor}-g{}.safetensors", g.generation));
    generation::train_guide(&a.data, &fused, a.sensor, g.generation, &settings, &guide)?;
    let guide_sha =
        fil_formats::file_sha256(&guide).with_context(|| format!("hashing {}", guide.display()))?;
    if guide_sha != g.guide.sha256 {
        bail!(
            "replayed {what} differs: the rebuilt guide has sha256 {guide_sha}, the manifest's \
             guide {}{notes}",
            g.guide.sha256
        );
    }
    if let Some(o) = &a.output {
        let bytes =
            std::fs::read(&guide).with_context(|| format!("reading {}", guide.display()))?;
        fil_formats::write_bytes_atomic(o, &bytes)
            .with_context(|| format!("writing {}", o.display()))?;
    }
    progress::print(format!("replayed {what}: identical (sha256 {guide_sha})"));
    Ok(())
}
