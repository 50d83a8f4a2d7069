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

mod bench;
mod camera;
mod drive;
mod error;
mod expert;
mod hash;
mod judge;
mod modality;
mod palette;
mod physics;
mod record;
mod render;
mod route;
mod scene;
mod sheet;
mod style;
mod weather;
mod world;

pub use bench::{bench, SimBench};
pub use camera::{CameraConfig, Pose, SensorFrame, DEPTH_FAR_M};
pub use drive::{drive, DriveConfig, DriveReport, DriveState, Driver, ExpertDriver};
pub use error::SimError;
pub use expert::measure_expert_times;
pub use judge::{ChallengeOutcome, ExpertTimes};
pub use modality::Modality;
pub use palette::{depth_colour, semantic_palette, tags, CARLA_TAGS};
pub use physics::{CarState, CONTROL_DT, MAX_STEER_RAD, TARGET_SPEED};
pub use record::{record, Learner, NoiseShape, RecordConfig, RecordSummary, RecordedStep};
pub use render::{noise_key, Renderer};
pub use sheet::contact_sheet;
pub use style::Style;
pub use weather::{Degradation, Weather, WeatherKind};
pub use world::{Challenge, ChallengeKind, Obstacle, ObstacleKind, World, WorldSpec, LANE_WIDTH};
