//! Writes sample frames of every style as PNG files for a visual check:
//! `cargo run -p fil-sim --example dump_frames -- OUT_DIR [HEIGHT WIDTH]`.

use fil_sim::{contact_sheet, CameraConfig, Degradation, Style, Weather, WeatherKind, WorldSpec};
use std::fs::File;
use std::io::BufWriter;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let out = args.get(1).cloned().unwrap_or_else(|| "frames".to_string());
    let h: u32 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(66);
    let w: u32 = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(200);
    std::fs::create_dir_all(&out)?;
    let cam = CameraConfig::new(h, w)?;
    let weathers: Vec<Weather> = WeatherKind::ALL.iter().map(|k| Weather::new(*k)).collect();
    for style in Style::ALL {
        let (sw, sh, px) = contact_sheet(
            &[WorldSpec::new(style, 1)],
            &weathers,
            cam,
            Degradation::SensorPlausible,
        )?;
        let path = format!("{out}/{style}.png");
        let mut enc = png::Encoder::new(BufWriter::new(File::create(&path)?), sw, sh);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header()?.write_image_data(&px)?;
        println!("{path}");
    }
    Ok(())
}
