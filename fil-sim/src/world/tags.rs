//! CARLA semantic tag ids (0.9.14+ numbering) that the world's primitives carry and the renderer's
//! semantic images hold; their names and colours are `CARLA_TAGS` in the sensing floor's palette.

/// Unlabeled.
pub const UNLABELED: u8 = 0;
/// Road surface.
pub const ROAD: u8 = 1;
/// Sidewalk (and kerb).
pub const SIDEWALK: u8 = 2;
/// Building.
pub const BUILDING: u8 = 3;
/// Wall.
pub const WALL: u8 = 4;
/// Fence.
pub const FENCE: u8 = 5;
/// Pole (street lamps).
pub const POLE: u8 = 6;
/// Traffic sign.
pub const TRAFFIC_SIGN: u8 = 8;
/// Vegetation (trees, hedges).
pub const VEGETATION: u8 = 9;
/// Terrain (grass, soil).
pub const TERRAIN: u8 = 10;
/// Sky.
pub const SKY: u8 = 11;
/// Pedestrian.
pub const PEDESTRIAN: u8 = 12;
/// Car.
pub const CAR: u8 = 14;
/// Static props (cones, barriers).
pub const STATIC: u8 = 20;
/// Road markings.
pub const ROAD_LINE: u8 = 24;
