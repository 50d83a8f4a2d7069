//! `fil train-local`, `fil train-guide` and `fil transfer`: the three training steps of FIL.

use crate::bail;
use crate::error::{Context, Result};
use crate::progress;
use crate::units::show_bytes;
use clap::Args;
use fil_formats::{read_fusion, write_train_log, FrameReader, Role, Sensor};
use fil_train::{
    Balance, Freeze, Labels, LrSchedule, Normaliser, Policy, PolicySpec, Select, TrainConfig,
    TrainOutcome,
};
use std::path::{Path, PathBuf};

/// Training options shared by every training subcommand.
#[derive(Args, Debug, Clone)]
pub struct TrainOpts {
    /// Passes over the training data.
    #[arg(long, default_value_t = 10)]
    pub epochs: u32,
    /// Mini-batch size.
    #[arg(long, default_value_t = 32)]
    pub batch_size: usize,
    /// Learning rate (Adam).
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// L2 regularisation strength λ of the λ/2·‖θ‖² term.
    #[arg(long, default_value_t = 1e-4)]
    pub l2: f64,
    /// Seed of initialisation, split and shuffling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Share of episodes held out for validation.
    #[arg(long, default_value_t = 0.2)]
    pub val_fraction: f64,
    /// Random horizontal mirroring of the training images (steering negated), half the samples.
    #[arg(long)]
    pub augment: bool,
    /// Shuffle-buffer size in frames (bounds memory on large datasets).
    #[arg(long, default_value_t = 4096)]
    pub shuffle_buffer: usize,
    /// Refuse to start when the images the shuffle buffer (and the loader's queue) would hold
    /// exceed this size, e.g. 512M or 2G (a robot's computer, a laptop).
    #[arg(long, value_parser = crate::units::parse_bytes)]
    pub max_memory: Option<u64>,
    /// Loss weights by challenge kind and |steering| band: none, kind, steer or kind-steer
    /// (rare bins weigh more; see fil_train::balance).
    #[arg(long, default_value = "none")]
    pub balance: Balance,
    /// Learning-rate schedule over the epochs: constant, or cosine (annealed from --lr down to a
    /// few percent of it in the last epoch).
    #[arg(long, default_value = "constant")]
    pub lr_schedule: LrSchedule,
    /// Which epoch the model keeps: best-val (the lowest validation loss) or last.
    #[arg(long, default_value = "best-val")]
    pub select: Select,
    /// Training log (Parquet); default: beside the model, `<model>.log.parquet`.
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// Model id stored in the file (default: the output file's stem).
    #[arg(long)]
    pub model_id: Option<String>,
}

impl TrainOpts {
    fn config(&self, freeze: Freeze, lr_decision: Option<f64>) -> TrainConfig {
        TrainConfig {
            epochs: self.epochs,
            batch_size: self.batch_size,
            lr: self.lr,
            l2: self.l2,
            seed: self.seed,
            threads: self.threads,
            val_fraction: self.val_fraction,
            augment: self.augment,
            freeze,
            lr_decision,
            shuffle_buffer: self.shuffle_buffer,
            balance: self.balance,
            lr_schedule: self.lr_schedule,
            select: self.select,
        }
    }

    fn log_path(&self, model: &Path) -> PathBuf {
        self.log.clone().unwrap_or_else(|| {
            let stem = model
                .file_stem()
                .map(|s| s.to_string_lossy().to_string())
                .unwrap_or_default();
            model.with_file_name(format!("{stem}.log.parquet"))
        })
    }

    fn model_id(&self, model: &Path) -> String {
        self.model_id.clone().unwrap_or_else(|| {
            model
                .file_stem()
                .map(|s| s.to_string_lossy().to_string())
                .unwrap_or_else(|| "model".into())
        })
    }
}

/// Arguments of `fil train-local`.
#[derive(Args, Debug)]
pub struct TrainLocalArgs {
    /// The robot's private, labelled frame dataset.
    #[arg(long)]
    pub data: PathBuf,
    /// Sensor to learn from (rgb, depth, semantic).
    #[arg(long)]
    pub sensor: Sensor,
    /// Network family: pilotnet or vgg.
    #[arg(long, default_value = "pilotnet")]
    pub arch: String,
    /// Output model (.safetensors).
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub opts: TrainOpts,
}

/// Arguments of `fil train-guide`.
#[derive(Args, Debug)]
pub struct TrainGuideArgs {
    /// The cloud's unlabeled multi-sensor frame dataset.
    #[arg(long)]
    pub data: PathBuf,
    /// Fused labels from `fil fuse-label`.
    #[arg(long)]
    pub labels: PathBuf,
    /// Sensor of the guide policy.
    #[arg(long)]
    pub sensor: Sensor,
    /// Network family: pilotnet or vgg.
    #[arg(long, default_value = "pilotnet")]
    pub arch: String,
    /// Output model (.safetensors).
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub opts: TrainOpts,
}

/// Arguments of `fil transfer`.
#[derive(Args, Debug)]
pub struct TransferArgs {
    /// Guide policy received from the cloud: a model file, or a generation on an exchange,
    /// `exchange+<URL>#<sensor>[/<N>]` (the latest without `/N`; downloaded and sha256-checked
    /// next to `--output` as `guide_<sensor>_g<N>.safetensors`).
    #[arg(long)]
    pub guide: PathBuf,
    /// The robot's local, labelled frame dataset.
    #[arg(long)]
    pub data: PathBuf,
    /// Layers to freeze: conv (feature layers), none, or the first N layers.
    #[arg(long, default_value = "conv")]
    pub freeze: Freeze,
    /// Learning rate of the unfrozen decision layers (default: --lr).
    #[arg(long)]
    pub lr_decision: Option<f64>,
    /// Baseline: train the guide's architecture from scratch on the same data and budget (role `standard`).
    #[arg(long)]
    pub from_scratch: bool,
    /// Output model (.safetensors).
    #[arg(short, long)]
    pub output: PathBuf,
    #[command(flatten)]
    pub opts: TrainOpts,
}

fn build_spec(arch: &str, sensor: Sensor, h: u32, w: u32) -> Result<PolicySpec> {
    Ok(match arch {
        "pilotnet" => PolicySpec::pilotnet(sensor, h, w)?,
        "vgg" => PolicySpec::vgg(sensor, h, w)?,
        other => bail!("unknown --arch `{other}` (expected pilotnet or vgg)"),
    })
}

/// Checks, before any training, that the model and its log can be written: both folders exist
/// and accept files, neither path is a folder, and they are two different files.
fn check_outputs(out: &Path, opts: &TrainOpts) -> Result<()> {
    let log = opts.log_path(out);
    fil_formats::check_writable(out).with_context(|| format!("output {}", out.display()))?;
    fil_formats::check_writable(&log).with_context(|| format!("--log {}", log.display()))?;
    let resolved = |p: &Path| -> Option<PathBuf> {
        let dir = match p.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        Some(std::fs::canonicalize(dir).ok()?.join(p.file_name()?))
    };
    if resolved(out) == resolved(&log) {
        bail!(
            "--log {} is the model's own path: the log needs a file of its own",
            log.display()
        );
    }
    Ok(())
}

fn open_for(data: &Path, sensor: Sensor) -> Result<(FrameReader, u32, u32)> {
    let reader = FrameReader::open(data).with_context(|| format!("opening {}", data.display()))?;
    // One full pass before training: the stored content hash and every value (see verify).
    reader
        .verify()
        .with_context(|| format!("verifying {}", data.display()))?;
    let spec = reader
        .info()
        .images
        .iter()
        .find(|s| s.sensor == sensor)
        .cloned()
        .with_context(|| {
            let have: Vec<_> = reader
                .info()
                .images
                .iter()
                .map(|s| s.sensor.name())
                .collect();
            format!(
                "{} has no {} images (it holds: {})",
                data.display(),
                sensor,
                if have.is_empty() {
                    "none".to_string()
                } else {
                    have.join(", ")
                }
            )
        })?;
    Ok((reader, spec.height, spec.width))
}

/// Progress sink: the observer's bar where it draws one, one line per epoch otherwise.
struct Bar {
    pb: Option<Box<dyn progress::Bar>>,
    what: &'static str,
}

impl fil_train::Progress for Bar {
    fn epoch(&mut self, e: u32, of: u32) {
        match &self.pb {
            Some(pb) => pb.set_message(format!("{} {}/{}", self.what, e, of)),
            None => progress::log(format!("{}: epoch {}/{}", self.what, e, of)),
        }
    }
    fn step(&mut self, samples_seen: u64, loss: f64) {
        if let Some(pb) = &self.pb {
            pb.set_position(samples_seen);
            pb.set_message(format!("{} loss {loss:.4}", self.what));
        }
    }
}

fn run_training(
    policy: &mut Policy,
    reader: &FrameReader,
    labels: Labels,
    cfg: &TrainConfig,
    what: &'static str,
    max_memory: Option<u64>,
) -> Result<TrainOutcome> {
    if let Some(max) = max_memory {
        let per = policy.raw_len() as u64;
        let rows = reader.info().rows;
        if let Some(why) = memory_refusal(max, per, cfg.shuffle_buffer, rows, policy.sensor()) {
            bail!("{why}");
        }
    }
    let total = reader.info().rows * u64::from(cfg.epochs);
    let mut bar = Bar {
        pb: progress::bar(total, what),
        what,
    };
    let outcome = fil_train::train(policy, reader, labels, cfg, &mut bar)
        .with_context(|| format!("training on {}", reader.path().display()))?;
    if let Some(pb) = &bar.pb {
        pb.finish();
    }
    Ok(outcome)
}

/// Samples training holds at once with a shuffle buffer of `buffer` on a dataset of `rows`: the
/// buffer and the loader's queue ([`fil_train::CHANNEL_DEPTH`]), never more than the dataset
/// has, since each sample is in one of them at most once.
fn held_samples(buffer: usize, rows: u64) -> u64 {
    (buffer as u64)
        .saturating_add(fil_train::CHANNEL_DEPTH as u64)
        .min(rows)
}

/// Why `--max-memory MAX` refuses a training run whose images are `per` bytes each, with
/// `--shuffle-buffer buffer` on a dataset of `rows`, or `None` when they fit. The advice names a
/// buffer that fits (the largest, at least 1), or says that even the smallest does not and how
/// much it needs.
fn memory_refusal(
    max: u64,
    per: u64,
    buffer: usize,
    rows: u64,
    sensor: impl std::fmt::Display,
) -> Option<String> {
    let held = |b: usize| held_samples(b, rows).saturating_mul(per);
    let need = held(buffer);
    if need <= max {
        return None;
    }
    let queued = fil_train::CHANNEL_DEPTH;
    let head = format!(
        "--max-memory {}: a shuffle buffer of {buffer} {sensor} images ({} each, with {queued} more \
         queued; {rows} frames in the dataset) holds {}",
        show_bytes(max),
        show_bytes(per),
        show_bytes(need),
    );
    // The buffer is refused only while it and the queue are smaller than the dataset, so the
    // largest buffer that fits is what MAX leaves beside the queue.
    let fits = (max / per.max(1)).saturating_sub(queued as u64);
    Some(if fits >= 1 {
        let fits = usize::try_from(fits).unwrap_or(usize::MAX);
        format!(
            "{head}; use --shuffle-buffer {fits} or less (it holds {}), or raise --max-memory",
            show_bytes(held(fits))
        )
    } else {
        format!(
            "{head}; even a shuffle buffer of 1 holds {} with the queue: raise --max-memory to \
             at least that",
            show_bytes(held(1))
        )
    })
}

#[allow(clippy::too_many_arguments)]
fn save(
    policy: &Policy,
    out: &Path,
    opts: &TrainOpts,
    role: Role,
    reader: &FrameReader,
    outcome: &TrainOutcome,
    cfg: &TrainConfig,
    extra: serde_json::Value,
) -> Result<()> {
    // The worlds the training data came from, so `fil evaluate` can tell training worlds from
    // held-out ones: (style, world seed), sorted and deduplicated.
    let worlds: std::collections::BTreeSet<(String, u64)> = reader
        .read_meta()
        .with_context(|| format!("reading the frames of {}", reader.path().display()))?
        .into_iter()
        .map(|(m, _)| (m.style, m.world_seed))
        .collect();
    let provenance = serde_json::json!({
        "worlds": worlds.into_iter().map(|(s, w)| serde_json::json!([s, w])).collect::<Vec<_>>(),
        "dataset_hash": reader.info().content_hash,
        "dataset_rows": reader.info().rows,
        "seed": cfg.seed,
        "epochs": cfg.epochs,
        "steps": outcome.steps,
        "samples_seen": outcome.samples_seen,
        "best_epoch": outcome.best_epoch,
        "best_val_mae": outcome.best_val_mae,
        "config": cfg,
        "balance_weights": outcome.weights,
        "extra": extra,
        "tool": concat!("fil ", env!("CARGO_PKG_VERSION")),
    });
    let meta = policy.meta(&opts.model_id(out), role, provenance);
    let tensors = policy.tensors()?;
    if let Some((t, v)) = tensors
        .iter()
        .find_map(|t| t.data.iter().find(|v| !v.is_finite()).map(|v| (t, v)))
    {
        bail!(
            "training on {} produced a non-finite parameter ({v} in tensor {}): refusing to write {}",
            reader.path().display(),
            t.name,
            out.display()
        );
    }
    // The model and its log commit together: both files or neither.
    let log = opts.log_path(out);
    let mut outputs = fil_formats::OutputSet::new();
    let staged_model = outputs
        .stage(out)
        .with_context(|| format!("writing {}", out.display()))?;
    let staged_log = outputs
        .stage(&log)
        .with_context(|| format!("writing {}", log.display()))?;
    policy
        .save(&staged_model, meta)
        .with_context(|| format!("writing {}", out.display()))?;
    write_train_log(
        &staged_log,
        &outcome.log,
        serde_json::json!({
            "model": opts.model_id(out),
            "role": role.to_string(),
            "sensor": policy.sensor().name(),
            "train_rows": reader.info().rows,
        }),
    )
    .with_context(|| format!("writing {}", log.display()))?;
    outputs
        .commit()
        .with_context(|| format!("writing {} and {}", out.display(), log.display()))?;
    let kinds = outcome
        .log
        .get(outcome.best_epoch.saturating_sub(1) as usize)
        .map(|r| {
            format!(
                " (obstacle {:.4}, turn {:.4}, straight {:.4})",
                r.val_mae_obstacle, r.val_mae_turn, r.val_mae_straight
            )
        })
        .unwrap_or_default();
    progress::log(format!(
        "{role} {} model: kept epoch {} (val MAE {:.4}{kinds}) after {} samples -> {} (log {})",
        policy.sensor(),
        outcome.best_epoch,
        outcome.best_val_mae,
        outcome.samples_seen,
        out.display(),
        log.display()
    ));
    Ok(())
}

/// Runs `fil train-local`.
pub fn train_local(a: &TrainLocalArgs) -> Result<()> {
    check_outputs(&a.output, &a.opts)?;
    let (reader, h, w) = open_for(&a.data, a.sensor)?;
    if !reader.info().labelled {
        bail!(
            "{} is unlabeled: train-local needs the robot's labelled data",
            a.data.display()
        );
    }
    let spec = build_spec(&a.arch, a.sensor, h, w)?;
    let norm = Normaliser::from_dataset(reader.info(), a.sensor);
    let mut policy = Policy::new(spec, norm, a.opts.seed)?;
    let cfg = a.opts.config(Freeze::None, None);
    let outcome = run_training(
        &mut policy,
        &reader,
        Labels::Dataset,
        &cfg,
        "train-local",
        a.opts.max_memory,
    )?;
    save(
        &policy,
        &a.output,
        &a.opts,
        Role::Private,
        &reader,
        &outcome,
        &cfg,
        serde_json::json!({}),
    )
}

/// Runs `fil train-guide`.
pub fn train_guide(a: &TrainGuideArgs) -> Result<()> {
    check_outputs(&a.output, &a.opts)?;
    let (reader, h, w) = open_for(&a.data, a.sensor)?;
    let fused =
        read_fusion(&a.labels).with_context(|| format!("reading {}", a.labels.display()))?;
    let spec = build_spec(&a.arch, a.sensor, h, w)?;
    let norm = Normaliser::from_dataset(reader.info(), a.sensor);
    let mut policy = Policy::new(spec, norm, a.opts.seed)?;
    let cfg = a.opts.config(Freeze::None, None);
    let outcome = run_training(
        &mut policy,
        &reader,
        Labels::Fused(&fused),
        &cfg,
        "train-guide",
        a.opts.max_memory,
    )
    .with_context(|| format!("with the fused labels of {}", a.labels.display()))?;
    let labels_hash = fil_formats::hash::file_sha256(&a.labels)?;
    let extra = serde_json::json!({"labels_hash": labels_hash, "fusion_method": fused.method, "teachers": fused.model_ids});
    save(
        &policy,
        &a.output,
        &a.opts,
        Role::Guide,
        &reader,
        &outcome,
        &cfg,
        extra,
    )
}

/// Runs `fil transfer` (and its `--from-scratch` baseline).
pub fn transfer(a: &TransferArgs) -> Result<()> {
    check_outputs(&a.output, &a.opts)?;
    let guide_path = crate::guide::resolve_guide(&a.guide, &a.output, a.opts.model_id.as_deref())?;
    let (guide, guide_meta) = Policy::load(&guide_path)
        .with_context(|| format!("loading guide {}", guide_path.display()))?;
    let sensor = guide.sensor();
    let (reader, h, w) = open_for(&a.data, sensor)?;
    if !reader.info().labelled {
        bail!(
            "{} is unlabeled: transfer needs the robot's labelled data",
            a.data.display()
        );
    }
    let gs = guide.spec();
    if (gs.input_height, gs.input_width) != (h, w) {
        bail!(
            "{} takes {}x{} {} images but {} holds {}x{}",
            a.guide.display(),
            gs.input_height,
            gs.input_width,
            sensor,
            a.data.display(),
            h,
            w
        );
    }
    let parent_hash = fil_formats::model_hash(&guide.tensors()?);
    if a.from_scratch {
        let norm = Normaliser::from_dataset(reader.info(), sensor);
        let mut policy = Policy::new(gs.clone(), norm, a.opts.seed)?;
        let cfg = a.opts.config(Freeze::None, None);
        let outcome = run_training(
            &mut policy,
            &reader,
            Labels::Dataset,
            &cfg,
            "standard",
            a.opts.max_memory,
        )?;
        let extra = serde_json::json!({"baseline_for_guide": parent_hash});
        return save(
            &policy,
            &a.output,
            &a.opts,
            Role::Standard,
            &reader,
            &outcome,
            &cfg,
            extra,
        );
    }
    let mut policy = guide;
    let cfg = a.opts.config(a.freeze.clone(), a.lr_decision);
    let outcome = run_training(
        &mut policy,
        &reader,
        Labels::Dataset,
        &cfg,
        "transfer",
        a.opts.max_memory,
    )?;
    let extra = serde_json::json!({
        "parent_model_hash": parent_hash,
        "parent_model_id": guide_meta.model_id,
        "freeze": a.freeze.to_string(),
    });
    save(
        &policy,
        &a.output,
        &a.opts,
        Role::Transferred,
        &reader,
        &outcome,
        &cfg,
        extra,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const KB: u64 = 1000;
    const QUEUE: u64 = fil_train::CHANNEL_DEPTH as u64;

    /// The number after `--shuffle-buffer` in a refusal.
    fn advised(msg: &str) -> Option<u64> {
        let rest = msg.split("use --shuffle-buffer ").nth(1)?;
        rest.split_whitespace().next()?.parse().ok()
    }

    #[test]
    fn a_small_dataset_bounds_the_buffer() {
        // 203 frames of 40 kB: 8.1 MB whatever the buffer, so a 4096-frame buffer fits in 9 MB.
        assert_eq!(held_samples(4096, 203), 203);
        assert_eq!(memory_refusal(9_000 * KB, 40 * KB, 4096, 203, "rgb"), None);
        // And is refused below 8.12 MB, naming the dataset's size.
        let msg = memory_refusal(8_000 * KB, 40 * KB, 4096, 203, "rgb").expect("refused");
        assert!(msg.contains("203 frames in the dataset"), "{msg}");
    }

    #[test]
    fn the_advised_buffer_fits_and_one_more_does_not() {
        let (per, rows) = (40 * KB, 240_000);
        for max in [11_000 * KB, 20_000 * KB, 100_000 * KB, 163_840 * KB] {
            let msg = memory_refusal(max, per, 4096, rows, "rgb").expect("refused");
            let b = advised(&msg).unwrap_or_else(|| panic!("no advice in: {msg}"));
            assert!(b >= 1, "{msg}");
            let b = b as usize;
            assert_eq!(memory_refusal(max, per, b, rows, "rgb"), None, "{msg}");
            assert!(
                memory_refusal(max, per, b + 1, rows, "rgb").is_some(),
                "{msg}"
            );
        }
    }

    #[test]
    fn when_no_buffer_fits_it_says_so() {
        // The queue alone (256 × 40 kB = 10.24 MB) exceeds 10 MB: no --shuffle-buffer helps.
        let msg = memory_refusal(10_000 * KB, 40 * KB, 4096, 240_000, "rgb").expect("refused");
        assert!(advised(&msg).is_none(), "{msg}");
        assert!(!msg.contains("--shuffle-buffer 0"), "{msg}");
        assert!(msg.contains("even a shuffle buffer of 1"), "{msg}");
        assert!(msg.contains(&show_bytes((1 + QUEUE) * 40 * KB)), "{msg}");
        // Exactly the buffer of 1 and the queue: a buffer of 1 fits, and is the advice.
        let max = (1 + QUEUE) * 40 * KB;
        let msg = memory_refusal(max, 40 * KB, 4096, 240_000, "rgb").expect("refused");
        assert_eq!(advised(&msg), Some(1), "{msg}");
    }
}
