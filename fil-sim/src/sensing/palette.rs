//! Colour maps for viewing: CARLA's semantic tags (0.9.14+ numbering, CityScapes-aligned; the ids
//! the world's primitives carry are [`crate::world::tags`]) with their colours, and a depth colour map.

use super::camera::DEPTH_FAR_M;

/// CARLA's tags 0..=28 with their CityScapes colours.
pub const CARLA_TAGS: [(u8, &str, [u8; 3]); 29] = [
    (0, "unlabeled", [0, 0, 0]),
    (1, "road", [128, 64, 128]),
    (2, "sidewalk", [244, 35, 232]),
    (3, "building", [70, 70, 70]),
    (4, "wall", [102, 102, 156]),
    (5, "fence", [190, 153, 153]),
    (6, "pole", [153, 153, 153]),
    (7, "traffic light", [250, 170, 30]),
    (8, "traffic sign", [220, 220, 0]),
    (9, "vegetation", [107, 142, 35]),
    (10, "terrain", [152, 251, 152]),
    (11, "sky", [70, 130, 180]),
    (12, "pedestrian", [220, 20, 60]),
    (13, "rider", [255, 0, 0]),
    (14, "car", [0, 0, 142]),
    (15, "truck", [0, 0, 70]),
    (16, "bus", [0, 60, 100]),
    (17, "train", [0, 80, 100]),
    (18, "motorcycle", [0, 0, 230]),
    (19, "bicycle", [119, 11, 32]),
    (20, "static", [110, 190, 160]),
    (21, "dynamic", [170, 120, 50]),
    (22, "other", [55, 90, 80]),
    (23, "water", [45, 60, 150]),
    (24, "road line", [157, 234, 50]),
    (25, "ground", [81, 0, 81]),
    (26, "bridge", [150, 100, 100]),
    (27, "rail track", [230, 150, 140]),
    (28, "guard rail", [180, 165, 180]),
];

/// The CityScapes colour of a CARLA tag (black for unknown ids).
pub fn semantic_palette(tag: u8) -> [u8; 3] {
    CARLA_TAGS
        .get(tag as usize)
        .map(|t| t.2)
        .unwrap_or([0, 0, 0])
}

/// Maps planar depth (metres) to a colour for viewing: near = bright yellow, far = dark blue,
/// no return (the far plane) = black.
pub fn depth_colour(d: f32) -> [u8; 3] {
    if !d.is_finite() || d <= 0.0 || d >= DEPTH_FAR_M {
        return [0, 0, 0];
    }
    let t = (d.max(1.0).ln() / DEPTH_FAR_M.ln()).clamp(0.0, 1.0);
    let r = 255.0 * (1.0 - t).powf(0.8);
    let g = 255.0
        * (1.0 - (2.0 * t - 1.0).abs())
            .max(0.0)
            .max(1.0 - t * 1.2)
            .min(1.0);
    let b = 60.0 + 160.0 * t.powf(0.7);
    [r as u8, g as u8, b as u8]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::tags;

    #[test]
    fn table_is_indexed_by_tag() {
        for (i, t) in CARLA_TAGS.iter().enumerate() {
            assert_eq!(t.0 as usize, i);
        }
        assert_eq!(semantic_palette(tags::ROAD), [128, 64, 128]);
        assert_eq!(semantic_palette(tags::ROAD_LINE), [157, 234, 50]);
        assert_eq!(semantic_palette(200), [0, 0, 0]);
    }
}
