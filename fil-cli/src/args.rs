//! Small argument parsers shared by several subcommands.

use anyhow::{bail, Context, Result};
use fil_formats::Sensor;

/// Parses an image size written `HxW`, e.g. `66x200`.
pub fn parse_size(s: &str) -> Result<(u32, u32)> {
    let (h, w) = s
        .split_once(['x', 'X'])
        .with_context(|| format!("size `{s}` is not of the form HxW (e.g. 66x200)"))?;
    let h: u32 = h
        .trim()
        .parse()
        .with_context(|| format!("height in `{s}` is not a number"))?;
    let w: u32 = w
        .trim()
        .parse()
        .with_context(|| format!("width in `{s}` is not a number"))?;
    if h < 32 || w < 64 {
        bail!("size `{s}` is too small: the smallest supported image is 32x64");
    }
    Ok((h, w))
}

/// Parses a comma-separated list with `parse` for each item, rejecting empty lists and duplicates.
pub fn parse_list<T: PartialEq>(
    s: &str,
    what: &str,
    parse: impl Fn(&str) -> Result<T>,
) -> Result<Vec<T>> {
    let mut out = Vec::new();
    for item in s.split(',').map(str::trim).filter(|i| !i.is_empty()) {
        let v = parse(item)?;
        if out.contains(&v) {
            bail!("{what} `{item}` is listed twice in `{s}`");
        }
        out.push(v);
    }
    if out.is_empty() {
        bail!("no {what} given in `{s}`");
    }
    Ok(out)
}

/// Parses a byte size: a number with an optional unit, `K`/`M`/`G`/`T` (powers of 1024; `KiB`,
/// `MB`, `GiB`... read the same) or none for bytes, e.g. `512M`, `1.5G`, `2000000`.
pub fn parse_bytes(s: &str) -> Result<u64> {
    let t = s.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let v: f64 = num
        .parse()
        .with_context(|| format!("size `{s}` does not start with a number (e.g. 512M, 2G)"))?;
    let unit = unit.trim().to_ascii_uppercase();
    let unit = unit.trim_end_matches('B').trim_end_matches('I');
    let scale: f64 = match unit {
        "" => 1.0,
        "K" => 1024.0,
        "M" => 1024.0 * 1024.0,
        "G" => 1024.0 * 1024.0 * 1024.0,
        "T" => 1024.0 * 1024.0 * 1024.0 * 1024.0,
        _ => bail!("size `{s}`: unknown unit (use K, M, G or T)"),
    };
    let bytes = v * scale;
    if !(bytes.is_finite() && bytes >= 1.0 && bytes < u64::MAX as f64) {
        bail!("size `{s}` must be at least one byte");
    }
    Ok(bytes as u64)
}

/// A byte count for messages: `1.5 GiB`, `512.0 MiB`, `900 B`.
pub fn show_bytes(b: u64) -> String {
    const UNITS: [&str; 4] = ["KiB", "MiB", "GiB", "TiB"];
    if b < 1024 {
        return format!("{b} B");
    }
    let mut v = b as f64 / 1024.0;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    format!("{v:.1} {}", UNITS[u])
}

/// Parses a comma-separated list of sensors (`rgb,depth,semantic`).
pub fn parse_sensors(s: &str) -> Result<Vec<Sensor>> {
    parse_list(s, "sensor", |i| {
        i.parse::<Sensor>().map_err(|e| anyhow::anyhow!("{e}"))
    })
}

/// Maps a dataset sensor onto the simulator's modality.
pub fn modality(s: Sensor) -> fil_sim::Modality {
    match s {
        Sensor::Rgb => fil_sim::Modality::Rgb,
        Sensor::Depth => fil_sim::Modality::Depth,
        Sensor::Semantic => fil_sim::Modality::Semantic,
    }
}

/// Takes the raw bytes of `sensor` out of a rendered frame, in the dataset's byte layout
/// (rgb8 HxWx3, depth f32 little-endian HxW, semantic u8 HxW).
pub fn frame_bytes(frame: &fil_sim::SensorFrame, sensor: Sensor) -> Option<Vec<u8>> {
    match sensor {
        Sensor::Rgb => frame.rgb.clone(),
        Sensor::Semantic => frame.semantic.clone(),
        Sensor::Depth => frame
            .depth
            .as_ref()
            .map(|d| d.iter().flat_map(|v| v.to_le_bytes()).collect()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_and_reject() {
        assert_eq!(parse_size("66x200").unwrap(), (66, 200));
        assert!(parse_size("66").is_err());
        assert!(parse_size("16x16").is_err());
        assert!(parse_size("ax200").is_err());
    }

    #[test]
    fn byte_sizes_parse_and_reject() {
        assert_eq!(parse_bytes("2000").unwrap(), 2000);
        assert_eq!(parse_bytes("512M").unwrap(), 512 << 20);
        assert_eq!(parse_bytes("1.5G").unwrap(), 3 << 29);
        assert_eq!(parse_bytes("2GiB").unwrap(), 2 << 30);
        assert_eq!(parse_bytes("64 kb").unwrap(), 64 << 10);
        for bad in ["", "M", "0", "-1G", "2X", "1e9", "NaNG"] {
            assert!(parse_bytes(bad).is_err(), "{bad}");
        }
        assert_eq!(show_bytes(900), "900 B");
        assert_eq!(show_bytes(3 << 29), "1.5 GiB");
    }

    #[test]
    fn sensor_lists_reject_duplicates() {
        assert_eq!(
            parse_sensors("rgb,depth").unwrap(),
            vec![Sensor::Rgb, Sensor::Depth]
        );
        assert!(parse_sensors("rgb,rgb").is_err());
        assert!(parse_sensors("").is_err());
        assert!(parse_sensors("lidar").is_err());
    }
}
