//! Vehicle dynamics and collision detection.
//!
//! The car is a kinematic bicycle (rear-axle reference, wheelbase 2.7 m) with a first-order
//! steering actuator and longitudinal dynamics (engine, brake, rolling resistance, drag) under a
//! PI speed controller holding [`TARGET_SPEED`]. Its body is a rapier3d collider moved to the
//! integrated pose every step; rapier's collision pipeline reports its contacts with obstacles,
//! buildings, trees, poles, fences and kerbs as collision events.

use crate::camera::Pose;
use crate::world::{ColShape, ColliderKind, World};
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::mpsc::{channel, Receiver};

/// Steering command 1.0 maps to this front-wheel angle (rad).
pub const MAX_STEER_RAD: f64 = 0.69;
/// Cruise speed held by the speed controller (m/s).
pub const TARGET_SPEED: f64 = 6.0;
/// Default physics step (s).
pub const CONTROL_DT: f64 = 0.02;

pub(crate) const WHEELBASE: f64 = 2.7;
/// Body centre ahead of the rear axle (m).
pub(crate) const REAR_TO_CENTRE: f64 = 1.35;
pub(crate) const HALF_LENGTH: f64 = 2.25;
pub(crate) const HALF_WIDTH: f64 = 0.9;
const HEIGHT: f64 = 1.5;
const STEER_TAU: f64 = 0.06;
const A_MAX: f64 = 3.0;
const B_MAX: f64 = 7.0;
const ROLL: f64 = 0.12;
const DRAG: f64 = 0.0012;

/// The car's state at one moment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CarState {
    /// Simulation time (s).
    pub t: f64,
    /// Pose of the body centre.
    pub pose: Pose,
    /// Forward speed (m/s).
    pub speed: f32,
    /// Yaw rate (rad/s).
    pub yaw_rate: f32,
    /// Applied steering command in [-1, 1] (front-wheel angle / 0.69 rad).
    pub steer: f32,
    /// Throttle in [0, 1].
    pub throttle: f32,
    /// Brake in [0, 1].
    pub brake: f32,
    /// Arc length along the route within the lap (m).
    pub route_s: f64,
    /// Completed laps.
    pub lap: u32,
    /// Signed lateral offset of the body centre from the ego-lane centre (m, left positive).
    pub lateral_offset: f32,
    /// True when the car touches any collider at this moment.
    pub collision: bool,
}

/// Kinematic bicycle with actuator lag and a speed controller.
#[derive(Clone, Debug)]
pub(crate) struct Car {
    /// Rear axle position.
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub v: f64,
    /// Actual front-wheel angle (rad).
    pub delta: f64,
    pub yaw_rate: f64,
    pub throttle: f64,
    pub brake: f64,
    integ: f64,
}

impl Car {
    /// A car whose body centre is at `pose`, moving at `speed`.
    pub fn at(pose: &Pose, speed: f64) -> Car {
        let (s, c) = pose.yaw.sin_cos();
        Car {
            x: pose.x - REAR_TO_CENTRE * c,
            y: pose.y - REAR_TO_CENTRE * s,
            yaw: pose.yaw,
            v: speed,
            delta: 0.0,
            yaw_rate: 0.0,
            throttle: 0.0,
            brake: 0.0,
            integ: 0.0,
        }
    }

    /// Body-centre pose.
    pub fn pose(&self) -> Pose {
        let (s, c) = self.yaw.sin_cos();
        Pose {
            x: self.x + REAR_TO_CENTRE * c,
            y: self.y + REAR_TO_CENTRE * s,
            z: 0.0,
            yaw: self.yaw,
        }
    }

    /// Front axle position.
    pub fn front(&self) -> (f64, f64) {
        let (s, c) = self.yaw.sin_cos();
        (self.x + WHEELBASE * c, self.y + WHEELBASE * s)
    }

    /// Steering command currently applied (actual angle / max).
    pub fn steer_cmd(&self) -> f64 {
        self.delta / MAX_STEER_RAD
    }

    /// Advances by `dt` with steering command `steer` in [-1, 1].
    pub fn step(&mut self, steer: f64, dt: f64) {
        let target = steer.clamp(-1.0, 1.0) * MAX_STEER_RAD;
        self.delta += (target - self.delta) * (1.0 - (-dt / STEER_TAU).exp());
        // PI speed controller with feed-forward of the resistances.
        let e = TARGET_SPEED - self.v;
        self.integ = (self.integ + e * dt).clamp(-2.0, 2.0);
        let ff = (ROLL + DRAG * self.v * self.v) / A_MAX;
        let u = 0.9 * e + 0.4 * self.integ + ff;
        self.throttle = u.clamp(0.0, 1.0);
        self.brake = (-u).clamp(0.0, 1.0);
        let resist = if self.v > 0.0 {
            ROLL + DRAG * self.v * self.v
        } else {
            0.0
        };
        let a = self.throttle * A_MAX - self.brake * B_MAX - resist;
        let v0 = self.v;
        self.v = (self.v + a * dt).max(0.0);
        let v = 0.5 * (v0 + self.v);
        self.yaw_rate = v * self.delta.tan() / WHEELBASE;
        let yaw_mid = self.yaw + 0.5 * self.yaw_rate * dt;
        self.x += v * yaw_mid.cos() * dt;
        self.y += v * yaw_mid.sin() * dt;
        self.yaw = crate::route::wrap_angle(self.yaw + self.yaw_rate * dt);
    }
}

/// Contacts reported in one step.
#[derive(Clone, Debug, Default)]
pub(crate) struct Contacts {
    /// Colliders whose contact with the car started this step.
    pub started: Vec<ColliderKind>,
    /// Whether the car touches anything after this step.
    pub touching: bool,
}

/// rapier3d collision world holding the static scene and the car's body.
pub(crate) struct Physics {
    colliders: ColliderSet,
    bodies: RigidBodySet,
    islands: IslandManager,
    broad: BroadPhaseBvh,
    narrow: NarrowPhase,
    pipeline: CollisionPipeline,
    events: ChannelEventCollector,
    rx: Receiver<CollisionEvent>,
    car: ColliderHandle,
    kinds: Vec<ColliderKind>,
    touching: Vec<ColliderHandle>,
    prediction: f32,
}

fn iso(x: f64, y: f64, z: f64, yaw: f64) -> rapier3d::math::Pose {
    rapier3d::math::Pose::new(
        Vector::new(x as f32, y as f32, z as f32),
        Vector::new(0.0, 0.0, yaw as f32),
    )
}

impl Physics {
    /// Builds the collision world of `world` with the car at `pose`.
    pub fn new(world: &World, pose: &Pose) -> Physics {
        let mut colliders = ColliderSet::new();
        let mut kinds = Vec::with_capacity(world.colliders.len());
        for (i, c) in world.colliders.iter().enumerate() {
            let b =
                match c.shape {
                    ColShape::Box {
                        cx,
                        cy,
                        hx,
                        hy,
                        yaw,
                        h,
                    } => ColliderBuilder::cuboid(hx as f32, hy as f32, (h / 2.0) as f32)
                        .position(iso(cx, cy, h / 2.0, yaw)),
                    ColShape::Cyl { cx, cy, r, h } => {
                        // rapier's cylinders stand along y: rotate onto z.
                        ColliderBuilder::cylinder((h / 2.0) as f32, r as f32).position(
                            rapier3d::math::Pose::new(
                                Vector::new(cx as f32, cy as f32, (h / 2.0) as f32),
                                Vector::new(std::f32::consts::FRAC_PI_2, 0.0, 0.0),
                            ),
                        )
                    }
                };
            colliders.insert(b.user_data(i as u128).build());
            kinds.push(c.kind);
        }
        let car = colliders.insert(
            ColliderBuilder::cuboid(HALF_LENGTH as f32, HALF_WIDTH as f32, (HEIGHT / 2.0) as f32)
                .position(iso(pose.x, pose.y, HEIGHT / 2.0, pose.yaw))
                .sensor(true)
                .active_collision_types(ActiveCollisionTypes::all())
                .active_events(ActiveEvents::COLLISION_EVENTS)
                .user_data(u128::MAX)
                .build(),
        );
        let (tx, rx) = channel();
        let (ftx, _) = channel();
        let (stx, _) = channel();
        let mut p = Physics {
            colliders,
            bodies: RigidBodySet::new(),
            islands: IslandManager::new(),
            broad: BroadPhaseBvh::new(),
            narrow: NarrowPhase::new(),
            pipeline: CollisionPipeline::new(),
            events: ChannelEventCollector::new(tx, ftx, stx),
            rx,
            car,
            kinds,
            touching: Vec::new(),
            prediction: IntegrationParameters::default().prediction_distance(),
        };
        p.detect();
        // Contacts present at creation are not new collisions.
        p.started();
        p
    }

    fn detect(&mut self) {
        self.pipeline.step(
            self.prediction,
            &mut self.islands,
            &mut self.broad,
            &mut self.narrow,
            &mut self.bodies,
            &mut self.colliders,
            &(),
            &self.events,
        );
    }

    fn started(&mut self) -> Vec<ColliderKind> {
        let mut out = Vec::new();
        while let Ok(ev) = self.rx.try_recv() {
            let (h1, h2) = (ev.collider1(), ev.collider2());
            let other = if h1 == self.car { h2 } else { h1 };
            if ev.started() {
                if !self.touching.contains(&other) {
                    self.touching.push(other);
                }
                if let Some(c) = self.colliders.get(other) {
                    if let Some(k) = self.kinds.get(c.user_data as usize) {
                        out.push(*k);
                    }
                }
            } else {
                self.touching.retain(|h| *h != other);
            }
        }
        out
    }

    /// Moves the car's body to `pose` and reports its contacts.
    pub fn step(&mut self, pose: &Pose) -> Contacts {
        if let Some(c) = self.colliders.get_mut(self.car) {
            c.set_position(iso(pose.x, pose.y, HEIGHT / 2.0, pose.yaw));
        }
        self.detect();
        let started = self.started();
        Contacts {
            started,
            touching: !self.touching.is_empty(),
        }
    }

    /// Teleports the car (after an intervention); contacts at the new place are not reported as new.
    pub fn teleport(&mut self, pose: &Pose) {
        let _ = self.step(pose);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::style::Style;
    use crate::world::WorldSpec;

    #[test]
    fn speed_controller_holds_six_metres_per_second() {
        let mut car = Car::at(
            &Pose {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                yaw: 0.0,
            },
            0.0,
        );
        for _ in 0..1500 {
            car.step(0.0, 0.02);
        }
        assert!((car.v - TARGET_SPEED).abs() < 0.02, "{}", car.v);
        assert!(car.y.abs() < 1e-9);
    }

    #[test]
    fn full_lock_turns_on_the_expected_radius() {
        let mut car = Car::at(
            &Pose {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                yaw: 0.0,
            },
            TARGET_SPEED,
        );
        for _ in 0..500 {
            car.step(1.0, 0.02);
        }
        let r = car.v / car.yaw_rate;
        assert!((r - WHEELBASE / MAX_STEER_RAD.tan()).abs() < 0.05, "{r}");
    }

    #[test]
    fn driving_into_an_obstacle_is_a_collision_event() {
        let world = World::generate(&WorldSpec::new(Style::Town, 2)).unwrap();
        let o = &world.obstacles()[0];
        let start = world.pose_at(o.s - 15.0, o.lateral);
        let mut phys = Physics::new(&world, &start);
        let mut car = Car::at(&start, TARGET_SPEED);
        let mut hit = None;
        for _ in 0..400 {
            car.step(0.0, 0.02);
            let c = phys.step(&car.pose());
            if let Some(k) = c.started.first() {
                hit = Some(*k);
                break;
            }
        }
        assert_eq!(hit, Some(ColliderKind::Obstacle(o.index)));
    }

    #[test]
    fn steering_into_the_kerb_is_a_collision_event() {
        let world = World::generate(&WorldSpec::new(Style::Suburb, 4)).unwrap();
        let start = world.pose_at(1.0, world.ego_lane_offset());
        let mut phys = Physics::new(&world, &start);
        let mut car = Car::at(&start, TARGET_SPEED);
        let mut kerb = false;
        for _ in 0..300 {
            car.step(-0.3, 0.02);
            if phys.step(&car.pose()).started.contains(&ColliderKind::Kerb) {
                kerb = true;
                break;
            }
        }
        assert!(kerb);
    }
}
