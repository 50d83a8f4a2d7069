//! Throughput benchmark for `fil bench sim`.

use crate::driving::drive::Sim;
use crate::driving::expert::{expert_steer, measure_expert_times};
use crate::driving::physics::CONTROL_DT;
use crate::error::SimError;
use crate::sensing::camera::CameraConfig;
use crate::sensing::render::Renderer;
use crate::sensing::weather::{Degradation, Weather};
use crate::world::style::Style;
use crate::world::{Pose, World, WorldSpec};
use fil_sensor::Sensor;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Measured throughput.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimBench {
    /// Physics + expert + judge steps per second (one thread).
    pub physics_steps_per_s: f64,
    /// Frames per second with all three sensors at 66x200 (the renderer uses every core).
    pub render_frames_per_s: f64,
    /// Frames per second of one sensor at 66x200 (RGB, depth, semantic: what a model of that
    /// sensor needs in closed loop), also on every core.
    pub render_one_sensor_frames_per_s: [f64; 3],
    /// Frames per second with all three sensors at 66x200, several frames at once, each on one
    /// thread of rayon's pool (as `fil evaluate` renders its cars and `fil render` its frames).
    pub render_frames_per_s_frame_parallel: f64,
}

/// Spends about `seconds` (half physics; a quarter rendering all three sensors, one frame at a
/// time on every core; an eighth one sensor at a time; an eighth all three sensors, a frame per
/// thread) on a town world and reports throughput.
pub fn bench(seconds: f64) -> Result<SimBench, SimError> {
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(SimError::Config(format!(
            "bench time {seconds} s must be positive"
        )));
    }
    let world = World::generate(&WorldSpec::new(Style::Town, 1))?;
    let half = seconds / 2.0;
    // Physics + expert.
    let expert = measure_expert_times(&world);
    let mut sim = Sim::new(&world, &expert, 50, CONTROL_DT);
    let start = Instant::now();
    let mut steps = 0u64;
    while start.elapsed().as_secs_f64() < half {
        if sim.done() {
            sim = Sim::new(&world, &expert, 50, CONTROL_DT);
        }
        for _ in 0..256 {
            let s = expert_steer(&world, &sim.car, true);
            sim.step(s);
        }
        steps += 256;
    }
    let physics_steps_per_s = steps as f64 / start.elapsed().as_secs_f64();
    // Rendering along the route.
    let mut r = Renderer::new(&world, CameraConfig::default());
    let mut sink = 0u64;
    let mut rate = |modalities: &[Sensor], secs: f64| {
        let start = Instant::now();
        let mut frames = 0u64;
        // At least one frame, however short the time.
        while frames == 0 || start.elapsed().as_secs_f64() < secs {
            let f = r.render(
                &route_pose(&world, frames),
                modalities,
                &Weather::CLEAR,
                Degradation::SensorPlausible,
                frames,
            );
            sink = sink
                .wrapping_add(f.rgb.map(|v| v[v.len() / 2] as u64).unwrap_or(0))
                .wrapping_add(f.semantic.map(|v| v[v.len() / 2] as u64).unwrap_or(0));
            frames += 1;
        }
        frames as f64 / start.elapsed().as_secs_f64()
    };
    let render_frames_per_s = rate(&[Sensor::Rgb, Sensor::Depth, Sensor::Semantic], half / 2.0);
    let render_one_sensor_frames_per_s =
        [Sensor::Rgb, Sensor::Depth, Sensor::Semantic].map(|m| rate(&[m], half / 12.0));
    std::hint::black_box(sink);
    let render_frames_per_s_frame_parallel = frame_parallel_rate(&world, half / 4.0);
    Ok(SimBench {
        physics_steps_per_s,
        render_frames_per_s,
        render_one_sensor_frames_per_s,
        render_frames_per_s_frame_parallel,
    })
}

/// The pose of bench frame `k`: 0.6 m apart along the route, in the ego lane.
fn route_pose(world: &World, k: u64) -> Pose {
    let s = (k as f64 * 0.6) % world.route_length();
    world.pose_at(s, world.ego_lane_offset())
}

/// Three-sensor frames per second along `world`'s route in clear weather at 66x200, a frame per
/// thread (see [`render_rate_frame_parallel`]).
fn frame_parallel_rate(world: &World, secs: f64) -> f64 {
    let sensors = [Sensor::Rgb, Sensor::Depth, Sensor::Semantic];
    render_rate_frame_parallel(
        &[(world, Weather::CLEAR)],
        &sensors,
        CameraConfig::default(),
        secs,
    )
}

/// Frames (of `sensors`, seen by `camera`) per second rendered along the routes of `scenes`
/// (each a world and its weather), whole frames on their own threads of rayon's pool, as
/// `fil evaluate` renders its cars and `fil render` its frames: rounds of tasks of
/// [`FRAMES_PER_TASK`] consecutive frames, task `t` in scene `t % scenes.len()` (a renderer per
/// scene and thread), for about `secs` (at least one round). Nothing else is timed: no physics, no driver.
/// Zero for no scenes or sensors.
pub fn render_rate_frame_parallel(
    scenes: &[(&World, Weather)],
    sensors: &[Sensor],
    camera: CameraConfig,
    secs: f64,
) -> f64 {
    use rayon::prelude::*;
    if scenes.is_empty() || sensors.is_empty() {
        return 0.0;
    }
    // Tasks per round: two per thread (so the round's join is a small share), and every scene.
    let tasks = (2 * rayon::current_num_threads().max(1)).max(scenes.len()) as u64;
    let start = Instant::now();
    let mut rounds = 0u64;
    while rounds == 0 || start.elapsed().as_secs_f64() < secs {
        let first = rounds * tasks;
        let sink: u64 = (first..first + tasks)
            .into_par_iter()
            .map_init(
                // A renderer per scene and rayon split, made on first use, as each car of
                // `fil evaluate` keeps its own.
                || -> Vec<Option<Renderer>> { scenes.iter().map(|_| None).collect() },
                |renderers, t| {
                    let si = (t % scenes.len() as u64) as usize;
                    let (world, weather) = &scenes[si];
                    let r = renderers[si].get_or_insert_with(|| {
                        let mut r = Renderer::new(world, camera);
                        r.set_parallel(false);
                        r
                    });
                    let mut sink = 0u64;
                    for k in t * FRAMES_PER_TASK..(t + 1) * FRAMES_PER_TASK {
                        let f = r.render(
                            &route_pose(world, k),
                            sensors,
                            weather,
                            Degradation::SensorPlausible,
                            k,
                        );
                        sink = sink.wrapping_add(f.rgb.map_or(0, |v| v[v.len() / 2] as u64));
                    }
                    sink
                },
            )
            .sum();
        std::hint::black_box(sink);
        rounds += 1;
    }
    (rounds * tasks * FRAMES_PER_TASK) as f64 / start.elapsed().as_secs_f64()
}

/// Consecutive frames a task of [`render_rate_frame_parallel`] renders with one renderer.
const FRAMES_PER_TASK: u64 = 8;

#[cfg(test)]
mod tests {
    #[test]
    fn every_figure_is_measured() {
        let b = super::bench(0.05).unwrap();
        assert!(b.physics_steps_per_s > 0.0);
        assert!(b.render_frames_per_s > 0.0);
        assert!(b.render_one_sensor_frames_per_s.iter().all(|r| *r > 0.0));
        assert!(b.render_frames_per_s_frame_parallel > 0.0);
        assert!(super::bench(0.0).is_err());
    }

    #[test]
    fn the_frame_parallel_rate_is_measured_and_zero_for_nothing_to_render() {
        use super::*;
        let a = World::generate(&WorldSpec::new(Style::Town, 1)).unwrap();
        let b = World::generate(&WorldSpec::new(Style::Neighborhood, 2)).unwrap();
        let fog = Weather::new(crate::WeatherKind::Fog);
        let scenes = [(&a, Weather::CLEAR), (&b, fog)];
        let cam = CameraConfig::new(32, 64).unwrap();
        assert!(render_rate_frame_parallel(&scenes, &[Sensor::Rgb], cam, 0.0) > 0.0);
        assert_eq!(
            render_rate_frame_parallel(&[], &[Sensor::Rgb], cam, 0.0),
            0.0
        );
        assert_eq!(render_rate_frame_parallel(&scenes, &[], cam, 0.0), 0.0);
    }
}
