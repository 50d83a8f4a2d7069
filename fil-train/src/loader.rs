//! Streaming sample loader: a worker thread reads a dataset row group by row group, decodes the
//! images and hands samples over a bounded channel, each holding its image's stored bytes (u8
//! RGB, f32 depth, u8 tags: the `fil_formats::ImageSpec` layouts). Samples are encoded per batch
//! ([`encode_batch`], on the compute threads, into one reused buffer), so with the shuffle buffer
//! in [`crate::train`] resident memory is about `(shuffle_buffer + CHANNEL_DEPTH + one row
//! group)` raw images plus one encoded batch, independent of the dataset size. At 66x200 a raw
//! image is 39.6 kB (RGB), 52.8 kB (depth) or 13.2 kB (semantic), against 1.4 MB for the
//! one-hot float encoding of a semantic crop, which is never built: semantic input is fed as one
//! class index per pixel (48 kB) and the first convolution gathers its weights by class.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::Arc;
use std::thread::JoinHandle;

use fil_formats::{Frame, FrameReader, Sensor};

use fil_kernels::team;

use crate::backprop::{shard_count, shard_range};
use crate::balance::{frame_kind, Weights};
use crate::error::TrainError;
use crate::policy::{check_raw_len, Encoder};
use fil_formats::ChallengeKind;

/// Samples in flight between the worker and the trainer.
pub const CHANNEL_DEPTH: usize = 256;

/// A sample's input as it waits in the channel and the shuffle buffer.
pub(crate) enum Payload {
    /// The image's stored bytes, encoded per batch by [`encode_batch`].
    Raw(Vec<u8>),
    /// Encoded on the loader thread ([`Plan::eager`]): the path before raw buffering, kept as
    /// the reference the raw path is tested against bit for bit.
    Encoded(Vec<f32>),
}

/// One training or validation sample.
pub(crate) struct Sample {
    pub x: Payload,
    pub y: f32,
    /// Loss weight ([`crate::balance`]; 1 without balancing).
    pub w: f32,
    /// Challenge kind of the frame (for per-kind validation errors).
    pub kind: Option<ChallengeKind>,
}

/// What the worker sends.
pub(crate) enum Msg {
    Sample(Sample),
    /// Row group `group` is done; `saw_other` says whether it held rows of the other split.
    GroupDone {
        group: usize,
        saw_other: bool,
    },
    Failed(TrainError),
}

/// Which rows belong to the validation split.
#[derive(Clone, Debug)]
pub(crate) enum Split {
    /// Whole episodes are held out.
    Episodes(BTreeSet<u32>),
    /// Single-episode fallback: frames at or after a per-episode frame index are held out.
    TailFrames(BTreeMap<u32, u32>),
}

impl Split {
    pub fn is_val(&self, episode: u32, frame: u32) -> bool {
        match self {
            Split::Episodes(set) => set.contains(&episode),
            Split::TailFrames(cut) => cut.get(&episode).is_some_and(|&c| frame >= c),
        }
    }
}

/// Where a sample's target comes from.
#[derive(Debug)]
pub(crate) enum LabelSource {
    /// The frame's own `action.steering`.
    Dataset,
    /// Fused pseudo-labels by scene id.
    Fused(BTreeMap<String, f32>),
}

impl LabelSource {
    pub fn label(&self, frame: &Frame) -> Option<f32> {
        match self {
            LabelSource::Dataset => frame.labels.as_ref().map(|l| l.steering),
            LabelSource::Fused(map) => map.get(&frame.meta.scene_id).copied(),
        }
    }
}

/// Everything a worker needs, shared by all passes of one training.
pub(crate) struct Plan {
    pub path: PathBuf,
    pub sensor: Sensor,
    pub encoder: Encoder,
    pub split: Split,
    pub labels: LabelSource,
    pub weights: Weights,
    /// Encode on the loader thread and buffer f32 samples ([`Payload::Encoded`]) instead of raw
    /// bytes; the same numbers, at up to 100x the memory (the reference for tests).
    pub eager: bool,
}

/// A running pass over `groups`, yielding the rows of the validation split if `val`, else of the
/// training split.
pub(crate) struct Pass {
    pub rx: Receiver<Msg>,
    handle: Option<JoinHandle<()>>,
}

impl Pass {
    pub fn start(plan: Arc<Plan>, groups: Vec<usize>, val: bool) -> Result<Self, TrainError> {
        let (tx, rx) = sync_channel(CHANNEL_DEPTH);
        let handle = std::thread::Builder::new()
            .name("fil-train-loader".into())
            .spawn(move || {
                if let Err(e) = run(&plan, &groups, val, &tx) {
                    let _ = tx.send(Msg::Failed(e));
                }
            })
            .map_err(|e| TrainError::Thread(e.to_string()))?;
        Ok(Self {
            rx,
            handle: Some(handle),
        })
    }

    /// Waits for the worker to end (after the channel is drained or dropped).
    pub fn join(mut self) -> Result<(), TrainError> {
        self.finish()
    }

    fn finish(&mut self) -> Result<(), TrainError> {
        if let Some(h) = self.handle.take() {
            // Unblock a worker waiting on a full channel, then wait for it.
            while self.rx.try_recv().is_ok() {}
            let (_, dummy) = sync_channel::<Msg>(0);
            let rx = std::mem::replace(&mut self.rx, dummy);
            drop(rx);
            h.join()
                .map_err(|_| TrainError::Thread("loader thread panicked".into()))?;
        }
        Ok(())
    }
}

impl Drop for Pass {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

fn run(
    plan: &Plan,
    groups: &[usize],
    val: bool,
    tx: &std::sync::mpsc::SyncSender<Msg>,
) -> Result<(), TrainError> {
    let reader = FrameReader::open(&plan.path)?;
    let n = plan.encoder.encoded_len();
    for &g in groups {
        let frames = reader.read_row_group(g, &[plan.sensor])?;
        let mut saw_other = false;
        for mut f in frames {
            if plan.split.is_val(f.meta.episode_index, f.meta.frame_index) != val {
                saw_other = true;
                continue;
            }
            let Some(y) = plan.labels.label(&f) else {
                continue;
            };
            let raw = f
                .images
                .remove(&plan.sensor)
                .ok_or_else(|| TrainError::MissingSensor {
                    path: plan.path.clone(),
                    sensor: plan.sensor,
                    available: f.images.keys().map(|s| s.name().to_string()).collect(),
                })?;
            let x = if plan.eager {
                let mut x = vec![0f32; n];
                plan.encoder.encode_into(&raw, &mut x)?;
                Payload::Encoded(x)
            } else {
                // Checked here, so a bad image fails the pass before any step uses it.
                check_raw_len(&plan.encoder.spec, &raw)?;
                Payload::Raw(raw)
            };
            let kind = frame_kind(f.labels.as_ref().and_then(|l| l.challenge.as_deref()));
            let w = plan.weights.weight(kind, y);
            if tx.send(Msg::Sample(Sample { x, y, w, kind })).is_err() {
                return Ok(());
            }
        }
        if tx
            .send(Msg::GroupDone {
                group: g,
                saw_other,
            })
            .is_err()
        {
            return Ok(());
        }
    }
    Ok(())
}

/// Mirrors a `C x h x w` planar sample left-right.
pub(crate) fn flip(x: &mut [f32], w: usize) {
    for row in x.chunks_exact_mut(w) {
        row.reverse();
    }
}

/// Encodes `batch` into `out` (resized to `batch.len() * encoded_len()` floats, planar
/// `N x C x h x w`), mirroring sample `i` left-right where `flips[i]` (an empty `flips` mirrors
/// none). Runs in the shards ([`shard_range`]) and on the threads (`fil_kernels::team`) of the
/// forward pass that follows, so each shard's inputs are written by the core that reads them.
/// Call inside the training pool. The numbers do not depend on the thread count.
pub(crate) fn encode_batch(
    enc: &Encoder,
    batch: &[Sample],
    flips: &[bool],
    out: &mut Vec<f32>,
) -> Result<(), TrainError> {
    let n = enc.encoded_len();
    let count = batch.len();
    // Every value is overwritten below; only a growing buffer is zero-filled.
    out.resize(n * count, 0.0);
    let shards = shard_count(count);
    let mut parts = Vec::with_capacity(shards);
    let mut rest = out.as_mut_slice();
    for i in 0..shards {
        let r = shard_range(count, shards, i);
        let (part, tail) = std::mem::take(&mut rest).split_at_mut(r.len() * n);
        parts.push((r, part));
        rest = tail;
    }
    let w = enc.spec.crop.width as usize;
    team::map_parts(parts, |(r, part)| {
        for (i, x) in r.zip(part.chunks_exact_mut(n)) {
            match &batch[i].x {
                Payload::Raw(raw) => enc.encode_into(raw, x)?,
                Payload::Encoded(e) => x.copy_from_slice(e),
            }
            if flips.get(i).copied().unwrap_or(false) {
                flip(x, w);
            }
        }
        Ok(())
    })
    .into_iter()
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Normaliser, Policy, PolicySpec};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn raw_image(sensor: Sensor, pixels: usize, rng: &mut ChaCha8Rng) -> Vec<u8> {
        match sensor {
            Sensor::Rgb => (0..pixels * 3).map(|_| rng.random()).collect(),
            Sensor::Depth => (0..pixels)
                .flat_map(|_| rng.random_range(-1.0f32..120.0).to_le_bytes())
                .collect(),
            Sensor::Semantic => (0..pixels).map(|_| rng.random_range(0..32u8)).collect(),
        }
    }

    #[test]
    fn batches_encode_like_single_samples_on_any_thread_count() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for sensor in Sensor::ALL {
            let spec = PolicySpec::pilotnet(sensor, 32, 64).unwrap();
            let policy = Policy::new(spec, Normaliser::standard(sensor), 0).unwrap();
            let enc = policy.encoder();
            let n = enc.encoded_len();
            let w = enc.spec.crop.width as usize;
            for count in [1, 3, 9] {
                let batch: Vec<Sample> = (0..count)
                    .map(|_| Sample {
                        x: Payload::Raw(raw_image(sensor, 32 * 64, &mut rng)),
                        y: 0.0,
                        w: 1.0,
                        kind: None,
                    })
                    .collect();
                let flips: Vec<bool> = (0..count).map(|i| i % 3 != 1).collect();
                let mut want = vec![0f32; n * count];
                for ((s, x), &f) in batch.iter().zip(want.chunks_exact_mut(n)).zip(&flips) {
                    let Payload::Raw(raw) = &s.x else {
                        unreachable!()
                    };
                    policy.encode_into(raw, x).unwrap();
                    if f {
                        flip(x, w);
                    }
                }
                let eager: Vec<Sample> = want
                    .chunks_exact(n)
                    .map(|x| Sample {
                        x: Payload::Encoded(x.to_vec()),
                        y: 0.0,
                        w: 1.0,
                        kind: None,
                    })
                    .collect();
                for threads in [1, 2, 3] {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()
                        .unwrap();
                    // A dirty, too long buffer is resized and fully overwritten.
                    let mut got = vec![f32::NAN; n * (count + 2)];
                    pool.install(|| encode_batch(&enc, &batch, &flips, &mut got))
                        .unwrap();
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&got), bits(&want), "{sensor} {count} x {threads}");
                    // Already encoded samples are copied, then mirrored only where flipped.
                    let unflipped = vec![false; count];
                    pool.install(|| encode_batch(&enc, &eager, &unflipped, &mut got))
                        .unwrap();
                    assert_eq!(bits(&got), bits(&want), "{sensor} eager {count}");
                }
            }
        }
    }

    #[test]
    fn images_of_the_wrong_size_are_refused_by_the_loader() {
        let spec = PolicySpec::pilotnet(Sensor::Semantic, 32, 64).unwrap();
        let policy = Policy::new(spec, Normaliser::standard(Sensor::Semantic), 0).unwrap();
        let enc = policy.encoder();
        assert!(check_raw_len(&enc.spec, &[0u8; 32 * 64]).is_ok());
        let err = check_raw_len(&enc.spec, &[0u8; 32 * 63]).unwrap_err();
        assert!(
            matches!(
                err,
                TrainError::RawLength {
                    expected: 2048,
                    found: 2016,
                    ..
                }
            ),
            "{err}"
        );
    }
}
