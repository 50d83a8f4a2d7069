//! Recording the expert, with noise injection as in Conditional Imitation Learning: on a share of
//! the drive a triangular steering perturbation is added to the executed command while the label
//! stays the expert's clean steering for the state the car is in (so the data holds recoveries).
//! Perturbations are suppressed inside obstacle windows.

use crate::drive::{ChallengeOutcome, Sim};
use crate::error::SimError;
use crate::expert::expert_steer;
use crate::physics::{CarState, TARGET_SPEED};
use crate::world::World;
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
    /// Whether a perturbation is being executed.
    pub noise_active: bool,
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
}

/// Triangular perturbation schedule.
struct NoiseSchedule {
    rng: ChaCha8Rng,
    share: f64,
    start: f64,
    dur: f64,
    amp: f64,
}

impl NoiseSchedule {
    fn new(seed: u64, share: f64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0015_E5EED);
        let first = rng.random_range(0.5..2.0);
        let mut n = NoiseSchedule {
            rng,
            share,
            start: first,
            dur: 1.0,
            amp: 0.0,
        };
        n.draw();
        n
    }

    fn draw(&mut self) {
        self.dur = self.rng.random_range(0.5..1.5);
        let a = self.rng.random_range(0.15..0.35);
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

/// Drives the expert through `world` and calls `on_frame` for every recorded frame (at
/// `frame_hz`), so the caller can stream it out. Stops at `duration_s` or after `laps`.
pub fn record(
    world: &World,
    cfg: &RecordConfig,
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
    if !(0.0..=1.0).contains(&cfg.noise) {
        return Err(SimError::Config(format!(
            "noise share {} is outside [0, 1]",
            cfg.noise
        )));
    }
    let l = world.route_length();
    let judge_laps = match (cfg.laps, cfg.duration_s) {
        (Some(n), _) => n,
        (None, Some(d)) => (d * TARGET_SPEED * 1.1 / l).ceil() as u32 + 1,
        (None, None) => 1,
    };
    let mut sim = Sim::new(world, judge_laps, cfg.dt);
    let mut noise = NoiseSchedule::new(cfg.seed, cfg.noise as f64);
    let period = 1.0 / cfg.frame_hz;
    let mut next_frame = 0.0f64;
    let mut frames = 0u32;
    let cap = judge_laps as f64 * l / TARGET_SPEED * 4.0 + 60.0;
    loop {
        let by_time = cfg.duration_s.is_some_and(|d| sim.t >= d - 1e-9);
        let by_laps = cfg.laps.is_some() && sim.done();
        if by_time || by_laps || sim.t > cap {
            break;
        }
        let clean = expert_steer(world, &sim.car, true);
        let p = noise.at(sim.t);
        let active = p != 0.0 && !sim.judge.in_obstacle_window();
        let applied = if active {
            (clean + p).clamp(-1.0, 1.0)
        } else {
            clean
        };
        if sim.t >= next_frame - 1e-9 {
            let step = RecordedStep {
                frame_index: frames,
                state: sim.state(),
                expert_steer: clean as f32,
                applied_steer: applied as f32,
                noise_active: active,
                challenge: sim.judge.current_label(),
            };
            on_frame(&step)?;
            frames += 1;
            next_frame = frames as f64 * period;
        }
        sim.step(applied);
    }
    let sim_time_s = sim.t;
    let distance_m = sim.distance;
    let (outcomes, _) = sim.judge.finish(false);
    Ok(RecordSummary {
        frames,
        sim_time_s,
        distance_m,
        outcomes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::style::Style;
    use crate::world::WorldSpec;

    fn run(world: &World, cfg: &RecordConfig) -> (RecordSummary, Vec<RecordedStep>) {
        let mut steps = Vec::new();
        let s = record(world, cfg, &mut |st| {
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
            assert!(record(&world, &c, &mut |_| Ok(())).is_err(), "{c:?}");
        }
    }
}
