//! `fil record`: drive the expert through a generated world and write an MCAP episode log.

use crate::args::{frame_bytes, modality, parse_sensors, parse_size};
use crate::progress;
use anyhow::{bail, Context, Result};
use clap::Args;
use fil_formats::{
    CameraFrame, ControlCommand, EpisodeHeader, EpisodeWriter, Sensor, VehicleState,
};
use fil_sim::{
    CameraConfig, Degradation, RecordConfig, Renderer, Style, Weather, World, WorldSpec,
};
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
    /// Recorded frames per simulated second.
    #[arg(long, default_value_t = 10.0)]
    pub frame_hz: f64,
    /// Embed camera frames for these sensors (e.g. rgb,depth,semantic) so the log plays in Foxglove.
    #[arg(long)]
    pub camera: Option<String>,
    /// Weather of the embedded camera frames (e.g. fog or fog:0.7).
    #[arg(long, default_value = "clear")]
    pub weather: Weather,
    /// Degradation of depth/semantic under weather: sensor-plausible or ground-truth.
    #[arg(long, default_value = "sensor-plausible")]
    pub degradation: Degradation,
    /// Size of the embedded camera frames, HxW.
    #[arg(long, default_value = "66x200")]
    pub size: String,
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
    };
    let camera = CameraConfig::new(h, w).context("camera size")?;
    let header = EpisodeHeader {
        world: serde_json::to_value(world.spec())?,
        recording: serde_json::json!({
            "config": cfg,
            "camera": camera,
            "cameras": cameras.iter().map(|s| s.name()).collect::<Vec<_>>(),
            "weather": a.weather.to_string(),
            "degradation": a.degradation,
            "tool": concat!("fil ", env!("CARGO_PKG_VERSION")),
        }),
        challenges: serde_json::to_value(world.challenges())?,
    };
    let mut writer = EpisodeWriter::create(&a.output, &header)
        .with_context(|| format!("creating {}", a.output.display()))?;
    let mut renderer = Renderer::new(&world, camera);
    let modalities: Vec<_> = cameras.iter().map(|s| modality(*s)).collect();
    let total = a
        .duration
        .unwrap_or_else(|| world.route_length() / 6.0 * f64::from(a.laps.unwrap_or(1)));
    let pb = progress::bar((total * a.frame_hz).ceil() as u64, "record");
    let mut write_err: Option<anyhow::Error> = None;
    let summary = fil_sim::record(&world, &cfg, &mut |step| {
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
            source: if step.noise_active {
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
                let noise_key =
                    a.seed ^ u64::from(step.frame_index).wrapping_mul(0x9E37_79B9_7F4A_7C15);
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
    let summary = summary.context("driving the expert")?;
    writer
        .finish()
        .with_context(|| format!("finishing {}", a.output.display()))?;
    let passed = summary.outcomes.iter().filter(|o| o.passed).count();
    progress::log(format!(
        "recorded {} frames, {:.1} s, {:.0} m in {} (seed {}); expert passed {}/{} challenges -> {}",
        summary.frames,
        summary.sim_time_s,
        summary.distance_m,
        a.style,
        a.seed,
        passed,
        summary.outcomes.len(),
        a.output.display()
    ));
    Ok(())
}
