//! Byte sizes as users write them (`512M`, `2G`) and as messages show them (`1.5 GiB`).

use crate::bail;
use crate::error::{Context, Result};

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

#[cfg(test)]
mod tests {
    use super::*;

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
}
