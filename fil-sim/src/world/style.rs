//! World styles and the layout parameters behind each.

use crate::error::SimError;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// The kind of environment a world is generated as.
///
/// `Neighborhood` is the held-out style: use it only for testing and new robots.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Style {
    /// Small town: two to four storey terraces with shops, street lamps, some trees.
    Town,
    /// Suburb: detached houses set back behind lawns, many trees.
    Suburb,
    /// Industrial estate: large warehouses, fences, cones and barriers.
    Industrial,
    /// Countryside: wide curves, no sidewalks, forests and the odd farmhouse.
    Countryside,
    /// Downtown: tall towers on wide sidewalks, tight corners.
    Downtown,
    /// Neighborhood (held out): bungalows, hedges, lawns and big trees.
    Neighborhood,
}

impl Style {
    /// Every style, in a fixed order.
    pub const ALL: [Style; 6] = [
        Style::Town,
        Style::Suburb,
        Style::Industrial,
        Style::Countryside,
        Style::Downtown,
        Style::Neighborhood,
    ];

    /// The lowercase name used on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            Style::Town => "town",
            Style::Suburb => "suburb",
            Style::Industrial => "industrial",
            Style::Countryside => "countryside",
            Style::Downtown => "downtown",
            Style::Neighborhood => "neighborhood",
        }
    }

    pub(crate) fn params(self) -> &'static StyleParams {
        match self {
            Style::Town => &TOWN,
            Style::Suburb => &SUBURB,
            Style::Industrial => &INDUSTRIAL,
            Style::Countryside => &COUNTRYSIDE,
            Style::Downtown => &DOWNTOWN,
            Style::Neighborhood => &NEIGHBORHOOD,
        }
    }
}

impl fmt::Display for Style {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Style {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        let t = s.trim().to_ascii_lowercase();
        Style::ALL
            .into_iter()
            .find(|st| st.name() == t)
            .ok_or_else(|| SimError::Parse {
                what: "style",
                value: s.to_string(),
                choices: Style::ALL.map(|s| s.name()).join(", "),
            })
    }
}

/// Obstacle mix of a style: relative weights of car, pedestrian, cone, barrier.
pub(crate) type ObstacleMix = [f32; 4];

/// Everything that makes one style look and drive differently.
pub(crate) struct StyleParams {
    /// Mean polygon radius of the route loop (m), min and max.
    pub loop_radius: (f64, f64),
    /// Number of route polygon corners, min and max.
    pub corners: (u32, u32),
    /// Fillet radii the corners are rounded with (m).
    pub fillets: &'static [f64],
    /// Sidewalk width (m); 0 = grass verge.
    pub sidewalk: f64,
    /// Obstacles per lap.
    pub obstacles: u32,
    /// Side-street crossings per lap the route goes straight through, min and max (as many as
    /// the straights leave room for).
    pub crossings: (u32, u32),
    pub obstacle_mix: ObstacleMix,
    /// Building footprint along the road, depth and height (m).
    pub bld_width: (f64, f64),
    pub bld_depth: (f64, f64),
    pub bld_height: (f64, f64),
    /// Setback behind the sidewalk (m) and gap between neighbours (m).
    pub bld_setback: (f64, f64),
    pub bld_gap: (f64, f64),
    /// Probability that a frontage slot holds a building.
    pub bld_prob: f64,
    pub facade: &'static [[u8; 3]],
    pub roof: [u8; 3],
    /// Whether facades get windows.
    pub windows: bool,
    /// Tree spacing along the road (m) and probability per slot; crown radius range.
    pub tree_spacing: f64,
    pub tree_prob: f64,
    pub tree_height: (f64, f64),
    pub crown: (f64, f64),
    /// Extra background trees per 100 m of route (forest).
    pub forest: u32,
    /// Street lamp spacing (m); 0 = none.
    pub lamp_spacing: f64,
    /// Fences along the plots (industrial) and hedges (neighborhood).
    pub fence: bool,
    pub hedge: bool,
    pub road: [u8; 3],
    pub centre_line: [u8; 3],
    pub centre_dashed: bool,
    pub edge_lines: bool,
    pub sidewalk_col: [u8; 3],
    pub terrain: [u8; 3],
    pub leaves: [u8; 3],
}

const TOWN: StyleParams = StyleParams {
    loop_radius: (48.0, 62.0),
    corners: (5, 6),
    fillets: &[12.0, 14.0, 20.0, 28.0],
    sidewalk: 2.5,
    obstacles: 3,
    crossings: (2, 3),
    obstacle_mix: [0.45, 0.3, 0.25, 0.0],
    bld_width: (8.0, 14.0),
    bld_depth: (8.0, 12.0),
    bld_height: (6.0, 13.0),
    bld_setback: (0.3, 1.5),
    bld_gap: (0.5, 3.0),
    bld_prob: 0.85,
    facade: &[
        [182, 140, 110],
        [205, 190, 160],
        [150, 95, 80],
        [220, 210, 190],
        [170, 160, 150],
    ],
    roof: [120, 60, 50],
    windows: true,
    tree_spacing: 22.0,
    tree_prob: 0.3,
    tree_height: (4.0, 7.0),
    crown: (1.6, 2.4),
    forest: 0,
    lamp_spacing: 24.0,
    fence: false,
    hedge: false,
    road: [78, 78, 82],
    centre_line: [235, 235, 230],
    centre_dashed: true,
    edge_lines: true,
    sidewalk_col: [168, 164, 158],
    terrain: [96, 130, 70],
    leaves: [70, 110, 45],
};

const SUBURB: StyleParams = StyleParams {
    loop_radius: (55.0, 70.0),
    corners: (5, 7),
    fillets: &[12.0, 16.0, 24.0, 34.0],
    sidewalk: 2.0,
    obstacles: 3,
    crossings: (1, 2),
    obstacle_mix: [0.5, 0.35, 0.15, 0.0],
    bld_width: (9.0, 13.0),
    bld_depth: (8.0, 11.0),
    bld_height: (4.5, 7.5),
    bld_setback: (5.0, 9.0),
    bld_gap: (5.0, 10.0),
    bld_prob: 0.8,
    facade: &[
        [230, 225, 210],
        [200, 210, 220],
        [235, 215, 180],
        [190, 200, 175],
    ],
    roof: [90, 70, 65],
    windows: true,
    tree_spacing: 12.0,
    tree_prob: 0.55,
    tree_height: (5.0, 9.0),
    crown: (2.0, 3.2),
    forest: 4,
    lamp_spacing: 35.0,
    fence: false,
    hedge: false,
    road: [70, 70, 74],
    centre_line: [240, 240, 235],
    centre_dashed: true,
    edge_lines: false,
    sidewalk_col: [180, 178, 170],
    terrain: [88, 145, 62],
    leaves: [58, 105, 40],
};

const INDUSTRIAL: StyleParams = StyleParams {
    loop_radius: (55.0, 72.0),
    corners: (4, 5),
    fillets: &[12.0, 14.0, 18.0],
    sidewalk: 1.5,
    obstacles: 4,
    crossings: (1, 2),
    obstacle_mix: [0.3, 0.1, 0.35, 0.25],
    bld_width: (18.0, 34.0),
    bld_depth: (14.0, 24.0),
    bld_height: (7.0, 13.0),
    bld_setback: (4.0, 8.0),
    bld_gap: (4.0, 9.0),
    bld_prob: 0.8,
    facade: &[
        [150, 160, 170],
        [120, 130, 145],
        [175, 170, 160],
        [110, 120, 110],
    ],
    roof: [95, 95, 100],
    windows: false,
    tree_spacing: 40.0,
    tree_prob: 0.2,
    tree_height: (4.0, 6.0),
    crown: (1.5, 2.2),
    forest: 0,
    lamp_spacing: 30.0,
    fence: true,
    hedge: false,
    road: [105, 105, 105],
    centre_line: [240, 240, 240],
    centre_dashed: false,
    edge_lines: true,
    sidewalk_col: [150, 150, 145],
    terrain: [130, 125, 100],
    leaves: [80, 100, 50],
};

const COUNTRYSIDE: StyleParams = StyleParams {
    loop_radius: (70.0, 86.0),
    corners: (5, 6),
    fillets: &[18.0, 26.0, 36.0, 48.0],
    sidewalk: 0.0,
    obstacles: 3,
    crossings: (1, 1),
    obstacle_mix: [0.55, 0.25, 0.2, 0.0],
    bld_width: (8.0, 12.0),
    bld_depth: (7.0, 10.0),
    bld_height: (4.0, 7.0),
    bld_setback: (10.0, 20.0),
    bld_gap: (40.0, 90.0),
    bld_prob: 0.35,
    facade: &[[200, 180, 150], [160, 70, 55], [225, 220, 205]],
    roof: [80, 55, 45],
    windows: true,
    tree_spacing: 9.0,
    tree_prob: 0.45,
    tree_height: (6.0, 11.0),
    crown: (2.2, 3.6),
    forest: 14,
    lamp_spacing: 0.0,
    fence: false,
    hedge: false,
    road: [88, 86, 84],
    centre_line: [230, 200, 60],
    centre_dashed: false,
    edge_lines: false,
    sidewalk_col: [120, 140, 80],
    terrain: [110, 150, 60],
    leaves: [45, 90, 35],
};

const DOWNTOWN: StyleParams = StyleParams {
    loop_radius: (44.0, 56.0),
    corners: (5, 7),
    fillets: &[12.0, 13.0, 16.0],
    sidewalk: 3.5,
    obstacles: 3,
    crossings: (2, 3),
    obstacle_mix: [0.5, 0.3, 0.2, 0.0],
    bld_width: (12.0, 22.0),
    bld_depth: (12.0, 20.0),
    bld_height: (18.0, 48.0),
    bld_setback: (0.0, 0.6),
    bld_gap: (0.4, 2.5),
    bld_prob: 0.95,
    facade: &[
        [120, 140, 160],
        [180, 180, 185],
        [90, 100, 115],
        [200, 195, 180],
        [140, 120, 110],
    ],
    roof: [70, 70, 75],
    windows: true,
    tree_spacing: 30.0,
    tree_prob: 0.25,
    tree_height: (4.0, 6.0),
    crown: (1.4, 2.0),
    forest: 0,
    lamp_spacing: 18.0,
    fence: false,
    hedge: false,
    road: [60, 60, 64],
    centre_line: [245, 245, 245],
    centre_dashed: true,
    edge_lines: true,
    sidewalk_col: [190, 185, 178],
    terrain: [120, 120, 112],
    leaves: [65, 100, 45],
};

const NEIGHBORHOOD: StyleParams = StyleParams {
    loop_radius: (52.0, 66.0),
    corners: (5, 6),
    fillets: &[12.0, 15.0, 22.0, 30.0],
    sidewalk: 1.8,
    obstacles: 3,
    crossings: (1, 2),
    obstacle_mix: [0.45, 0.4, 0.15, 0.0],
    bld_width: (10.0, 15.0),
    bld_depth: (9.0, 12.0),
    bld_height: (3.5, 5.5),
    bld_setback: (6.0, 10.0),
    bld_gap: (4.0, 8.0),
    bld_prob: 0.85,
    facade: &[
        [240, 235, 225],
        [215, 190, 160],
        [180, 195, 210],
        [230, 205, 200],
    ],
    roof: [60, 60, 70],
    windows: true,
    tree_spacing: 10.0,
    tree_prob: 0.5,
    tree_height: (7.0, 11.0),
    crown: (2.6, 3.8),
    forest: 3,
    lamp_spacing: 0.0,
    fence: false,
    hedge: true,
    road: [82, 80, 78],
    centre_line: [230, 230, 225],
    centre_dashed: true,
    edge_lines: false,
    sidewalk_col: [200, 195, 185],
    terrain: [80, 150, 55],
    leaves: [50, 100, 38],
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_and_display_round_trip() {
        for s in Style::ALL {
            assert_eq!(s.to_string().parse::<Style>().unwrap(), s);
        }
        let e = "moon".parse::<Style>().unwrap_err().to_string();
        assert!(e.contains("neighborhood"), "{e}");
    }
}
