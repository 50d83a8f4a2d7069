//! PNG contact sheets: sample frames laid out in a grid by fil-sim's sheet builder, each sensor
//! coloured for viewing ([`fil_sim::Tile::of_sensor`], the colours of `fil preview`'s sheet).

use anyhow::{Context, Result};
pub use fil_sim::Tile;
use std::path::Path;

/// Picks up to `n` items spread evenly over `items`.
pub fn pick_evenly<T>(items: &[T], n: usize) -> Vec<&T> {
    if items.is_empty() || n == 0 {
        return Vec::new();
    }
    let n = n.min(items.len());
    (0..n).map(|i| &items[i * items.len() / n]).collect()
}

/// Writes tiles as a PNG grid (rows of equally sized tiles; [`fil_sim::grid`]), with a 2-pixel
/// gap on dark grey.
pub fn write_sheet(path: &Path, rows: &[Vec<Tile>]) -> Result<()> {
    let (width, height, img) = fil_sim::grid(rows, 2, 40);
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
}
