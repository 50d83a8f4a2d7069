//! The sensing floor: what the car's one central camera sees of a world. [`camera`] (optics and
//! frames), [`render`] (the ray caster: RGB, planar depth, CARLA semantic tags of one moment),
//! [`weather`] (five kinds and how they degrade each sensor), [`palette`] (colour maps for viewing)
//! and the sensors of `fil_sensor` (which of the three images). It reads the world floor (`crate::world`) only,
//! and knows nothing of driving.

pub(crate) mod camera;
pub(crate) mod palette;
pub(crate) mod render;
pub(crate) mod weather;
