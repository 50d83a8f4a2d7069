//! The world floor: procedural worlds, their types and the queries on them. A [`World`] is the
//! route ([`route`]), its scenery ([`scenery`]), obstacles and challenge annotations
//! ([`challenges`]), the render primitives in grids ([`scene`]) and the static colliders, all from
//! a [`WorldSpec`] of a [`Style`] and a seed. It knows nothing of cameras or driving: the sensing
//! floor (`crate::sensing`) renders it, the driving floor (`crate::driving`) drives and judges in it.

mod challenges;
pub(crate) mod route;
pub(crate) mod scene;
mod scenery;
pub(crate) mod style;
pub mod tags;

use crate::error::SimError;
use crate::hash;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use route::{gen_route, Route};
use scene::{Grid, Prim, SegGrid};
use scenery::{shadow_grid, Builder};
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;
use style::{Style, StyleParams};

/// Width of one lane (m). Roads have two lanes; traffic keeps right.
pub const LANE_WIDTH: f64 = 3.5;

/// Half-length of an obstacle challenge window around the obstacle (m).
pub(crate) const OBSTACLE_WINDOW: f64 = 20.0;

/// Everything needed to regenerate a world exactly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldSpec {
    /// Generator name and version, `fil-sim/<version>`.
    pub generator: String,
    /// Style.
    pub style: Style,
    /// Seed of the layout.
    pub seed: u64,
    /// Lane width (m); 3.5.
    pub lane_width: f64,
    /// Sidewalk width (m) on each side; 0 = grass verge (from the style).
    pub sidewalk_width: f64,
    /// Obstacles placed per lap (fewer where straights are short).
    pub obstacles_per_lap: u32,
}

impl WorldSpec {
    /// The default spec of a style and seed.
    pub fn new(style: Style, seed: u64) -> Self {
        let p = style.params();
        WorldSpec {
            generator: format!("fil-sim/{}", env!("CARGO_PKG_VERSION")),
            style,
            seed,
            lane_width: LANE_WIDTH,
            sidewalk_width: p.sidewalk,
            obstacles_per_lap: p.obstacles,
        }
    }
}

/// A car pose on the ground: position of the body centre (m) and heading (rad, counter-clockwise
/// from +x). `z` is the ground height (0 in these flat worlds).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// East (m).
    pub x: f64,
    /// North (m).
    pub y: f64,
    /// Up (m).
    pub z: f64,
    /// Heading (rad).
    pub yaw: f64,
}

/// Kinds of static obstacle in the ego lane.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObstacleKind {
    /// A parked or stalled car.
    Car,
    /// A pedestrian standing in the lane.
    Pedestrian,
    /// A row of three traffic cones.
    Cones,
    /// A striped barrier across the lane.
    Barrier,
}

/// One static obstacle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Obstacle {
    /// Index of the obstacle in the world.
    pub index: u32,
    /// Kind.
    pub kind: ObstacleKind,
    /// Arc length of its centre along the route (m).
    pub s: f64,
    /// Lateral offset of its centre from the route centreline (m, left positive).
    pub lateral: f64,
    /// Half its extent along the road (m).
    pub half_length: f64,
}

pub use fil_sensor::ChallengeKind;

/// A stretch of route the judge scores.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Challenge {
    /// Unique id, in order of `start_s`.
    pub id: u32,
    /// Kind.
    pub kind: ChallengeKind,
    /// Start arc length (m).
    pub start_s: f64,
    /// End arc length (m).
    pub end_s: f64,
    /// For obstacles: the obstacle's index.
    pub obstacle: Option<u32>,
    /// For obstacles: the obstacle's kind.
    pub obstacle_kind: Option<ObstacleKind>,
    /// For turns: centreline radius (m).
    pub turn_radius: Option<f64>,
    /// For turns: signed angle turned (degrees, left positive).
    pub turn_angle_deg: Option<f64>,
}

impl Challenge {
    /// `"<kind>:<id>"`, e.g. `"turn:3"`.
    pub fn label(&self) -> String {
        self.kind.label(self.id)
    }

    /// Length of the stretch (m).
    pub fn length(&self) -> f64 {
        self.end_s - self.start_s
    }
}

/// A side street crossing the route at right angles on a straight. The route goes straight
/// through; the side street's arms (one or both sides) end in the scenery.
#[derive(Clone, Debug, PartialEq)]
pub struct Crossing {
    /// Arc length of the crossing's centre on the route (m).
    pub s: f64,
    /// Centre of the crossing (m).
    pub x: f64,
    /// Centre of the crossing (m).
    pub y: f64,
    /// Heading of the route there (rad); the side street runs at heading + 90°.
    pub heading: f64,
    /// Length of the left arm from the route's centreline (m; 0 = none).
    pub left: f64,
    /// Length of the right arm from the route's centreline (m; 0 = none).
    pub right: f64,
    /// Half width of the side street's carriageway (m).
    pub half_width: f64,
    /// sin and cos of `heading`.
    sin_cos: (f64, f64),
}

impl Crossing {
    /// Coordinates of (x, y) in the crossing's frame (along the side street, left positive;
    /// along the route), or `None` when (x, y) is farther than `reach` plus the longer arm from
    /// the centre (a cheap test first).
    pub(crate) fn local(&self, x: f64, y: f64, reach: f64) -> Option<(f64, f64)> {
        let (dx, dy) = (x - self.x, y - self.y);
        let r = self.left.max(self.right) + reach;
        if dx.abs() > r || dy.abs() > r {
            return None;
        }
        let (s, c) = self.sin_cos;
        Some((-dx * s + dy * c, dx * c + dy * s))
    }

    /// Whether `along` (metres along the side street from the route's centreline) lies on an arm.
    pub(crate) fn on_arm(&self, along: f64) -> bool {
        (along >= 0.0 && along <= self.left) || (along < 0.0 && -along <= self.right)
    }
}

/// What a static collider is, for the judge.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum ColliderKind {
    Kerb,
    Building,
    Vegetation,
    Pole,
    Fence,
    Obstacle(u32),
}

/// Shape of a static collider (z from 0 up to `h`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum ColShape {
    Box {
        cx: f64,
        cy: f64,
        hx: f64,
        hy: f64,
        yaw: f64,
        h: f64,
    },
    Cyl {
        cx: f64,
        cy: f64,
        r: f64,
        h: f64,
    },
}

/// A static collider.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct StaticCollider {
    pub kind: ColliderKind,
    pub shape: ColShape,
}

/// A generated world: route, scenery, obstacles, challenges.
pub struct World {
    pub(crate) spec: WorldSpec,
    pub(crate) route: Route,
    pub(crate) road_half: f64,
    pub(crate) sidewalk: f64,
    pub(crate) prims: Vec<Prim>,
    pub(crate) grid: Grid,
    pub(crate) seg_grid: SegGrid,
    pub(crate) obstacles: Vec<Obstacle>,
    pub(crate) crossings: Vec<Crossing>,
    pub(crate) challenges: Vec<Challenge>,
    pub(crate) colliders: Vec<StaticCollider>,
    pub(crate) params: &'static StyleParams,
    /// Unit vector toward the sun.
    pub(crate) sun: [f32; 3],
    /// Per cell, the primitives whose shadow may fall there (see [`shadow_grid`]).
    pub(crate) shadow_grid: Grid,
    pub(crate) texture_seed: u64,
    /// Extent of everything in the world (x0, y0, x1, y1), 2 m margin.
    pub(crate) bounds: [f64; 4],
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World")
            .field("spec", &self.spec)
            .field("route_length", &self.route.length)
            .field("prims", &self.prims.len())
            .field("obstacles", &self.obstacles.len())
            .field("challenges", &self.challenges.len())
            .finish()
    }
}

/// A uniform draw from `r.0..r.1`, or `r.0` when the range is empty.
fn range(rng: &mut ChaCha8Rng, r: (f64, f64)) -> f64 {
    if r.1 > r.0 {
        rng.random_range(r.0..r.1)
    } else {
        r.0
    }
}

impl World {
    /// Generates the world of `spec`. Same spec, same world, on any machine.
    pub fn generate(spec: &WorldSpec) -> Result<World, SimError> {
        let fail = |reason: String| SimError::Generation {
            style: spec.style.to_string(),
            seed: spec.seed,
            reason,
        };
        if (spec.lane_width - LANE_WIDTH).abs() > 1.5 || spec.lane_width <= 0.0 {
            return Err(fail(format!(
                "lane width {} is outside [2, 5] m",
                spec.lane_width
            )));
        }
        if !(0.0..=6.0).contains(&spec.sidewalk_width) {
            return Err(fail(format!(
                "sidewalk width {} is outside [0, 6] m",
                spec.sidewalk_width
            )));
        }
        let p = spec.style.params();
        let style_idx = Style::ALL
            .iter()
            .position(|s| *s == spec.style)
            .unwrap_or(0) as u64;
        let mut rng = ChaCha8Rng::seed_from_u64(hash::hash3(spec.seed, style_idx, 0x05EE_DF11));
        let road_half = spec.lane_width;
        let sidewalk = spec.sidewalk_width;
        let clearance = 2.0 * (road_half + sidewalk) + 12.0;
        let mut route = None;
        let long_straights = (spec.obstacles_per_lap as usize).min(2);
        for _ in 0..2000 {
            if let Some(r) = gen_route(p, &mut rng, clearance, long_straights) {
                route = Some(r);
                break;
            }
        }
        let route = route.ok_or_else(|| fail("no valid closed route in 2000 attempts".into()))?;
        let mut b = Builder {
            route: &route,
            p,
            rng,
            road_half,
            sidewalk,
            prims: Vec::new(),
            colliders: Vec::new(),
            rects: Vec::new(),
            crossings: Vec::new(),
        };
        let (obstacles, challenges) = b.obstacles_and_challenges(spec.obstacles_per_lap);
        b.crossings(&obstacles);
        b.kerbs();
        b.buildings();
        b.fences_and_hedges();
        b.trees();
        b.lamps();
        let sun_az = b.rng.random_range(0.0..TAU);
        let sun_el = b.rng.random_range(0.6..0.95f64);
        let texture_seed = b.rng.random::<u64>();
        let Builder {
            prims,
            colliders,
            crossings,
            ..
        } = b;
        // Bounds: route bbox plus scenery.
        let mut bb = [f64::MAX, f64::MAX, f64::MIN, f64::MIN];
        for (_, x, y) in route.samples(2.0) {
            bb = [bb[0].min(x), bb[1].min(y), bb[2].max(x), bb[3].max(y)];
        }
        for pr in &prims {
            let (cx, cy, r) = pr.circle();
            let (cx, cy, r) = (cx as f64, cy as f64, r as f64);
            bb = [
                bb[0].min(cx - r),
                bb[1].min(cy - r),
                bb[2].max(cx + r),
                bb[3].max(cy + r),
            ];
        }
        let m = 2.0;
        let bounds = [bb[0] - m, bb[1] - m, bb[2] + m, bb[3] + m];
        let grid = Grid::build(&prims, bounds.map(|v| v as f32), 6.0);
        let seg_grid = SegGrid::build(&route, bounds, 4.0, road_half + sidewalk + 0.5);
        let sun = [
            (sun_el.cos() * sun_az.cos()) as f32,
            (sun_el.cos() * sun_az.sin()) as f32,
            sun_el.sin() as f32,
        ];
        let shadow_grid = shadow_grid(&prims, sun, bounds.map(|v| v as f32));
        Ok(World {
            spec: spec.clone(),
            route,
            road_half,
            sidewalk,
            prims,
            grid,
            seg_grid,
            obstacles,
            crossings,
            challenges,
            colliders,
            params: p,
            sun,
            shadow_grid,
            texture_seed,
            bounds,
        })
    }

    /// The spec this world was generated from.
    pub fn spec(&self) -> &WorldSpec {
        &self.spec
    }

    /// Challenges of one lap, in order of `start_s`.
    pub fn challenges(&self) -> &[Challenge] {
        &self.challenges
    }

    /// Obstacles, in order of `s`.
    pub fn obstacles(&self) -> &[Obstacle] {
        &self.obstacles
    }

    /// Side-street crossings the route goes straight through, in order of `s` (they lie on
    /// straight challenges).
    pub fn crossings(&self) -> &[Crossing] {
        &self.crossings
    }

    /// Length of one lap (m).
    pub fn route_length(&self) -> f64 {
        self.route.length
    }

    /// Lane width (m).
    pub fn lane_width(&self) -> f64 {
        self.road_half
    }

    /// Lateral offset of the ego (right) lane centre from the centreline (m).
    pub fn ego_lane_offset(&self) -> f64 {
        -self.road_half / 2.0
    }

    /// Pose of a car at arc length `s`, `lateral` metres left of the centreline, heading along the route.
    pub fn pose_at(&self, s: f64, lateral: f64) -> Pose {
        let (x, y, h) = self.route.offset_point(s, lateral);
        Pose {
            x,
            y,
            z: 0.0,
            yaw: h,
        }
    }

    /// Projects a point: (arc length in [0, length), lateral offset from the centreline, left positive).
    pub fn project(&self, x: f64, y: f64) -> (f64, f64) {
        let p = self.route.project(x, y);
        (p.s, p.lat)
    }

    /// Number of render primitives (buildings, trees, props...).
    pub fn primitive_count(&self) -> usize {
        self.prims.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_style_generates_a_valid_world() {
        for style in Style::ALL {
            let (mut crossings, mut worlds_with) = (0, 0);
            for seed in 0..4 {
                let w = World::generate(&WorldSpec::new(style, seed)).unwrap();
                let l = w.route_length();
                assert!((240.0..=560.0).contains(&l), "{style} {seed}: {l}");
                assert!(w.challenges().iter().any(|c| c.kind == ChallengeKind::Turn));
                assert!(w
                    .challenges()
                    .iter()
                    .any(|c| c.kind == ChallengeKind::Straight));
                assert!(!w.obstacles().is_empty(), "{style} {seed}: no obstacles");
                crossings += w.crossings().len();
                for x in w.crossings() {
                    // On a straight, clear of every obstacle window, and left or right arm real.
                    assert!(w
                        .challenges()
                        .iter()
                        .any(|c| c.kind == ChallengeKind::Straight
                            && c.start_s < x.s - x.half_width
                            && c.end_s > x.s + x.half_width));
                    assert!(w
                        .challenges()
                        .iter()
                        .filter(|c| c.kind == ChallengeKind::Obstacle)
                        .all(|c| x.s + x.half_width < c.start_s || x.s - x.half_width > c.end_s));
                    assert!(x.left >= 12.0 || x.right >= 12.0);
                }
                worlds_with += usize::from(!w.crossings().is_empty());
                for c in w.challenges() {
                    assert!(c.start_s >= 0.0 && c.end_s <= l + 1e-9 && c.end_s > c.start_s);
                }
                for (i, c) in w.challenges().iter().enumerate() {
                    assert_eq!(c.id as usize, i);
                    assert_eq!(c.label(), format!("{}:{}", c.kind.name(), c.id));
                }
                assert!(
                    w.primitive_count() > 20,
                    "{style} {seed}: {}",
                    w.primitive_count()
                );
            }
            eprintln!("{style}: {crossings} crossings, {worlds_with}/4 worlds with one");
            assert!(
                worlds_with >= 3,
                "{style}: only {worlds_with} of 4 worlds have a crossing"
            );
        }
    }

    #[test]
    fn same_spec_same_world() {
        let s = WorldSpec::new(Style::Town, 7);
        let a = World::generate(&s).unwrap();
        let b = World::generate(&s).unwrap();
        assert_eq!(a.route, b.route);
        assert_eq!(a.prims, b.prims);
        assert_eq!(a.challenges, b.challenges);
        assert_eq!(a.obstacles, b.obstacles);
        let c = World::generate(&WorldSpec::new(Style::Town, 8)).unwrap();
        assert_ne!(a.route, c.route);
    }

    #[test]
    fn spec_round_trips_through_json() {
        let s = WorldSpec::new(Style::Neighborhood, 3);
        let j = serde_json::to_string(&s).unwrap();
        assert_eq!(serde_json::from_str::<WorldSpec>(&j).unwrap(), s);
        assert!(j.contains("\"neighborhood\""));
    }
}
