//! The expert driver: a Stanley controller on the front axle tracking the ego-lane centre, shifted
//! into the free lane around obstacles (cosine ramps), with the speed held by the car's PI speed
//! controller.

use crate::physics::{Car, MAX_STEER_RAD};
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
