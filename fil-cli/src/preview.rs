//! PNG contact sheets: sample frames laid out in a grid, each sensor coloured for viewing
//! (RGB as is, depth through fil-sim's colour map, semantic ids through CARLA's CityScapes palette:
//! the colours of `fil preview`'s sheet).

use anyhow::{Context, Result};
use fil_formats::Sensor;
use std::path::Path;

/// One RGB picture of a grid cell.
pub struct Tile {
    /// Height in pixels.
    pub height: u32,
    /// Width in pixels.
    pub width: u32,
    /// RGB8 pixels, row-major.
    pub rgb: Vec<u8>,
}

/// Picks up to `n` items spread evenly over `items`.
pub fn pick_evenly<T>(items: &[T], n: usize) -> Vec<&T> {
    if items.is_empty() || n == 0 {
        return Vec::new();
    }
    let n = n.min(items.len());
    (0..n).map(|i| &items[i * items.len() / n]).collect()
}

/// Colours the raw bytes of one sensor image for viewing.
pub fn tile(sensor: Sensor, height: u32, width: u32, raw: &[u8]) -> Tile {
    let px = (height * width) as usize;
    let mut rgb = vec![0u8; px * 3];
    match sensor {
        Sensor::Rgb => rgb.copy_from_slice(&raw[..px * 3]),
        Sensor::Semantic => {
            for (i, tag) in raw.iter().take(px).enumerate() {
                rgb[i * 3..i * 3 + 3].copy_from_slice(&fil_sim::semantic_palette(*tag));
            }
        }
        Sensor::Depth => {
            for i in 0..px {
                let b = [raw[i * 4], raw[i * 4 + 1], raw[i * 4 + 2], raw[i * 4 + 3]];
                let d = f32::from_le_bytes(b);
                rgb[i * 3..i * 3 + 3].copy_from_slice(&fil_sim::depth_colour(d));
            }
        }
    }
    Tile { height, width, rgb }
}

/// Writes tiles as a PNG grid (rows of equally sized tiles), with a 2-pixel gap.
pub fn write_sheet(path: &Path, rows: &[Vec<Tile>]) -> Result<()> {
    let gap = 2u32;
    let cols = rows.iter().map(Vec::len).max().unwrap_or(0) as u32;
    let th = rows.iter().flatten().map(|t| t.height).max().unwrap_or(1);
    let tw = rows.iter().flatten().map(|t| t.width).max().unwrap_or(1);
    let width = cols.max(1) * (tw + gap) + gap;
    let height = (rows.len() as u32).max(1) * (th + gap) + gap;
    let mut img = vec![40u8; (width * height * 3) as usize];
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
    write_png(path, width, height, &img)
}

/// Writes an RGB8 image as PNG, atomically.
pub fn write_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<()> {
    let mut buf = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut buf, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().context("encoding PNG header")?;
        w.write_image_data(rgb).context("encoding PNG data")?;
    }
    fil_formats::atomic::write_bytes_atomic(path, &buf)
        .with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn picks_spread_and_bounded() {
        let v: Vec<u32> = (0..10).collect();
        assert_eq!(pick_evenly(&v, 3), vec![&0, &3, &6]);
        assert_eq!(pick_evenly(&v, 20).len(), 10);
        assert!(pick_evenly::<u32>(&[], 3).is_empty());
    }

    #[test]
    fn depth_tiles_use_the_simulators_colour_map() {
        let raw: Vec<u8> = [2.0f32, 80.0, f32::INFINITY]
            .iter()
            .flat_map(|d| d.to_le_bytes())
            .collect();
        let t = tile(Sensor::Depth, 1, 3, &raw);
        assert_eq!(&t.rgb[0..3], &fil_sim::depth_colour(2.0));
        assert_ne!(&t.rgb[0..3], &t.rgb[3..6]);
        assert_eq!(&t.rgb[6..9], &[0, 0, 0]);
    }
}
