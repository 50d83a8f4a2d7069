//! Recording, `fil record`: the expert driven through a generated world ([`RecordPlan`]), written
//! as an MCAP episode log ([`record`]): each recorded moment's vehicle state ([`vehicle_state`])
//! and control command, with who drove it ([`ControlSource`]), and optional camera frames.
//!
//! With a [`DaggerPolicy`] the recording is on-policy data aggregation (DAgger): at every recorded
//! frame the expert drives with probability β, the policy otherwise (from its own sensor, rendered
//! at the car's pose), and every frame is labelled with the expert's clean steering for the state
//! the car is in. The log is an ordinary episode log: `ControlCommand.source` says who drove each
//! frame and the header names the policy.

use crate::driver::PolicyDriver;
use crate::error::{Context, Result, StepError};
use crate::progress;
use crate::sensors::frame_bytes;
use fil_formats::{
    CameraFrame, ControlCommand, EpisodeHeader, EpisodeWriter, ModelMeta, Sensor, VehicleState,
};
use fil_sim::{
    CameraConfig, Degradation, Learner, NoiseShape, RecordConfig, RecordSummary, RecordedStep,
    Renderer, Style, Weather, World, WorldSpec,
};
use fil_train::Policy;
use std::path::Path;

/// How long a recording drives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Length {
    /// Simulated seconds.
    Seconds(f64),
    /// Laps of the closed route.
    Laps(u32),
}

/// What to record: the world, the drive and the embedded cameras.
#[derive(Clone, Debug)]
pub struct RecordPlan {
    /// World style.
    pub style: Style,
    /// Seed of the world (unless `world_seed`) and of the expert's noise.
    pub seed: u64,
    /// Seed of the world layout when it differs from `seed` (same world, other drives).
    pub world_seed: Option<u64>,
    /// How long to drive.
    pub length: Length,
    /// Share of the drive with injected steering perturbations, in [0, 1].
    pub noise: f32,
    /// Length and peak of each perturbation.
    pub noise_shape: NoiseShape,
    /// Recorded frames per simulated second, in (0, 100].
    pub frame_hz: f64,
    /// Sensors whose camera frames are embedded (none: a log without images).
    pub cameras: Vec<Sensor>,
    /// Size of the embedded camera frames, (height, width).
    pub size: (u32, u32),
    /// Weather of the embedded camera frames and of the policy's view.
    pub weather: Weather,
    /// Degradation of depth/semantic under weather.
    pub degradation: Degradation,
}

impl RecordPlan {
    /// Refuses a share of noise outside [0, 1] or a frame rate outside (0, 100].
    pub fn check(&self) -> Result<()> {
        if !(0.0..=1.0).contains(&self.noise) {
            crate::bail!("--noise {} is outside [0, 1]", self.noise);
        }
        if !(self.frame_hz > 0.0 && self.frame_hz <= 100.0) {
            crate::bail!("--frame-hz {} is outside (0, 100]", self.frame_hz);
        }
        Ok(())
    }

    /// The simulator's recording settings (physics at 100 Hz).
    pub fn config(&self) -> RecordConfig {
        let (duration_s, laps) = match self.length {
            Length::Seconds(s) => (Some(s), None),
            Length::Laps(n) => (None, Some(n)),
        };
        RecordConfig {
            seed: self.seed,
            duration_s,
            laps,
            noise: self.noise,
            dt: 1.0 / 100.0,
            frame_hz: self.frame_hz,
            noise_shape: self.noise_shape,
        }
    }

    /// Frames a recording of `world` is expected to have (the progress bar's length; laps at
    /// about 6 m/s).
    fn expected_frames(&self, world: &World) -> u64 {
        let seconds = match self.length {
            Length::Seconds(s) => s,
            Length::Laps(n) => world.route_length() / 6.0 * f64::from(n),
        };
        (seconds * self.frame_hz).ceil() as u64
    }
}

/// Who drove a recorded frame: the `source` of its `ControlCommand`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ControlSource {
    /// The DAgger policy.
    Policy,
    /// The expert, with an injected perturbation.
    ExpertNoise,
    /// The expert.
    Expert,
}

impl ControlSource {
    /// Who drove `step`.
    pub fn of(step: &RecordedStep) -> ControlSource {
        if step.policy_active {
            ControlSource::Policy
        } else if step.noise_active {
            ControlSource::ExpertNoise
        } else {
            ControlSource::Expert
        }
    }

    /// The name in the log (`policy`, `expert+noise`, `expert`).
    pub fn name(self) -> &'static str {
        match self {
            ControlSource::Policy => "policy",
            ControlSource::ExpertNoise => "expert+noise",
            ControlSource::Expert => "expert",
        }
    }
}

/// The time stamp of `step` in nanoseconds.
fn t_ns(step: &RecordedStep) -> u64 {
    (step.state.t * 1e9).round() as u64
}

/// The episode log's vehicle state of a recorded moment.
pub fn vehicle_state(step: &RecordedStep) -> VehicleState {
    let st = &step.state;
    VehicleState {
        t_ns: t_ns(step),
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
    }
}

/// The episode log's control command of a recorded moment: what was applied, and by whom.
pub fn control_command(step: &RecordedStep) -> ControlCommand {
    ControlCommand {
        t_ns: t_ns(step),
        steer: step.applied_steer,
        throttle: step.state.throttle,
        brake: step.state.brake,
        source: ControlSource::of(step).name().to_string(),
    }
}

/// The policy of a DAgger recording, loaded and checked before anything is written.
pub struct DaggerPolicy {
    /// The policy.
    pub policy: Policy,
    /// Its model metadata.
    pub meta: ModelMeta,
    /// Hash of its weights (`fil_formats::model_hash`, as `fil export-weights` reports it).
    pub hash: String,
    /// Its view: the policy's input size.
    pub camera: CameraConfig,
    /// Probability, in [0, 1], that the expert drives a frame.
    pub beta: f64,
}

impl DaggerPolicy {
    /// Loads the policy at `path` and checks β and that the recording can render what it sees.
    pub fn load(path: &Path, beta: f64) -> Result<DaggerPolicy> {
        if !(0.0..=1.0).contains(&beta) {
            crate::bail!("--beta {beta} is outside [0, 1]");
        }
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
        Ok(DaggerPolicy {
            policy,
            meta,
            hash,
            camera,
            beta,
        })
    }

    /// What the episode header says about the policy.
    pub fn describe(&self) -> serde_json::Value {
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

/// The episode header of a recording of `world`: the world spec, the recording parameters (and
/// the DAgger policy with its β) and the challenges.
pub fn header(
    world: &World,
    cfg: &RecordConfig,
    camera: &CameraConfig,
    plan: &RecordPlan,
    dagger: Option<&DaggerPolicy>,
) -> Result<EpisodeHeader> {
    let mut recording = serde_json::json!({
        "config": cfg,
        "camera": camera,
        "cameras": plan.cameras.iter().map(|s| s.name()).collect::<Vec<_>>(),
        "weather": plan.weather.to_string(),
        "degradation": plan.degradation,
        "tool": concat!("fil ", env!("CARGO_PKG_VERSION")),
    });
    if let (Some(l), serde_json::Value::Object(r)) = (dagger, &mut recording) {
        r.insert("policy".into(), l.describe());
        r.insert("beta".into(), serde_json::json!(l.beta));
    }
    Ok(EpisodeHeader {
        world: serde_json::to_value(world.spec())?,
        recording,
        challenges: serde_json::to_value(world.challenges())?,
    })
}

/// Records `plan` (with `dagger`, the DAgger mix) into the episode log `output` and returns what
/// the drive did.
pub fn record(
    plan: &RecordPlan,
    dagger: Option<&DaggerPolicy>,
    output: &Path,
) -> Result<RecordSummary> {
    let (h, w) = plan.size;
    let spec = WorldSpec::new(plan.style, plan.world_seed.unwrap_or(plan.seed));
    let world = World::generate(&spec).context("generating the world")?;
    let cfg = plan.config();
    cfg.noise_shape
        .validate()
        .context("--noise-duration / --noise-peak")?;
    let camera = CameraConfig::new(h, w).context("camera size")?;
    let header = header(&world, &cfg, &camera, plan, dagger)?;
    let mut policy_driver = dagger.map(|l| PolicyDriver::new(&l.policy));
    let learner = match (dagger, policy_driver.as_mut()) {
        (Some(l), Some(driver)) => Some(Learner {
            driver,
            sensor: l.policy.sensor(),
            camera: l.camera,
            weather: plan.weather,
            degradation: plan.degradation,
            beta: l.beta,
        }),
        _ => None,
    };
    let mut writer = EpisodeWriter::create(output, &header)
        .with_context(|| format!("creating {}", output.display()))?;
    let mut renderer = Renderer::new(&world, camera);
    let bar = progress::bar(plan.expected_frames(&world), "record");
    let mut frames = 0;
    let mut write_err: Option<StepError> = None;
    let summary = fil_sim::record(&world, &cfg, learner, &mut |step| {
        let t_ns = t_ns(step);
        let res = (|| -> Result<()> {
            writer.write_state(&vehicle_state(step))?;
            writer.write_control(&control_command(step))?;
            if !plan.cameras.is_empty() {
                // One episode: episode 0 of `fil_sim::noise_key`.
                let noise_key = fil_sim::noise_key(plan.seed, 0, step.frame_index);
                let frame = renderer.render(
                    &step.state.pose,
                    &plan.cameras,
                    &plan.weather,
                    plan.degradation,
                    noise_key,
                );
                for s in &plan.cameras {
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
        frames += 1;
        if let Some(b) = &bar {
            b.set_position(frames);
        }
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
    if let Some(b) = &bar {
        b.finish();
    }
    if let Some(e) = write_err {
        return Err(e).with_context(|| format!("writing {}", output.display()));
    }
    let summary = summary.context(if dagger.is_some() {
        "driving the policy and the expert"
    } else {
        "driving the expert"
    })?;
    writer
        .finish()
        .with_context(|| format!("finishing {}", output.display()))?;
    Ok(summary)
}

/// The line that sums up a recording: frames, time, distance, and the expert's passes or the
/// DAgger mix's share and failures.
pub fn summary_line(
    plan: &RecordPlan,
    dagger: Option<&DaggerPolicy>,
    summary: &RecordSummary,
    output: &Path,
) -> String {
    let passed = summary.outcomes.iter().filter(|o| o.passed).count();
    let n = summary.outcomes.len();
    let who = match dagger {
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
    format!(
        "recorded {} frames, {:.1} s, {:.0} m in {} (seed {}); {who} -> {}",
        summary.frames,
        summary.sim_time_s,
        summary.distance_m,
        plan.style,
        plan.seed,
        output.display()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan() -> RecordPlan {
        RecordPlan {
            style: Style::Town,
            seed: 3,
            world_seed: None,
            length: Length::Seconds(2.0),
            noise: 0.5,
            noise_shape: NoiseShape::default(),
            frame_hz: 10.0,
            cameras: Vec::new(),
            size: (32, 64),
            weather: Weather::CLEAR,
            degradation: Degradation::default(),
        }
    }

    #[test]
    fn plans_check_noise_and_frame_rate() {
        assert!(plan().check().is_ok());
        let e = RecordPlan {
            noise: 1.5,
            ..plan()
        }
        .check()
        .unwrap_err();
        assert_eq!(e.to_string(), "--noise 1.5 is outside [0, 1]");
        let e = RecordPlan {
            frame_hz: 0.0,
            ..plan()
        }
        .check()
        .unwrap_err();
        assert_eq!(e.to_string(), "--frame-hz 0 is outside (0, 100]");
        let c = RecordPlan {
            length: Length::Laps(2),
            ..plan()
        }
        .config();
        assert_eq!((c.duration_s, c.laps, c.dt), (None, Some(2), 0.01));
    }

    #[test]
    fn states_and_controls_say_who_drove() {
        let world = World::generate(&WorldSpec::new(Style::Town, 3)).unwrap();
        let mut steps = Vec::new();
        fil_sim::record(&world, &plan().config(), None, &mut |s| {
            steps.push(s.clone());
            Ok(())
        })
        .unwrap();
        assert!(!steps.is_empty());
        for s in &steps {
            let st = vehicle_state(s);
            let c = control_command(s);
            assert_eq!((st.t_ns, st.frame_index), (c.t_ns, s.frame_index));
            assert_eq!(
                (st.steer, st.expert_steer),
                (s.applied_steer, s.expert_steer)
            );
            let want = if s.noise_active {
                "expert+noise"
            } else {
                "expert"
            };
            assert_eq!(c.source, want);
        }
        let mut s = steps[0].clone();
        s.policy_active = true;
        assert_eq!(ControlSource::of(&s), ControlSource::Policy);
    }

    #[test]
    fn dagger_policies_refuse_a_beta_outside_0_1() {
        let e = DaggerPolicy::load(Path::new("/nonexistent"), 1.5)
            .err()
            .unwrap();
        assert_eq!(e.to_string(), "--beta 1.5 is outside [0, 1]");
    }
}
