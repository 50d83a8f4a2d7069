//! The expert driver: a Stanley controller on the front axle tracking the ego-lane centre, shifted
//! into the free lane around obstacles (cosine ramps), with the speed held by the car's PI speed
//! controller.

use super::judge::{ExpertTimes, Odometer, START_S};
use super::physics::{Car, Physics, CONTROL_DT, MAX_STEER_RAD, TARGET_SPEED};
use crate::world::route::wrap_angle;
use crate::world::World;
use std::f64::consts::PI;

/// Cross-track gain of the Stanley law (1/s).
const K_CROSS: f64 = 2.2;
/// Softening speed (m/s).
const K_SOFT: f64 = 1.0;
/// Yaw-rate damping (s).
const K_DAMP: f64 = 0.08;
/// Avoidance profile before the obstacle: lateral ramp length (m) and hold before the obstacle
/// centre (m). The swerve begins `RAMP_IN + HOLD_IN` = 12 m before the centre, late enough that
/// a pedestrian or a cone is wide enough in the 66x200 camera to justify it.
const RAMP_IN: f64 = 8.0;
const HOLD_IN: f64 = 4.0;
/// After the obstacle centre: hold (m), then the ramp back into the ego lane (m).
const HOLD_OUT: f64 = 6.0;
const RAMP_OUT: f64 = 12.0;

/// Avoidance weight in [0, 1] at `s` and its derivative d(weight)/ds: 1 = fully in the opposite
/// lane to pass an obstacle (a cosine ramp of [`RAMP_IN`] m into it, held [`HOLD_IN`] m before
/// and [`HOLD_OUT`] m after the obstacle, then a cosine ramp of [`RAMP_OUT`] m back).
fn avoidance(world: &World, s: f64) -> (f64, f64) {
    let l = world.route.length;
    let mut w = 0.0;
    let mut dw = 0.0;
    for o in &world.obstacles {
        let mut u = (s - o.s).rem_euclid(l);
        if u > l / 2.0 {
            u -= l;
        }
        let (a, da) = if !(-HOLD_IN - RAMP_IN..=HOLD_OUT + RAMP_OUT).contains(&u) {
            (0.0, 0.0)
        } else if u < -HOLD_IN {
            let x = (u + HOLD_IN + RAMP_IN) / RAMP_IN;
            (
                (1.0 - (PI * x).cos()) / 2.0,
                PI * (PI * x).sin() / (2.0 * RAMP_IN),
            )
        } else if u <= HOLD_OUT {
            (1.0, 0.0)
        } else {
            let x = (u - HOLD_OUT) / RAMP_OUT;
            (
                (1.0 + (PI * x).cos()) / 2.0,
                -PI * (PI * x).sin() / (2.0 * RAMP_OUT),
            )
        };
        w += a;
        dw += da;
    }
    (w.min(1.0), dw)
}

/// The expert's target lateral offset at `s` and its derivative d(lat)/ds.
fn target_lateral(world: &World, s: f64) -> (f64, f64) {
    let (w, dw) = avoidance(world, s);
    (
        world.ego_lane_offset() + world.road_half * w,
        world.road_half * dw,
    )
}

/// The expert's steering command in [-1, 1] for the car's current state. With `avoid` false the
/// expert ignores obstacles and keeps its lane (a deliberately bad driver for tests).
pub(crate) fn expert_steer(world: &World, car: &Car, avoid: bool) -> f64 {
    let (fx, fy) = car.front();
    let p = world.route.project(fx, fy);
    let (lt, dlt) = if avoid {
        target_lateral(world, p.s)
    } else {
        (world.ego_lane_offset(), 0.0)
    };
    let (_, _, h_route) = world.route.point(p.s);
    let kappa = world.route.curvature(p.s);
    let stretch = 1.0 - kappa * lt;
    let h_ref = h_route + (dlt / stretch).atan();
    let e = lt - p.lat;
    let heading_err = wrap_angle(h_ref - car.yaw);
    // Yaw rate the reference path asks for at this speed.
    let ref_rate = car.v * kappa / stretch;
    let delta =
        heading_err + (K_CROSS * e).atan2(car.v + K_SOFT) - K_DAMP * (car.yaw_rate - ref_rate);
    (delta / MAX_STEER_RAD).clamp(-1.0, 1.0)
}

/// Drives the expert once around `world` (noise-free, from where every drive starts, one lap at
/// [`CONTROL_DT`]) and returns, per challenge, the seconds from the body centre's entering the
/// challenge's stretch to its leaving it. A challenge the drive never finished gets its length at
/// the cruise speed. Same world, same times; measure once and share them among the world's drives.
pub fn measure_expert_times(world: &World) -> ExpertTimes {
    let n = world.challenges().len();
    let mut entered = vec![f64::NAN; n];
    let mut times: Vec<f64> = world
        .challenges()
        .iter()
        .map(|c| c.length() / TARGET_SPEED)
        .collect();
    let mut done = vec![false; n];
    let l = world.route_length();
    let s0 = START_S;
    let pose = world.pose_at(s0, world.ego_lane_offset());
    let mut car = Car::at(&pose, TARGET_SPEED);
    let mut phys = Physics::new(world, &pose, TARGET_SPEED);
    // The judge's lap-unwrapped arc length, without its scoring.
    let mut track = Odometer::new(l, s0);
    let mut t = 0.0;
    let cap = 4.0 * l / TARGET_SPEED + 60.0;
    while track.s_total < l && t < cap {
        let steer = expert_steer(world, &car, true);
        phys.step(&mut car, steer, CONTROL_DT);
        t += CONTROL_DT;
        let p = car.pose();
        let s = world.route.project(p.x, p.y).s;
        track.track(s);
        let s_total = track.s_total;
        for (i, c) in world.challenges().iter().enumerate() {
            if done[i] {
                continue;
            }
            let inside = c.start_s <= s_total && s_total < c.end_s;
            if inside && entered[i].is_nan() {
                entered[i] = t - CONTROL_DT;
            } else if s_total >= c.end_s && !entered[i].is_nan() {
                times[i] = t - entered[i];
                done[i] = true;
            }
        }
    }
    ExpertTimes::new(times)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::style::Style;
    use crate::world::{ChallengeKind, WorldSpec, OBSTACLE_WINDOW};

    #[test]
    fn expert_times_are_measured_per_challenge() {
        let world = World::generate(&WorldSpec::new(Style::Downtown, 6)).unwrap();
        let times = measure_expert_times(&world);
        assert_eq!(times.len(), world.challenges().len());
        let mut turns = 0;
        for (i, c) in world.challenges().iter().enumerate() {
            let t = times.get(i);
            // The expert holds about the cruise speed through every stretch.
            let nominal = c.length() / TARGET_SPEED;
            assert!(
                t > 0.0 && (t - nominal).abs() < 0.15 * nominal + 0.1,
                "{}: {t} vs {nominal}",
                c.label()
            );
            turns += usize::from(c.kind == ChallengeKind::Turn);
        }
        assert!(turns > 0);
        assert!(times.get(times.len()).is_nan());
        // Same world, same times.
        assert_eq!(measure_expert_times(&world), times);
    }

    #[test]
    fn avoidance_profile_covers_the_obstacle() {
        let w = World::generate(&WorldSpec::new(Style::Town, 1)).unwrap();
        for o in w.obstacles() {
            assert_eq!(avoidance(&w, o.s).0, 1.0);
            assert_eq!(avoidance(&w, o.s - OBSTACLE_WINDOW).0, 0.0);
            assert_eq!(avoidance(&w, o.s + OBSTACLE_WINDOW).0, 0.0);
            // The swerve begins 12 m before the centre, and is full from 4 m before it.
            assert_eq!(avoidance(&w, o.s - 12.01).0, 0.0);
            assert!(avoidance(&w, o.s - 11.9).0 > 0.0);
            assert_eq!(avoidance(&w, o.s - HOLD_IN).0, 1.0);
        }
    }
}
