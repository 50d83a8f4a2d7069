//! The expert driver: a Stanley controller on the front axle tracking the ego-lane centre, shifted
//! into the free lane around obstacles (cosine ramps), with the speed held by the car's PI speed
//! controller.

use crate::physics::{Car, Physics, CONTROL_DT, MAX_STEER_RAD, TARGET_SPEED};
use crate::route::wrap_angle;
use crate::world::World;

/// Cross-track gain of the Stanley law (1/s).
const K_CROSS: f64 = 2.2;
/// Softening speed (m/s).
const K_SOFT: f64 = 1.0;
/// Yaw-rate damping (s).
const K_DAMP: f64 = 0.08;

/// The expert's steering command in [-1, 1] for the car's current state. With `avoid` false the
/// expert ignores obstacles and keeps its lane (a deliberately bad driver for tests).
pub(crate) fn expert_steer(world: &World, car: &Car, avoid: bool) -> f64 {
    let (fx, fy) = car.front();
    let p = world.route.project(fx, fy);
    let (lt, dlt) = if avoid {
        world.target_lateral(p.s)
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
/// the cruise speed.
pub(crate) fn measure_expert_times(world: &World) -> Vec<f64> {
    let n = world.challenges().len();
    let mut entered = vec![f64::NAN; n];
    let mut times: Vec<f64> = world
        .challenges()
        .iter()
        .map(|c| c.length() / TARGET_SPEED)
        .collect();
    let mut done = vec![false; n];
    let l = world.route_length();
    let s0 = crate::drive::START_S;
    let pose = world.pose_at(s0, world.ego_lane_offset());
    let mut car = Car::at(&pose, TARGET_SPEED);
    let mut phys = Physics::new(world, &pose, TARGET_SPEED);
    // The judge's lap-unwrapped arc length, without its scoring.
    let mut track = crate::judge::Judge::new(world, 1, s0);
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
    times
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::style::Style;
    use crate::world::{ChallengeKind, WorldSpec};

    #[test]
    fn expert_times_are_measured_per_challenge() {
        let world = World::generate(&WorldSpec::new(Style::Downtown, 6)).unwrap();
        let mut turns = 0;
        for (i, c) in world.challenges().iter().enumerate() {
            let t = world.expert_time(i);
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
        // Measured once: the same values on the second call.
        assert_eq!(world.expert_time(0), world.expert_time(0));
    }
}
