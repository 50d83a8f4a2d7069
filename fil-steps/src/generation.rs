//! How a guide generation is built from its uploads: the steps `fil cloud serve` runs and
//! `fil cloud replay` reruns (fetching the uploads, fusing them into labels of the cloud's scenes,
//! training the guide), and the training settings a generation manifest records (`train`).
//!
//! Both commands go through these functions, so a replay runs exactly what the cloud ran.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crate::bail;
use crate::error::{Context, Result};
use fil_exchange::{BlobRef, Exchange, ExchangeError, GenerationInput};
use fil_formats::Sensor;
use fil_train::{Balance, FusionRule, LrSchedule, Select};
use serde_json::Value;

use crate::fuse::{self, FuseArgs, InputNames};
use crate::train::{self, TrainGuideArgs, TrainOpts};

/// The training settings of a generation's guides: the network family and the training options.
#[derive(Clone, Debug)]
pub struct GuideSettings {
    /// Network family (`pilotnet`, `vgg`).
    pub arch: String,
    /// Epochs, seed, ... (`log` and `model_id` are set per guide).
    pub opts: TrainOpts,
}

/// The keys of a manifest's `train` object; the last two are written only when they differ from
/// their defaults (manifests from before they were recorded have neither).
const TRAIN_KEYS: [&str; 13] = [
    "arch",
    "epochs",
    "batch_size",
    "lr",
    "l2",
    "seed",
    "threads",
    "val_fraction",
    "augment",
    "shuffle_buffer",
    "balance",
    "lr_schedule",
    "select",
];

impl GuideSettings {
    /// The `train` object of a generation manifest.
    pub fn to_json(&self) -> Value {
        let o = &self.opts;
        let mut v = serde_json::json!({
            "arch": self.arch,
            "epochs": o.epochs,
            "batch_size": o.batch_size,
            "lr": o.lr,
            "l2": o.l2,
            "seed": o.seed,
            "threads": o.threads,
            "val_fraction": o.val_fraction,
            "augment": o.augment,
            "shuffle_buffer": o.shuffle_buffer,
            "balance": o.balance.to_string(),
        });
        if let Value::Object(m) = &mut v {
            if !o.lr_schedule.is_constant() {
                m.insert(
                    "lr_schedule".into(),
                    serde_json::to_value(o.lr_schedule).unwrap_or(Value::Null),
                );
            }
            if !o.select.is_best_val() {
                m.insert(
                    "select".into(),
                    serde_json::to_value(o.select).unwrap_or(Value::Null),
                );
            }
        }
        v
    }

    /// Reads a manifest's `train` object back: every key it must have, no key this fil does not
    /// know, and values that write back as the same object.
    pub fn from_json(v: &Value) -> Result<GuideSettings> {
        let Value::Object(m) = v else {
            bail!("the training settings {v} are not a JSON object");
        };
        if let Some(k) = m.keys().find(|k| !TRAIN_KEYS.contains(&k.as_str())) {
            bail!("unknown training setting `{k}` (this fil cannot rerun it)");
        }
        let get = |k: &str| {
            m.get(k)
                .with_context(|| format!("the training settings lack `{k}`"))
        };
        let whole = |k: &str| -> Result<u64> {
            let x = get(k)?;
            x.as_u64()
                .with_context(|| format!("training setting `{k}` = {x} is not a whole number"))
        };
        let number = |k: &str| -> Result<f64> {
            let x = get(k)?;
            x.as_f64()
                .with_context(|| format!("training setting `{k}` = {x} is not a number"))
        };
        let text = |k: &str| -> Result<&str> {
            let x = get(k)?;
            x.as_str()
                .with_context(|| format!("training setting `{k}` = {x} is not a string"))
        };
        let usize_of = |k: &str| -> Result<usize> {
            usize::try_from(whole(k)?).with_context(|| format!("training setting `{k}`"))
        };
        let augment = get("augment")?
            .as_bool()
            .context("training setting `augment` is not true or false")?;
        let balance: Balance = text("balance")?
            .parse()
            .context("training setting `balance`")?;
        let lr_schedule: LrSchedule = match m.get("lr_schedule") {
            None => LrSchedule::default(),
            Some(x) => serde_json::from_value(x.clone())
                .with_context(|| format!("training setting `lr_schedule` = {x}"))?,
        };
        let select: Select = match m.get("select") {
            None => Select::default(),
            Some(x) => serde_json::from_value(x.clone())
                .with_context(|| format!("training setting `select` = {x}"))?,
        };
        let settings = GuideSettings {
            arch: text("arch")?.to_string(),
            opts: TrainOpts {
                epochs: u32::try_from(whole("epochs")?).context("training setting `epochs`")?,
                batch_size: usize_of("batch_size")?,
                lr: number("lr")?,
                l2: number("l2")?,
                seed: whole("seed")?,
                threads: usize_of("threads")?,
                val_fraction: number("val_fraction")?,
                augment,
                shuffle_buffer: usize_of("shuffle_buffer")?,
                max_memory: None,
                balance,
                lr_schedule,
                select,
                log: None,
                model_id: None,
            },
        };
        // A default written out, or a number of another type: not what `cloud serve` writes.
        if settings.to_json() != *v {
            bail!(
                "the training settings {v} are not as fil cloud serve writes them ({})",
                settings.to_json()
            );
        }
        Ok(settings)
    }
}

/// Where an upload's model lives in a working folder: `uploads/<sha256>.safetensors`.
pub fn upload_path(work: &Path, sha256: &str) -> PathBuf {
    work.join("uploads").join(format!("{sha256}.safetensors"))
}

/// An upload's model in the working folder `work`, downloaded (size and sha256 checked, at most
/// `limit` bytes) unless a copy with the right hash is there.
pub fn fetch_upload(
    ex: &Exchange,
    blob: &BlobRef,
    work: &Path,
    limit: u64,
) -> Result<PathBuf, ExchangeError> {
    let path = upload_path(work, &blob.sha256);
    if fil_formats::file_sha256(&path).ok().as_deref() == Some(blob.sha256.as_str()) {
        return Ok(path);
    }
    let bytes = ex.get_blob(blob, limit)?;
    let folder_err = |e: String| ExchangeError::Folder {
        url: ex.url().to_string(),
        path: path.display().to_string(),
        source: std::io::Error::other(e),
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| folder_err(e.to_string()))?;
    }
    fil_formats::write_bytes_atomic(&path, &bytes).map_err(|e| folder_err(e.to_string()))?;
    Ok(path)
}

/// The tag of a generation's local files: a hash of its inputs and the cloud's dataset.
pub fn tag(inputs: &[GenerationInput], cloud_data_hash: &str) -> Result<String> {
    let source = fil_formats::json::to_canonical_string(&serde_json::json!({
        "inputs": inputs,
        "cloud_data_hash": cloud_data_hash,
    }))?;
    Ok(fil_formats::sha256_hex(source.as_bytes())[..16].to_string())
}

/// Nanoseconds this process has spent in [`fuse_uploads`] and [`train_guide`], all threads.
static WORK_NANOS: AtomicU64 = AtomicU64::new(0);

/// The time this process has spent fusing uploads and training guides so far ([`fuse_uploads`],
/// [`train_guide`]; failed calls included): the difference across a cloud pass is the pass's own
/// fusion and training, measured within it (`fil bench exchange`).
pub fn work_time() -> Duration {
    Duration::from_nanos(WORK_NANOS.load(Ordering::SeqCst))
}

/// Runs `f`, adding its wall time to [`work_time`].
fn timed<T>(f: impl FnOnce() -> T) -> T {
    let t0 = Instant::now();
    let out = f();
    let nanos = u64::try_from(t0.elapsed().as_nanos()).unwrap_or(u64::MAX);
    WORK_NANOS.fetch_add(nanos, Ordering::SeqCst);
    out
}

/// Fuses the uploads' steering on the cloud's scenes into labels (`fil fuse-label` with `rule`),
/// written to `output`. `names`: what the labels record as the inputs' names (default: the paths).
/// `scored`: withheld labels and where to write the scores against them (the labels are the
/// same bytes either way).
#[allow(clippy::too_many_arguments)]
pub fn fuse_uploads(
    data: &Path,
    models: Vec<PathBuf>,
    rule: FusionRule,
    batch: usize,
    seed: u64,
    output: &Path,
    names: Option<&InputNames>,
    scored: Option<&(PathBuf, PathBuf)>,
) -> Result<()> {
    let n = models.len();
    timed(|| {
        fuse::fuse_named(
            &FuseArgs {
                data: data.to_path_buf(),
                models,
                method: fil_train::FusionMethod::Rule(rule),
                clusters: fil_train::Clusters::Style,
                truth: scored.map(|(t, _)| t.clone()),
                quality_json: scored.map(|(_, q)| q.clone()),
                corrupt: Vec::new(),
                batch,
                seed,
                output: output.to_path_buf(),
            },
            names,
        )
    })
    .with_context(|| format!("fusing {n} uploads"))
}

/// Trains generation `n` of the `sensor` guide (`fil train-guide`, model id `guide_<sensor>_g<n>`)
/// on the fused labels `labels`, written to `output` (its training log beside it).
pub fn train_guide(
    data: &Path,
    labels: &Path,
    sensor: Sensor,
    n: u64,
    settings: &GuideSettings,
    output: &Path,
) -> Result<()> {
    let mut opts = settings.opts.clone();
    opts.model_id = Some(format!("guide_{sensor}_g{n}"));
    opts.log = None;
    timed(|| {
        train::train_guide(&TrainGuideArgs {
            data: data.to_path_buf(),
            labels: labels.to_path_buf(),
            sensor,
            arch: settings.arch.clone(),
            output: output.to_path_buf(),
            opts,
        })
    })
    .with_context(|| format!("training generation {n} of the {sensor} guide"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    fn settings(extra: &[&str]) -> GuideSettings {
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            opts: TrainOpts,
        }
        let mut argv = vec!["x"];
        argv.extend_from_slice(extra);
        GuideSettings {
            arch: "pilotnet".into(),
            opts: Cli::parse_from(argv).opts,
        }
    }

    #[test]
    fn settings_write_the_legacy_keys_and_read_back() {
        let d = settings(&[]);
        let text = fil_formats::json::to_canonical_string(&d.to_json()).unwrap();
        // The object every manifest has held so far, byte for byte.
        assert_eq!(
            text,
            r#"{"arch":"pilotnet","augment":false,"balance":"none","batch_size":32,"epochs":10,"l2":0.0001,"lr":0.001,"seed":0,"shuffle_buffer":4096,"threads":0,"val_fraction":0.2}"#
        );
        let back = GuideSettings::from_json(&d.to_json()).unwrap();
        assert_eq!(back.to_json(), d.to_json());
        let odd = settings(&[
            "--epochs",
            "3",
            "--lr",
            "3.3e-4",
            "--lr-schedule",
            "cosine",
            "--select",
            "last",
            "--balance",
            "kind-steer",
            "--augment",
        ]);
        let v = odd.to_json();
        assert_eq!(v["lr_schedule"], "cosine");
        assert_eq!(v["select"], "last");
        let text = fil_formats::json::to_canonical_string(&v).unwrap();
        let parsed: Value = serde_json::from_str(&text).unwrap();
        let back = GuideSettings::from_json(&parsed).unwrap();
        assert_eq!(back.opts.lr.to_bits(), odd.opts.lr.to_bits());
        assert_eq!(back.to_json(), v);
    }

    #[test]
    fn settings_refuse_what_they_cannot_rerun() {
        let v = settings(&[]).to_json();
        for (key, value, word) in [
            (
                "momentum",
                serde_json::json!(0.9),
                "unknown training setting `momentum`",
            ),
            ("epochs", serde_json::json!(-1), "not a whole number"),
            ("balance", serde_json::json!("sideways"), "balance"),
            (
                "lr_schedule",
                serde_json::json!("constant"),
                "not as fil cloud serve",
            ),
            ("epochs", serde_json::json!(2.0), "not a whole number"),
        ] {
            let mut bad = v.clone();
            bad[key] = value;
            let e = format!("{:#}", GuideSettings::from_json(&bad).unwrap_err());
            assert!(e.contains(word), "{key}: {e}");
        }
        let mut bad = v.clone();
        bad.as_object_mut().unwrap().remove("seed");
        let e = format!("{:#}", GuideSettings::from_json(&bad).unwrap_err());
        assert!(e.contains("lack `seed`"), "{e}");
    }
}
