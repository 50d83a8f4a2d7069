//! Contact sheets: sample frames of several worlds and weathers in one RGB picture.

use crate::error::SimError;
use crate::sensing::camera::CameraConfig;
use crate::sensing::palette::{depth_colour, semantic_palette};
use crate::sensing::render::Renderer;
use crate::sensing::weather::{Degradation, Weather};
use crate::world::{World, WorldSpec};
use fil_sensor::Sensor;

const PAD: u32 = 2;

/// One picture of a contact sheet's grid: RGB8, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Tile {
    /// Height in pixels.
    pub height: u32,
    /// Width in pixels.
    pub width: u32,
    /// RGB8 pixels, row-major (`height * width * 3` bytes).
    pub rgb: Vec<u8>,
}

impl Tile {
    /// Colour-mapped depth (metres; [`depth_colour`], black for no return).
    pub fn depth(height: u32, width: u32, depth: &[f32]) -> Tile {
        let rgb = depth.iter().flat_map(|d| depth_colour(*d)).collect();
        Tile { height, width, rgb }
    }

    /// Semantic tags in the CityScapes palette ([`semantic_palette`]).
    pub fn semantic(height: u32, width: u32, tags: &[u8]) -> Tile {
        let rgb = tags.iter().flat_map(|t| semantic_palette(*t)).collect();
        Tile { height, width, rgb }
    }

    /// The raw bytes of one `sensor` image (its byte layout, see [`Sensor`]) coloured for
    /// viewing: RGB as it is, depth and semantic as [`Tile::depth`] and [`Tile::semantic`].
    pub fn of_sensor(sensor: Sensor, height: u32, width: u32, raw: &[u8]) -> Tile {
        let px = height as usize * width as usize;
        match sensor {
            Sensor::Rgb => Tile {
                height,
                width,
                rgb: raw[..px * 3].to_vec(),
            },
            Sensor::Semantic => Tile::semantic(height, width, &raw[..px]),
            Sensor::Depth => {
                let depth: Vec<f32> = raw[..px * 4]
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect();
                Tile::depth(height, width, &depth)
            }
        }
    }
}

/// Lays out `rows` of tiles in a grid of cells as large as the largest tile, `gap` pixels
/// between and around them, on a `background` grey. Returns (width, height, RGB8 row-major).
pub fn grid(rows: &[Vec<Tile>], gap: u32, background: u8) -> (u32, u32, Vec<u8>) {
    let cols = rows.iter().map(Vec::len).max().unwrap_or(0) as u32;
    let th = rows.iter().flatten().map(|t| t.height).max().unwrap_or(1);
    let tw = rows.iter().flatten().map(|t| t.width).max().unwrap_or(1);
    let width = cols.max(1) * (tw + gap) + gap;
    let height = (rows.len() as u32).max(1) * (th + gap) + gap;
    let mut img = vec![background; (width * height * 3) as usize];
    for (r, row) in rows.iter().enumerate() {
        for (c, t) in row.iter().enumerate() {
            let ox = gap + c as u32 * (tw + gap);
            let oy = gap + r as u32 * (th + gap);
            for y in 0..t.height {
                let src = &t.rgb[(y * t.width * 3) as usize..((y + 1) * t.width * 3) as usize];
                let dst = (((oy + y) * width + ox) * 3) as usize;
                img[dst..dst + src.len()].copy_from_slice(src);
            }
        }
    }
    (width, height, img)
}

/// Renders one row per (world, weather) with three columns (RGB, colour-mapped depth, semantic in
/// the CityScapes palette), each seen from the ego lane 14 m before the world's first obstacle.
/// Returns (width, height, RGB8 row-major pixels); the caller encodes it (e.g. as PNG).
pub fn contact_sheet(
    specs: &[WorldSpec],
    weathers: &[Weather],
    camera: CameraConfig,
    degradation: Degradation,
) -> Result<(u32, u32, Vec<u8>), SimError> {
    if specs.is_empty() || weathers.is_empty() {
        return Err(SimError::Config(
            "a contact sheet needs at least one world and one weather".into(),
        ));
    }
    let (cw, ch) = (camera.width, camera.height);
    let all = [Sensor::Rgb, Sensor::Depth, Sensor::Semantic];
    let mut rows = Vec::with_capacity(specs.len() * weathers.len());
    for spec in specs {
        let world = World::generate(spec)?;
        let s = world
            .obstacles()
            .first()
            .map(|o| o.s - 14.0)
            .unwrap_or(5.0)
            .max(0.0);
        let pose = world.pose_at(s, world.ego_lane_offset());
        let mut r = Renderer::new(&world, camera);
        for (wi, w) in weathers.iter().enumerate() {
            let f = r.render(&pose, &all, w, degradation, spec.seed ^ wi as u64);
            let (rgb, depth, sem) = (f.rgb, f.depth, f.semantic);
            let px = cw as usize * ch as usize;
            rows.push(vec![
                Tile {
                    height: ch,
                    width: cw,
                    rgb: rgb.unwrap_or_else(|| vec![0; px * 3]),
                },
                Tile::depth(ch, cw, &depth.unwrap_or_else(|| vec![0.0; px])),
                sem.map_or_else(
                    || Tile {
                        height: ch,
                        width: cw,
                        rgb: vec![0; px * 3],
                    },
                    |v| Tile::semantic(ch, cw, &v),
                ),
            ]);
        }
    }
    Ok(grid(&rows, PAD, 255))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_tiles_use_the_colour_map_and_the_grid_places_tiles() {
        let raw: Vec<u8> = [2.0f32, 80.0, f32::INFINITY]
            .iter()
            .flat_map(|d| d.to_le_bytes())
            .collect();
        let t = Tile::of_sensor(Sensor::Depth, 1, 3, &raw);
        assert_eq!(&t.rgb[0..3], &depth_colour(2.0));
        assert_ne!(&t.rgb[0..3], &t.rgb[3..6]);
        assert_eq!(&t.rgb[6..9], &[0, 0, 0]);
        let sem = Tile::of_sensor(Sensor::Semantic, 1, 1, &[7]);
        assert_eq!(sem.rgb, semantic_palette(7));
        // Two rows of one 1x3 tile and one 1x1 tile: cells of 1x3, a gap of 1 around them.
        let (w, h, img) = grid(&[vec![t.clone(), sem], vec![t]], 1, 9);
        assert_eq!((w, h), (2 * (3 + 1) + 1, 2 * (1 + 1) + 1));
        assert_eq!(img.len(), (w * h * 3) as usize);
        let px = |x: u32, y: u32| &img[((y * w + x) * 3) as usize..((y * w + x) * 3 + 3) as usize];
        assert_eq!(px(0, 0), [9, 9, 9]);
        assert_eq!(px(1, 1), depth_colour(2.0));
        assert_eq!(px(5, 1), semantic_palette(7));
        assert_eq!(px(6, 1), [9, 9, 9]);
        assert_eq!(px(1, 3), depth_colour(2.0));
    }
}
