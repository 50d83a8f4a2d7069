//! Closed-loop driving: a [`Driver`] steers from rendered frames, the judge scores every challenge.

use super::expert::expert_steer;
use super::judge::{ChallengeOutcome, ExpertTimes, Judge, START_S};
use super::physics::{Car, CarState, Physics, CONTROL_DT, MAX_STEER_RAD, TARGET_SPEED};
use crate::error::SimError;
use crate::hash;
use crate::sensing::camera::{CameraConfig, SensorFrame};
use crate::sensing::render::Renderer;
use crate::sensing::weather::{Degradation, Weather};
use crate::world::World;
use fil_sensor::Sensor;
use serde::{Deserialize, Serialize};

/// Something that steers the car from what the camera sees.
pub trait Driver {
    /// Steering command in [-1, 1] for this frame and state (values outside are clamped; NaN is 0).
    fn steer(&mut self, frame: &SensorFrame, state: &CarState) -> Result<f32, SimError>;
}

/// The expert as a [`Driver`] (it reads the state, not the frame). With `avoid_obstacles` false it
/// keeps its lane through obstacles: a deliberately bad driver.
pub struct ExpertDriver<'w> {
    world: &'w World,
    /// Whether to swerve around obstacles.
    pub avoid_obstacles: bool,
}

impl<'w> ExpertDriver<'w> {
    /// The expert of `world`.
    pub fn new(world: &'w World) -> Self {
        ExpertDriver {
            world,
            avoid_obstacles: true,
        }
    }
}

impl Driver for ExpertDriver<'_> {
    fn steer(&mut self, _frame: &SensorFrame, state: &CarState) -> Result<f32, SimError> {
        let mut car = Car::at(&state.pose, state.speed as f64);
        car.yaw_rate = state.yaw_rate as f64;
        car.delta = state.steer as f64 * MAX_STEER_RAD;
        Ok(expert_steer(self.world, &car, self.avoid_obstacles) as f32)
    }
}

/// Settings of a closed-loop drive.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DriveConfig {
    /// Seed of the sensor noise.
    pub seed: u64,
    /// Laps to drive.
    pub laps: u32,
    /// Weather rendered.
    pub weather: Weather,
    /// Depth/semantic degradation.
    pub degradation: Degradation,
    /// Camera.
    pub camera: CameraConfig,
    /// The sensor the driver sees.
    pub sensor: Sensor,
    /// Control (and render) rate (Hz); physics runs at 1 / [`CONTROL_DT`] = 50 Hz.
    pub control_hz: f64,
}

/// Result of a closed-loop drive.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DriveReport {
    /// One outcome per challenge per lap, sorted by (lap, challenge id).
    pub outcomes: Vec<ChallengeOutcome>,
    /// Resets after failures.
    pub interventions: u32,
    /// Distance driven (m).
    pub distance_m: f64,
    /// Simulated time (s).
    pub sim_time_s: f64,
    /// Per control step: (time, the driver's steer, the expert's steer at that state).
    pub trace: Vec<(f64, f32, f32)>,
}

/// The stepping core shared by `drive` and `record`.
pub(crate) struct Sim<'w> {
    pub world: &'w World,
    pub car: Car,
    phys: Physics,
    pub judge: Judge<'w>,
    pub t: f64,
    pub dt: f64,
    pub distance: f64,
    lat: f64,
    collision: bool,
}

impl<'w> Sim<'w> {
    /// The car at the start of `laps` laps of `world`, judged against the expert's times there.
    pub fn new(world: &'w World, expert: &'w ExpertTimes, laps: u32, dt: f64) -> Sim<'w> {
        let s0 = START_S;
        let pose = world.pose_at(s0, world.ego_lane_offset());
        Sim {
            world,
            car: Car::at(&pose, TARGET_SPEED),
            phys: Physics::new(world, &pose, TARGET_SPEED),
            judge: Judge::new(world, expert, laps, s0),
            t: 0.0,
            dt,
            distance: 0.0,
            lat: world.ego_lane_offset(),
            collision: false,
        }
    }

    pub fn state(&self) -> CarState {
        let l = self.world.route_length();
        CarState {
            t: self.t,
            pose: self.car.pose(),
            speed: self.car.v as f32,
            yaw_rate: self.car.yaw_rate as f32,
            steer: self.car.steer_cmd() as f32,
            throttle: self.car.throttle as f32,
            brake: self.car.brake as f32,
            route_s: self.judge.s_total().rem_euclid(l),
            lap: self.judge.lap(),
            lateral_offset: (self.lat - self.world.ego_lane_offset()) as f32,
            collision: self.collision,
        }
    }

    pub fn done(&self) -> bool {
        self.judge.s_total() >= self.judge.goal
    }

    /// One physics step with steering `steer`; resets the car after a failure.
    pub fn step(&mut self, steer: f64) {
        let steer = if steer.is_finite() {
            steer.clamp(-1.0, 1.0)
        } else {
            0.0
        };
        let contacts = self.phys.step(&mut self.car, steer, self.dt);
        self.t += self.dt;
        self.distance += self.car.v.max(0.0) * self.dt;
        let pose = self.car.pose();
        self.collision = contacts.touching || !contacts.started.is_empty();
        let p = self.world.route.project(pose.x, pose.y);
        self.lat = p.lat;
        self.judge.track(p.s);
        if let Some(next) = self.judge.update(self.t, self.dt, p.lat, &contacts.started) {
            let pose = self.world.pose_at(
                next.rem_euclid(self.world.route_length()),
                self.world.ego_lane_offset(),
            );
            self.phys.teleport(&mut self.car, &pose, TARGET_SPEED);
            self.judge.place(next, self.t);
            self.lat = self.world.ego_lane_offset();
        }
    }
}

/// One car's closed-loop drive, advanced one control tick at a time: [`DriveState::observe`]
/// renders what the car sees at the tick, [`DriveState::act`] applies the steering chosen for it and
/// runs the physics up to the next tick. Many drives can be stepped in lockstep this way, their
/// frames rendered in parallel and their steering computed as one batch; each drive's report
/// depends only on its world, its [`DriveConfig`] and the steering it was given, so it is the
/// same as [`drive`]'s with a driver that steers alike.
pub struct DriveState<'w> {
    world: &'w World,
    cfg: DriveConfig,
    sim: Sim<'w>,
    renderer: Renderer<'w>,
    /// Physics steps per control tick.
    every: u64,
    /// Simulated time after which the drive stops even if the laps are not done (s).
    cap: f64,
    /// Physics steps taken.
    k: u64,
    trace: Vec<(f64, f32, f32)>,
}

impl<'w> DriveState<'w> {
    /// A drive of `cfg.laps` laps of `world`, the car at the start, before its first tick; `expert`
    /// holds the expert's times through `world`'s challenges ([`super::expert::measure_expert_times`]),
    /// which the judge's turn time-outs are measured against.
    pub fn new(
        world: &'w World,
        expert: &'w ExpertTimes,
        cfg: &DriveConfig,
    ) -> Result<Self, SimError> {
        if cfg.laps == 0 {
            return Err(SimError::Config("laps must be at least 1".into()));
        }
        if !(cfg.control_hz > 0.0 && cfg.control_hz <= 1.0 / CONTROL_DT) {
            return Err(SimError::Config(format!(
                "control rate {} Hz is outside (0, {}]",
                cfg.control_hz,
                1.0 / CONTROL_DT
            )));
        }
        CameraConfig::new(cfg.camera.height, cfg.camera.width)?;
        if expert.len() != world.challenges().len() {
            return Err(SimError::Config(format!(
                "expert times for {} challenges, the world has {}",
                expert.len(),
                world.challenges().len()
            )));
        }
        Ok(DriveState {
            world,
            cfg: cfg.clone(),
            sim: Sim::new(world, expert, cfg.laps, CONTROL_DT),
            renderer: Renderer::new(world, cfg.camera),
            every: ((1.0 / (cfg.control_hz * CONTROL_DT)).round() as u64).max(1),
            cap: cfg.laps as f64 * world.route_length() / TARGET_SPEED * 4.0 + 60.0,
            k: 0,
            trace: Vec::new(),
        })
    }

    /// Whether the drive is over: every lap driven, or the time cap reached.
    pub fn done(&self) -> bool {
        self.sim.done() || self.sim.t >= self.cap
    }

    /// The settings of this drive.
    pub fn config(&self) -> &DriveConfig {
        &self.cfg
    }

    /// Whether each frame's columns are rendered on rayon's threads (the default) or all on the
    /// calling thread (for callers that render many drives in parallel). The pixels are the same.
    pub fn set_parallel_render(&mut self, parallel: bool) {
        self.renderer.set_parallel(parallel);
    }

    /// What the car sees now: the frame of `cfg.sensor` and the car's state, or `None` once the
    /// drive is [`done`](Self::done). Call [`act`](Self::act) with the steering for it next.
    pub fn observe(&mut self) -> Option<(SensorFrame, CarState)> {
        if self.done() {
            return None;
        }
        let state = self.sim.state();
        let key = hash::hash3(self.cfg.seed, self.k, 0xD21E);
        let frame = self.renderer.render(
            &state.pose,
            &[self.cfg.sensor],
            &self.cfg.weather,
            self.cfg.degradation,
            key,
        );
        Some((frame, state))
    }

    /// Steers with `steer` (clamped to [-1, 1]; NaN and infinities are 0) until the next control
    /// tick or the end of the drive, and records it in the trace beside the expert's steering for
    /// the state it was chosen in. Does nothing once the drive is done.
    pub fn act(&mut self, steer: f32) {
        if self.done() {
            return;
        }
        let steer = if steer.is_finite() {
            steer.clamp(-1.0, 1.0) as f64
        } else {
            0.0
        };
        let expert = expert_steer(self.world, &self.sim.car, true) as f32;
        self.trace.push((self.sim.t, steer as f32, expert));
        loop {
            self.sim.step(steer);
            self.k += 1;
            if self.k.is_multiple_of(self.every) || self.done() {
                break;
            }
        }
    }

    /// Simulated time so far (s).
    pub fn sim_time_s(&self) -> f64 {
        self.sim.t
    }

    /// The judge's report (challenges not reached count as failed "timeout").
    pub fn finish(self) -> DriveReport {
        let distance_m = self.sim.distance;
        let sim_time_s = self.sim.t;
        let (outcomes, interventions) = self.sim.judge.finish(true);
        DriveReport {
            outcomes,
            interventions,
            distance_m,
            sim_time_s,
            trace: self.trace,
        }
    }
}

/// Drives `cfg.laps` laps of `world` with `driver`, rendering `cfg.sensor` at every control step,
/// and returns the judge's report; `expert` as for [`DriveState::new`]. (One car; [`DriveState`]
/// steps many.)
pub fn drive(
    world: &World,
    expert: &ExpertTimes,
    driver: &mut dyn Driver,
    cfg: &DriveConfig,
) -> Result<DriveReport, SimError> {
    let mut car = DriveState::new(world, expert, cfg)?;
    while let Some((frame, state)) = car.observe() {
        let s = driver.steer(&frame, &state)?;
        car.act(s);
    }
    Ok(car.finish())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::driving::expert::measure_expert_times;
    use crate::sensing::weather::WeatherKind;
    use crate::world::style::Style;
    use crate::world::{ChallengeKind, WorldSpec};

    fn cfg(weather: Weather, laps: u32) -> DriveConfig {
        DriveConfig {
            seed: 5,
            laps,
            weather,
            degradation: Degradation::SensorPlausible,
            camera: CameraConfig::new(32, 64).unwrap(),
            sensor: Sensor::Rgb,
            control_hz: 10.0,
        }
    }

    #[test]
    fn expert_passes_every_challenge_in_every_style_and_weather() {
        for style in Style::ALL {
            let world = World::generate(&WorldSpec::new(style, 11)).unwrap();
            let times = measure_expert_times(&world);
            for kind in WeatherKind::ALL {
                let mut d = ExpertDriver::new(&world);
                let r = drive(&world, &times, &mut d, &cfg(Weather::new(kind), 1)).unwrap();
                let failed: Vec<_> = r.outcomes.iter().filter(|o| !o.passed).collect();
                assert!(failed.is_empty(), "{style} {kind}: {failed:?}");
                assert_eq!(r.outcomes.len(), world.challenges().len());
                assert_eq!(r.interventions, 0);
            }
        }
    }

    struct Constant(f32);
    impl Driver for Constant {
        fn steer(&mut self, _f: &SensorFrame, _s: &CarState) -> Result<f32, SimError> {
            Ok(self.0)
        }
    }

    #[test]
    fn judge_flags_a_constant_steering_driver() {
        let world = World::generate(&WorldSpec::new(Style::Town, 3)).unwrap();
        let times = measure_expert_times(&world);
        let r = drive(&world, &times, &mut Constant(0.35), &cfg(Weather::CLEAR, 1)).unwrap();
        assert!(r.interventions > 3, "{}", r.interventions);
        let straights_failed = r
            .outcomes
            .iter()
            .filter(|o| o.kind == ChallengeKind::Straight && !o.passed)
            .count();
        assert!(straights_failed > 0);
        assert!(r
            .outcomes
            .iter()
            .filter(|o| !o.passed)
            .all(|o| o.reason.is_some()));
    }

    #[test]
    fn judge_flags_an_obstacle_ignoring_driver_on_the_obstacles() {
        for style in [Style::Town, Style::Industrial, Style::Countryside] {
            let world = World::generate(&WorldSpec::new(style, 4)).unwrap();
            let times = measure_expert_times(&world);
            let mut d = ExpertDriver::new(&world);
            d.avoid_obstacles = false;
            let r = drive(&world, &times, &mut d, &cfg(Weather::CLEAR, 1)).unwrap();
            for o in &r.outcomes {
                if o.kind == ChallengeKind::Obstacle {
                    assert!(!o.passed, "{style}: {o:?}");
                    assert_eq!(o.reason.as_deref(), Some("collision"));
                } else {
                    assert!(o.passed, "{style}: {o:?}");
                }
            }
            assert_eq!(r.interventions as usize, world.obstacles().len());
        }
    }

    /// The expert, except that it turns right into the side street at `s_turn`.
    struct TurnsOff<'w> {
        expert: ExpertDriver<'w>,
        s_turn: f64,
    }
    impl Driver for TurnsOff<'_> {
        fn steer(&mut self, f: &SensorFrame, s: &CarState) -> Result<f32, SimError> {
            if s.lap == 0 && (s.route_s - self.s_turn).abs() < 6.0 {
                return Ok(-1.0);
            }
            self.expert.steer(f, s)
        }
    }

    #[test]
    fn turning_into_a_side_street_is_off_road_on_that_straight() {
        let (world, c) = (0..20)
            .find_map(|seed| {
                let w = World::generate(&WorldSpec::new(Style::Town, seed)).unwrap();
                let c = w.crossings().iter().find(|c| c.right >= 20.0)?.clone();
                Some((w, c))
            })
            .unwrap();
        let times = measure_expert_times(&world);
        let mut d = TurnsOff {
            expert: ExpertDriver::new(&world),
            s_turn: c.s - c.half_width,
        };
        let r = drive(&world, &times, &mut d, &cfg(Weather::CLEAR, 1)).unwrap();
        let failed: Vec<_> = r.outcomes.iter().filter(|o| !o.passed).collect();
        assert_eq!(failed.len(), 1, "{failed:?}");
        let ch = &world.challenges()[failed[0].challenge_id as usize];
        assert_eq!(ch.kind, ChallengeKind::Straight);
        assert!(ch.start_s < c.s && c.s < ch.end_s);
        assert_eq!(failed[0].reason.as_deref(), Some("off-road"));
        assert_eq!(r.interventions, 1);
    }

    /// The expert, nudged by what the camera sees (mean brightness of the image's left half
    /// against its right), so the steering depends on every rendered pixel.
    struct Looks<'w>(ExpertDriver<'w>);
    impl Driver for Looks<'_> {
        fn steer(&mut self, f: &SensorFrame, s: &CarState) -> Result<f32, SimError> {
            let (left, right) = match (&f.rgb, &f.depth, &f.semantic) {
                (Some(rgb), _, _) => halves(rgb.chunks(3).map(|p| p[1] as f32)),
                (_, Some(d), _) => halves(d.iter().copied()),
                (_, _, Some(sem)) => halves(sem.iter().map(|t| *t as f32)),
                _ => return Err(SimError::Aborted("nothing rendered".into())),
            };
            Ok(self.0.steer(f, s)? + 0.05 * (left - right) / (left + right + 1.0))
        }
    }

    /// Mean of the left and right halves of a 64-pixel-wide image given row by row.
    fn halves(px: impl Iterator<Item = f32>) -> (f32, f32) {
        let (mut l, mut r) = (0.0, 0.0);
        for (i, v) in px.enumerate() {
            if i % 64 < 32 {
                l += v;
            } else {
                r += v;
            }
        }
        (l, r)
    }

    #[test]
    fn lockstep_drives_report_what_one_car_at_a_time_does() {
        let world = World::generate(&WorldSpec::new(Style::Town, 6)).unwrap();
        let times = measure_expert_times(&world);
        let mut cfgs = Vec::new();
        for (i, (kind, sensor)) in [
            (WeatherKind::Clear, Sensor::Rgb),
            (WeatherKind::Rain, Sensor::Depth),
            (WeatherKind::Snow, Sensor::Semantic),
            (WeatherKind::Fog, Sensor::Rgb),
        ]
        .into_iter()
        .enumerate()
        {
            let mut c = cfg(Weather::new(kind), 1);
            c.seed = 40 + i as u64;
            c.sensor = sensor;
            // Different control rates: the cars' ticks fall at different times.
            c.control_hz = [10.0, 12.5, 10.0, 25.0][i];
            cfgs.push(c);
        }
        let one: Vec<DriveReport> = cfgs
            .iter()
            .map(|c| drive(&world, &times, &mut Looks(ExpertDriver::new(&world)), c).unwrap())
            .collect();
        let mut cars: Vec<DriveState> = cfgs
            .iter()
            .map(|c| {
                let mut d = DriveState::new(&world, &times, c).unwrap();
                d.set_parallel_render(false);
                d
            })
            .collect();
        let mut drivers: Vec<Looks> = cfgs
            .iter()
            .map(|_| Looks(ExpertDriver::new(&world)))
            .collect();
        let mut ticks = 0;
        while cars.iter().any(|c| !c.done()) {
            // Observe every car first, then act on all: the lockstep order.
            let seen: Vec<_> = cars.iter_mut().map(|c| c.observe()).collect();
            for ((car, d), obs) in cars.iter_mut().zip(&mut drivers).zip(seen) {
                if let Some((f, s)) = obs {
                    car.act(d.steer(&f, &s).unwrap());
                }
            }
            ticks += 1;
        }
        let lockstep: Vec<DriveReport> = cars.into_iter().map(DriveState::finish).collect();
        assert!(ticks > 100, "{ticks}");
        assert_eq!(lockstep, one);
        assert!(one.iter().all(|r| !r.trace.is_empty()));
        // The frames mattered: the drives differ from the expert's.
        let expert = drive(&world, &times, &mut ExpertDriver::new(&world), &cfgs[0]).unwrap();
        assert_ne!(expert.trace, one[0].trace);
    }

    #[test]
    fn drive_state_rejects_bad_settings_and_stops_when_done() {
        let world = World::generate(&WorldSpec::new(Style::Town, 3)).unwrap();
        let times = measure_expert_times(&world);
        let mut c = cfg(Weather::CLEAR, 0);
        assert!(matches!(
            DriveState::new(&world, &times, &c),
            Err(SimError::Config(_))
        ));
        c.laps = 1;
        c.control_hz = 0.0;
        assert!(DriveState::new(&world, &times, &c).is_err());
        c.control_hz = 10.0;
        // The expert's times of some other world.
        assert!(matches!(
            DriveState::new(&world, &ExpertTimes::new(vec![1.0]), &c),
            Err(SimError::Config(_))
        ));
        let mut car = DriveState::new(&world, &times, &c).unwrap();
        let mut n = 0;
        while let Some((_, state)) = car.observe() {
            let mut ex = ExpertDriver::new(&world);
            car.act(ex.steer(&SensorFrame::default(), &state).unwrap());
            n += 1;
        }
        assert!(car.done() && car.observe().is_none());
        let t = car.sim_time_s();
        car.act(1.0);
        assert_eq!(car.sim_time_s(), t, "act after the end does nothing");
        let r = car.finish();
        assert_eq!(r.trace.len(), n);
        assert!(r.outcomes.iter().all(|o| o.passed));
    }

    #[test]
    fn drive_is_deterministic() {
        let world = World::generate(&WorldSpec::new(Style::Suburb, 2)).unwrap();
        let times = measure_expert_times(&world);
        let c = cfg(Weather::new(WeatherKind::Rain), 1);
        let a = drive(&world, &times, &mut Constant(0.1), &c).unwrap();
        let b = drive(&world, &times, &mut Constant(0.1), &c).unwrap();
        assert_eq!(a, b);
    }
}
