//! `fil robot`: one robot of online FIL (the paper's Algorithm 1) on an exchange.
//!
//! For every round t = F..F+T-1 (`--from-round F`, default 1; `--rounds T`) the robot learns from
//! its local data (`fil train-local`; its k-th round takes the k-th `--data` file, the last one
//! once they run out), or takes `--model` as is. Every
//! q-th round (t % q == 0) it exports the parameters that leave the robot (`fil export-weights`),
//! uploads them (a blob and a manifest), asks the exchange for the latest generation of its
//! sensor's guide — waiting up to `--wait` seconds for one built with this upload — checks the
//! guide's sha256, and transfers it onto its local data (`fil transfer`, conv layers frozen).
//!
//! Files in `--output`: `private_rT`, `upload_rT`, `guide_<sensor>_gN`, `transferred_<sensor>_gN_rT`
//! (`.safetensors`, training logs beside them), and `traffic.parquet`: every run appends its
//! traffic with the exchange (requests, bytes up and down per upload and guide fetch).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::bail;
use crate::error::{Context, Result};
use clap::Args;
use fil_exchange::{BlobRef, Exchange, GenerationManifest, Put, UploadId, UploadManifest, Verdict};
use fil_formats::{FrameReader, Sensor};
use fil_train::Freeze;

use crate::export::{self, Dtype, ExportArgs};
use crate::progress;
use crate::traffic::{Entry, Ledger};
use crate::train::{self, TrainLocalArgs, TrainOpts, TransferArgs};

/// Arguments of `fil robot`.
#[derive(Args, Debug)]
pub struct RobotArgs {
    /// The exchange: file:///folder or a plain path (default kind, no server), memory://NAME,
    /// s3://bucket/prefix, gs://bucket/prefix or az://container/prefix (builds with the
    /// fil-exchange features s3, gcs, azure).
    #[arg(long)]
    pub exchange: String,
    /// The robot's id (its uploads' key and its models' id): A-Z a-z 0-9 _ - . (up to 64).
    #[arg(long)]
    pub id: String,
    /// The robot's sensor (rgb, depth, semantic).
    #[arg(long)]
    pub sensor: Sensor,
    /// The robot's labelled local data, one file per round: round t takes the t-th, the last
    /// one once they run out.
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// Take this private model instead of training (one round: upload it, then ask for a guide).
    /// Its model id must be the robot's id.
    #[arg(long, conflicts_with_all = ["rounds", "q"])]
    pub model: Option<PathBuf>,
    /// Rounds of local learning.
    #[arg(long, default_value_t = 1)]
    pub rounds: u64,
    /// Number of the first round (the rounds are F..F+rounds-1): a pipeline runs a robot's rounds
    /// one invocation each, `--from-round t --rounds 1`, with the cloud's pass between them.
    #[arg(long, default_value_t = 1, conflicts_with = "model")]
    pub from_round: u64,
    /// Update frequency q: upload after every q-th round (t % q == 0).
    #[arg(long, default_value_t = 1)]
    pub q: u64,
    /// Seconds to wait, after an upload, for a generation of the sensor's guide that includes it
    /// (0: take the latest generation there is, if any).
    #[arg(long, default_value_t = 0.0)]
    pub wait: f64,
    /// Upload only: never ask for a guide.
    #[arg(long)]
    pub no_guide: bool,
    /// Network family of the private model: pilotnet or vgg.
    #[arg(long, default_value = "pilotnet")]
    pub arch: String,
    /// Storage precision of the uploads.
    #[arg(long, value_enum, default_value = "f32")]
    pub dtype: Dtype,
    /// Layers frozen in the transfer: conv (feature layers), none, or the first N layers.
    #[arg(long, default_value = "conv")]
    pub freeze: Freeze,
    /// Learning rate of the unfrozen layers in the transfer (default: --lr).
    #[arg(long)]
    pub lr_decision: Option<f64>,
    /// Folder for the robot's models and logs (`--out`, its old name, is still accepted).
    #[arg(short, long, alias = "out")]
    pub output: PathBuf,
    /// Local training and transfer (`--seed` seeds both; `--epochs`, `--lr`, ...).
    #[command(flatten)]
    pub opts: TrainOpts,
}

/// Runs `fil robot`.
pub fn run(a: &RobotArgs) -> Result<()> {
    fil_exchange::layout::check_name("robot id", &a.id).context("--id")?;
    if a.q == 0 || a.rounds == 0 || a.from_round == 0 {
        bail!("--rounds, --from-round and --q must be at least 1");
    }
    if !(a.wait.is_finite() && a.wait >= 0.0) {
        bail!("--wait must be a number of seconds, not {}", a.wait);
    }
    if a.opts.log.is_some() {
        bail!("fil robot names its models' logs itself: drop --log");
    }
    if let Some(m) = &a.opts.model_id {
        if *m != a.id {
            bail!("--model-id {m}: a robot's models carry its id (`{}`)", a.id);
        }
    }
    if a.from_round.checked_add(a.rounds).is_none() {
        bail!(
            "--from-round {} with --rounds {}: too many rounds",
            a.from_round,
            a.rounds
        );
    }
    if !(a.from_round + a.rounds - 1).is_multiple_of(a.q) && a.model.is_none() {
        progress::log(format!(
            "note: rounds after the last multiple of q = {} are trained but not uploaded",
            a.q
        ));
    }
    std::fs::create_dir_all(&a.output)
        .with_context(|| format!("creating {}", a.output.display()))?;
    let ex = Exchange::open(&a.exchange)
        .with_context(|| format!("opening the exchange {}", a.exchange))?;
    let mut ledger = Ledger::open(&a.output, "robot", &ex)?;
    let result = rounds(a, &ex, &mut ledger);
    ledger.finish(&ex, result)
}

/// The robot's rounds, each exchange step booked in `ledger`.
fn rounds(a: &RobotArgs, ex: &Exchange, ledger: &mut Ledger) -> Result<()> {
    let entry = |activity, t, seq: Option<u64>| Entry {
        activity,
        robot: Some(a.id.clone()),
        sensor: Some(a.sensor.name().to_string()),
        round: Some(t),
        upload_seq: seq,
        ..Entry::default()
    };
    let rounds = if a.model.is_some() { 1 } else { a.rounds };
    for t in a.from_round..a.from_round + rounds {
        let idx = ((t - a.from_round + 1) as usize).min(a.data.len()) - 1;
        let data = &a.data[idx];
        let private = match &a.model {
            Some(m) => m.clone(),
            None => {
                let out = a.output.join(format!("private_r{t}.safetensors"));
                let mut opts = a.opts.clone();
                opts.model_id = Some(a.id.clone());
                train::train_local(&TrainLocalArgs {
                    data: data.clone(),
                    sensor: a.sensor,
                    arch: a.arch.clone(),
                    output: out.clone(),
                    opts,
                })
                .with_context(|| format!("round {t}: local training on {}", data.display()))?;
                out
            }
        };
        if !t.is_multiple_of(a.q) && a.model.is_none() {
            progress::print(format!(
                "robot {} round {t}: trained {}",
                a.id,
                private.display()
            ));
            continue;
        }
        let id = upload(a, ex, t, data, &private)?;
        ledger.book(ex, entry("upload", t, Some(id.seq)));
        let mut line = format!("robot {} round {t}: uploaded {id}", a.id);
        if !a.no_guide {
            let got = ask_for_guide(a, ex, &id)?;
            ledger.book(
                ex,
                Entry {
                    generation: got.as_ref().map(|(g, _)| g.generation),
                    ..entry("guide", t, Some(id.seq))
                },
            );
            match got {
                Some((g, guide)) => {
                    let out = a.output.join(format!(
                        "transferred_{}_g{}_r{t}.safetensors",
                        a.sensor, g.generation
                    ));
                    let mut opts = a.opts.clone();
                    opts.model_id = Some(a.id.clone());
                    train::transfer(&TransferArgs {
                        guide: guide.clone(),
                        data: data.clone(),
                        freeze: a.freeze.clone(),
                        lr_decision: a.lr_decision,
                        from_scratch: false,
                        output: out.clone(),
                        opts,
                    })
                    .with_context(|| {
                        format!(
                            "round {t}: transfer from generation {} of the {} guide",
                            g.generation, a.sensor
                        )
                    })?;
                    line.push_str(&format!(
                        "; guide {}/{} -> {}",
                        a.sensor,
                        g.generation,
                        out.display()
                    ));
                }
                None => line.push_str(&format!("; no {} guide yet", a.sensor)),
            }
        }
        progress::print(&line);
        // Each round's traffic is on disk before the next round trains.
        ledger.write()?;
    }
    Ok(())
}

/// `fil export-weights MODEL --dtype D --seed S -o OUT` (every other option at its default).
fn export_args(model: &Path, out: &Path, dtype: Dtype, seed: u64) -> ExportArgs {
    ExportArgs {
        model: model.to_path_buf(),
        data: None,
        domain_layer: 0,
        domain_directions: fil_train::domain::DEFAULT_DIRECTIONS,
        no_domain: true,
        batch: 64,
        dtype,
        seed,
        no_verify: false,
        output: out.to_path_buf(),
    }
}

/// Exports the private model's parameters and publishes them as the robot's next upload.
fn upload(a: &RobotArgs, ex: &Exchange, t: u64, data: &Path, private: &Path) -> Result<UploadId> {
    let (meta, _) = fil_formats::read_model(private)
        .with_context(|| format!("reading {}", private.display()))?;
    if meta.model_id != a.id {
        bail!(
            "{}: its model id `{}` is not the robot's id `{}` (the cloud refuses such uploads; \
             train it with --model-id {})",
            private.display(),
            meta.model_id,
            a.id,
            a.id
        );
    }
    if meta.sensor != a.sensor {
        bail!(
            "{}: the model reads {} images, the robot's sensor is {}",
            private.display(),
            meta.sensor,
            a.sensor
        );
    }
    let file = a.output.join(format!("upload_r{t}.safetensors"));
    export::run(&export_args(private, &file, a.dtype, a.opts.seed))
        .with_context(|| format!("exporting {}", private.display()))?;
    let bytes = std::fs::read(&file).with_context(|| format!("reading {}", file.display()))?;
    let data_hash = FrameReader::open(data)
        .with_context(|| format!("opening {}", data.display()))?
        .info()
        .content_hash
        .clone();
    let seq = ex.next_seq(&a.id)?;
    let manifest = UploadManifest {
        schema: fil_exchange::SCHEMA_VERSION,
        robot: a.id.clone(),
        sensor: a.sensor.name().to_string(),
        seq,
        round: t,
        blob: BlobRef {
            sha256: String::new(),
            bytes: 0,
        },
        model_spec: meta.architecture,
        data_hash,
        fil_version: crate::FIL_VERSION.to_string(),
    };
    match ex.publish_upload(&manifest, &bytes) {
        Ok(Put::Created) | Ok(Put::Identical) => {}
        Err(e) => {
            return Err(e).with_context(|| {
                format!(
                    "publishing upload {seq} of robot {} (another process with this id?)",
                    a.id
                )
            })
        }
    }
    progress::log(format!(
        "uploaded {} ({} bytes) as {}#{seq}",
        file.display(),
        bytes.len(),
        a.id
    ));
    Ok(manifest.id())
}

/// The latest generation of the robot's guide, downloaded and checked (sha256 against its name
/// and manifest) into `--output`; with `--wait`, first waits for one that includes `upload`, unless
/// the cloud refuses that upload.
fn ask_for_guide(
    a: &RobotArgs,
    ex: &Exchange,
    upload: &UploadId,
) -> Result<Option<(GenerationManifest, PathBuf)>> {
    let sensor = a.sensor.name();
    let deadline = Instant::now() + Duration::from_secs_f64(a.wait);
    let mut refused_said = false;
    let latest = loop {
        let latest = ex
            .latest_generation(sensor)
            .with_context(|| format!("asking for the latest {sensor} guide"))?;
        let includes = latest
            .as_ref()
            .is_some_and(|g| g.uploads.iter().any(|i| i.upload == *upload));
        if includes || Instant::now() >= deadline {
            break latest;
        }
        match ex.ack_of(upload)? {
            Some(ack) if ack.verdict == Verdict::Refused => {
                if !refused_said {
                    progress::log(format!(
                        "the cloud refused upload {upload}: {}",
                        ack.reason.as_deref().unwrap_or("no reason given")
                    ));
                    refused_said = true;
                }
                break latest;
            }
            _ => {}
        }
        let left = deadline.saturating_duration_since(Instant::now());
        std::thread::sleep(left.min(Duration::from_millis(500)));
    };
    if let Some(ack) = ex.ack_of(upload)? {
        if ack.verdict == Verdict::Refused && !refused_said {
            progress::log(format!(
                "the cloud refused upload {upload}: {}",
                ack.reason.as_deref().unwrap_or("no reason given")
            ));
        }
    }
    let Some(g) = latest else {
        return Ok(None);
    };
    let path = crate::guide::save_guide(ex, &g, &a.output)?;
    Ok(Some((g, path)))
}
