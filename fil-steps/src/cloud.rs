//! `fil cloud serve`: the cloud of online FIL (the paper's Algorithm 1) on an exchange.
//!
//! Each pass reads the exchange's state from its objects alone ([`fil_exchange::Snapshot`]), so a
//! worker that crashed resumes where it stopped:
//!
//! 1. every pending upload (one without an ack) is reviewed and acked, accepted or refused with
//!    the reason: its manifest reads and matches its key, its sensor is known and in the cloud's
//!    data, it is within the size limit, its blob hashes to its name, it loads as a policy with
//!    its shape checks and finite values, its model id is its robot's id, its spec and input size
//!    fit, and (with `--outlier-mae`) it steers the cloud's scenes close to the other robots;
//! 2. once at least `--min-uploads` robots have an accepted upload, the latest accepted upload of
//!    every robot is fused (`fil fuse-label`, median) into labels of the cloud's scenes;
//! 3. for every sensor whose latest generation was built from another set of uploads, a guide is
//!    trained (`fil train-guide`) and published as the next generation of that sensor.
//!
//! Everything written to the exchange is write-once; a generation another worker published first
//! is left to it. The fusion and the training go through [`crate::generation`], which
//! `fil cloud replay` ([`crate::replay`]) reruns from a generation's manifest.
//!
//! Every pass books its traffic with the exchange (per reviewed upload, fusion and published
//! generation; polls merged) and appends it to `traffic.parquet` in the working folder, after
//! every pass that did something (and after the one pass of `--once`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::bail;
use crate::error::{Context, Result};
use clap::Args;
use fil_exchange::{
    Ack, Exchange, ExchangeError, GenerationInput, GenerationManifest, Put, UploadId, Verdict,
    SCHEMA_VERSION,
};
use fil_formats::{FrameReader, Sensor};
use fil_train::{FusionRule, Policy};

use crate::generation::{self, GuideSettings};
use crate::progress;
use crate::traffic::{self, Entry, Ledger};
use crate::train::TrainOpts;

/// Arguments of `fil cloud serve`.
#[derive(Args, Debug)]
pub struct ServeArgs {
    /// The exchange: file:///folder or a plain path (default kind, no server), memory://NAME,
    /// s3://bucket/prefix, gs://bucket/prefix or az://container/prefix (builds with the
    /// fil-exchange features s3, gcs, azure).
    #[arg(long)]
    pub exchange: String,
    /// The cloud's own unlabeled multi-sensor frame dataset, which the fused labels label.
    #[arg(long)]
    pub data: PathBuf,
    /// Fuse once at least this many robots have an accepted upload.
    #[arg(long, default_value_t = 2)]
    pub min_uploads: usize,
    /// Seconds between two passes over the exchange (the service runs until stopped).
    #[arg(long, default_value_t = 10.0, conflicts_with = "once")]
    pub every: f64,
    /// One pass: handle what is pending, publish the generations that are due, and exit.
    #[arg(long)]
    pub once: bool,
    /// Sensors to train guides for (default: every sensor of the cloud's data).
    #[arg(long, value_delimiter = ',')]
    pub sensors: Vec<Sensor>,
    /// Largest upload accepted, in bytes.
    #[arg(long, default_value_t = 64 << 20)]
    pub max_upload_bytes: u64,
    /// Refuse an upload whose steering on the cloud's scenes is further than this (mean absolute
    /// difference) from the median of the other robots' latest accepted models (checked when
    /// there are at least two of them).
    #[arg(long)]
    pub outlier_mae: Option<f64>,
    /// Network family of the guides: pilotnet or vgg.
    #[arg(long, default_value = "pilotnet")]
    pub arch: String,
    /// Inference batch size (fusion and review).
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Withheld labels of the cloud's scenes (`fil render --truth-out`), for evaluation only: with
    /// them, every published generation's fused labels and guide are scored against them, in
    /// `quality/<sensor>-g<N>.quality.json` of the working folder (`fil report` reads it). They
    /// never enter fusion or training.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Local working folder (uploads as downloaded, fused labels, guides and their logs).
    /// Default: `fil-cloud/<hash of the exchange URL>` in the system's temporary folder.
    #[arg(long)]
    pub work: Option<PathBuf>,
    /// Training of the guides (`--seed` seeds it; `--epochs`, `--lr`, ...).
    #[command(flatten)]
    pub opts: TrainOpts,
}

/// What stays fixed across passes.
struct Cloud<'a> {
    a: &'a ServeArgs,
    ex: Exchange,
    work: PathBuf,
    info: fil_formats::DatasetInfo,
    sensors: Vec<Sensor>,
    settings: GuideSettings,
    ledger: Ledger,
    /// Steering of each reviewed model on the cloud's scenes, by blob hash (`--outlier-mae`).
    predictions: BTreeMap<String, BTreeMap<String, f32>>,
}

/// What one pass did.
#[derive(Default)]
struct Pass {
    accepted: usize,
    refused: usize,
    published: Vec<String>,
    waiting: Option<String>,
}

/// Runs `fil cloud serve`.
pub fn serve(a: &ServeArgs) -> Result<()> {
    if a.opts.model_id.is_some() || a.opts.log.is_some() {
        bail!("fil cloud serve names its guides and their logs itself: drop --model-id and --log");
    }
    if a.min_uploads == 0 {
        bail!("--min-uploads must be at least 1");
    }
    if !(a.every.is_finite() && a.every > 0.0) {
        bail!(
            "--every must be a positive number of seconds, not {}",
            a.every
        );
    }
    if let Some(x) = a.outlier_mae {
        if !(x.is_finite() && x > 0.0) {
            bail!("--outlier-mae must be a positive number, not {x}");
        }
    }
    let reader =
        FrameReader::open(&a.data).with_context(|| format!("opening {}", a.data.display()))?;
    let info = reader.info().clone();
    if let Some(t) = &a.truth {
        let truth = FrameReader::open(t).with_context(|| format!("--truth {}", t.display()))?;
        if !truth.info().labelled {
            bail!("--truth {}: it holds no labels", t.display());
        }
        // One full pass before serving: the stored content hash and every label's range.
        truth
            .verify()
            .with_context(|| format!("--truth {}", t.display()))?;
    }
    let sensors = if a.sensors.is_empty() {
        info.sensors()
    } else {
        for s in &a.sensors {
            if info.image(*s).is_none() {
                bail!(
                    "--sensors {s}: {} holds no {s} images (it holds: {})",
                    a.data.display(),
                    names(&info.sensors())
                );
            }
        }
        a.sensors.clone()
    };
    let ex = Exchange::open(&a.exchange)
        .with_context(|| format!("opening the exchange {}", a.exchange))?;
    let work = match &a.work {
        Some(w) => w.clone(),
        None => std::env::temp_dir()
            .join("fil-cloud")
            .join(&fil_formats::sha256_hex(a.exchange.as_bytes())[..16]),
    };
    std::fs::create_dir_all(work.join("uploads"))
        .with_context(|| format!("creating the working folder {}", work.display()))?;
    if a.truth.is_some() {
        std::fs::create_dir_all(work.join("quality"))
            .with_context(|| format!("creating {}", work.join("quality").display()))?;
    }
    let ledger = Ledger::open(&work, "cloud", &ex)?;
    let mut cloud = Cloud {
        a,
        ex,
        work,
        info,
        sensors,
        settings: GuideSettings {
            arch: a.arch.clone(),
            opts: a.opts.clone(),
        },
        ledger,
        predictions: BTreeMap::new(),
    };
    loop {
        let result = cloud.pass();
        // Idle (or failing) passes of a service only merge their polls into the rows booked so
        // far; the table is written after a pass that did something, and after `--once`.
        let busy = match &result {
            Ok(p) => p.accepted + p.refused > 0 || !p.published.is_empty(),
            Err(_) => false,
        };
        cloud.ledger.book(
            &cloud.ex,
            Entry::of(if result.is_ok() {
                traffic::POLL
            } else {
                traffic::OTHER
            }),
        );
        if a.once || busy {
            if let Err(e) = cloud.ledger.write() {
                if a.once && result.is_ok() {
                    return Err(e);
                }
                progress::log(crate::error::chain(&e));
            }
        }
        match result {
            Ok(p) => {
                let mut line = format!(
                    "cloud {}: {} accepted, {} refused",
                    a.exchange, p.accepted, p.refused
                );
                if !p.published.is_empty() {
                    line.push_str(&format!("; published {}", p.published.join(", ")));
                }
                if let Some(w) = &p.waiting {
                    line.push_str(&format!("; {w}"));
                }
                // A service polling an idle exchange stays quiet.
                if a.once || p.accepted + p.refused > 0 || !p.published.is_empty() {
                    progress::print(&line);
                }
            }
            // A long-running service outlives a store that is away for a while; --once reports.
            Err(e) if !a.once => progress::log(format!(
                "cloud pass failed (retrying): {}",
                crate::error::chain(&e)
            )),
            Err(e) => return Err(e),
        }
        if a.once {
            return Ok(());
        }
        std::thread::sleep(Duration::from_secs_f64(a.every));
    }
}

fn names(sensors: &[Sensor]) -> String {
    if sensors.is_empty() {
        return "none".into();
    }
    sensors
        .iter()
        .map(|s| s.name())
        .collect::<Vec<_>>()
        .join(", ")
}

impl Cloud<'_> {
    /// One pass: ack the pending uploads, then publish the generations that are due.
    fn pass(&mut self) -> Result<Pass> {
        let mut pass = Pass::default();
        let snap = self.ex.snapshot()?;
        for p in &snap.problems {
            progress::log(format!("exchange {}: ignoring {p}", self.a.exchange));
        }
        self.ledger.book(&self.ex, Entry::of(traffic::POLL));
        for id in snap.pending() {
            let ack = self.review(&id, &snap)?;
            match ack.verdict {
                Verdict::Accepted => pass.accepted += 1,
                Verdict::Refused => pass.refused += 1,
            }
            match self.ex.ack(&ack) {
                Ok(Put::Created) | Ok(Put::Identical) => {}
                Err(ExchangeError::AlreadyExists { .. }) => {
                    progress::log(format!("upload {id}: another worker acked it first"));
                }
                Err(e) => return Err(e).with_context(|| format!("acking upload {id}")),
            }
            match &ack.reason {
                None => progress::log(format!("upload {id}: accepted")),
                Some(r) => progress::log(format!("upload {id}: refused: {r}")),
            }
            self.ledger.book(
                &self.ex,
                Entry {
                    activity: "review",
                    robot: Some(id.robot.clone()),
                    sensor: ack.sensor.clone(),
                    upload_seq: Some(id.seq),
                    ..Entry::default()
                },
            );
        }
        self.publish_due(&mut pass)?;
        Ok(pass)
    }

    /// The upload's model in the working folder, downloaded (and hash-checked) unless a copy with
    /// the right hash is there.
    fn fetch_model(&self, blob: &fil_exchange::BlobRef) -> Result<PathBuf, ExchangeError> {
        generation::fetch_upload(&self.ex, blob, &self.work, self.a.max_upload_bytes)
    }

    /// Reviews one upload. Bad uploads give a refusing ack; only failures of the store (or of
    /// this machine) are errors.
    fn review(&mut self, id: &UploadId, snap: &fil_exchange::Snapshot) -> Result<Ack> {
        let mut ack = Ack {
            schema: SCHEMA_VERSION,
            upload: id.clone(),
            manifest_sha256: None,
            sensor: None,
            blob: None,
            verdict: Verdict::Refused,
            reason: None,
            fil_version: crate::FIL_VERSION.to_string(),
        };
        let refuse = |mut ack: Ack, reason: String| -> Result<Ack> {
            ack.reason = Some(reason);
            Ok(ack)
        };
        let (m, manifest_sha) = match self.ex.upload(id) {
            Ok(x) => x,
            Err(e @ (ExchangeError::BadManifest { .. } | ExchangeError::TooLarge { .. })) => {
                return refuse(ack, e.to_string())
            }
            Err(e) => return Err(e).with_context(|| format!("reading upload {id}")),
        };
        ack.manifest_sha256 = Some(manifest_sha);
        ack.sensor = Some(m.sensor.clone());
        ack.blob = Some(m.blob.clone());
        let sensor: Sensor = match m.sensor.parse() {
            Ok(s) => s,
            Err(_) => {
                return refuse(
                    ack,
                    format!(
                        "unknown sensor `{}` (expected one of: {})",
                        m.sensor,
                        names(&Sensor::ALL)
                    ),
                )
            }
        };
        let Some(image) = self.info.image(sensor).cloned() else {
            return refuse(
                ack,
                format!(
                    "wrong sensor: the cloud's data holds no {sensor} images (it holds: {})",
                    names(&self.info.sensors())
                ),
            );
        };
        if m.blob.bytes > self.a.max_upload_bytes {
            return refuse(
                ack,
                format!(
                    "oversized: {} bytes, over the limit of {} (--max-upload-bytes)",
                    m.blob.bytes, self.a.max_upload_bytes
                ),
            );
        }
        let path = match self.fetch_model(&m.blob) {
            Ok(p) => p,
            Err(
                e @ (ExchangeError::HashMismatch { .. }
                | ExchangeError::SizeMismatch { .. }
                | ExchangeError::NotFound { .. }
                | ExchangeError::TooLarge { .. }),
            ) => return refuse(ack, format!("corrupt upload: {e}")),
            Err(e) => return Err(e).with_context(|| format!("downloading upload {id}")),
        };
        let (policy, meta) = match Policy::load(&path) {
            Ok(x) => x,
            // The robot knows the blob, not this worker's folder: name the blob.
            Err(e) => {
                let why = e.to_string().replace(
                    &path.display().to_string(),
                    &format!("blob {}", m.blob.sha256),
                );
                return refuse(ack, format!("not a valid policy: {why}"));
            }
        };
        // Non-finite weights poison the fused labels: refuse them before anything else.
        let tensors = policy
            .tensors()
            .with_context(|| format!("reading the weights of upload {id}"))?;
        if let Some(t) = tensors
            .iter()
            .find(|t| t.data.iter().any(|v| !v.is_finite()))
        {
            return refuse(
                ack,
                format!(
                    "not a valid policy: tensor {} of blob {} holds NaN or Inf",
                    t.name, m.blob.sha256
                ),
            );
        }
        if policy.sensor() != sensor {
            return refuse(
                ack,
                format!(
                    "wrong sensor: the manifest says {sensor}, the model reads {}",
                    policy.sensor()
                ),
            );
        }
        if meta.model_id != id.robot {
            return refuse(
                ack,
                format!(
                    "the model's id `{}` is not the robot's id `{}`",
                    meta.model_id, id.robot
                ),
            );
        }
        if meta.architecture != m.model_spec {
            return refuse(
                ack,
                "the manifest's model spec differs from the model's architecture".into(),
            );
        }
        let spec = policy.spec();
        if (spec.input_height, spec.input_width) != (image.height, image.width) {
            return refuse(
                ack,
                format!(
                    "the model takes {}x{} {sensor} images, the cloud's are {}x{}",
                    spec.input_height, spec.input_width, image.height, image.width
                ),
            );
        }
        if let Some(limit) = self.a.outlier_mae {
            if let Some(reason) = self.outlier(id, &m.blob.sha256, &policy, snap, limit)? {
                return refuse(ack, reason);
            }
        }
        ack.verdict = Verdict::Accepted;
        Ok(ack)
    }

    /// Steering of a model on the cloud's scenes (computed once per model and process).
    fn predictions_of(&mut self, sha256: &str, policy: &Policy) -> Result<&BTreeMap<String, f32>> {
        if !self.predictions.contains_key(sha256) {
            let reader = FrameReader::open(&self.a.data)
                .with_context(|| format!("opening {}", self.a.data.display()))?;
            let p = fil_train::predict_dataset(policy, &reader, self.a.batch)
                .with_context(|| format!("running upload {sha256} on {}", self.a.data.display()))?;
            self.predictions
                .insert(sha256.to_string(), p.into_iter().collect());
        }
        Ok(&self.predictions[sha256])
    }

    /// With `--outlier-mae`: why the upload is an outlier, if it is one.
    fn outlier(
        &mut self,
        id: &UploadId,
        sha256: &str,
        policy: &Policy,
        snap: &fil_exchange::Snapshot,
        limit: f64,
    ) -> Result<Option<String>> {
        let others: Vec<fil_exchange::BlobRef> = snap
            .latest_accepted()
            .into_iter()
            .filter(|(robot, _)| *robot != id.robot)
            .filter_map(|(_, ack)| ack.blob.clone())
            .collect();
        if others.len() < 2 {
            return Ok(None);
        }
        let mut theirs = Vec::new();
        for blob in &others {
            let path = self
                .fetch_model(blob)
                .with_context(|| format!("downloading accepted upload {}", blob.sha256))?;
            let (p, _) = Policy::load(&path)
                .with_context(|| format!("loading accepted upload {}", path.display()))?;
            theirs.push(self.predictions_of(&blob.sha256, &p)?.clone());
        }
        let mine = self.predictions_of(sha256, policy)?.clone();
        let (mut sum, mut n) = (0.0f64, 0usize);
        for (scene, v) in &mine {
            let others: Vec<f32> = theirs
                .iter()
                .filter_map(|t| t.get(scene).copied())
                .collect();
            if others.len() < 2 {
                continue;
            }
            let median = fil_train::fuse(&others, &FusionRule::Median)
                .with_context(|| format!("fusing scene {scene}"))?;
            sum += f64::from((v - median).abs());
            n += 1;
        }
        if n == 0 {
            return Ok(None);
        }
        let mae = sum / n as f64;
        Ok((mae > limit).then(|| {
            format!(
                "outlier: its steering differs from the median of {} other robots by {mae:.4} on \
                 average over {n} scenes (--outlier-mae {limit})",
                others.len()
            )
        }))
    }

    /// Publishes the next generation of every sensor whose latest one was built from another set
    /// of uploads, once enough robots have an accepted upload.
    fn publish_due(&mut self, pass: &mut Pass) -> Result<()> {
        let snap = self.ex.snapshot()?;
        let latest = snap.latest_accepted();
        if latest.len() < self.a.min_uploads {
            pass.waiting = Some(format!(
                "waiting for uploads: {} of {} robots accepted (--min-uploads)",
                latest.len(),
                self.a.min_uploads
            ));
            return Ok(());
        }
        let mut inputs = Vec::new();
        let mut blobs = Vec::new();
        for ack in latest.values() {
            let (Some(sensor), Some(blob)) = (&ack.sensor, &ack.blob) else {
                bail!("the accepted ack of {} names no sensor or blob", ack.upload);
            };
            inputs.push(GenerationInput {
                upload: ack.upload.clone(),
                sensor: sensor.clone(),
                sha256: blob.sha256.clone(),
            });
            blobs.push(blob.clone());
        }
        let mut due = Vec::new();
        for &sensor in &self.sensors {
            let last = self
                .ex
                .latest_generation(sensor.name())
                .with_context(|| format!("reading the latest {sensor} generation"))?;
            match last {
                Some(g) if g.uploads == inputs => {}
                Some(g) => due.push((sensor, g.generation + 1)),
                None => due.push((sensor, 1)),
            }
        }
        if due.is_empty() {
            return Ok(());
        }
        self.ledger.book(&self.ex, Entry::of(traffic::POLL));
        // One fusion serves every sensor: the labels are of the cloud's scenes.
        let tag = generation::tag(&inputs, &self.info.content_hash)?;
        let mut models = Vec::new();
        for blob in &blobs {
            models.push(
                self.fetch_model(blob)
                    .with_context(|| format!("downloading accepted upload {}", blob.sha256))?,
            );
        }
        let fused = self.work.join(format!("fused-{tag}.parquet"));
        let scored = self.a.truth.as_ref().map(|t| {
            let q = self.work.join("quality").join(format!("fused-{tag}.json"));
            (t.clone(), q)
        });
        generation::fuse_uploads(
            &self.a.data,
            models,
            FusionRule::Median,
            self.a.batch,
            self.settings.opts.seed,
            &fused,
            None,
            scored.as_ref(),
        )?;
        let fused_blob = self.put_file(&fused)?;
        self.ledger.book(&self.ex, Entry::of("fuse"));
        for (sensor, n) in due {
            let guide = self.work.join(format!("guide-{sensor}-{tag}.safetensors"));
            generation::train_guide(&self.a.data, &fused, sensor, n, &self.settings, &guide)?;
            let guide_blob = self.put_file(&guide)?;
            let (meta, _) = fil_formats::read_model(&guide)
                .with_context(|| format!("reading {}", guide.display()))?;
            let g = GenerationManifest {
                schema: SCHEMA_VERSION,
                sensor: sensor.name().to_string(),
                generation: n,
                guide: guide_blob,
                guide_spec: meta.architecture,
                uploads: inputs.clone(),
                fused_labels: fused_blob.clone(),
                fusion: FusionRule::Median.to_string(),
                cloud_data_hash: self.info.content_hash.clone(),
                train: self.settings.to_json(),
                fil_version: crate::FIL_VERSION.to_string(),
            };
            let published = self.ex.publish_generation(&g);
            self.ledger.book(
                &self.ex,
                Entry {
                    activity: "publish",
                    sensor: Some(sensor.name().to_string()),
                    generation: Some(n),
                    ..Entry::default()
                },
            );
            match published {
                Ok(Put::Created) => {
                    progress::log(format!(
                        "published generation {n} of the {sensor} guide ({} uploads)",
                        inputs.len()
                    ));
                    if let Some((truth, fusion_quality)) = &scored {
                        self.score_generation(&g, &guide, truth, fusion_quality)?;
                    }
                    pass.published.push(format!("{sensor}/{n}"));
                }
                Ok(Put::Identical) => progress::log(format!(
                    "generation {n} of the {sensor} guide was already published, identical"
                )),
                Err(ExchangeError::AlreadyExists { .. }) => progress::log(format!(
                    "generation {n} of the {sensor} guide was published by another worker first"
                )),
                Err(e) => {
                    return Err(e).with_context(|| {
                        format!("publishing generation {n} of the {sensor} guide")
                    })
                }
            }
        }
        Ok(())
    }

    /// Writes `quality/<sensor>-g<N>.quality.json`: the fusion's scores against the withheld
    /// labels (`fusion_quality`, every upload and fusion rule) with the generation's guide added
    /// (its steering on the cloud's scenes against the same labels).
    fn score_generation(
        &self,
        g: &GenerationManifest,
        guide: &Path,
        truth: &Path,
        fusion_quality: &Path,
    ) -> Result<()> {
        let text = std::fs::read_to_string(fusion_quality)
            .with_context(|| format!("reading {}", fusion_quality.display()))?;
        let mut q: serde_json::Value = serde_json::from_str(&text)
            .with_context(|| format!("reading {}", fusion_quality.display()))?;
        let (policy, meta) =
            Policy::load(guide).with_context(|| format!("loading {}", guide.display()))?;
        let reader = FrameReader::open(&self.a.data)
            .with_context(|| format!("opening {}", self.a.data.display()))?;
        let steer: BTreeMap<String, f32> =
            fil_train::predict_dataset(&policy, &reader, self.a.batch)
                .with_context(|| format!("steering the cloud's scenes with {}", guide.display()))?
                .into_iter()
                .collect();
        // Verified again: the file may have changed since the server started.
        let truth_reader =
            FrameReader::open(truth).with_context(|| format!("opening {}", truth.display()))?;
        truth_reader
            .verify()
            .with_context(|| format!("verifying {}", truth.display()))?;
        let labels: BTreeMap<String, f32> = truth_reader
            .read_meta()
            .with_context(|| format!("reading {}", truth.display()))?
            .into_iter()
            .filter_map(|(m, l)| l.map(|l| (m.scene_id, l.steering)))
            .collect();
        let (mae, rmse, n) = crate::stats::errors(
            steer
                .iter()
                .filter_map(|(s, v)| labels.get(s).map(|t| (*v, *t))),
        );
        q["sensor"] = serde_json::json!(g.sensor);
        q["generation"] = serde_json::json!(g.generation);
        q["uploads"] = serde_json::json!(g.uploads.len());
        if let Some(sources) = q["sources"].as_array_mut() {
            sources.push(serde_json::json!({
                "source": meta.model_id, "kind": "guide", "mae": mae, "rmse": rmse, "scenes": n
            }));
        }
        let path = self
            .work
            .join("quality")
            .join(format!("{}-g{}.quality.json", g.sensor, g.generation));
        let text = serde_json::to_string_pretty(&q)? + "\n";
        fil_formats::write_bytes_atomic(&path, text.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(())
    }

    fn put_file(&self, path: &Path) -> Result<fil_exchange::BlobRef> {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        self.ex
            .put_blob(&bytes)
            .with_context(|| format!("storing {}", path.display()))
    }
}
