//! Rendering, `fil render`: recorded moments re-rendered into a Parquet frame dataset
//! ([`render`] of a [`RenderPlan`]). Which moments are kept ([`EveryKind`], by the challenge kind
//! of their label), in which weather ([`WeatherMix`], a fixed draw per frame), where the camera
//! stands ([`pose`]) and what each row says ([`frame_meta`], its stable `scene_id`, and
//! [`frame_labels`]).

use crate::error::{Context, Result, StepError};
use crate::progress;
use crate::sensors::frame_bytes;
use fil_formats::ChallengeKind;
use fil_formats::{
    read_episode, Frame, FrameLabels, FrameMeta, FrameWriter, ImageSpec, Sensor, VehicleState,
};
use fil_sim::{CameraConfig, Degradation, Pose, Renderer, SensorFrame, Weather, World, WorldSpec};
use fil_train::frame_kind;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// Frames rendered in parallel (a frame per thread) before they are written in order.
const RENDER_CHUNK: usize = 64;

/// Frames kept for a contact sheet at most.
pub const MAX_SAMPLES: usize = 4096;

/// One frame's images, by sensor.
pub type Images = BTreeMap<Sensor, Vec<u8>>;

/// A chunk's rendered frames in order, each with the weather it was rendered in.
type Rendered<'w> = Vec<(&'w Weather, SensorFrame)>;

/// The kinds `--every-kind` can thin, in the order its message lists them (`none`: frames outside
/// every challenge).
const KINDS: [Option<ChallengeKind>; 4] = [
    Some(ChallengeKind::Obstacle),
    Some(ChallengeKind::Turn),
    Some(ChallengeKind::Straight),
    None,
];

/// The name of a kind in `--every-kind`.
fn kind_name(kind: Option<ChallengeKind>) -> &'static str {
    kind.map_or("none", ChallengeKind::name)
}

/// `--every-kind`: a keep stride per challenge kind, overriding `--every` for those kinds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EveryKind(BTreeMap<Option<ChallengeKind>, u32>);

impl EveryKind {
    /// The stride of a frame whose challenge label is `challenge` (`kind:id`, or none). A label
    /// that names no kind fil knows keeps `default` (`none` is for frames outside every challenge).
    pub fn every(&self, challenge: Option<&str>, default: u32) -> u32 {
        let kind = frame_kind(challenge);
        if kind.is_none() && challenge.is_some() {
            return default;
        }
        self.0.get(&kind).copied().unwrap_or(default)
    }
}

impl std::fmt::Display for EveryKind {
    /// `KIND=N` by kind name, comma-separated (the syntax [`FromStr`] reads).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let by_name: BTreeMap<&str, u32> =
            self.0.iter().map(|(k, n)| (kind_name(*k), *n)).collect();
        let parts: Vec<String> = by_name.iter().map(|(k, n)| format!("{k}={n}")).collect();
        f.write_str(&parts.join(","))
    }
}

impl FromStr for EveryKind {
    type Err = StepError;

    /// `KIND=N,...` (kinds: obstacle, turn, straight, none); empty: none.
    fn from_str(s: &str) -> Result<EveryKind> {
        let mut out = BTreeMap::new();
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (k, n) = part
                .split_once('=')
                .with_context(|| format!("`{part}` is not KIND=N"))?;
            let kind = KINDS
                .into_iter()
                .find(|f| kind_name(*f) == k.trim())
                .with_context(|| {
                    let names: Vec<&str> = KINDS.into_iter().map(kind_name).collect();
                    format!("`{k}` is not a challenge kind ({})", names.join(", "))
                })?;
            let n: u32 = n
                .trim()
                .parse()
                .map_err(|_| StepError::msg(format!("`{n}` in `{part}` is not a whole number")))?;
            if n == 0 {
                crate::bail!("`{part}`: the stride must be at least 1");
            }
            if out.insert(kind, n).is_some() {
                crate::bail!("`{}` is named twice", kind_name(kind));
            }
        }
        Ok(EveryKind(out))
    }
}

/// The weathers of a render: one, or a mix (duplicates weigh) from which each frame gets one.
#[derive(Clone, Debug, PartialEq)]
pub struct WeatherMix(Vec<Weather>);

impl WeatherMix {
    /// The weathers, in the order given.
    pub fn weathers(&self) -> &[Weather] {
        &self.0
    }

    /// The weather of one frame: a fixed function of the seed, episode and frame, drawn evenly
    /// from the mix.
    pub fn pick(&self, seed: u64, episode: usize, frame: u32) -> &Weather {
        let mix = &self.0;
        if mix.len() == 1 {
            return &mix[0];
        }
        let mut z = seed
            ^ (episode as u64).wrapping_mul(0xA076_1D64_78BD_642F)
            ^ u64::from(frame).wrapping_mul(0xE703_7ED1_A0B4_28DB);
        // splitmix64 finaliser
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        &mix[(z % mix.len() as u64) as usize]
    }
}

impl std::fmt::Display for WeatherMix {
    /// The weathers, comma-separated.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let names: Vec<String> = self.0.iter().map(Weather::to_string).collect();
        f.write_str(&names.join(","))
    }
}

impl FromStr for WeatherMix {
    type Err = StepError;

    /// One weather or a comma-separated mix.
    fn from_str(s: &str) -> Result<WeatherMix> {
        let mut out = Vec::new();
        for part in s.split(',') {
            let w: Weather = part
                .trim()
                .parse()
                .map_err(|e| StepError::msg(format!("`{}` is not a weather: {e}", part.trim())))?;
            out.push(w);
        }
        if out.is_empty() {
            crate::bail!("names no weather");
        }
        Ok(WeatherMix(out))
    }
}

/// What to render: which logs, sensors, size, weathers, frames, labels and noise.
#[derive(Clone, Debug)]
pub struct RenderPlan {
    /// Episode logs written by `fil record`.
    pub logs: Vec<PathBuf>,
    /// Sensors, one image column each.
    pub sensors: Vec<Sensor>,
    /// The camera (image size).
    pub camera: CameraConfig,
    /// Weather of each frame.
    pub weathers: WeatherMix,
    /// Degradation of depth/semantic under weather.
    pub degradation: Degradation,
    /// Keep every N-th recorded frame (at least 1).
    pub every: u32,
    /// The strides of the kinds it names, instead of `every`.
    pub every_kind: EveryKind,
    /// Whether the dataset holds the labels.
    pub labelled: bool,
    /// Seed of the sensor degradation noise and of the weather draw.
    pub seed: u64,
}

impl RenderPlan {
    /// The dataset's provenance: the tool, logs, weathers, camera, degradation, strides and seed.
    pub fn provenance(&self) -> serde_json::Value {
        let mut provenance = serde_json::json!({
            "tool": concat!("fil ", env!("CARGO_PKG_VERSION")),
            "logs": self.logs.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
            "weather": self.weathers.to_string(),
            "camera": self.camera,
            "degradation": self.degradation,
            "every": self.every,
            "seed": self.seed,
        });
        if self.every_kind != EveryKind::default() {
            provenance["every_kind"] = self.every_kind.to_string().into();
        }
        provenance
    }

    /// Whether the recorded moment `s` is kept.
    pub fn keeps(&self, s: &VehicleState) -> bool {
        s.frame_index
            .is_multiple_of(self.every_kind.every(s.challenge.as_deref(), self.every))
    }
}

/// A dataset to write: the file written and the name its messages give (a staged output is
/// written beside its destination and named by it).
#[derive(Clone, Copy, Debug)]
pub struct Target<'a> {
    /// Where the bytes go.
    pub path: &'a Path,
    /// The name in messages.
    pub name: &'a Path,
}

/// Where the camera stood at a recorded moment.
pub fn pose(s: &VehicleState) -> Pose {
    Pose {
        x: s.x,
        y: s.y,
        z: s.z,
        yaw: s.yaw,
    }
}

/// The stable id of a recorded moment in a weather: the same in every sensor's dataset.
pub fn scene_id(world: &WorldSpec, rec_seed: u64, frame_index: u32, weather: &Weather) -> String {
    format!(
        "{}-w{}-r{}-f{:06}-{}",
        world.style, world.seed, rec_seed, frame_index, weather
    )
}

/// The identity of the row of moment `s` of episode `episode_index` (recorded in `world` with
/// seed `rec_seed`), rendered in `weather`.
pub fn frame_meta(
    world: &WorldSpec,
    rec_seed: u64,
    episode_index: usize,
    s: &VehicleState,
    weather: &Weather,
) -> FrameMeta {
    FrameMeta {
        scene_id: scene_id(world, rec_seed, s.frame_index, weather),
        episode_index: episode_index as u32,
        frame_index: s.frame_index,
        timestamp_ns: s.t_ns,
        style: world.style.to_string(),
        world_seed: world.seed,
        weather: weather.to_string(),
    }
}

/// The labels of moment `s`: the expert's clean steering, throttle, speed and challenge.
pub fn frame_labels(s: &VehicleState) -> FrameLabels {
    FrameLabels {
        steering: s.expert_steer,
        throttle: s.throttle,
        speed: s.speed,
        challenge: s.challenge.clone(),
    }
}

/// Renders `plan` into `data` (and the withheld labels, no images, into `truth`) and returns the
/// rows written. With `samples`, up to [`MAX_SAMPLES`] frames' images are kept there, in order,
/// for a contact sheet.
pub fn render(
    plan: &RenderPlan,
    data: Target<'_>,
    truth: Option<Target<'_>>,
    mut samples: Option<&mut Vec<Images>>,
) -> Result<u64> {
    let (h, w) = (plan.camera.height, plan.camera.width);
    let specs: Vec<ImageSpec> = plan
        .sensors
        .iter()
        .map(|s| ImageSpec::new(*s, h, w))
        .collect();
    let provenance = plan.provenance();
    let mut writer = FrameWriter::create(data.path, specs, plan.labelled, provenance.clone())
        .with_context(|| format!("creating {}", data.name.display()))?;
    let mut truth = match truth {
        Some(t) => Some((
            FrameWriter::create(t.path, Vec::new(), true, provenance.clone())
                .with_context(|| format!("creating {}", t.name.display()))?,
            t.name,
        )),
        None => None,
    };
    for (episode_index, log) in plan.logs.iter().enumerate() {
        let episode = read_episode(log).with_context(|| format!("reading {}", log.display()))?;
        let spec: WorldSpec =
            serde_json::from_value(episode.header.world.clone()).with_context(|| {
                format!(
                    "{}: the world spec in its metadata is not valid",
                    log.display()
                )
            })?;
        let world = World::generate(&spec)
            .with_context(|| format!("regenerating the world of {}", log.display()))?;
        let states: Vec<&VehicleState> = episode.states.iter().filter(|s| plan.keeps(s)).collect();
        // Borrowed mutably by the writing side of each `rayon::join` (a bar need not be `Sync`).
        let mut bar = progress::bar(states.len() as u64, "render");
        let mut done = 0;
        let rec_seed = episode.header.recording["config"]["seed"]
            .as_u64()
            .unwrap_or(0);
        // Frames are rendered a chunk at a time, each whole frame on one thread (a renderer per
        // thread), then written in order: a frame depends only on its pose, weather and noise
        // key, so the bytes are those of rendering one frame after the other.
        let render_one = |r: &mut Renderer, s: &VehicleState| {
            let noise_key = fil_sim::noise_key(plan.seed, episode_index as u64, s.frame_index);
            let weather = plan.weathers.pick(plan.seed, episode_index, s.frame_index);
            let frame = r.render(
                &pose(s),
                &plan.sensors,
                weather,
                plan.degradation,
                noise_key,
            );
            (weather, frame)
        };
        let render_chunk = |chunk: &[&VehicleState]| -> Rendered<'_> {
            chunk
                .par_iter()
                .map_init(
                    || {
                        let mut r = Renderer::new(&world, plan.camera);
                        r.set_parallel(false);
                        r
                    },
                    |r, s| render_one(r, s),
                )
                .collect()
        };
        // Writes a rendered chunk in order (on the calling thread, while the next chunk renders).
        let mut write_chunk = |chunk: &[&VehicleState], frames: Rendered<'_>| -> Result<()> {
            for (s, (weather, rendered)) in chunk.iter().zip(frames) {
                let mut images = BTreeMap::new();
                for sensor in &plan.sensors {
                    let bytes = frame_bytes(&rendered, *sensor)
                        .with_context(|| format!("renderer returned no {sensor} image"))?;
                    images.insert(*sensor, bytes);
                }
                let meta = frame_meta(&spec, rec_seed, episode_index, s, weather);
                let labels = frame_labels(s);
                if let Some(kept) = samples.as_deref_mut() {
                    if kept.len() < MAX_SAMPLES {
                        kept.push(images.clone());
                    }
                }
                let frame = Frame {
                    meta: meta.clone(),
                    labels: plan.labelled.then(|| labels.clone()),
                    images,
                };
                writer
                    .push(&frame)
                    .with_context(|| format!("writing {}", data.name.display()))?;
                if let Some((t, name)) = truth.as_mut() {
                    t.push(&Frame {
                        meta,
                        labels: Some(labels),
                        images: BTreeMap::new(),
                    })
                    .with_context(|| format!("writing {}", name.display()))?;
                }
                done += 1;
                if let Some(b) = bar.as_mut() {
                    b.set_position(done);
                }
            }
            Ok(())
        };
        let mut pending: Option<(&[&VehicleState], Rendered<'_>)> = None;
        for chunk in states.chunks(RENDER_CHUNK) {
            let (frames, written) = rayon::join(
                || render_chunk(chunk),
                || match pending.take() {
                    Some((c, f)) => write_chunk(c, f),
                    None => Ok(()),
                },
            );
            written?;
            pending = Some((chunk, frames));
        }
        if let Some((c, f)) = pending {
            write_chunk(c, f)?;
        }
        if let Some(b) = &bar {
            b.finish();
        }
    }
    let info = writer
        .finish()
        .with_context(|| format!("finishing {}", data.name.display()))?;
    if let Some((t, name)) = truth {
        t.finish()
            .with_context(|| format!("finishing {}", name.display()))?;
    }
    Ok(info.rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weather_mix_parses_and_spreads_evenly() {
        let mix: WeatherMix = "clear,rain,snow,fog,dust".parse().unwrap();
        assert_eq!(mix.weathers().len(), 5);
        let mut counts = [0usize; 5];
        for f in 0..5000 {
            let w = mix.pick(7, 0, f);
            counts[mix.weathers().iter().position(|m| m == w).unwrap()] += 1;
        }
        assert!(counts.iter().all(|&c| c > 850 && c < 1150), "{counts:?}");
        assert_eq!(mix.pick(7, 1, 3), mix.pick(7, 1, 3));
        assert!("clear,hail".parse::<WeatherMix>().is_err());
        let one: WeatherMix = "fog:0.7".parse().unwrap();
        assert_eq!(one.to_string(), "fog:0.7");
        assert_eq!(
            "clear, fog".parse::<WeatherMix>().unwrap().to_string(),
            "clear,fog"
        );
    }

    #[test]
    fn every_kind_thins_only_the_kinds_it_names() {
        let e: EveryKind = "straight=4, turn=2".parse().unwrap();
        assert_eq!(e.every(Some("straight:3"), 1), 4);
        assert_eq!(e.every(Some("turn:8"), 1), 2);
        assert_eq!(e.every(Some("obstacle:5"), 1), 1);
        assert_eq!(e.every(None, 3), 3);
        assert_eq!(e.to_string(), "straight=4,turn=2");
        assert_eq!("".parse::<EveryKind>().unwrap(), EveryKind::default());
        for bad in ["straight", "bend=2", "turn=0", "turn=x", "turn=2,turn=3"] {
            assert!(bad.parse::<EveryKind>().is_err(), "{bad}");
        }
    }

    #[test]
    fn none_thins_the_frames_outside_every_challenge_only() {
        let e: EveryKind = "turn=5,none=3,obstacle=2".parse().unwrap();
        // Listed by name, as the provenance stores it.
        assert_eq!(e.to_string(), "none=3,obstacle=2,turn=5");
        assert_eq!(e.every(None, 1), 3);
        // A label of a kind fil does not know keeps the default stride.
        assert_eq!(e.every(Some("bogus:1"), 7), 7);
        let err = "bend=2".parse::<EveryKind>().unwrap_err().to_string();
        assert_eq!(
            err,
            "`bend` is not a challenge kind (obstacle, turn, straight, none)"
        );
    }

    #[test]
    fn rows_name_their_moment_and_weather() {
        let world = WorldSpec::new(fil_sim::Style::Town, 4);
        let s = VehicleState {
            t_ns: 5,
            frame_index: 12,
            x: 1.0,
            y: 2.0,
            z: 0.5,
            yaw: 0.25,
            speed: 6.0,
            yaw_rate: 0.0,
            steer: 0.1,
            throttle: 0.4,
            brake: 0.0,
            expert_steer: -0.2,
            route_s: 3.0,
            lap: 0,
            lateral_offset: 0.0,
            challenge: Some("turn:2".into()),
            noise_active: true,
            collision: false,
        };
        let fog: Weather = "fog:0.7".parse().unwrap();
        let m = frame_meta(&world, 9, 1, &s, &fog);
        assert_eq!(m.scene_id, "town-w4-r9-f000012-fog:0.7");
        assert_eq!(
            (m.episode_index, m.timestamp_ns, m.weather.as_str()),
            (1, 5, "fog:0.7")
        );
        let l = frame_labels(&s);
        assert_eq!((l.steering, l.challenge.as_deref()), (-0.2, Some("turn:2")));
        assert_eq!((pose(&s).x, pose(&s).yaw), (1.0, 0.25));
    }
}
