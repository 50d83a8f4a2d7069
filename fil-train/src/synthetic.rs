//! Synthetic frame datasets, seeded: the tests' (steering is a known function of the image, so a
//! network must learn to read it) and the benches' (`fil bench fuse`, `fil bench exchange`).
//!
//! Each frame has a left-half brightness `a` and a right-half brightness `b` (uniform in [0, 1],
//! plus small pixel noise) and steering `a - b`. A network must read the image to predict it; the
//! predict-the-mean baseline's MAE is about 1/3.

use std::collections::BTreeMap;
use std::path::Path;

use fil_formats::{Frame, FrameLabels, FrameMeta, FrameWriter, ImageSpec, Sensor};

use crate::error::TrainError;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Parameters of a synthetic dataset.
#[derive(Clone, Debug)]
pub struct Synth {
    /// The sensors every frame has an image of.
    pub sensors: Vec<Sensor>,
    /// Image height.
    pub height: u32,
    /// Image width.
    pub width: u32,
    /// Episodes (scene ids `syn-eEEE-fFFFFF`).
    pub episodes: u32,
    /// Frames per episode.
    pub frames_per_episode: u32,
    /// Whether the frames carry labels (steering, challenge).
    pub labelled: bool,
    /// The seed of the images and the steering.
    pub seed: u64,
}

impl Synth {
    /// `scenes` frames of one episode with images of `sensors` at `height` x `width`, labelled or
    /// not: what `fil bench fuse` and `fil bench exchange` run on.
    pub fn scenes(
        sensors: &[Sensor],
        (height, width): (u32, u32),
        scenes: u32,
        labelled: bool,
        seed: u64,
    ) -> Synth {
        Synth {
            sensors: sensors.to_vec(),
            height,
            width,
            episodes: 1,
            frames_per_episode: scenes,
            labelled,
            seed,
        }
    }
}

impl Default for Synth {
    fn default() -> Self {
        Self {
            sensors: vec![Sensor::Rgb],
            height: 32,
            width: 64,
            episodes: 6,
            frames_per_episode: 60,
            labelled: true,
            seed: 7,
        }
    }
}

fn image(sensor: Sensor, h: u32, w: u32, a: f32, b: f32, rng: &mut ChaCha8Rng) -> Vec<u8> {
    let mut out = Vec::with_capacity(h as usize * w as usize * sensor.bytes_per_pixel());
    for _y in 0..h {
        for x in 0..w {
            let v = if x < w / 2 { a } else { b };
            let noisy = (v + rng.random_range(-0.05..0.05)).clamp(0.0, 1.0);
            match sensor {
                Sensor::Rgb => {
                    let p = (noisy * 255.0) as u8;
                    out.extend_from_slice(&[p, p / 2, 255 - p]);
                }
                Sensor::Depth => out.extend_from_slice(&(1.0 + 40.0 * noisy).to_le_bytes()),
                Sensor::Semantic => out.push((noisy * 10.0).round() as u8),
            }
        }
    }
    out
}

/// Writes the dataset to `path` and returns the scene id and steering of every row in order.
pub fn write_to(path: &Path, s: &Synth) -> Result<Vec<(String, f32)>, TrainError> {
    let images = s
        .sensors
        .iter()
        .map(|&x| ImageSpec::new(x, s.height, s.width))
        .collect();
    let mut w = FrameWriter::create(
        path,
        images,
        s.labelled,
        serde_json::json!({"synthetic": true}),
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(s.seed);
    let mut truth = Vec::new();
    for e in 0..s.episodes {
        for f in 0..s.frames_per_episode {
            let (a, b): (f32, f32) = (rng.random(), rng.random());
            let steer = a - b;
            let scene_id = format!("syn-e{e:03}-f{f:05}");
            let mut imgs = BTreeMap::new();
            for &sensor in &s.sensors {
                imgs.insert(sensor, image(sensor, s.height, s.width, a, b, &mut rng));
            }
            let frame = Frame {
                meta: FrameMeta {
                    scene_id: scene_id.clone(),
                    episode_index: e,
                    frame_index: f,
                    timestamp_ns: f as u64 * 50_000_000,
                    style: "synthetic".into(),
                    world_seed: s.seed,
                    weather: "clear".into(),
                },
                labels: s.labelled.then_some(FrameLabels {
                    steering: steer,
                    throttle: 0.5,
                    speed: 6.0,
                    // A few labelled challenge kinds, for per-kind metrics and balancing.
                    challenge: Some(if steer.abs() > 0.5 {
                        "turn:0".to_string()
                    } else if f % 7 == 0 {
                        "obstacle:1".to_string()
                    } else {
                        "straight:2".to_string()
                    }),
                }),
                images: imgs,
            };
            w.push(&frame)?;
            truth.push((scene_id, steer));
        }
    }
    w.finish()?;
    Ok(truth)
}

/// [`write_to`] `dir/name`, for the tests: its path and the steering of every row in order.
#[cfg(test)]
pub(crate) fn write(dir: &Path, name: &str, s: &Synth) -> (std::path::PathBuf, Vec<(String, f32)>) {
    let path = dir.join(name);
    let truth = write_to(&path, s).expect("writing a synthetic dataset");
    (path, truth)
}
