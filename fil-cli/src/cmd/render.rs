//! `fil render`: re-render recorded moments into a Parquet frame dataset.

use crate::args::{parse_sensors, parse_size};
use crate::{preview, progress};
use anyhow::{bail, Context, Result};
use clap::Args;
use fil_formats::{
    read_episode, Frame, FrameLabels, FrameMeta, FrameWriter, ImageSpec, Sensor, VehicleState,
};
use fil_sim::{CameraConfig, Degradation, Pose, Renderer, SensorFrame, Weather, World, WorldSpec};
use fil_steps::sensors::frame_bytes;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Frames rendered in parallel (a frame per thread) before they are written in order.
const RENDER_CHUNK: usize = 64;

/// A chunk's rendered frames in order, each with the weather it was rendered in.
type Rendered<'w> = Vec<(&'w Weather, SensorFrame)>;

/// Arguments of `fil render`.
#[derive(Args, Debug)]
pub struct RenderArgs {
    /// Episode logs written by `fil record`.
    #[arg(required = true)]
    pub logs: Vec<PathBuf>,
    /// Sensors to render, comma-separated (rgb, depth, semantic).
    #[arg(long, default_value = "rgb")]
    pub sensors: String,
    /// Weather to render in (clear, rain, snow, fog, dust; optionally `:severity`), or a
    /// comma-separated mix (e.g. `clear,rain,snow,fog,dust`): each frame then gets one of them,
    /// drawn evenly from `--seed`, the episode and the frame.
    #[arg(long, default_value = "clear")]
    pub weather: String,
    /// Degradation of depth/semantic under weather: sensor-plausible or ground-truth.
    #[arg(long, default_value = "sensor-plausible")]
    pub degradation: Degradation,
    /// Image size HxW.
    #[arg(long, default_value = "66x200")]
    pub size: String,
    /// Keep every N-th recorded frame.
    #[arg(long, default_value_t = 1)]
    pub every: u32,
    /// Keep every N-th frame of these challenge kinds instead, `KIND=N[,KIND=N...]` (kinds:
    /// obstacle, turn, straight, none), e.g. `straight=4,turn=4` to thin the common frames of
    /// long drives and keep every frame of the rare obstacle windows.
    #[arg(long, value_parser = parse_every_kind, default_value = "")]
    pub every_kind: EveryKind,
    /// Leave the labels out (the cloud's data); see --truth-out to keep them apart.
    #[arg(long)]
    pub unlabeled: bool,
    /// Also write the withheld labels (no images) to this dataset, for scoring pseudo-labels.
    #[arg(long)]
    pub truth_out: Option<PathBuf>,
    /// Seed of the sensor degradation noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Write a PNG contact sheet of sample frames here.
    #[arg(long)]
    pub preview: Option<PathBuf>,
    /// Output frame dataset (.parquet).
    #[arg(short, long)]
    pub output: PathBuf,
}

/// Runs `fil render`.
pub fn run(a: &RenderArgs) -> Result<()> {
    let sensors = parse_sensors(&a.sensors)?;
    let (h, w) = parse_size(&a.size)?;
    if a.every == 0 {
        bail!("--every must be at least 1");
    }
    if a.truth_out.is_some() && !a.unlabeled {
        bail!("--truth-out only makes sense with --unlabeled");
    }
    let weathers = parse_weather_mix(&a.weather)?;
    let camera = CameraConfig::new(h, w).context("camera size")?;
    let specs: Vec<ImageSpec> = sensors.iter().map(|s| ImageSpec::new(*s, h, w)).collect();
    let modalities: Vec<_> = sensors.clone();
    let mut provenance = serde_json::json!({
        "tool": concat!("fil ", env!("CARGO_PKG_VERSION")),
        "logs": a.logs.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "weather": weathers.iter().map(|w| w.to_string()).collect::<Vec<_>>().join(","),
        "camera": camera,
        "degradation": a.degradation,
        "every": a.every,
        "seed": a.seed,
    });
    if a.every_kind != EveryKind::default() {
        provenance["every_kind"] = a.every_kind.to_string().into();
    }
    // The dataset, its truth and its preview commit together (all of them or none, also after a
    // kill): each is written whole to a staging file beside its destination first. Every path is
    // checked before any rendering, so a bad one costs nothing and leaves no dataset behind.
    for (flag, path) in [("--truth-out", &a.truth_out), ("--preview", &a.preview)] {
        if let Some(p) = path {
            fil_formats::check_writable(p).with_context(|| format!("{flag} {}", p.display()))?;
        }
    }
    let mut outputs = fil_formats::OutputSet::new();
    let staged_data = outputs
        .stage(&a.output)
        .with_context(|| format!("-o {}", a.output.display()))?;
    let staged_truth = match &a.truth_out {
        Some(p) => Some(
            outputs
                .stage(p)
                .with_context(|| format!("--truth-out {}", p.display()))?,
        ),
        None => None,
    };
    let staged_preview = match &a.preview {
        Some(p) => Some(
            outputs
                .stage(p)
                .with_context(|| format!("--preview {}", p.display()))?,
        ),
        None => None,
    };
    let mut writer = FrameWriter::create(&staged_data, specs, !a.unlabeled, provenance.clone())
        .with_context(|| format!("creating {}", a.output.display()))?;
    let mut truth = match (&a.truth_out, &staged_truth) {
        (Some(p), Some(staged)) => Some(
            FrameWriter::create(staged, Vec::new(), true, provenance.clone())
                .with_context(|| format!("creating {}", p.display()))?,
        ),
        _ => None,
    };
    let mut samples: Vec<BTreeMap<Sensor, Vec<u8>>> = Vec::new();
    for (episode_index, log) in a.logs.iter().enumerate() {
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
        let states: Vec<&VehicleState> = episode
            .states
            .iter()
            .filter(|s| s.frame_index % a.every_kind.every(s.challenge.as_deref(), a.every) == 0)
            .collect();
        let pb = progress::bar(states.len() as u64, "render");
        let rec_seed = episode.header.recording["config"]["seed"]
            .as_u64()
            .unwrap_or(0);
        // Frames are rendered a chunk at a time, each whole frame on one thread (a renderer per
        // thread), then written in order: a frame depends only on its pose, weather and noise
        // key, so the bytes are those of rendering one frame after the other.
        let render_one = |r: &mut Renderer, s: &VehicleState| {
            let pose = Pose {
                x: s.x,
                y: s.y,
                z: s.z,
                yaw: s.yaw,
            };
            let noise_key = fil_sim::noise_key(a.seed, episode_index as u64, s.frame_index);
            let weather = pick_weather(&weathers, a.seed, episode_index, s.frame_index);
            let frame = r.render(&pose, &modalities, weather, a.degradation, noise_key);
            (weather, frame)
        };
        let render_chunk = |chunk: &[&VehicleState]| -> Rendered<'_> {
            chunk
                .par_iter()
                .map_init(
                    || {
                        let mut r = Renderer::new(&world, camera);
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
                for sensor in &sensors {
                    let bytes = frame_bytes(&rendered, *sensor)
                        .with_context(|| format!("renderer returned no {sensor} image"))?;
                    images.insert(*sensor, bytes);
                }
                let meta = FrameMeta {
                    scene_id: format!(
                        "{}-w{}-r{}-f{:06}-{}",
                        spec.style, spec.seed, rec_seed, s.frame_index, weather
                    ),
                    episode_index: episode_index as u32,
                    frame_index: s.frame_index,
                    timestamp_ns: s.t_ns,
                    style: spec.style.to_string(),
                    world_seed: spec.seed,
                    weather: weather.to_string(),
                };
                let labels = FrameLabels {
                    steering: s.expert_steer,
                    throttle: s.throttle,
                    speed: s.speed,
                    challenge: s.challenge.clone(),
                };
                if a.preview.is_some() && samples.len() < 4096 {
                    samples.push(images.clone());
                }
                let frame = Frame {
                    meta: meta.clone(),
                    labels: (!a.unlabeled).then(|| labels.clone()),
                    images,
                };
                writer
                    .push(&frame)
                    .with_context(|| format!("writing {}", a.output.display()))?;
                if let (Some(t), Some(p)) = (truth.as_mut(), &a.truth_out) {
                    t.push(&Frame {
                        meta,
                        labels: Some(labels),
                        images: BTreeMap::new(),
                    })
                    .with_context(|| format!("writing {}", p.display()))?;
                }
                pb.inc(1);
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
        pb.finish_and_clear();
    }
    let info = writer
        .finish()
        .with_context(|| format!("finishing {}", a.output.display()))?;
    if let (Some(t), Some(p)) = (truth, &a.truth_out) {
        t.finish()
            .with_context(|| format!("finishing {}", p.display()))?;
    }
    if let (Some(p), Some(staged)) = (&a.preview, &staged_preview) {
        let picks = preview::pick_evenly(&samples, 8);
        let rows: Vec<Vec<preview::Tile>> = picks
            .iter()
            .map(|imgs| {
                sensors
                    .iter()
                    .map(|s| preview::tile(*s, h, w, &imgs[s]))
                    .collect()
            })
            .collect();
        preview::write_sheet(staged, &rows).with_context(|| format!("writing {}", p.display()))?;
    }
    outputs.commit().with_context(|| {
        let mut names = vec![a.output.display().to_string()];
        names.extend(a.truth_out.iter().map(|p| p.display().to_string()));
        names.extend(a.preview.iter().map(|p| p.display().to_string()));
        format!("writing {}", names.join(" and "))
    })?;
    progress::log(format!(
        "rendered {} frames ({}) at {}x{} in {} -> {}",
        info.rows,
        sensors
            .iter()
            .map(|s| s.name())
            .collect::<Vec<_>>()
            .join(","),
        h,
        w,
        a.weather,
        a.output.display()
    ));
    Ok(())
}

/// Challenge kinds `--every-kind` can thin (`none`: frames outside every challenge).
const FRAME_KINDS: [&str; 4] = ["obstacle", "turn", "straight", "none"];

/// `--every-kind`: a keep stride per challenge kind, overriding `--every` for those kinds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EveryKind(BTreeMap<&'static str, u32>);

impl EveryKind {
    /// The stride of a frame whose challenge label is `challenge` (`kind:id`, or none).
    fn every(&self, challenge: Option<&str>, default: u32) -> u32 {
        let kind = challenge.map_or("none", |c| c.split(':').next().unwrap_or(c));
        self.0.get(kind).copied().unwrap_or(default)
    }
}

impl std::fmt::Display for EveryKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let parts: Vec<String> = self.0.iter().map(|(k, n)| format!("{k}={n}")).collect();
        f.write_str(&parts.join(","))
    }
}

/// Parses `--every-kind` (`KIND=N,...`; empty: none).
fn parse_every_kind(s: &str) -> std::result::Result<EveryKind, String> {
    let mut out = BTreeMap::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (k, n) = part
            .split_once('=')
            .ok_or_else(|| format!("`{part}` is not KIND=N"))?;
        let kind = FRAME_KINDS
            .iter()
            .find(|f| **f == k.trim())
            .ok_or_else(|| format!("`{k}` is not a challenge kind ({})", FRAME_KINDS.join(", ")))?;
        let n: u32 = n
            .trim()
            .parse()
            .map_err(|_| format!("`{n}` in `{part}` is not a whole number"))?;
        if n == 0 {
            return Err(format!("`{part}`: the stride must be at least 1"));
        }
        if out.insert(*kind, n).is_some() {
            return Err(format!("`{kind}` is named twice"));
        }
    }
    Ok(EveryKind(out))
}

/// Parses `--weather`: one weather or a comma-separated mix (duplicates allowed: they weigh).
pub(crate) fn parse_weather_mix(s: &str) -> Result<Vec<Weather>> {
    let mut out = Vec::new();
    for part in s.split(',') {
        let w: Weather = part
            .trim()
            .parse()
            .map_err(|e| anyhow::anyhow!("--weather: `{}` is not a weather: {e}", part.trim()))?;
        out.push(w);
    }
    if out.is_empty() {
        bail!("--weather names no weather");
    }
    Ok(out)
}

/// The weather of one frame of a mix: a fixed function of the seed, episode and frame.
fn pick_weather(mix: &[Weather], seed: u64, episode: usize, frame: u32) -> &Weather {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weather_mix_parses_and_spreads_evenly() {
        let mix = parse_weather_mix("clear,rain,snow,fog,dust").unwrap();
        assert_eq!(mix.len(), 5);
        let mut counts = [0usize; 5];
        for f in 0..5000 {
            let w = pick_weather(&mix, 7, 0, f);
            counts[mix.iter().position(|m| m == w).unwrap()] += 1;
        }
        assert!(counts.iter().all(|&c| c > 850 && c < 1150), "{counts:?}");
        assert_eq!(pick_weather(&mix, 7, 1, 3), pick_weather(&mix, 7, 1, 3));
        assert!(parse_weather_mix("clear,hail").is_err());
        assert!(parse_weather_mix("fog:0.7").is_ok());
    }

    #[test]
    fn every_kind_thins_only_the_kinds_it_names() {
        let e = parse_every_kind("straight=4, turn=2").unwrap();
        assert_eq!(e.every(Some("straight:3"), 1), 4);
        assert_eq!(e.every(Some("turn:8"), 1), 2);
        assert_eq!(e.every(Some("obstacle:5"), 1), 1);
        assert_eq!(e.every(None, 3), 3);
        assert_eq!(e.to_string(), "straight=4,turn=2");
        assert_eq!(parse_every_kind("").unwrap(), EveryKind::default());
        for bad in ["straight", "bend=2", "turn=0", "turn=x", "turn=2,turn=3"] {
            assert!(parse_every_kind(bad).is_err(), "{bad}");
        }
    }
}
