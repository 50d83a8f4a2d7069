//! The three sensor modalities of the central camera.

use crate::error::SimError;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// One sensor image kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Modality {
    /// RGB8, H x W x 3.
    Rgb,
    /// Planar metric depth, f32 metres, H x W.
    Depth,
    /// CARLA semantic tags, u8, H x W.
    Semantic,
}

impl Modality {
    /// All modalities in a fixed order.
    pub const ALL: [Modality; 3] = [Modality::Rgb, Modality::Depth, Modality::Semantic];

    /// The lowercase name.
    pub fn name(self) -> &'static str {
        match self {
            Modality::Rgb => "rgb",
            Modality::Depth => "depth",
            Modality::Semantic => "semantic",
        }
    }
}

impl fmt::Display for Modality {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Modality {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        let t = s.trim().to_ascii_lowercase();
        Modality::ALL
            .into_iter()
            .find(|m| m.name() == t)
            .ok_or_else(|| SimError::Parse {
                what: "modality",
                value: s.to_string(),
                choices: "rgb, depth, semantic".to_string(),
            })
    }
}
