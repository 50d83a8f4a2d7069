//! The driving floor: a car in a world, who steers it and how it is scored. In dependency order:
//! [`physics`] (the rapier car and its collisions), [`judge`] (the challenge rules, against the
//! expert's times it is handed), [`expert`] (the expert's steering, its avoidance planning and the
//! measurement of its times), [`drive`] (closed-loop drives around a `Driver`) and [`record`]
//! (expert recordings with noise injection, and the DAgger mix). It reads the world floor
//! (`crate::world`) and renders through the sensing floor (`crate::sensing`).

pub(crate) mod drive;
pub(crate) mod expert;
pub(crate) mod judge;
pub(crate) mod physics;
pub(crate) mod record;
