//! Training: behavioural cloning (`train-local`), guide training on fused labels (`train-guide`) and
//! layer transfer (`transfer`), all one loop.
//!
//! Objective per step (formula 5 of the paper, formula 1–2 with `l2 = 0`):
//! `loss = mean((pi(x) - y)^2) + l2/2 * sum(theta^2)` over the trainable parameters, minimised with
//! Adam ([`crate::adam`]: candle's `AdamW` update with weight decay 0, the L2 term's gradient
//! `l2 * theta` added to each gradient in the same pass). Frozen parameters are
//! not given to any optimizer and enter the graph detached, so they come out bitwise unchanged and
//! no gradient is computed below the lowest trainable layer.
//!
//! Data: one pass over the training rows per epoch, row groups in a seeded order, through a seeded
//! shuffle buffer (`shuffle_buffer` samples) that holds each sample's stored image bytes; decoding
//! runs on a loader thread, encoding per batch on the compute threads (`loader`). The
//! validation split holds out whole worlds when the data spans two or more (a seeded choice of
//! `round(val_fraction * worlds)`, with every drive in them), else whole episodes (a seeded choice of `round(val_fraction * episodes)`,
//! at least one, leaving at least one for training); a single-episode dataset holds out the last
//! `val_fraction` of its frames instead. After each epoch the validation MSE and MAE are measured;
//! the weights of the epoch with the lowest validation MSE are kept (the last epoch's when there is
//! no validation split).
//!
//! Threads: each training step and validation batch runs inside a rayon pool of `threads` threads
//! (0 = all cores); the convolutions of the hand-written passes (`backprop`) split their images over that pool (the
//! dense layers and the Adam pass are single-threaded). The loader is one extra thread.
//!
//! Determinism: everything random (split, group order, shuffle buffer, augmentation flips) comes from
//! one ChaCha8 stream on the training thread seeded with `seed`; the loader yields samples in a fixed
//! order; so the same data, seed and thread count give the same weights, bit for bit.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::str::FromStr;
use std::sync::Arc;
use std::time::Instant;

use candle_core::Var;
use fil_formats::{FrameReader, FusionTable, TrainLogRow};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::adam::{sum_of_squares, Adam, AdamConfig};
use crate::backprop::Net;
use crate::balance::{frame_kind, kind_index, Balance, Weights};
use crate::error::TrainError;
use crate::loader::{encode_batch, LabelSource, Msg, Pass, Plan, Sample, Split};
use crate::policy::{check_dataset, Policy};
use fil_formats::ChallengeKind;

/// Hyper-parameters of one training run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Passes over the training rows.
    pub epochs: u32,
    /// Samples per optimizer step (the last step of an epoch may be smaller).
    pub batch_size: usize,
    /// Adam learning rate (feature layers, and decision layers unless `lr_decision` is set).
    pub lr: f64,
    /// L2 coefficient lambda of the `lambda/2 * ||theta||^2` term.
    pub l2: f64,
    /// Seed of every random choice.
    pub seed: u64,
    /// Compute threads (0 = all cores).
    pub threads: usize,
    /// Fraction of episodes held out for validation, in [0, 1).
    pub val_fraction: f64,
    /// Random horizontal flips (steering negated), probability 0.5 per training sample.
    pub augment: bool,
    /// Which layers stay fixed.
    pub freeze: Freeze,
    /// Learning rate of the decision (FC) layers, if different from `lr`.
    pub lr_decision: Option<f64>,
    /// Shuffle buffer size in samples (bounds memory; larger shuffles better).
    pub shuffle_buffer: usize,
    /// Per-sample loss weights by challenge kind and steering band ([`crate::balance`]).
    #[serde(default)]
    pub balance: Balance,
    /// How the learning rates change over the epochs (left out of the stored config when
    /// constant, so models trained before the option existed keep their bytes).
    #[serde(default, skip_serializing_if = "LrSchedule::is_constant")]
    pub lr_schedule: LrSchedule,
    /// Which epoch's weights the model keeps (left out of the stored config when it is the
    /// default, the best validation loss).
    #[serde(default, skip_serializing_if = "Select::is_best_val")]
    pub select: Select,
}

/// Which epoch's weights training keeps.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Select {
    /// The epoch with the lowest validation loss (the last epoch when nothing is held out).
    #[default]
    BestVal,
    /// The last epoch: for a schedule that anneals the rate, or when the validation worlds say
    /// little about driving (their loss can rise while closed-loop driving improves).
    Last,
}

impl Select {
    /// Whether this is [`Select::BestVal`].
    pub fn is_best_val(&self) -> bool {
        *self == Select::BestVal
    }
}

impl std::str::FromStr for Select {
    type Err = TrainError;

    /// `best-val` or `last`.
    fn from_str(s: &str) -> Result<Self, TrainError> {
        match s.trim() {
            "best-val" => Ok(Self::BestVal),
            "last" => Ok(Self::Last),
            _ => Err(TrainError::Config(format!(
                "epoch selection `{s}`: expected best-val | last"
            ))),
        }
    }
}

/// How the learning rates change from epoch to epoch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LrSchedule {
    /// The same rate every epoch.
    #[default]
    Constant,
    /// Cosine annealing per epoch: epoch `e` of `E` (from 0) trains at
    /// `lr * (1 + cos(pi * e / E)) / 2`, from the full rate down to a few percent of it in the
    /// last epoch, so the final epochs settle instead of jumping between minima.
    Cosine,
}

impl LrSchedule {
    /// Whether this is [`LrSchedule::Constant`].
    pub fn is_constant(&self) -> bool {
        *self == LrSchedule::Constant
    }

    /// The factor on the base rates for epoch `epoch` (1-based) of `epochs`.
    pub fn factor(&self, epoch: u32, epochs: u32) -> f64 {
        match self {
            LrSchedule::Constant => 1.0,
            LrSchedule::Cosine => {
                let x = f64::from(epoch.saturating_sub(1)) / f64::from(epochs.max(1));
                (1.0 + (std::f64::consts::PI * x).cos()) / 2.0
            }
        }
    }
}

impl std::str::FromStr for LrSchedule {
    type Err = TrainError;

    /// `constant` or `cosine`.
    fn from_str(s: &str) -> Result<Self, TrainError> {
        match s.trim() {
            "constant" => Ok(Self::Constant),
            "cosine" => Ok(Self::Cosine),
            _ => Err(TrainError::Config(format!(
                "learning-rate schedule `{s}`: expected constant | cosine"
            ))),
        }
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 10,
            batch_size: 32,
            lr: 1e-3,
            l2: 1e-5,
            seed: 0,
            threads: 0,
            val_fraction: 0.2,
            augment: false,
            freeze: Freeze::None,
            lr_decision: None,
            shuffle_buffer: 2048,
            balance: Balance::None,
            lr_schedule: LrSchedule::Constant,
            select: Select::BestVal,
        }
    }
}

impl TrainConfig {
    /// Most bytes of image data training holds for `policy` at once on a dataset of `rows`: the
    /// shuffle buffer and the loader's channel ([`crate::loader::CHANNEL_DEPTH`] samples), never
    /// more samples than the dataset has (each is in one of them at most once), each sample its
    /// stored raw image. This is the part of resident memory that grows with `shuffle_buffer`; one
    /// row group being decoded, one encoded batch, the activations and the program come on top.
    pub fn buffered_image_bytes(&self, policy: &Policy, rows: u64) -> u64 {
        (self.shuffle_buffer as u64)
            .saturating_add(crate::loader::CHANNEL_DEPTH as u64)
            .min(rows)
            .saturating_mul(policy.raw_len() as u64)
    }

    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |m: String| Err(TrainError::Config(m));
        if self.epochs == 0 {
            return bad("epochs must be at least 1".into());
        }
        if self.batch_size == 0 {
            return bad("batch size must be at least 1".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad(format!("learning rate {} must be positive", self.lr));
        }
        if let Some(lr) = self.lr_decision {
            if !(lr.is_finite() && lr > 0.0) {
                return bad(format!("decision learning rate {lr} must be positive"));
            }
        }
        if !(self.l2.is_finite() && self.l2 >= 0.0) {
            return bad(format!("l2 {} must be >= 0", self.l2));
        }
        if !(0.0..1.0).contains(&self.val_fraction) {
            return bad(format!(
                "validation fraction {} must be in [0, 1)",
                self.val_fraction
            ));
        }
        if self.shuffle_buffer == 0 {
            return bad("shuffle buffer must hold at least 1 sample".into());
        }
        Ok(())
    }
}

/// Which parameters training leaves untouched.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Freeze {
    /// Train everything.
    None,
    /// Freeze all feature (conv) layers — the paper's layer transfer.
    Conv,
    /// Freeze the first N layers in forward order (conv layers first, then FC layers).
    FirstN(usize),
}

impl FromStr for Freeze {
    type Err = TrainError;

    /// `none`, `conv`, or a layer count `N`.
    fn from_str(s: &str) -> Result<Self, TrainError> {
        match s.trim() {
            "none" => Ok(Self::None),
            "conv" => Ok(Self::Conv),
            n => n.parse().map(Self::FirstN).map_err(|_| {
                TrainError::Config(format!(
                    "freeze `{s}`: expected none | conv | a layer count"
                ))
            }),
        }
    }
}

impl fmt::Display for Freeze {
    /// The syntax [`FromStr`] accepts.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::None => write!(f, "none"),
            Self::Conv => write!(f, "conv"),
            Self::FirstN(n) => write!(f, "{n}"),
        }
    }
}

impl Freeze {
    /// Names of the parameters this setting freezes in `policy`'s architecture, sorted.
    pub fn frozen_params(&self, spec: &crate::PolicySpec) -> Result<Vec<String>, TrainError> {
        let layers = spec.layer_names();
        let frozen_layers: Vec<String> = match self {
            Self::None => Vec::new(),
            Self::Conv => layers
                .into_iter()
                .filter(|l| l.starts_with("conv"))
                .collect(),
            Self::FirstN(n) if *n < layers.len() => layers.into_iter().take(*n).collect(),
            Self::FirstN(n) => {
                return Err(TrainError::Config(format!(
                    "freezing {n} layers leaves nothing to train ({} layers)",
                    layers.len()
                )))
            }
        };
        let mut names: Vec<String> = frozen_layers
            .iter()
            .flat_map(|l| [format!("{l}.bias"), format!("{l}.weight")])
            .collect();
        names.sort();
        Ok(names)
    }
}

/// Where the targets come from.
pub enum Labels<'a> {
    /// The dataset's own `action.steering` column (behavioural cloning).
    Dataset,
    /// Fused pseudo-labels, matched by `scene_id`; rows without a fused label are skipped.
    Fused(&'a FusionTable),
}

/// What a training run did.
#[derive(Clone, Debug)]
pub struct TrainOutcome {
    /// One row per epoch (`wall_s` is a measurement, not deterministic).
    pub log: Vec<TrainLogRow>,
    /// The epoch (1-based) whose weights were kept.
    pub best_epoch: u32,
    /// Validation MAE of that epoch (NaN without a validation split).
    pub best_val_mae: f64,
    /// Optimizer steps taken.
    pub steps: u64,
    /// Training samples processed (all epochs).
    pub samples_seen: u64,
    /// Training rows / validation rows after the split.
    pub train_rows: u64,
    /// Validation rows.
    pub val_rows: u64,
    /// Parameter names frozen in this run.
    pub frozen: Vec<String>,
    /// The balancing weights used, as JSON (`null` without balancing).
    pub weights: serde_json::Value,
}

/// Progress callbacks (a CLI progress bar implements these).
pub trait Progress {
    /// Epoch `e` (1-based) of `of` starts.
    fn epoch(&mut self, _e: u32, _of: u32) {}
    /// A step finished; `loss` is its objective.
    fn step(&mut self, _samples_seen: u64, _loss: f64) {}
}

/// A [`Progress`] that ignores everything.
pub struct NoProgress;
impl Progress for NoProgress {}

/// Trains `policy` in place on `data` (see the module docs); on return it holds the best epoch's
/// weights and remembers the frozen names for [`Policy::save`]. Nothing is written to disk.
pub fn train(
    policy: &mut Policy,
    data: &FrameReader,
    labels: Labels,
    cfg: &TrainConfig,
    progress: &mut dyn Progress,
) -> Result<TrainOutcome, TrainError> {
    train_with(policy, data, labels, cfg, progress, false)
}

/// [`train`], buffering raw image bytes (`eager = false`, what `train` does) or samples encoded
/// on the loader thread (`eager = true`: the reference path the tests pin the raw one to).
pub(crate) fn train_with(
    policy: &mut Policy,
    data: &FrameReader,
    labels: Labels,
    cfg: &TrainConfig,
    progress: &mut dyn Progress,
    eager: bool,
) -> Result<TrainOutcome, TrainError> {
    cfg.validate()?;
    check_dataset(policy.spec(), data)?;
    let path = data.path().to_path_buf();
    let label_source = match labels {
        Labels::Dataset if !data.info().labelled => return Err(TrainError::Unlabelled { path }),
        Labels::Dataset => LabelSource::Dataset,
        Labels::Fused(t) => LabelSource::Fused(
            t.rows
                .iter()
                .filter_map(|r| {
                    r.fused
                        .filter(|v| v.is_finite())
                        .map(|v| (r.scene_id.clone(), v))
                })
                .collect(),
        ),
    };
    let frozen = cfg.freeze.frozen_params(policy.spec())?;
    let frozen_set: BTreeSet<String> = frozen.iter().cloned().collect();
    let trainable: BTreeSet<String> = policy
        .vars()
        .keys()
        .filter(|n| !frozen_set.contains(*n))
        .cloned()
        .collect();

    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);

    // Split by episode, from the image-free metadata.
    let meta = data.read_meta()?;
    // (episode, frame, kind, target) of every labelled row.
    let targets: Vec<(u32, u32, Option<ChallengeKind>, f32)> = meta
        .iter()
        .filter_map(|(m, l)| {
            let y = match &label_source {
                LabelSource::Dataset => l.as_ref().map(|l| l.steering),
                LabelSource::Fused(map) => map.get(&m.scene_id).copied(),
            }?;
            let kind = frame_kind(l.as_ref().and_then(|l| l.challenge.as_deref()));
            Some((m.episode_index, m.frame_index, kind, y))
        })
        .collect();
    let labelled: Vec<(u32, u32)> = targets.iter().map(|t| (t.0, t.1)).collect();
    if labelled.is_empty() {
        let detail = match &label_source {
            LabelSource::Dataset => "no row carries a steering label".to_string(),
            LabelSource::Fused(map) => {
                format!(
                    "none of the {} fused labels matches a scene_id of the dataset's {} rows",
                    map.len(),
                    meta.len()
                )
            }
        };
        return Err(TrainError::NoLabelledRows { path, detail });
    }
    let worlds: BTreeMap<u32, (String, u64)> = meta
        .iter()
        .map(|(m, _)| (m.episode_index, (m.style.clone(), m.world_seed)))
        .collect();
    let split = choose_split(&labelled, &worlds, cfg.val_fraction, &mut rng);
    let val_rows = labelled
        .iter()
        .filter(|(e, f)| split.is_val(*e, *f))
        .count() as u64;
    let train_rows = labelled.len() as u64 - val_rows;
    if train_rows == 0 {
        return Err(TrainError::NoLabelledRows {
            path,
            detail: "the validation split left no training rows".into(),
        });
    }
    let weights = Weights::fit(
        cfg.balance,
        targets
            .iter()
            .filter(|t| !split.is_val(t.0, t.1))
            .map(|t| (t.2, t.3)),
    );
    let weights_json = if weights.is_uniform() {
        serde_json::Value::Null
    } else {
        weights.to_json()
    };

    let vars = policy.vars();
    let pick = |feature: bool| -> Vec<(String, Var)> {
        vars.iter()
            .filter(|(n, _)| trainable.contains(*n) && n.starts_with("conv") == feature)
            .map(|(n, v)| (n.clone(), v.clone()))
            .collect()
    };
    let mut optimizers = Vec::new();
    let mut base_lrs = Vec::new();
    for (feature, lr) in [(true, cfg.lr), (false, cfg.lr_decision.unwrap_or(cfg.lr))] {
        let vs = pick(feature);
        if !vs.is_empty() {
            optimizers.push(Adam::new(vs, AdamConfig::with_lr(lr)));
            base_lrs.push(lr);
        }
    }
    let l2_vars: Vec<Var> = vars
        .iter()
        .filter(|(n, _)| trainable.contains(*n))
        .map(|(_, v)| v.clone())
        .collect();

    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(cfg.threads)
        .thread_name(|i| format!("fil-train-{i}"))
        .build()
        .map_err(|e| TrainError::Thread(e.to_string()))?;
    let plan = Arc::new(Plan {
        path: path.clone(),
        sensor: policy.sensor(),
        encoder: policy.encoder(),
        split,
        labels: label_source,
        weights,
        eager,
    });
    // The encoded batch, reused by every step and validation batch.
    let mut xs: Vec<f32> = Vec::new();
    let groups = data.num_row_groups();
    let mut val_groups: Option<Vec<usize>> = None;

    let start = Instant::now();
    let (mut steps, mut seen) = (0u64, 0u64);
    let mut log = Vec::new();
    let mut best: Option<(f64, u32, f64, Vec<fil_formats::NamedTensor>)> = None;
    for epoch in 1..=cfg.epochs {
        if !cfg.lr_schedule.is_constant() {
            let f = cfg.lr_schedule.factor(epoch, cfg.epochs);
            for (opt, lr) in optimizers.iter_mut().zip(&base_lrs) {
                opt.set_lr(lr * f);
            }
        }
        progress.epoch(epoch, cfg.epochs);
        let mut order: Vec<usize> = (0..groups).collect();
        order.shuffle(&mut rng);
        let pass = Pass::start(plan.clone(), order, false)?;
        let mut buffer: Vec<Sample> =
            Vec::with_capacity(cfg.shuffle_buffer.min(train_rows as usize));
        let mut batch: Vec<Sample> = Vec::with_capacity(cfg.batch_size);
        let mut seen_val_groups = BTreeSet::new();
        let (mut loss_sum, mut loss_n) = (0f64, 0u64);
        let mut run_step =
            |batch: &mut Vec<Sample>, rng: &mut ChaCha8Rng| -> Result<(), TrainError> {
                // One coin per sample, in batch order; heads mirror the image and the target.
                let flips: Vec<bool> = if cfg.augment {
                    batch
                        .iter_mut()
                        .map(|s| {
                            let f = rng.random_bool(0.5);
                            if f {
                                s.y = -s.y;
                            }
                            f
                        })
                        .collect()
                } else {
                    Vec::new()
                };
                let n = batch.len() as u64;
                let loss = pool.install(|| {
                    encode_batch(&plan.encoder, batch, &flips, &mut xs)?;
                    step(
                        policy,
                        &trainable,
                        &l2_vars,
                        &mut optimizers,
                        &xs,
                        batch,
                        cfg.l2,
                    )
                })?;
                batch.clear();
                steps += 1;
                if !loss.is_finite() {
                    return Err(TrainError::Diverged {
                        epoch,
                        step: steps,
                        detail: format!("the batch loss is {loss}"),
                    });
                }
                seen += n;
                loss_sum += loss * n as f64;
                loss_n += n;
                progress.step(seen, loss);
                Ok(())
            };
        for msg in pass.rx.iter() {
            match msg {
                Msg::Failed(e) => return Err(e),
                Msg::GroupDone { group, saw_other } => {
                    if saw_other {
                        seen_val_groups.insert(group);
                    }
                }
                Msg::Sample(s) => {
                    let out = if buffer.len() < cfg.shuffle_buffer {
                        buffer.push(s);
                        None
                    } else {
                        let i = rng.random_range(0..buffer.len());
                        Some(std::mem::replace(&mut buffer[i], s))
                    };
                    if let Some(s) = out {
                        batch.push(s);
                        if batch.len() == cfg.batch_size {
                            run_step(&mut batch, &mut rng)?;
                        }
                    }
                }
            }
        }
        pass.join()?;
        buffer.shuffle(&mut rng);
        for s in buffer.drain(..) {
            batch.push(s);
            if batch.len() == cfg.batch_size {
                run_step(&mut batch, &mut rng)?;
            }
        }
        if !batch.is_empty() {
            run_step(&mut batch, &mut rng)?;
        }
        if let Some(t) = policy
            .tensors()?
            .iter()
            .find(|t| t.data.iter().any(|v| !v.is_finite()))
        {
            return Err(TrainError::Diverged {
                epoch,
                step: steps,
                detail: format!("parameter `{}` holds a non-finite value", t.name),
            });
        }
        let vg = val_groups
            .get_or_insert_with(|| seen_val_groups.into_iter().collect())
            .clone();
        let v = if val_rows > 0 {
            pool.install(|| validate(policy, plan.clone(), vg, cfg.batch_size, &mut xs))?
        } else {
            Validation::none()
        };
        let (val_loss, val_mae) = (v.mse, v.mae);
        log.push(TrainLogRow {
            epoch,
            step: steps,
            samples_seen: seen,
            train_loss: if loss_n > 0 {
                loss_sum / loss_n as f64
            } else {
                f64::NAN
            },
            val_loss,
            val_mae,
            val_mae_obstacle: v.kind_mae[0],
            val_mae_turn: v.kind_mae[1],
            val_mae_straight: v.kind_mae[2],
            wall_s: start.elapsed().as_secs_f64(),
        });
        let better = match &best {
            None => true,
            Some((b, ..)) => val_rows == 0 || cfg.select == Select::Last || val_loss < *b,
        };
        if better {
            best = Some((val_loss, epoch, val_mae, policy.tensors()?));
        }
    }
    let (_, best_epoch, best_val_mae, weights) =
        best.ok_or_else(|| TrainError::Config("no epoch was run".into()))?;
    policy.set_tensors(&weights)?;
    policy.set_frozen(frozen.clone());
    Ok(TrainOutcome {
        log,
        best_epoch,
        best_val_mae,
        steps,
        samples_seen: seen,
        train_rows,
        val_rows,
        frozen,
        weights: weights_json,
    })
}

/// Seeded validation split (see the module docs). `worlds` maps each episode to its world
/// (style and world seed): with two worlds or more, whole worlds are held out, so that no held-out
/// frame comes from a world seen in training (several drives of one world, e.g. DAgger rounds,
/// stay on one side).
fn choose_split(
    rows: &[(u32, u32)],
    worlds: &BTreeMap<u32, (String, u64)>,
    val_fraction: f64,
    rng: &mut ChaCha8Rng,
) -> Split {
    let episodes: BTreeSet<u32> = rows.iter().map(|r| r.0).collect();
    if val_fraction <= 0.0 {
        return Split::Episodes(BTreeSet::new());
    }
    let distinct: BTreeSet<&(String, u64)> =
        episodes.iter().filter_map(|e| worlds.get(e)).collect();
    if distinct.len() >= 2 && episodes.iter().all(|e| worlds.contains_key(e)) {
        let mut ws: Vec<&(String, u64)> = distinct.into_iter().collect();
        ws.shuffle(rng);
        let k = ((val_fraction * ws.len() as f64).round() as usize).clamp(1, ws.len() - 1);
        let held: BTreeSet<&(String, u64)> = ws.into_iter().take(k).collect();
        return Split::Episodes(
            episodes
                .into_iter()
                .filter(|e| worlds.get(e).is_some_and(|w| held.contains(w)))
                .collect(),
        );
    }
    if episodes.len() >= 2 {
        let mut eps: Vec<u32> = episodes.into_iter().collect();
        eps.shuffle(rng);
        let k = ((val_fraction * eps.len() as f64).round() as usize).clamp(1, eps.len() - 1);
        return Split::Episodes(eps.into_iter().take(k).collect());
    }
    let mut frames: Vec<u32> = rows.iter().map(|r| r.1).collect();
    frames.sort_unstable();
    let keep = ((1.0 - val_fraction) * frames.len() as f64).round() as usize;
    let mut cut = BTreeMap::new();
    if let (Some(&(ep, _)), true) = (rows.first(), frames.len() >= 2) {
        cut.insert(ep, frames[keep.clamp(1, frames.len() - 1)]);
    }
    Split::TailFrames(cut)
}

/// One optimizer step on `batch`, whose encoded inputs are `x` ([`encode_batch`]); returns the
/// objective.
pub(crate) fn step(
    policy: &Policy,
    trainable: &BTreeSet<String>,
    l2_vars: &[Var],
    optimizers: &mut [Adam],
    x: &[f32],
    batch: &[Sample],
    l2: f64,
) -> Result<f64, TrainError> {
    let n = batch.len();
    let y: Vec<f32> = batch.iter().map(|s| s.y).collect();
    let net = Net::load(policy.spec(), policy.vars())?;
    let acts = net.forward(x, n)?;
    let pred = acts.output();
    let weighted = batch.iter().any(|s| s.w != 1.0);
    let (mut loss, dout) = if weighted {
        // sum w (p - y)^2 / sum w, and its gradient.
        let sw: f64 = batch.iter().map(|s| s.w as f64).sum::<f64>().max(1e-12);
        let loss = pred
            .iter()
            .zip(batch)
            .map(|(&p, s)| s.w as f64 * ((p - s.y) as f64).powi(2))
            .sum::<f64>()
            / sw;
        let dout: Vec<f32> = pred
            .iter()
            .zip(batch)
            .map(|(&p, s)| (2.0 * s.w as f64 * (p - s.y) as f64 / sw) as f32)
            .collect();
        (loss, dout)
    } else {
        let loss = pred
            .iter()
            .zip(&y)
            .map(|(&p, &t)| ((p - t) as f64).powi(2))
            .sum::<f64>()
            / n.max(1) as f64;
        // d mean((p - y)^2) / dp
        let dout: Vec<f32> = pred
            .iter()
            .zip(&y)
            .map(|(&p, &t)| 2.0 * (p - t) / n.max(1) as f32)
            .collect();
        (loss, dout)
    };
    // The L2 term's gradient, l2 * theta, is added inside the optimizer step; its value is added
    // to the objective here, at the parameters the gradient was taken at.
    if l2 > 0.0 {
        loss += l2 / 2.0 * sum_of_squares(l2_vars)?;
    }
    let grads = net.backward(&acts, x, &dout, trainable);
    // The net read-locks the parameters; the optimizer writes them.
    drop(net);
    for opt in optimizers.iter_mut() {
        opt.step(&grads, l2)?;
    }
    Ok(loss)
}

/// Validation errors of one epoch (unweighted; no L2 term).
struct Validation {
    mse: f64,
    mae: f64,
    /// MAE per [`ChallengeKind::ALL`] kind (NaN where the split has none).
    kind_mae: [f64; 3],
}

impl Validation {
    fn none() -> Self {
        Validation {
            mse: f64::NAN,
            mae: f64::NAN,
            kind_mae: [f64::NAN; 3],
        }
    }
}

/// Validation MSE and MAE over the held-out rows, overall and per challenge kind; `xs` is the
/// reused buffer of encoded batches.
fn validate(
    policy: &Policy,
    plan: Arc<Plan>,
    groups: Vec<usize>,
    batch: usize,
    xs: &mut Vec<f32>,
) -> Result<Validation, TrainError> {
    let pass = Pass::start(plan.clone(), groups, true)?;
    let (mut se, mut ae, mut n) = (0f64, 0f64, 0u64);
    let mut kind_ae = [(0f64, 0u64); 4];
    let mut pending: Vec<Sample> = Vec::with_capacity(batch);
    let mut flush = |pending: &mut Vec<Sample>| -> Result<(), TrainError> {
        let count = pending.len();
        encode_batch(&plan.encoder, pending, &[], xs)?;
        let net = Net::load(policy.spec(), policy.vars())?;
        let acts = net.forward(xs, count)?;
        for (p, s) in acts.output().iter().zip(pending.iter()) {
            let d = (*p - s.y) as f64;
            se += d * d;
            ae += d.abs();
            let k = &mut kind_ae[kind_index(s.kind)];
            k.0 += d.abs();
            k.1 += 1;
        }
        n += count as u64;
        pending.clear();
        Ok(())
    };
    for msg in pass.rx.iter() {
        match msg {
            Msg::Failed(e) => return Err(e),
            Msg::GroupDone { .. } => {}
            Msg::Sample(s) => {
                pending.push(s);
                if pending.len() == batch {
                    flush(&mut pending)?;
                }
            }
        }
    }
    pass.join()?;
    if !pending.is_empty() {
        flush(&mut pending)?;
    }
    if n == 0 {
        return Ok(Validation::none());
    }
    let per = |(sum, count): (f64, u64)| {
        if count > 0 {
            sum / count as f64
        } else {
            f64::NAN
        }
    };
    Ok(Validation {
        mse: se / n as f64,
        mae: ae / n as f64,
        kind_mae: [per(kind_ae[0]), per(kind_ae[1]), per(kind_ae[2])],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{write, Synth};
    use crate::{Normaliser, PolicySpec};
    use fil_formats::{FusionRow, Role, Sensor};

    fn fresh(reader: &FrameReader, sensor: Sensor, seed: u64) -> Policy {
        let spec = PolicySpec::pilotnet(sensor, 32, 64).unwrap();
        Policy::new(spec, Normaliser::from_dataset(reader.info(), sensor), seed).unwrap()
    }

    fn quick() -> TrainConfig {
        TrainConfig {
            epochs: 1,
            batch_size: 16,
            threads: 2,
            val_fraction: 0.34,
            shuffle_buffer: 64,
            ..TrainConfig::default()
        }
    }

    #[test]
    fn cosine_schedule_anneals_and_is_left_out_of_constant_configs() {
        let c = LrSchedule::Cosine;
        assert_eq!(c.factor(1, 4), 1.0);
        assert!((c.factor(3, 4) - 0.5).abs() < 1e-12);
        assert!(c.factor(4, 4) > 0.1 && c.factor(4, 4) < 0.2);
        assert_eq!(LrSchedule::Constant.factor(4, 4), 1.0);
        assert_eq!("cosine".parse::<LrSchedule>().unwrap(), c);
        assert!("linear".parse::<LrSchedule>().is_err());
        let plain = serde_json::to_value(TrainConfig::default()).unwrap();
        assert!(plain.get("lr_schedule").is_none(), "{plain}");
        let cos = TrainConfig {
            lr_schedule: c,
            ..TrainConfig::default()
        };
        let v = serde_json::to_value(cos).unwrap();
        assert_eq!(v["lr_schedule"], "cosine");
        let back: TrainConfig = serde_json::from_value(plain).unwrap();
        assert_eq!(back.lr_schedule, LrSchedule::Constant);

        // Training with it: deterministic, and not the constant-rate model.
        let dir = tempfile::tempdir().unwrap();
        let (path, _) = write(dir.path(), "d.parquet", &Synth::default());
        let reader = FrameReader::open(&path).unwrap();
        let run = |schedule| {
            let cfg = TrainConfig {
                epochs: 3,
                lr_schedule: schedule,
                ..quick()
            };
            let mut p = fresh(&reader, Sensor::Rgb, 1);
            train(&mut p, &reader, Labels::Dataset, &cfg, &mut NoProgress).unwrap();
            p.tensors().unwrap()
        };
        let a = run(LrSchedule::Cosine);
        assert_eq!(a, run(LrSchedule::Cosine));
        assert_ne!(a, run(LrSchedule::Constant));
    }

    #[test]
    fn select_last_keeps_the_final_epoch() {
        assert_eq!("last".parse::<Select>().unwrap(), Select::Last);
        assert!("first".parse::<Select>().is_err());
        assert!(serde_json::to_value(TrainConfig::default())
            .unwrap()
            .get("select")
            .is_none());
        let dir = tempfile::tempdir().unwrap();
        let (path, _) = write(dir.path(), "d.parquet", &Synth::default());
        let reader = FrameReader::open(&path).unwrap();
        let cfg = TrainConfig {
            epochs: 3,
            select: Select::Last,
            ..quick()
        };
        let mut p = fresh(&reader, Sensor::Rgb, 1);
        let out = train(&mut p, &reader, Labels::Dataset, &cfg, &mut NoProgress).unwrap();
        assert_eq!(out.best_epoch, 3);
        assert_eq!(out.best_val_mae, out.log[2].val_mae);
    }

    #[test]
    fn balanced_training_weighs_rare_kinds_and_logs_per_kind_errors() {
        let dir = tempfile::tempdir().unwrap();
        let (path, _) = write(
            dir.path(),
            "d.parquet",
            &Synth {
                frames_per_episode: 30,
                ..Synth::default()
            },
        );
        let reader = FrameReader::open(&path).unwrap();
        let plain_cfg = TrainConfig {
            epochs: 2,
            ..quick()
        };
        let mut plain = fresh(&reader, Sensor::Rgb, 1);
        let a = train(
            &mut plain,
            &reader,
            Labels::Dataset,
            &plain_cfg,
            &mut NoProgress,
        )
        .unwrap();
        assert!(a.weights.is_null());
        let cfg = TrainConfig {
            balance: Balance::KindSteer,
            ..plain_cfg
        };
        let mut balanced = fresh(&reader, Sensor::Rgb, 1);
        let b = train(
            &mut balanced,
            &reader,
            Labels::Dataset,
            &cfg,
            &mut NoProgress,
        )
        .unwrap();
        // Obstacle frames (one in seven) weigh more than straight ones in the same band.
        let w = b.weights.as_object().unwrap();
        let obstacle = w
            .iter()
            .find(|(k, _)| k.starts_with("obstacle/"))
            .unwrap()
            .1;
        let straight = w
            .iter()
            .find(|(k, _)| k.starts_with("straight/"))
            .unwrap()
            .1;
        assert!(
            obstacle.as_f64().unwrap() > straight.as_f64().unwrap(),
            "{w:?}"
        );
        // Different weights, different model; same split, so the same validation rows.
        assert_eq!(a.val_rows, b.val_rows);
        assert_ne!(plain.tensors().unwrap(), balanced.tensors().unwrap());
        for r in a.log.iter().chain(&b.log) {
            for m in [r.val_mae_obstacle, r.val_mae_turn, r.val_mae_straight] {
                assert!(m.is_finite() && m >= 0.0, "{r:?}");
            }
        }
    }

    #[test]
    fn raw_buffer_trains_the_weights_of_eager_encoding() {
        // The eager path encodes every sample on the loader thread and buffers f32 samples, as
        // training did before the buffer held raw bytes; the raw path must give the same weights
        // and validation figures bit for bit, for every sensor, with flips and loss weights.
        let dir = tempfile::tempdir().unwrap();
        for sensor in Sensor::ALL {
            let synth = Synth {
                sensors: vec![sensor],
                episodes: 3,
                frames_per_episode: 40,
                ..Synth::default()
            };
            let (path, _) = write(dir.path(), &format!("{}.parquet", sensor.name()), &synth);
            let reader = FrameReader::open(&path).unwrap();
            let cfg = TrainConfig {
                epochs: 2,
                augment: true,
                shuffle_buffer: 50,
                balance: Balance::KindSteer,
                ..quick()
            };
            let run = |eager: bool| {
                let mut p = fresh(&reader, sensor, 3);
                let out = train_with(
                    &mut p,
                    &reader,
                    Labels::Dataset,
                    &cfg,
                    &mut NoProgress,
                    eager,
                )
                .unwrap();
                (p.tensors().unwrap(), out)
            };
            let ((eager, le), (raw, lr)) = (run(true), run(false));
            assert_eq!((le.val_rows, lr.val_rows), (40, 40), "{sensor}");
            assert_eq!(le.steps, lr.steps);
            assert_ne!(
                eager,
                fresh(&reader, sensor, 3).tensors().unwrap(),
                "{sensor}"
            );
            for (a, b) in eager.iter().zip(&raw) {
                assert_eq!(a.name, b.name);
                let same = a.data.len() == b.data.len()
                    && a.data
                        .iter()
                        .zip(&b.data)
                        .all(|(x, y)| x.to_bits() == y.to_bits());
                assert!(same, "{sensor}: {} differs", a.name);
            }
            for (a, b) in le.log.iter().zip(&lr.log) {
                let figures = |r: &TrainLogRow| {
                    [
                        r.train_loss,
                        r.val_loss,
                        r.val_mae,
                        r.val_mae_obstacle,
                        r.val_mae_turn,
                        r.val_mae_straight,
                    ]
                    .map(f64::to_bits)
                };
                assert_eq!(figures(a), figures(b), "{sensor}: epoch {}", a.epoch);
            }
        }
    }

    #[test]
    fn learning_beats_the_mean_baseline() {
        let dir = tempfile::tempdir().unwrap();
        let (path, truth) = write(
            dir.path(),
            "d.parquet",
            &Synth {
                frames_per_episode: 40,
                ..Synth::default()
            },
        );
        let reader = FrameReader::open(&path).unwrap();
        let mut p = fresh(&reader, Sensor::Rgb, 1);
        let cfg = TrainConfig {
            epochs: 4,
            lr: 1e-3,
            l2: 1e-5,
            ..quick()
        };
        let out = train(&mut p, &reader, Labels::Dataset, &cfg, &mut NoProgress).unwrap();
        assert_eq!(out.log.len(), 4);
        assert_eq!(out.train_rows + out.val_rows, 240);
        assert_eq!(out.val_rows, 80, "two of six episodes held out");
        // Baseline: predict the training mean on the validation rows.
        let preds = crate::predict_dataset(&p, &reader, 32).unwrap();
        let train_mean = truth.iter().map(|t| t.1 as f64).sum::<f64>() / truth.len() as f64;
        let baseline = truth
            .iter()
            .map(|t| (t.1 as f64 - train_mean).abs())
            .sum::<f64>()
            / truth.len() as f64;
        let model = preds
            .iter()
            .zip(&truth)
            .map(|(p, t)| (p.1 - t.1).abs() as f64)
            .sum::<f64>()
            / truth.len() as f64;
        eprintln!(
            "baseline {baseline:.4} best val mae {:.4} (epoch {}) all-rows mae {model:.4}",
            out.best_val_mae, out.best_epoch
        );
        assert!(baseline > 0.25);
        assert!(
            out.best_val_mae < 0.4 * baseline,
            "val MAE {} vs baseline {baseline}",
            out.best_val_mae
        );
        assert!(model < 0.4 * baseline);
        let best = &out.log[out.best_epoch as usize - 1];
        assert!(out.log.iter().all(|r| r.val_loss >= best.val_loss));
    }

    #[test]
    fn transfer_with_frozen_conv_changes_only_fc() {
        let dir = tempfile::tempdir().unwrap();
        let (path, _) = write(
            dir.path(),
            "d.parquet",
            &Synth {
                episodes: 3,
                frames_per_episode: 40,
                ..Synth::default()
            },
        );
        let reader = FrameReader::open(&path).unwrap();
        let guide = fresh(&reader, Sensor::Rgb, 5);
        let gpath = dir.path().join("guide.safetensors");
        guide
            .save(
                &gpath,
                guide.meta("g", Role::Guide, serde_json::Value::Null),
            )
            .unwrap();
        let (mut t, _) = Policy::load(&gpath).unwrap();
        let cfg = TrainConfig {
            freeze: Freeze::Conv,
            lr_decision: Some(2e-3),
            ..quick()
        };
        let out = train(&mut t, &reader, Labels::Dataset, &cfg, &mut NoProgress).unwrap();
        assert_eq!(out.frozen, t.spec().feature_params());
        let tpath = dir.path().join("t.safetensors");
        t.save(
            &tpath,
            t.meta("t", Role::Transferred, serde_json::Value::Null),
        )
        .unwrap();
        let (_, g) = fil_formats::read_model(&gpath).unwrap();
        let (meta, tt) = fil_formats::read_model(&tpath).unwrap();
        assert_eq!(meta.frozen, t.spec().feature_params());
        for (a, b) in g.iter().zip(&tt) {
            assert_eq!(a.name, b.name);
            let same = a
                .data
                .iter()
                .zip(&b.data)
                .all(|(x, y)| x.to_bits() == y.to_bits());
            if a.name.starts_with("conv") {
                assert!(same, "{} changed although frozen", a.name);
            } else {
                assert!(!same, "{} did not change", a.name);
            }
        }
    }

    #[test]
    fn freeze_first_n_layers() {
        let dir = tempfile::tempdir().unwrap();
        let (path, _) = write(
            dir.path(),
            "d.parquet",
            &Synth {
                episodes: 2,
                frames_per_episode: 32,
                ..Synth::default()
            },
        );
        let reader = FrameReader::open(&path).unwrap();
        let mut p = fresh(&reader, Sensor::Rgb, 5);
        let before = p.tensors().unwrap();
        let out = train(
            &mut p,
            &reader,
            Labels::Dataset,
            &TrainConfig {
                freeze: Freeze::FirstN(2),
                ..quick()
            },
            &mut NoProgress,
        )
        .unwrap();
        assert_eq!(
            out.frozen,
            vec!["conv0.bias", "conv0.weight", "conv1.bias", "conv1.weight"]
        );
        for (a, b) in before.iter().zip(p.tensors().unwrap()) {
            assert_eq!(a.data == b.data, out.frozen.contains(&a.name), "{}", a.name);
        }
    }

    #[test]
    fn same_seed_and_threads_give_identical_files() {
        let dir = tempfile::tempdir().unwrap();
        let (path, _) = write(
            dir.path(),
            "d.parquet",
            &Synth {
                episodes: 3,
                frames_per_episode: 40,
                ..Synth::default()
            },
        );
        let reader = FrameReader::open(&path).unwrap();
        let run = |seed: u64, name: &str| {
            let mut p = fresh(&reader, Sensor::Rgb, 9);
            let cfg = TrainConfig {
                epochs: 2,
                augment: true,
                seed,
                shuffle_buffer: 50,
                ..quick()
            };
            train(&mut p, &reader, Labels::Dataset, &cfg, &mut NoProgress).unwrap();
            let out = dir.path().join(name);
            p.save(
                &out,
                p.meta("m", Role::Private, serde_json::json!({"seed": 9})),
            )
            .unwrap();
            std::fs::read(out).unwrap()
        };
        let (a, b, c) = (
            run(4, "a.safetensors"),
            run(4, "b.safetensors"),
            run(5, "c.safetensors"),
        );
        assert!(a == b, "same seed, different bytes");
        assert!(a != c, "different seed, same bytes");
    }

    #[test]
    fn guide_trains_on_fused_labels_by_scene() {
        let dir = tempfile::tempdir().unwrap();
        let synth = Synth {
            episodes: 3,
            frames_per_episode: 20,
            labelled: false,
            ..Synth::default()
        };
        let (path, truth) = write(dir.path(), "cloud.parquet", &synth);
        let reader = FrameReader::open(&path).unwrap();
        let rows = truth
            .iter()
            .enumerate()
            .map(|(i, (id, y))| FusionRow {
                scene_id: id.clone(),
                predictions: vec![Some(*y)],
                fused: (i % 2 == 0).then_some(*y),
                spread: Some(0.0),
                n_models: 1,
            })
            .collect();
        let table = FusionTable {
            model_ids: vec!["m".into()],
            method: "median".into(),
            rows,
            extra: serde_json::Value::Null,
        };
        let mut p = fresh(&reader, Sensor::Rgb, 2);
        let out = train(
            &mut p,
            &reader,
            Labels::Fused(&table),
            &TrainConfig {
                l2: 1e-3,
                ..quick()
            },
            &mut NoProgress,
        )
        .unwrap();
        assert_eq!(out.train_rows + out.val_rows, 30);
        assert_eq!(out.samples_seen, out.train_rows);
        // The same unlabelled data cannot be used for behavioural cloning.
        let err = train(&mut p, &reader, Labels::Dataset, &quick(), &mut NoProgress).unwrap_err();
        assert!(matches!(err, TrainError::Unlabelled { .. }), "{err}");
        assert!(err.to_string().contains("cloud.parquet"));
        // Labels for other scenes.
        let other = FusionTable {
            rows: vec![FusionRow {
                scene_id: "elsewhere".into(),
                predictions: vec![Some(0.1)],
                fused: Some(0.1),
                spread: None,
                n_models: 1,
            }],
            ..table
        };
        let err = train(
            &mut p,
            &reader,
            Labels::Fused(&other),
            &quick(),
            &mut NoProgress,
        )
        .unwrap_err();
        assert!(matches!(err, TrainError::NoLabelledRows { .. }), "{err}");
    }

    #[test]
    fn bad_inputs_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let (path, _) = write(
            dir.path(),
            "d.parquet",
            &Synth {
                sensors: vec![Sensor::Depth],
                episodes: 2,
                frames_per_episode: 8,
                ..Synth::default()
            },
        );
        let reader = FrameReader::open(&path).unwrap();
        let mut rgb = fresh(&reader, Sensor::Rgb, 0);
        let err = train(
            &mut rgb,
            &reader,
            Labels::Dataset,
            &quick(),
            &mut NoProgress,
        )
        .unwrap_err();
        assert!(
            matches!(
                err,
                TrainError::MissingSensor {
                    sensor: Sensor::Rgb,
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("depth"));
        let spec = PolicySpec::pilotnet(Sensor::Depth, 40, 64).unwrap();
        let mut wrong = Policy::new(spec, Normaliser::standard(Sensor::Depth), 0).unwrap();
        let err = train(
            &mut wrong,
            &reader,
            Labels::Dataset,
            &quick(),
            &mut NoProgress,
        )
        .unwrap_err();
        assert!(matches!(err, TrainError::InputShape { .. }), "{err}");
        let mut depth = fresh(&reader, Sensor::Depth, 0);
        for cfg in [
            TrainConfig {
                epochs: 0,
                ..quick()
            },
            TrainConfig {
                batch_size: 0,
                ..quick()
            },
            TrainConfig {
                lr: -1.0,
                ..quick()
            },
            TrainConfig {
                val_fraction: 1.0,
                ..quick()
            },
            TrainConfig {
                freeze: Freeze::FirstN(9),
                ..quick()
            },
        ] {
            let err =
                train(&mut depth, &reader, Labels::Dataset, &cfg, &mut NoProgress).unwrap_err();
            assert!(matches!(err, TrainError::Config(_)), "{err}");
        }
        // A depth policy does train on it (and a single-episode split still validates).
        let out = train(
            &mut depth,
            &reader,
            Labels::Dataset,
            &quick(),
            &mut NoProgress,
        )
        .unwrap();
        assert_eq!(out.val_rows, 8);
    }

    #[test]
    fn single_episode_holds_out_the_tail() {
        let rows: Vec<(u32, u32)> = (0..10).map(|f| (3, f)).collect();
        let split = choose_split(
            &rows,
            &BTreeMap::new(),
            0.2,
            &mut ChaCha8Rng::seed_from_u64(0),
        );
        let val: Vec<u32> = rows
            .iter()
            .filter(|r| split.is_val(r.0, r.1))
            .map(|r| r.1)
            .collect();
        assert_eq!(val, vec![8, 9]);
    }

    #[test]
    fn several_worlds_hold_out_whole_worlds() {
        // Ten episodes: two drives in each of five worlds.
        let rows: Vec<(u32, u32)> = (0..10).flat_map(|e| (0..4).map(move |f| (e, f))).collect();
        let worlds: BTreeMap<u32, (String, u64)> = (0..10)
            .map(|e| (e, ("town".to_string(), u64::from(e / 2))))
            .collect();
        for seed in 0..8 {
            let split = choose_split(&rows, &worlds, 0.2, &mut ChaCha8Rng::seed_from_u64(seed));
            let Split::Episodes(held) = &split else {
                panic!("expected whole episodes")
            };
            // One world of five: both of its drives, nothing else.
            assert_eq!(held.len(), 2, "{held:?}");
            let w: BTreeSet<u64> = held.iter().map(|e| worlds[e].1).collect();
            assert_eq!(w.len(), 1, "{held:?}");
        }
    }

    #[test]
    fn freeze_parses() {
        assert_eq!("conv".parse::<Freeze>().unwrap(), Freeze::Conv);
        assert_eq!("none".parse::<Freeze>().unwrap(), Freeze::None);
        assert_eq!("3".parse::<Freeze>().unwrap(), Freeze::FirstN(3));
        assert!("fc".parse::<Freeze>().is_err());
        assert_eq!(Freeze::FirstN(2).to_string(), "2");
    }
}
