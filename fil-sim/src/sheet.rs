//! Contact sheets: sample frames of several worlds and weathers in one RGB picture.

use crate::error::SimError;
use crate::sensing::camera::{CameraConfig, DEPTH_FAR_M};
use crate::sensing::palette::{depth_colour, semantic_palette};
use crate::sensing::render::Renderer;
use crate::sensing::weather::{Degradation, Weather};
use crate::world::{World, WorldSpec};
use fil_sensor::Sensor;

const PAD: usize = 2;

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
    let (cw, ch) = (camera.width as usize, camera.height as usize);
    let rows = specs.len() * weathers.len();
    let width = PAD + 3 * (cw + PAD);
    let height = PAD + rows * (ch + PAD);
    let mut img = vec![255u8; width * height * 3];
    let all = [Sensor::Rgb, Sensor::Depth, Sensor::Semantic];
    let mut row = 0;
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
            let y0 = PAD + row * (ch + PAD);
            for col in 0..3 {
                let x0 = PAD + col * (cw + PAD);
                for j in 0..ch {
                    for i in 0..cw {
                        let k = j * cw + i;
                        let c = match col {
                            0 => f
                                .rgb
                                .as_ref()
                                .map(|v| [v[k * 3], v[k * 3 + 1], v[k * 3 + 2]]),
                            1 => f
                                .depth
                                .as_ref()
                                .map(|v| depth_colour(v[k].min(DEPTH_FAR_M))),
                            _ => f.semantic.as_ref().map(|v| semantic_palette(v[k])),
                        }
                        .unwrap_or([0, 0, 0]);
                        let o = ((y0 + j) * width + x0 + i) * 3;
                        img[o..o + 3].copy_from_slice(&c);
                    }
                }
            }
            row += 1;
        }
    }
    Ok((width as u32, height as u32, img))
}
