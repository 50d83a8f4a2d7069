//! `fil-sim`: the embedded driving simulator of the FIL toolkit.
//!
//! A small, fast, deterministic driving world that stands in for CARLA/AirSim:
//!
//! - [`World`]: a procedural, seeded closed route (straights, corners and curves, two 3.5 m lanes,
//!   kerbs/sidewalks) with buildings and vegetation per [`Style`], static obstacles in the ego lane and
//!   [`Challenge`] annotations along the route's arc length.
//! - Physics: a rapier3d rigid-body car on rapier's ray-cast vehicle controller (four suspended
//!   wheels, rear drive, a PI speed controller at about 6 m/s, steering `[-1, 1]` = ±0.69 rad);
//!   collisions with obstacles, buildings and kerbs come from rapier's collision events.
//! - [`Renderer`]: one central forward camera, one ray per pixel, giving RGB, planar depth and CARLA
//!   semantic tags of the same moment, with five [`WeatherKind`]s and two [`Degradation`] modes.
//! - The expert, [`record`], the closed-loop [`drive`] (one car; [`DriveState`] steps many in
//!   lockstep) with its judge, [`bench`] and [`contact_sheet`].
//!
//! The code stands in three floors, each using only those below it (and the ground, `error` and
//! `hash`): `world` (generation, types, queries; no sensing, no driving), `sensing` (camera,
//! renderer, weather, palettes; reads the world) and `driving` (physics, judge, expert, drive,
//! record; reads the world, renders through sensing). `bench` and `sheet` sit on top. The public
//! names are re-exported here.

// The ground: what every floor uses.
mod error;
mod hash;

// Three floors, each using only those below it: the world, what a camera senses of it, and
// driving in it.
mod world;

mod sensing;

mod driving;

// Tools over all three floors.
mod bench;
mod sheet;

pub use bench::{bench, render_rate_frame_parallel, SimBench};
pub use driving::drive::{drive, DriveConfig, DriveReport, DriveState, Driver, ExpertDriver};
pub use driving::expert::measure_expert_times;
pub use driving::judge::{ChallengeOutcome, ExpertTimes};
pub use driving::physics::{CarState, CONTROL_DT, MAX_STEER_RAD, TARGET_SPEED};
pub use driving::record::{record, Learner, NoiseShape, RecordConfig, RecordSummary, RecordedStep};
pub use error::SimError;
pub use fil_sensor::Sensor;
pub use sensing::camera::{CameraConfig, SensorFrame, DEPTH_FAR_M};
pub use sensing::palette::{depth_colour, semantic_palette, CARLA_TAGS};
pub use sensing::render::{noise_key, Renderer};
pub use sensing::weather::{Degradation, Weather, WeatherKind};
pub use sheet::{contact_sheet, grid, Tile};
pub use world::style::Style;
pub use world::{
    tags, Challenge, ChallengeKind, Obstacle, ObstacleKind, Pose, World, WorldSpec, LANE_WIDTH,
};
