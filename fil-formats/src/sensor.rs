//! The camera sensors and their image byte layouts, and the challenge kinds labels name:
//! [`fil_sensor`]'s, re-exported.

pub use fil_sensor::{ChallengeKind, ParseSensorError, Sensor};
