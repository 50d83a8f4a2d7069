//! The camera sensors and their image byte layouts: [`fil_sensor`]'s, re-exported.

pub use fil_sensor::{ParseSensorError, Sensor};
