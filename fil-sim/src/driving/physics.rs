//! Vehicle dynamics and collision detection, both by rapier3d.
//!
//! The car is a rapier rigid body (1,200 kg, 4.5 × 1.8 m, wheelbase 2.7 m) on four suspended
//! wheels driven by rapier's ray-cast vehicle controller (`DynamicRayCastVehicleController`):
//! the front wheels steer through a first-order actuator (±0.69 rad), the rear wheels drive, and a
//! PI speed controller on the engine force holds [`TARGET_SPEED`]. The world's buildings, trees,
//! poles, fences, kerbs and obstacles are fixed colliders on a flat ground. Collisions come from
//! rapier's collision events: a sensor volume on the car body (from 5 cm above the road up to the
//! roof) reports every collider it starts to touch, kerbs included, while the solid body under it
//! gives the physical response.

use crate::world::{ColShape, ColliderKind, Pose, World};
use rapier3d::control::{DynamicRayCastVehicleController, WheelTuning};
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
const MASS: f32 = 1200.0;
const HALF_TRACK: f32 = 0.78;
const WHEEL_RADIUS: f32 = 0.34;
const SUSPENSION_REST: f32 = 0.3;
/// Suspension stiffness (Bullet convention: force per metre of compression per kg of chassis).
const SUSPENSION_K: f32 = 40.0;
const SUSPENSION_DAMP: f32 = 4.5;
/// Height of the body origin (the wheel hard points) at rest on the ground.
const BODY_Z: f32 = WHEEL_RADIUS + SUSPENSION_REST - 9.81 / (4.0 * SUSPENSION_K);
const STEER_TAU: f64 = 0.06;
const A_MAX: f64 = 3.0;
const B_MAX: f64 = 7.0;
/// Rolling resistance (m/s²) and aerodynamic drag (1/m) applied to the body as a force.
const ROLL: f64 = 0.12;
const DRAG: f64 = 0.0012;
/// Membership of the ground, which only the wheels' rays see.
const GROUND: Group = Group::GROUP_2;
/// Membership of the car's sensor and solid body.
const CAR: Group = Group::GROUP_3;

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

/// The car as the drivers see it: planar state read back from the rigid body after each step,
/// plus the actuator and speed-controller state.
#[derive(Clone, Debug)]
pub(crate) struct Car {
    /// Rear axle position.
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    /// Forward speed (m/s).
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

    /// Advances the steering actuator and the PI speed controller by `dt`; returns the front-wheel
    /// angle (rad) and the longitudinal force to apply (N, negative = braking).
    fn actuate(&mut self, steer: f64, dt: f64) -> (f64, f64) {
        let target = steer.clamp(-1.0, 1.0) * MAX_STEER_RAD;
        self.delta += (target - self.delta) * (1.0 - (-dt / STEER_TAU).exp());
        let e = TARGET_SPEED - self.v;
        self.integ = (self.integ + e * dt).clamp(-2.0, 2.0);
        // Feed-forward of the resistances.
        let ff = (ROLL + DRAG * self.v * self.v) / A_MAX;
        let u = 0.9 * e + 0.4 * self.integ + ff;
        self.throttle = u.clamp(0.0, 1.0);
        // Braking never pushes a stopped car backwards.
        self.brake = if self.v > 0.05 {
            (-u).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let m = MASS as f64;
        (self.delta, m * (self.throttle * A_MAX - self.brake * B_MAX))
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

/// The rapier3d world: the static scene on a flat ground and the car's rigid body on its
/// ray-cast wheels.
pub(crate) struct Physics {
    world: PhysicsWorld,
    vehicle: DynamicRayCastVehicleController,
    body: RigidBodyHandle,
    sensor: ColliderHandle,
    events: ChannelEventCollector,
    rx: Receiver<CollisionEvent>,
    kinds: Vec<ColliderKind>,
    touching: Vec<ColliderHandle>,
}

fn iso(x: f64, y: f64, z: f64, yaw: f64) -> rapier3d::math::Pose {
    rapier3d::math::Pose::new(
        Vector::new(x as f32, y as f32, z as f32),
        Vector::new(0.0, 0.0, yaw as f32),
    )
}

/// Pose of the car body (origin at the wheel hard points, centred between the axles).
fn body_pose(pose: &Pose) -> rapier3d::math::Pose {
    iso(pose.x, pose.y, BODY_Z as f64, pose.yaw)
}

impl Physics {
    /// Builds the physics world of `world` with the car at rest on its wheels at `pose`, moving
    /// at `speed`.
    pub fn new(world: &World, pose: &Pose, speed: f64) -> Physics {
        let mut pw = PhysicsWorld::new();
        pw.gravity = Vector::new(0.0, 0.0, -9.81);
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
            pw.colliders.insert(b.user_data(i as u128).build());
            kinds.push(c.kind);
        }
        // The ground: a slab whose top is the road plane, seen by the wheels only.
        let [x0, y0, x1, y1] = world.bounds;
        pw.colliders.insert(
            ColliderBuilder::cuboid(
                ((x1 - x0) / 2.0 + 1000.0) as f32,
                ((y1 - y0) / 2.0 + 1000.0) as f32,
                0.5,
            )
            .translation(Vector::new(
                ((x0 + x1) / 2.0) as f32,
                ((y0 + y1) / 2.0) as f32,
                -0.5,
            ))
            .collision_groups(InteractionGroups::new(
                GROUND,
                Group::NONE,
                InteractionTestMode::And,
            ))
            .user_data(u128::MAX)
            .build(),
        );
        let (s, c) = pose.yaw.sin_cos();
        let body = pw.bodies.insert(
            RigidBodyBuilder::dynamic()
                .pose(body_pose(pose))
                .linvel(Vector::new((speed * c) as f32, (speed * s) as f32, 0.0))
                .additional_mass_properties(MassProperties::new(
                    Vector::new(0.0, 0.0, 0.15),
                    MASS,
                    // Solid box 4.5 x 1.8 x 1.5 m.
                    Vector::new(549.0, 2250.0, 2349.0),
                ))
                .can_sleep(false),
        );
        let car_groups =
            InteractionGroups::new(CAR, Group::ALL.difference(GROUND), InteractionTestMode::And);
        // Solid body: from the floor pan (0.3 m above the road) to the roof.
        let bottom = 0.3 - BODY_Z;
        let top = HEIGHT as f32 - BODY_Z;
        pw.colliders.insert_with_parent(
            ColliderBuilder::cuboid(
                HALF_LENGTH as f32 - 0.05,
                HALF_WIDTH as f32 - 0.05,
                (top - bottom) / 2.0,
            )
            .translation(Vector::new(0.0, 0.0, (top + bottom) / 2.0))
            .density(0.0)
            .collision_groups(car_groups)
            .user_data(u128::MAX)
            .build(),
            body,
            &mut pw.bodies,
        );
        // Contact sensor: the full footprint, from 5 cm above the road to the roof.
        let bottom = 0.05 - BODY_Z;
        let sensor = pw.colliders.insert_with_parent(
            ColliderBuilder::cuboid(HALF_LENGTH as f32, HALF_WIDTH as f32, (top - bottom) / 2.0)
                .translation(Vector::new(0.0, 0.0, (top + bottom) / 2.0))
                .density(0.0)
                .sensor(true)
                .collision_groups(car_groups)
                .active_collision_types(ActiveCollisionTypes::all())
                .active_events(ActiveEvents::COLLISION_EVENTS)
                .user_data(u128::MAX)
                .build(),
            body,
            &mut pw.bodies,
        );
        let mut vehicle = DynamicRayCastVehicleController::new(body);
        vehicle.index_up_axis = 2;
        vehicle.index_forward_axis = 0;
        let tuning = WheelTuning {
            suspension_stiffness: SUSPENSION_K,
            suspension_compression: SUSPENSION_DAMP,
            suspension_damping: SUSPENSION_DAMP,
            max_suspension_travel: 0.25,
            side_friction_stiffness: 1.0,
            friction_slip: 1.2,
            max_suspension_force: 30_000.0,
        };
        let half_base = (WHEELBASE / 2.0) as f32;
        for (x, y) in [
            (half_base, HALF_TRACK),
            (half_base, -HALF_TRACK),
            (-half_base, HALF_TRACK),
            (-half_base, -HALF_TRACK),
        ] {
            vehicle.add_wheel(
                Vector::new(x, y, 0.0),
                -Vector::Z,
                // Axle such that up x axle is forward (+x).
                -Vector::Y,
                SUSPENSION_REST,
                WHEEL_RADIUS,
                &tuning,
            );
        }
        let (tx, rx) = channel();
        let (ftx, _) = channel();
        let (stx, _) = channel();
        let mut p = Physics {
            world: pw,
            vehicle,
            body,
            sensor,
            events: ChannelEventCollector::new(tx, ftx, stx),
            rx,
            kinds,
            touching: Vec::new(),
        };
        // Builds the query tree over the static scene; contacts present at creation are not
        // new collisions.
        p.world.detect_collisions(&(), &p.events);
        p.started();
        p
    }

    fn started(&mut self) -> Vec<ColliderKind> {
        let mut out = Vec::new();
        while let Ok(ev) = self.rx.try_recv() {
            let (h1, h2) = (ev.collider1(), ev.collider2());
            if h1 != self.sensor && h2 != self.sensor {
                continue;
            }
            let other = if h1 == self.sensor { h2 } else { h1 };
            if ev.started() {
                if !self.touching.contains(&other) {
                    self.touching.push(other);
                }
                if let Some(c) = self.world.colliders.get(other) {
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

    /// Advances the car by `dt` under steering command `steer` in [-1, 1] and reports its contacts.
    pub fn step(&mut self, car: &mut Car, steer: f64, dt: f64) -> Contacts {
        let (delta, force) = car.actuate(steer, dt);
        let wheels = self.vehicle.wheels_mut();
        for (i, w) in wheels.iter_mut().enumerate() {
            if i < 2 {
                w.steering = delta as f32;
            }
            // Rear-wheel drive; all four wheels brake.
            w.engine_force = if i >= 2 && force > 0.0 {
                force as f32 / 2.0
            } else if force < 0.0 {
                force as f32 / 4.0
            } else {
                0.0
            };
        }
        self.world.integration_parameters.dt = dt as f32;
        if let Some(b) = self.world.bodies.get_mut(self.body) {
            let v = b.linvel();
            let speed = v.length() as f64;
            b.reset_forces(false);
            if speed > 1e-3 {
                let f = MASS as f64 * (ROLL + DRAG * speed * speed);
                b.add_force(-v * (f / speed) as f32, false);
            }
        }
        let pw = &mut self.world;
        self.vehicle.update_vehicle(
            dt as f32,
            pw.broad_phase.as_query_pipeline_mut(
                pw.narrow_phase.query_dispatcher(),
                &mut pw.bodies,
                &mut pw.colliders,
                QueryFilter::exclude_dynamic().exclude_sensors(),
            ),
        );
        self.world.step_with_events(&(), &self.events);
        self.read_back(car);
        let started = self.started();
        Contacts {
            started,
            touching: !self.touching.is_empty(),
        }
    }

    /// Copies the rigid body's planar state into `car`.
    fn read_back(&self, car: &mut Car) {
        let Some(b) = self.world.bodies.get(self.body) else {
            return;
        };
        let pos = b.position();
        let fwd = pos.rotation * Vector::X;
        let yaw = (fwd.y as f64).atan2(fwd.x as f64);
        let (s, c) = yaw.sin_cos();
        let t = pos.translation;
        car.x = t.x as f64 - REAR_TO_CENTRE * c;
        car.y = t.y as f64 - REAR_TO_CENTRE * s;
        car.yaw = yaw;
        car.v = b.linvel().dot(fwd) as f64;
        car.yaw_rate = b.angvel().z as f64;
    }

    /// Teleports the car (after an intervention) to `pose` at `speed`, wheels straight; contacts
    /// at the new place are not reported as new.
    pub fn teleport(&mut self, car: &mut Car, pose: &Pose, speed: f64) {
        *car = Car::at(pose, speed);
        let (s, c) = pose.yaw.sin_cos();
        if let Some(b) = self.world.bodies.get_mut(self.body) {
            b.set_position(body_pose(pose), true);
            b.set_linvel(
                Vector::new((speed * c) as f32, (speed * s) as f32, 0.0),
                true,
            );
            b.set_angvel(Vector::ZERO, true);
        }
        for w in self.vehicle.wheels_mut() {
            w.steering = 0.0;
            w.engine_force = 0.0;
        }
        self.world.detect_collisions(&(), &self.events);
        let _ = self.started();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::style::Style;
    use crate::world::WorldSpec;

    fn origin() -> Pose {
        Pose {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            yaw: 0.0,
        }
    }

    fn town() -> World {
        World::generate(&WorldSpec::new(Style::Town, 2)).unwrap()
    }

    #[test]
    fn speed_controller_holds_six_metres_per_second() {
        // Far outside the scene: only the ground is there.
        let world = town();
        let start = Pose {
            x: world.bounds[2] + 50.0,
            y: world.bounds[1] - 50.0,
            ..origin()
        };
        let mut phys = Physics::new(&world, &start, 0.0);
        let mut car = Car::at(&start, 0.0);
        for _ in 0..1500 {
            phys.step(&mut car, 0.0, 0.02);
        }
        assert!((car.v - TARGET_SPEED).abs() < 0.05, "{}", car.v);
        assert!((car.y - start.y).abs() < 1e-3, "{}", car.y);
        assert!(car.yaw.abs() < 1e-3);
    }

    #[test]
    fn steady_steering_turns_on_the_bicycle_radius() {
        let world = town();
        let start = Pose {
            x: world.bounds[2] + 80.0,
            y: world.bounds[1] - 80.0,
            ..origin()
        };
        let mut phys = Physics::new(&world, &start, TARGET_SPEED);
        let mut car = Car::at(&start, TARGET_SPEED);
        for _ in 0..500 {
            phys.step(&mut car, 0.2, 0.02);
        }
        // Left turn for positive steering, close to the kinematic radius at this lateral
        // acceleration (about 1.9 m/s^2).
        assert!(car.yaw_rate > 0.0);
        let r = car.v / car.yaw_rate;
        let r0 = WHEELBASE / (0.2 * MAX_STEER_RAD).tan();
        assert!((r - r0).abs() / r0 < 0.1, "{r} vs {r0}");
    }

    #[test]
    fn driving_into_an_obstacle_is_a_collision_event() {
        let world = town();
        let o = &world.obstacles()[0];
        let start = world.pose_at(o.s - 15.0, o.lateral);
        let mut phys = Physics::new(&world, &start, TARGET_SPEED);
        let mut car = Car::at(&start, TARGET_SPEED);
        let mut hit = None;
        for _ in 0..400 {
            let c = phys.step(&mut car, 0.0, 0.02);
            if let Some(k) = c.started.first() {
                hit = Some(*k);
                break;
            }
        }
        assert_eq!(hit, Some(ColliderKind::Obstacle(o.index)));
    }

    #[test]
    fn the_solid_body_is_stopped_by_an_obstacle() {
        // Hold straight at the obstacle: the solid body must not pass through it.
        let world = town();
        let o = &world.obstacles()[0];
        let start = world.pose_at(o.s - 15.0, o.lateral);
        let mut phys = Physics::new(&world, &start, TARGET_SPEED);
        let mut car = Car::at(&start, TARGET_SPEED);
        for _ in 0..600 {
            phys.step(&mut car, 0.0, 0.02);
        }
        let p = world.route.project(car.pose().x, car.pose().y);
        assert!(p.s < o.s, "passed through the obstacle: {} >= {}", p.s, o.s);
    }

    #[test]
    fn steering_into_the_kerb_is_a_collision_event() {
        let world = World::generate(&WorldSpec::new(Style::Suburb, 4)).unwrap();
        let start = world.pose_at(1.0, world.ego_lane_offset());
        let mut phys = Physics::new(&world, &start, TARGET_SPEED);
        let mut car = Car::at(&start, TARGET_SPEED);
        let mut kerb = false;
        for _ in 0..300 {
            if phys
                .step(&mut car, -0.3, 0.02)
                .started
                .contains(&ColliderKind::Kerb)
            {
                kerb = true;
                break;
            }
        }
        assert!(kerb);
    }

    #[test]
    fn teleport_places_the_car_and_drops_old_contacts() {
        let world = town();
        let o = &world.obstacles()[0];
        let start = world.pose_at(o.s - 15.0, o.lateral);
        let mut phys = Physics::new(&world, &start, TARGET_SPEED);
        let mut car = Car::at(&start, TARGET_SPEED);
        for _ in 0..400 {
            if !phys.step(&mut car, 0.0, 0.02).started.is_empty() {
                break;
            }
        }
        let next = world.pose_at(o.s + 20.0, world.ego_lane_offset());
        phys.teleport(&mut car, &next, TARGET_SPEED);
        let c = phys.step(&mut car, 0.0, 0.02);
        assert!(c.started.is_empty() && !c.touching, "{c:?}");
        let p = car.pose();
        assert!((p.x - next.x).hypot(p.y - next.y) < 0.3);
        assert!((car.v - TARGET_SPEED).abs() < 0.2, "{}", car.v);
    }
}
