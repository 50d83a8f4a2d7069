//! Recording the expert, with noise injection as in Conditional Imitation Learning: on a share of
//! the drive a triangular steering perturbation is added to the executed command while the label
//! stays the expert's clean steering for the state the car is in (so the data holds recoveries).
//! Perturbations run everywhere, obstacle windows included, so the data holds recoveries exactly
//! where the swerve is. Their shape is [`NoiseShape`]: by default CIL's data collector's (triangles
//! of 2.5–4 s whose peak reaches 0.5 steer).
//!
//! With a [`Learner`] the recording is on-policy data aggregation (DAgger, Ross et al. 2011): at
//! every recorded frame (the control tick) the expert keeps the wheel with probability `beta`,
//! otherwise the learner's [`Driver`] steers from a frame rendered at the car's pose and its
//! command is held until the next frame. The label is always the expert's clean steering for the
//! state the car is in, so the data covers the states the learner itself reaches. Perturbations
//! apply on expert-driven stretches only; the judge resets the car after a failure as in
//! [`crate::drive`], so a bad learner still gives a full drive.

use super::drive::{Driver, Sim};
use super::expert::{expert_steer, measure_expert_times};
use super::judge::ChallengeOutcome;
use super::physics::{CarState, TARGET_SPEED};
use crate::error::SimError;
use crate::hash;
use crate::sensing::camera::CameraConfig;
use crate::sensing::render::Renderer;
use crate::sensing::weather::{Degradation, Weather};
use crate::world::World;
use fil_sensor::Sensor;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Settings of a recording.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecordConfig {
    /// Seed of the noise schedule.
    pub seed: u64,
    /// Stop after this much simulated time (s).
    pub duration_s: Option<f64>,
    /// Stop after this many laps.
    pub laps: Option<u32>,
    /// Share of the drive perturbed, in [0, 1].
    pub noise: f32,
    /// Physics step (s), in (0, 0.05].
    pub dt: f64,
    /// Recorded frames per second, at most 1 / dt.
    pub frame_hz: f64,
    /// Shape of the perturbations.
    pub noise_shape: NoiseShape,
}

/// Shape of the injected perturbations: triangles (linear ramp up, linear ramp down) whose length
/// is drawn uniformly from `duration_s` and whose peak |steer| from `peak`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoiseShape {
    /// Shortest and longest perturbation (s), 0 < min <= max.
    pub duration_s: (f64, f64),
    /// Smallest and largest peak |steer| in steering units, 0 < min <= max <= 1.
    pub peak: (f64, f64),
}

impl Default for NoiseShape {
    /// CARLA's CIL data collector: ramps of 2.5–4 s reaching 0.5 steer.
    fn default() -> Self {
        NoiseShape {
            duration_s: (2.5, 4.0),
            peak: (0.3, 0.5),
        }
    }
}

impl NoiseShape {
    /// Checks the ranges (see the field docs).
    pub fn validate(&self) -> Result<(), SimError> {
        let (d0, d1) = self.duration_s;
        let (a0, a1) = self.peak;
        if !(d0.is_finite() && d1.is_finite() && d0 > 0.0 && d0 <= d1 && d1 <= 60.0) {
            return Err(SimError::Config(format!(
                "perturbation durations {d0}..{d1} s must satisfy 0 < min <= max <= 60"
            )));
        }
        if !(a0.is_finite() && a1.is_finite() && a0 > 0.0 && a0 <= a1 && a1 <= 1.0) {
            return Err(SimError::Config(format!(
                "perturbation peaks {a0}..{a1} must satisfy 0 < min <= max <= 1"
            )));
        }
        Ok(())
    }
}

impl Default for RecordConfig {
    fn default() -> Self {
        RecordConfig {
            seed: 0,
            duration_s: None,
            laps: Some(1),
            noise: 0.0,
            dt: 0.02,
            frame_hz: 10.0,
            noise_shape: NoiseShape::default(),
        }
    }
}

/// One recorded moment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecordedStep {
    /// Index of the frame (0, 1, ...).
    pub frame_index: u32,
    /// Car state at the moment.
    pub state: CarState,
    /// The expert's clean steering for this state: the label.
    pub expert_steer: f32,
    /// The command executed (expert + perturbation while noise is active).
    pub applied_steer: f32,
    /// Whether a perturbation is being executed (never while the learner drives).
    pub noise_active: bool,
    /// Whether the learner's command is being executed (DAgger); false in an expert recording.
    pub policy_active: bool,
    /// Label of the challenge the car is in (obstacle first), e.g. "turn:3".
    pub challenge: Option<String>,
}

/// What a recording did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RecordSummary {
    /// Frames passed to the callback.
    pub frames: u32,
    /// Simulated time (s).
    pub sim_time_s: f64,
    /// Distance driven (m).
    pub distance_m: f64,
    /// The judge's outcomes of the completed challenges.
    pub outcomes: Vec<ChallengeOutcome>,
    /// Resets of the car after failures.
    pub interventions: u32,
    /// Frames at which the learner held the wheel (0 without a learner).
    pub policy_frames: u32,
}

/// The learner of an on-policy recording (DAgger): who steers instead of the expert on a share
/// `1 - beta` of the control ticks, and how its view is rendered.
pub struct Learner<'d> {
    /// The learner; it sees a frame of `sensor` at `camera` size, rendered at the car's pose.
    pub driver: &'d mut dyn Driver,
    /// The sensor the learner sees.
    pub sensor: Sensor,
    /// The learner's camera (its input size).
    pub camera: CameraConfig,
    /// Weather of the learner's frames.
    pub weather: Weather,
    /// Depth/semantic degradation of the learner's frames.
    pub degradation: Degradation,
    /// Probability, in [0, 1], that the expert drives a control tick (1: the plain expert).
    pub beta: f64,
}

impl Learner<'_> {
    /// Checks `beta` and the camera size.
    pub fn validate(&self) -> Result<(), SimError> {
        if !(self.beta.is_finite() && (0.0..=1.0).contains(&self.beta)) {
            return Err(SimError::Config(format!(
                "expert share beta {} is outside [0, 1]",
                self.beta
            )));
        }
        CameraConfig::new(self.camera.height, self.camera.width)?;
        Ok(())
    }
}

/// A [`Learner`] in a running recording: its renderer and the seeded coin of the mixing.
struct Mixer<'l, 'w> {
    learner: Learner<'l>,
    renderer: Renderer<'w>,
    coin: ChaCha8Rng,
}

impl Mixer<'_, '_> {
    /// Tosses the coin for control tick `frame`; `Some(steer)` when the learner drives it.
    fn tick(&mut self, seed: u64, frame: u32, state: &CarState) -> Result<Option<f64>, SimError> {
        if self.coin.random::<f64>() < self.learner.beta {
            return Ok(None);
        }
        let key = hash::hash3(seed, u64::from(frame), 0xDA66);
        let l = &mut self.learner;
        let view = self
            .renderer
            .render(&state.pose, &[l.sensor], &l.weather, l.degradation, key);
        let s = l.driver.steer(&view, state)?;
        Ok(Some(if s.is_finite() {
            f64::from(s).clamp(-1.0, 1.0)
        } else {
            0.0
        }))
    }
}

/// Triangular perturbation schedule.
struct NoiseSchedule {
    rng: ChaCha8Rng,
    shape: NoiseShape,
    share: f64,
    start: f64,
    dur: f64,
    amp: f64,
}

impl NoiseSchedule {
    fn new(seed: u64, share: f64, shape: NoiseShape) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0015_E5EED);
        let first = rng.random_range(0.5..2.0);
        let mut n = NoiseSchedule {
            rng,
            shape,
            share,
            start: first,
            dur: 1.0,
            amp: 0.0,
        };
        n.draw();
        n
    }

    fn draw(&mut self) {
        let (d0, d1) = self.shape.duration_s;
        let (a0, a1) = self.shape.peak;
        self.dur = d0 + (d1 - d0) * self.rng.random::<f64>();
        let a = a0 + (a1 - a0) * self.rng.random::<f64>();
        self.amp = if self.rng.random::<bool>() { a } else { -a };
    }

    /// Perturbation at time t (0 outside perturbations).
    fn at(&mut self, t: f64) -> f64 {
        if self.share <= 0.0 {
            return 0.0;
        }
        while t >= self.start + self.dur {
            let end = self.start + self.dur;
            let gap = if self.share >= 1.0 {
                0.0
            } else {
                self.dur * (1.0 - self.share) / self.share
            };
            self.draw();
            self.start = end + gap * self.rng.random_range(0.5..1.5);
        }
        if t < self.start {
            return 0.0;
        }
        let phase = (t - self.start) / self.dur;
        self.amp * (1.0 - (2.0 * phase - 1.0).abs())
    }
}

/// Drives the expert (mixed with `learner`, if any: see the module doc) through `world` and
/// calls `on_frame` for every recorded frame (at `frame_hz`), so the caller can stream it out.
/// Stops at `duration_s` or after `laps`. Everything is checked before the first frame.
pub fn record(
    world: &World,
    cfg: &RecordConfig,
    learner: Option<Learner<'_>>,
    on_frame: &mut dyn FnMut(&RecordedStep) -> Result<(), SimError>,
) -> Result<RecordSummary, SimError> {
    if cfg.duration_s.is_none() && cfg.laps.is_none() {
        return Err(SimError::Config(
            "give a duration or a number of laps".into(),
        ));
    }
    if let Some(d) = cfg.duration_s {
        if !(d.is_finite() && d > 0.0) {
            return Err(SimError::Config(format!("duration {d} s must be positive")));
        }
    }
    if cfg.laps == Some(0) {
        return Err(SimError::Config("laps must be at least 1".into()));
    }
    if !(cfg.dt > 0.0 && cfg.dt <= 0.05) {
        return Err(SimError::Config(format!(
            "physics step {} s is outside (0, 0.05]",
            cfg.dt
        )));
    }
    if !(cfg.frame_hz > 0.0 && cfg.frame_hz <= 1.0 / cfg.dt + 1e-9) {
        return Err(SimError::Config(format!(
            "frame rate {} Hz is outside (0, 1/dt]",
            cfg.frame_hz
        )));
    }
    cfg.noise_shape.validate()?;
    if !(0.0..=1.0).contains(&cfg.noise) {
        return Err(SimError::Config(format!(
            "noise share {} is outside [0, 1]",
            cfg.noise
        )));
    }
    if let Some(l) = &learner {
        l.validate()?;
    }
    let mut mixer = learner.map(|learner| Mixer {
        renderer: Renderer::new(world, learner.camera),
        coin: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xDA66_E2BE_7A00),
        learner,
    });
    let l = world.route_length();
    let judge_laps = match (cfg.laps, cfg.duration_s) {
        (Some(n), _) => n,
        (None, Some(d)) => (d * TARGET_SPEED * 1.1 / l).ceil() as u32 + 1,
        (None, None) => 1,
    };
    // One recording per world: the expert's times for the judge are measured here.
    let expert = measure_expert_times(world);
    let mut sim = Sim::new(world, &expert, judge_laps, cfg.dt);
    let mut noise = NoiseSchedule::new(cfg.seed, cfg.noise as f64, cfg.noise_shape);
    let period = 1.0 / cfg.frame_hz;
    let mut next_frame = 0.0f64;
    let mut frames = 0u32;
    let mut policy_frames = 0u32;
    // The learner's command while it holds the wheel (until the next control tick).
    let mut held: Option<f64> = None;
    let cap = judge_laps as f64 * l / TARGET_SPEED * 4.0 + 60.0;
    loop {
        let by_time = cfg.duration_s.is_some_and(|d| sim.t >= d - 1e-9);
        let by_laps = cfg.laps.is_some() && sim.done();
        if by_time || by_laps || sim.t > cap {
            break;
        }
        let clean = expert_steer(world, &sim.car, true);
        let tick = sim.t >= next_frame - 1e-9;
        let state = tick.then(|| sim.state());
        if let (Some(m), Some(st)) = (mixer.as_mut(), &state) {
            held = m.tick(cfg.seed, frames, st)?;
        }
        let p = noise.at(sim.t);
        let (applied, active) = match held {
            Some(s) => (s, false),
            None if p != 0.0 => ((clean + p).clamp(-1.0, 1.0), true),
            None => (clean, false),
        };
        if let Some(state) = state {
            let step = RecordedStep {
                frame_index: frames,
                state,
                expert_steer: clean as f32,
                applied_steer: applied as f32,
                noise_active: active,
                policy_active: held.is_some(),
                challenge: sim.judge.current_label(),
            };
            on_frame(&step)?;
            frames += 1;
            policy_frames += u32::from(held.is_some());
            next_frame = frames as f64 * period;
        }
        sim.step(applied);
    }
    let sim_time_s = sim.t;
    let distance_m = sim.distance;
    let (outcomes, interventions) = sim.judge.finish(false);
    Ok(RecordSummary {
        frames,
        sim_time_s,
        distance_m,
        outcomes,
        interventions,
        policy_frames,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensing::camera::SensorFrame;
    use crate::world::style::Style;
    use crate::world::WorldSpec;

    fn run(world: &World, cfg: &RecordConfig) -> (RecordSummary, Vec<RecordedStep>) {
        let mut steps = Vec::new();
        let s = record(world, cfg, None, &mut |st| {
            steps.push(st.clone());
            Ok(())
        })
        .unwrap();
        (s, steps)
    }

    #[test]
    fn same_seed_same_recording() {
        let world = World::generate(&WorldSpec::new(Style::Town, 9)).unwrap();
        let cfg = RecordConfig {
            seed: 3,
            duration_s: Some(30.0),
            laps: None,
            noise: 0.3,
            dt: 0.01,
            frame_hz: 10.0,
            noise_shape: NoiseShape::default(),
        };
        let (a, sa) = run(&world, &cfg);
        let (b, sb) = run(&world, &cfg);
        assert_eq!(a, b);
        assert_eq!(
            serde_json::to_string(&sa).unwrap(),
            serde_json::to_string(&sb).unwrap()
        );
        assert_eq!(a.frames, 300);
        let c = RecordConfig { seed: 4, ..cfg };
        let (_, sc) = run(&world, &c);
        assert_ne!(sa, sc);
    }

    #[test]
    fn noise_perturbs_the_command_not_the_label() {
        let world = World::generate(&WorldSpec::new(Style::Suburb, 1)).unwrap();
        let cfg = RecordConfig {
            seed: 1,
            duration_s: None,
            laps: Some(1),
            noise: 0.25,
            dt: 0.02,
            frame_hz: 10.0,
            // Short, mild perturbations: the expert recovers from each within its challenge.
            noise_shape: NoiseShape {
                duration_s: (0.5, 1.5),
                peak: (0.15, 0.35),
            },
        };
        let (s, steps) = run(&world, &cfg);
        let active = steps.iter().filter(|s| s.noise_active).count() as f64 / steps.len() as f64;
        assert!(active > 0.1 && active < 0.35, "share {active}");
        for st in steps.iter().filter(|s| s.noise_active) {
            assert_ne!(st.applied_steer, st.expert_steer);
        }
        for st in steps.iter().filter(|s| !s.noise_active) {
            assert_eq!(st.applied_steer, st.expert_steer);
        }
        // The expert recovers from every perturbation.
        assert!(
            s.outcomes.iter().all(|o| o.passed),
            "{:?}",
            s.outcomes.iter().filter(|o| !o.passed).collect::<Vec<_>>()
        );
        assert_eq!(s.outcomes.len(), world.challenges().len());
    }

    #[test]
    fn default_perturbations_are_cil_length_and_reach_into_obstacle_windows() {
        let world = World::generate(&WorldSpec::new(Style::Town, 5)).unwrap();
        let cfg = RecordConfig {
            seed: 2,
            duration_s: None,
            laps: Some(2),
            noise: 0.4,
            dt: 0.02,
            frame_hz: 10.0,
            noise_shape: NoiseShape::default(),
        };
        let (_, steps) = run(&world, &cfg);
        let in_obstacles = steps
            .iter()
            .filter(|s| {
                s.noise_active
                    && s.challenge
                        .as_deref()
                        .is_some_and(|c| c.starts_with("obstacle"))
            })
            .count();
        assert!(
            in_obstacles > 0,
            "no perturbation inside an obstacle window"
        );
        // Runs of perturbed frames: each at least 2.5 s long except where one is cut by another's
        // start (none here: gaps are positive) or by the end of the drive.
        let mut runs = Vec::new();
        let mut len = 0usize;
        let mut peak = 0f32;
        for st in &steps {
            if st.noise_active {
                len += 1;
                peak = peak.max((st.applied_steer - st.expert_steer).abs());
            } else if len > 0 {
                runs.push((len, peak));
                (len, peak) = (0, 0.0);
            }
        }
        assert!(runs.len() >= 3, "{runs:?}");
        // 10 Hz frames: a 2.5 s triangle is active on about 25 frames (its two ends are 0).
        assert!(runs.iter().all(|&(n, _)| n >= 23), "{runs:?}");
        assert!(runs.iter().any(|&(_, p)| p > 0.3), "{runs:?}");
        assert!(runs.iter().all(|&(_, p)| p <= 0.5 + 1e-6), "{runs:?}");
        assert!(NoiseShape {
            duration_s: (3.0, 2.0),
            peak: (0.1, 0.2)
        }
        .validate()
        .is_err());
        assert!(NoiseShape {
            duration_s: (1.0, 2.0),
            peak: (0.1, 1.5)
        }
        .validate()
        .is_err());
    }

    #[test]
    fn expert_passes_everything_over_a_long_drive() {
        for style in Style::ALL {
            for seed in [21, 22] {
                let world = World::generate(&WorldSpec::new(style, seed)).unwrap();
                let cfg = RecordConfig {
                    seed,
                    duration_s: None,
                    laps: Some(3),
                    noise: 0.0,
                    dt: 0.02,
                    frame_hz: 5.0,
                    noise_shape: NoiseShape::default(),
                };
                let (s, steps) = run(&world, &cfg);
                let failed: Vec<_> = s.outcomes.iter().filter(|o| !o.passed).collect();
                assert!(failed.is_empty(), "{style} {seed}: {failed:?}");
                assert_eq!(s.outcomes.len(), 3 * world.challenges().len());
                let max_dev = steps
                    .iter()
                    .map(|s| s.state.speed)
                    .fold(0.0f32, |m, v| m.max((v - 6.0).abs()));
                assert!(max_dev < 0.2, "speed deviates by {max_dev}");
            }
        }
    }

    /// Steers a constant, checking that it is shown the learner's sensor at the learner's size.
    struct Constant {
        steer: f32,
        calls: u32,
    }
    impl Driver for Constant {
        fn steer(&mut self, frame: &SensorFrame, _s: &CarState) -> Result<f32, SimError> {
            let rgb = frame.rgb.as_ref().expect("an rgb frame");
            assert_eq!(rgb.len(), 32 * 64 * 3);
            assert!(frame.depth.is_none() && frame.semantic.is_none());
            self.calls += 1;
            Ok(self.steer)
        }
    }

    fn learner(driver: &mut Constant, beta: f64) -> Learner<'_> {
        Learner {
            driver,
            sensor: Sensor::Rgb,
            camera: CameraConfig::new(32, 64).unwrap(),
            weather: Weather::CLEAR,
            degradation: Degradation::SensorPlausible,
            beta,
        }
    }

    fn run_mixed(
        world: &World,
        cfg: &RecordConfig,
        driver: &mut Constant,
        beta: f64,
    ) -> (RecordSummary, Vec<RecordedStep>) {
        let mut steps = Vec::new();
        let s = record(world, cfg, Some(learner(driver, beta)), &mut |st| {
            steps.push(st.clone());
            Ok(())
        })
        .unwrap();
        (s, steps)
    }

    fn dagger_cfg(seed: u64) -> RecordConfig {
        RecordConfig {
            seed,
            duration_s: Some(40.0),
            laps: None,
            noise: 0.3,
            dt: 0.01,
            frame_hz: 10.0,
            noise_shape: NoiseShape::default(),
        }
    }

    #[test]
    fn beta_zero_executes_the_learner_and_labels_with_the_expert() {
        let world = World::generate(&WorldSpec::new(Style::Town, 3)).unwrap();
        let cfg = dagger_cfg(2);
        let mut d = Constant {
            steer: 0.35,
            calls: 0,
        };
        let (s, steps) = run_mixed(&world, &cfg, &mut d, 0.0);
        assert_eq!(s.frames, 400);
        assert_eq!(s.policy_frames, s.frames);
        assert_eq!(d.calls, s.frames);
        let mut expert = crate::driving::drive::ExpertDriver::new(&world);
        let blank = SensorFrame::default();
        for st in &steps {
            assert!(st.policy_active && !st.noise_active, "{st:?}");
            assert_eq!(st.applied_steer, 0.35);
            // The label is the clean expert's steering for the state the car is in.
            let want = expert.steer(&blank, &st.state).unwrap();
            assert!((st.expert_steer - want).abs() < 1e-3, "{st:?} vs {want}");
        }
        let labels: Vec<f32> = steps.iter().map(|s| s.expert_steer).collect();
        let (lo, hi) = labels
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        assert!(
            lo < 0.0 && hi > 0.0,
            "labels {lo}..{hi} should correct both ways"
        );
        // A constant-steering car fails, is reset by the judge and drives on.
        assert!(s.interventions > 3, "{}", s.interventions);
        assert!(s.outcomes.iter().any(|o| !o.passed));
        assert!(s.distance_m > 0.8 * 40.0 * TARGET_SPEED, "{}", s.distance_m);
    }

    #[test]
    fn beta_one_is_the_plain_expert_recording() {
        let world = World::generate(&WorldSpec::new(Style::Suburb, 1)).unwrap();
        let cfg = dagger_cfg(5);
        let (plain_summary, plain) = run(&world, &cfg);
        let mut d = Constant {
            steer: -0.8,
            calls: 0,
        };
        let (s, steps) = run_mixed(&world, &cfg, &mut d, 1.0);
        assert_eq!(d.calls, 0);
        assert_eq!(s, plain_summary);
        assert_eq!(steps, plain);
        assert!(steps.iter().any(|s| s.noise_active));
        assert!(steps.iter().all(|s| !s.policy_active));
    }

    #[test]
    fn mixing_is_seeded_and_shares_the_drive() {
        let world = World::generate(&WorldSpec::new(Style::Town, 9)).unwrap();
        let cfg = dagger_cfg(7);
        let mut d = Constant {
            steer: 0.1,
            calls: 0,
        };
        let (a, sa) = run_mixed(&world, &cfg, &mut d, 0.5);
        let (b, sb) = run_mixed(&world, &cfg, &mut d, 0.5);
        assert_eq!(a, b);
        assert_eq!(sa, sb);
        let share = f64::from(a.policy_frames) / f64::from(a.frames);
        assert!((0.38..0.62).contains(&share), "policy share {share}");
        assert_eq!(
            a.policy_frames as usize,
            sa.iter().filter(|s| s.policy_active).count()
        );
        for st in &sa {
            if st.policy_active {
                assert_eq!(st.applied_steer, 0.1);
                assert!(!st.noise_active);
            } else if !st.noise_active {
                assert_eq!(st.applied_steer, st.expert_steer);
            }
        }
        let (_, sc) = run_mixed(&world, &RecordConfig { seed: 8, ..cfg }, &mut d, 0.5);
        let who = |v: &[RecordedStep]| v.iter().map(|s| s.policy_active).collect::<Vec<_>>();
        assert_ne!(who(&sa), who(&sc));
    }

    #[test]
    fn bad_learners_are_rejected_before_the_first_frame() {
        let world = World::generate(&WorldSpec::new(Style::Town, 1)).unwrap();
        for beta in [-0.1, 1.5, f64::NAN] {
            let mut d = Constant {
                steer: 0.0,
                calls: 0,
            };
            let mut frames = 0;
            let r = record(
                &world,
                &RecordConfig::default(),
                Some(learner(&mut d, beta)),
                &mut |_| {
                    frames += 1;
                    Ok(())
                },
            );
            assert!(r.is_err(), "beta {beta}");
            assert_eq!(frames, 0);
        }
    }

    #[test]
    fn bad_configs_are_rejected() {
        let world = World::generate(&WorldSpec::new(Style::Town, 1)).unwrap();
        let bad = [
            RecordConfig {
                laps: None,
                duration_s: None,
                ..Default::default()
            },
            RecordConfig {
                dt: 0.0,
                ..Default::default()
            },
            RecordConfig {
                frame_hz: 1000.0,
                ..Default::default()
            },
            RecordConfig {
                noise: 1.5,
                ..Default::default()
            },
        ];
        for c in bad {
            assert!(record(&world, &c, None, &mut |_| Ok(())).is_err(), "{c:?}");
        }
    }
}
