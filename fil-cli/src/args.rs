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

/// Parses a comma-separated list of sensors (`rgb,depth,semantic`).
pub fn parse_sensors(s: &str) -> Result<Vec<Sensor>> {
    parse_list(s, "sensor", |i| {
        i.parse::<Sensor>().map_err(|e| anyhow::anyhow!("{e}"))
    })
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
