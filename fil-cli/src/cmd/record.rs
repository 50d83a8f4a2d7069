//! `fil record`: drive the expert through a generated world and write an MCAP episode log.
//!
//! With `--policy M --beta B` the recording is on-policy data aggregation (DAgger): at every
//! recorded frame the expert drives with probability B, the policy otherwise (from its own sensor,
//! rendered at the car's pose), and every frame is labelled with the expert's clean steering for
//! the state the car is in. The log is an ordinary episode log: `ControlCommand.source` says who
//! drove each frame (`policy`, `expert` or `expert+noise`) and the header names the policy.

use crate::args::{parse_sensors, parse_size};
use crate::progress;
use anyhow::{bail, Context, Result};
use clap::Args;
use fil_formats::{
    CameraFrame, ControlCommand, EpisodeHeader, EpisodeWriter, ModelMeta, Sensor, VehicleState,
};
use fil_sim::{
    CameraConfig, Degradation, Learner, NoiseShape, RecordConfig, Renderer, Style, Weather, World,
    WorldSpec,
};
use fil_steps::driver::PolicyDriver;
use fil_steps::sensors::frame_bytes;
use fil_train::Policy;
use std::path::PathBuf;

/// Arguments of `fil record`.
#[derive(Args, Debug)]
pub struct RecordArgs {
    /// World style (town, suburb, industrial, countryside, downtown, neighborhood).
    #[arg(long, default_value = "town")]
    pub style: Style,
    /// Seed of the world and of the expert's noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Seed of the world layout when it differs from `--seed` (same world, other drives).
    #[arg(long)]
    pub world_seed: Option<u64>,
    /// Simulated seconds to record.
    #[arg(long, conflicts_with = "laps")]
    pub duration: Option<f64>,
    /// Laps of the closed route to record.
    #[arg(long)]
    pub laps: Option<u32>,
    /// Share of the drive with injected steering perturbations (labels stay the expert's).
    #[arg(long, default_value_t = 0.2)]
    pub noise: f32,
    /// Length of each perturbation in seconds, MIN,MAX (drawn uniformly; CIL's collector: 2.5,4).
    #[arg(long, default_value = "2.5,4", value_parser = parse_range)]
    pub noise_duration: (f64, f64),
    /// Peak |steer| of each perturbation, MIN,MAX in steering units (CIL's collector reaches 0.5).
    #[arg(long, default_value = "0.3,0.5", value_parser = parse_range)]
    pub noise_peak: (f64, f64),
    /// Recorded frames per simulated second.
    #[arg(long, default_value_t = 10.0)]
    pub frame_hz: f64,
    /// Embed camera frames for these sensors (e.g. rgb,depth,semantic) so the log plays in Foxglove.
    #[arg(long)]
    pub camera: Option<String>,
    /// Weather of the embedded camera frames and of the policy's view (e.g. fog or fog:0.7).
    #[arg(long, default_value = "clear")]
    pub weather: Weather,
    /// Degradation of depth/semantic under weather: sensor-plausible or ground-truth.
    #[arg(long, default_value = "sensor-plausible")]
    pub degradation: Degradation,
    /// Size of the embedded camera frames, HxW.
    #[arg(long, default_value = "66x200")]
    pub size: String,
    /// On-policy data aggregation (DAgger): a trained policy (.safetensors) that drives the frames
    /// the expert does not; it sees its own sensor at its own input size. Needs --beta.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// With --policy: probability, in [0, 1], that the expert drives a frame (1 = the pure expert,
    /// 0 = the policy throughout). Labels are the expert's either way.
    #[arg(long, allow_negative_numbers = true)]
    pub beta: Option<f64>,
    /// Output episode log (.mcap).
    #[arg(short, long)]
    pub output: PathBuf,
}

/// Runs `fil record`.
pub fn run(a: &RecordArgs) -> Result<()> {
    if a.duration.is_none() && a.laps.is_none() {
        bail!("give --duration SECONDS or --laps N");
    }
    if !(0.0..=1.0).contains(&a.noise) {
        bail!("--noise {} is outside [0, 1]", a.noise);
    }
    if !(a.frame_hz > 0.0 && a.frame_hz <= 100.0) {
        bail!("--frame-hz {} is outside (0, 100]", a.frame_hz);
    }
    let learner = match (&a.policy, a.beta) {
        (None, None) => None,
        (None, Some(_)) => bail!("--beta needs --policy (the policy it mixes with the expert)"),
        (Some(_), None) => bail!("--policy needs --beta (the expert's share of frames, in [0, 1])"),
        (Some(_), Some(b)) if !(0.0..=1.0).contains(&b) => {
            bail!("--beta {b} is outside [0, 1]")
        }
        (Some(p), Some(b)) => Some(load_learner(p, b)?),
    };
    let cameras: Vec<Sensor> = match &a.camera {
        Some(s) => parse_sensors(s)?,
        None => Vec::new(),
    };
    let (h, w) = parse_size(&a.size)?;
    let spec = WorldSpec::new(a.style, a.world_seed.unwrap_or(a.seed));
    let world = World::generate(&spec).context("generating the world")?;
    let cfg = RecordConfig {
        seed: a.seed,
        duration_s: a.duration,
        laps: a.laps,
        noise: a.noise,
        dt: 1.0 / 100.0,
        frame_hz: a.frame_hz,
        noise_shape: NoiseShape {
            duration_s: a.noise_duration,
            peak: a.noise_peak,
        },
    };
    cfg.noise_shape
        .validate()
        .context("--noise-duration / --noise-peak")?;
    let camera = CameraConfig::new(h, w).context("camera size")?;
    let mut recording = serde_json::json!({
        "config": cfg,
        "camera": camera,
        "cameras": cameras.iter().map(|s| s.name()).collect::<Vec<_>>(),
        "weather": a.weather.to_string(),
        "degradation": a.degradation,
        "tool": concat!("fil ", env!("CARGO_PKG_VERSION")),
    });
    if let (Some(l), serde_json::Value::Object(r)) = (&learner, &mut recording) {
        r.insert("policy".into(), l.describe());
        r.insert("beta".into(), serde_json::json!(l.beta));
    }
    let header = EpisodeHeader {
        world: serde_json::to_value(world.spec())?,
        recording,
        challenges: serde_json::to_value(world.challenges())?,
    };
    let mut policy_driver = learner.as_ref().map(|l| PolicyDriver::new(&l.policy));
    let sim_learner = match (&learner, policy_driver.as_mut()) {
        (Some(l), Some(driver)) => Some(Learner {
            driver,
            sensor: l.policy.sensor(),
            camera: l.camera,
            weather: a.weather,
            degradation: a.degradation,
            beta: l.beta,
        }),
        _ => None,
    };
    let mut writer = EpisodeWriter::create(&a.output, &header)
        .with_context(|| format!("creating {}", a.output.display()))?;
    let mut renderer = Renderer::new(&world, camera);
    let modalities: Vec<_> = cameras.clone();
    let total = a
        .duration
        .unwrap_or_else(|| world.route_length() / 6.0 * f64::from(a.laps.unwrap_or(1)));
    let pb = progress::bar((total * a.frame_hz).ceil() as u64, "record");
    let mut write_err: Option<anyhow::Error> = None;
    let summary = fil_sim::record(&world, &cfg, sim_learner, &mut |step| {
        let t_ns = (step.state.t * 1e9).round() as u64;
        let st = &step.state;
        let state = VehicleState {
            t_ns,
            frame_index: step.frame_index,
            x: st.pose.x,
            y: st.pose.y,
            z: st.pose.z,
            yaw: st.pose.yaw,
            speed: st.speed,
            yaw_rate: st.yaw_rate,
            steer: step.applied_steer,
            throttle: st.throttle,
            brake: st.brake,
            expert_steer: step.expert_steer,
            route_s: st.route_s,
            lap: st.lap,
            lateral_offset: st.lateral_offset,
            challenge: step.challenge.clone(),
            noise_active: step.noise_active,
            collision: st.collision,
        };
        let control = ControlCommand {
            t_ns,
            steer: step.applied_steer,
            throttle: st.throttle,
            brake: st.brake,
            source: if step.policy_active {
                "policy"
            } else if step.noise_active {
                "expert+noise"
            } else {
                "expert"
            }
            .to_string(),
        };
        let res = (|| -> Result<()> {
            writer.write_state(&state)?;
            writer.write_control(&control)?;
            if !modalities.is_empty() {
                // One episode: episode 0 of `fil_sim::noise_key`.
                let noise_key = fil_sim::noise_key(a.seed, 0, step.frame_index);
                let frame =
                    renderer.render(&st.pose, &modalities, &a.weather, a.degradation, noise_key);
                for s in &cameras {
                    let data = frame_bytes(&frame, *s)
                        .with_context(|| format!("renderer returned no {s} image"))?;
                    writer.write_camera(&CameraFrame {
                        t_ns,
                        sensor: *s,
                        width: w,
                        height: h,
                        data,
                    })?;
                }
            }
            Ok(())
        })();
        pb.inc(1);
        match res {
            Ok(()) => Ok(()),
            Err(e) => {
                write_err = Some(e);
                Err(fil_sim::SimError::Aborted(
                    "writing the episode log failed".into(),
                ))
            }
        }
    });
    pb.finish_and_clear();
    if let Some(e) = write_err {
        return Err(e.context(format!("writing {}", a.output.display())));
    }
    let summary = summary.context(if learner.is_some() {
        "driving the policy and the expert"
    } else {
        "driving the expert"
    })?;
    writer
        .finish()
        .with_context(|| format!("finishing {}", a.output.display()))?;
    let passed = summary.outcomes.iter().filter(|o| o.passed).count();
    let n = summary.outcomes.len();
    let who = match &learner {
        None => format!("expert passed {passed}/{n} challenges"),
        Some(l) => format!(
            "policy {} (beta {}) drove {}/{} frames ({:.1}%); the mixed driver failed {}/{n} \
             challenges ({} resets)",
            l.meta.model_id,
            l.beta,
            summary.policy_frames,
            summary.frames,
            100.0 * f64::from(summary.policy_frames) / f64::from(summary.frames.max(1)),
            n - passed,
            summary.interventions,
        ),
    };
    progress::log(format!(
        "recorded {} frames, {:.1} s, {:.0} m in {} (seed {}); {who} -> {}",
        summary.frames,
        summary.sim_time_s,
        summary.distance_m,
        a.style,
        a.seed,
        a.output.display()
    ));
    Ok(())
}

/// The policy of a DAgger recording, loaded and checked before anything is written.
struct LoadedLearner {
    policy: Policy,
    meta: ModelMeta,
    /// Hash of its weights (`fil_formats::model_hash`, as `fil export-weights` reports it).
    hash: String,
    /// Its view: the policy's input size.
    camera: CameraConfig,
    beta: f64,
}

impl LoadedLearner {
    /// What the episode header says about the policy.
    fn describe(&self) -> serde_json::Value {
        serde_json::json!({
            "model_id": self.meta.model_id,
            "model_hash": self.hash,
            "role": self.meta.role.to_string(),
            "sensor": self.meta.sensor.name(),
            "height": self.camera.height,
            "width": self.camera.width,
        })
    }
}

/// Loads the policy at `path` and checks that the recording can render what it sees.
fn load_learner(path: &std::path::Path, beta: f64) -> Result<LoadedLearner> {
    let (policy, meta) =
        Policy::load(path).with_context(|| format!("--policy: loading {}", path.display()))?;
    let spec = policy.spec();
    let camera = CameraConfig::new(spec.input_height, spec.input_width).with_context(|| {
        format!(
            "--policy {}: its {} input cannot be rendered",
            path.display(),
            policy.sensor()
        )
    })?;
    let hash = fil_formats::model_hash(
        &policy
            .tensors()
            .with_context(|| format!("--policy: reading the weights of {}", path.display()))?,
    );
    Ok(LoadedLearner {
        policy,
        meta,
        hash,
        camera,
        beta,
    })
}

/// Parses `MIN,MAX` (or one value for both).
fn parse_range(s: &str) -> Result<(f64, f64), String> {
    let parse = |t: &str| {
        t.trim()
            .parse::<f64>()
            .map_err(|_| format!("`{t}` is not a number (expected MIN,MAX)"))
    };
    match s.split_once(',') {
        Some((a, b)) => Ok((parse(a)?, parse(b)?)),
        None => {
            let v = parse(s)?;
            Ok((v, v))
        }
    }
}
