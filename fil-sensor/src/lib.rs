//! The three camera sensors and their image byte layouts: the one sensor type of the toolkit,
//! which the simulator renders (`fil-sim`), the artifacts store (`fil-formats`) and the networks
//! read (`fil-train`). It depends on no other `fil-*` crate, so both the simulator and the formats
//! can share it without depending on each other.

mod challenge;

pub use challenge::ChallengeKind;

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// A camera sensor. Each has a fixed image byte layout, shared by MCAP camera channels and
/// Parquet image columns:
///
/// - [`Sensor::Rgb`]: `H x W x 3` `u8`, row-major, channels R, G, B (Foxglove `rgb8`).
/// - [`Sensor::Depth`]: `H x W` `f32` little-endian, metres along the optical axis (planar depth,
///   Foxglove `32FC1`). No return is stored as `+inf` or as the renderer's far plane.
/// - [`Sensor::Semantic`]: `H x W` `u8` CARLA semantic tag ids (Foxglove `mono8`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Sensor {
    /// Colour camera.
    Rgb,
    /// Depth camera.
    Depth,
    /// Semantic segmentation camera.
    Semantic,
}

impl Sensor {
    /// Every sensor, in canonical order.
    pub const ALL: [Sensor; 3] = [Sensor::Rgb, Sensor::Depth, Sensor::Semantic];

    /// Short lower-case name: `"rgb"`, `"depth"` or `"semantic"`.
    pub fn name(self) -> &'static str {
        match self {
            Sensor::Rgb => "rgb",
            Sensor::Depth => "depth",
            Sensor::Semantic => "semantic",
        }
    }

    /// Parquet image column name, e.g. `"observation.images.rgb"`.
    pub fn column(self) -> &'static str {
        match self {
            Sensor::Rgb => "observation.images.rgb",
            Sensor::Depth => "observation.images.depth",
            Sensor::Semantic => "observation.images.semantic",
        }
    }

    /// MCAP topic of the camera channel, e.g. `"/camera/rgb"`.
    pub fn topic(self) -> &'static str {
        match self {
            Sensor::Rgb => "/camera/rgb",
            Sensor::Depth => "/camera/depth",
            Sensor::Semantic => "/camera/semantic",
        }
    }

    /// Channels per pixel: 3, 1, 1.
    pub fn channels(self) -> usize {
        match self {
            Sensor::Rgb => 3,
            Sensor::Depth | Sensor::Semantic => 1,
        }
    }

    /// Element type: `"u8"`, `"f32"`, `"u8"`.
    pub fn dtype(self) -> &'static str {
        match self {
            Sensor::Rgb | Sensor::Semantic => "u8",
            Sensor::Depth => "f32",
        }
    }

    /// Bytes per pixel: 3, 4, 1.
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            Sensor::Rgb => 3,
            Sensor::Depth => 4,
            Sensor::Semantic => 1,
        }
    }

    /// Foxglove `RawImage` encoding: `"rgb8"`, `"32FC1"`, `"mono8"`.
    pub fn encoding(self) -> &'static str {
        match self {
            Sensor::Rgb => "rgb8",
            Sensor::Depth => "32FC1",
            Sensor::Semantic => "mono8",
        }
    }
}

impl fmt::Display for Sensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Error parsing a [`Sensor`] name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown sensor {0:?} (expected one of: rgb, depth, semantic)")]
pub struct ParseSensorError(pub String);

impl FromStr for Sensor {
    type Err = ParseSensorError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "rgb" => Ok(Sensor::Rgb),
            "depth" => Ok(Sensor::Depth),
            "semantic" => Ok(Sensor::Semantic),
            other => Err(ParseSensorError(other.to_string())),
        }
    }
}

#[cfg(test)]
mod tests {
    // The serde names are what every artifact stores.
    use super::*;

    #[test]
    fn names_round_trip() {
        for s in Sensor::ALL {
            assert_eq!(s.name().parse::<Sensor>().unwrap(), s);
            assert_eq!(s.to_string(), s.name());
            assert_eq!(s.column(), format!("observation.images.{}", s.name()));
            assert_eq!(
                serde_json::to_string(&s).unwrap(),
                format!("\"{}\"", s.name())
            );
        }
    }

    #[test]
    fn bad_name_lists_choices() {
        let e = "lidar".parse::<Sensor>().unwrap_err();
        assert!(e.to_string().contains("rgb, depth, semantic"));
    }
}
