//! Procedural worlds: the route, its surroundings, obstacles and challenge annotations.

use crate::error::SimError;
use crate::hash;
use crate::palette::tags;
use crate::route::{wrap_angle, Route, SegKind, Segment};
use crate::scene::{Finish, Grid, Prim, SegGrid, Shape};
use crate::style::{Style, StyleParams};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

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

/// Kinds of challenge.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ChallengeKind {
    /// Pass an obstacle in the ego lane without hitting it.
    Obstacle,
    /// Drive through a corner or curve.
    Turn,
    /// Keep the lane on a straight.
    Straight,
}

impl ChallengeKind {
    /// The lowercase name.
    pub fn name(self) -> &'static str {
        match self {
            ChallengeKind::Obstacle => "obstacle",
            ChallengeKind::Turn => "turn",
            ChallengeKind::Straight => "straight",
        }
    }
}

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
        format!("{}:{}", self.kind.name(), self.id)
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

fn col(c: [u8; 3]) -> [f32; 3] {
    [
        c[0] as f32 / 255.0,
        c[1] as f32 / 255.0,
        c[2] as f32 / 255.0,
    ]
}

fn range(rng: &mut ChaCha8Rng, r: (f64, f64)) -> f64 {
    if r.1 > r.0 {
        rng.random_range(r.0..r.1)
    } else {
        r.0
    }
}

/// An oriented rectangle for overlap tests.
#[derive(Clone, Copy)]
struct Rect {
    cx: f64,
    cy: f64,
    hx: f64,
    hy: f64,
    yaw: f64,
}

impl Rect {
    fn corners(&self) -> [(f64, f64); 4] {
        let (s, c) = self.yaw.sin_cos();
        let mut out = [(0.0, 0.0); 4];
        for (k, (a, b)) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
            .iter()
            .enumerate()
        {
            let lx = a * self.hx;
            let ly = b * self.hy;
            out[k] = (self.cx + lx * c - ly * s, self.cy + lx * s + ly * c);
        }
        out
    }

    fn overlaps(&self, o: &Rect) -> bool {
        let ca = self.corners();
        let cb = o.corners();
        for r in [self, o] {
            let (s, c) = r.yaw.sin_cos();
            for axis in [(c, s), (-s, c)] {
                let proj = |p: &(f64, f64)| p.0 * axis.0 + p.1 * axis.1;
                let (amin, amax) = ca
                    .iter()
                    .map(proj)
                    .fold((f64::MAX, f64::MIN), |m, v| (m.0.min(v), m.1.max(v)));
                let (bmin, bmax) = cb
                    .iter()
                    .map(proj)
                    .fold((f64::MAX, f64::MIN), |m, v| (m.0.min(v), m.1.max(v)));
                if amax < bmin || bmax < amin {
                    return false;
                }
            }
        }
        true
    }

    fn contains(&self, x: f64, y: f64, margin: f64) -> bool {
        let (s, c) = self.yaw.sin_cos();
        let dx = x - self.cx;
        let dy = y - self.cy;
        let lx = dx * c + dy * s;
        let ly = -dx * s + dy * c;
        lx.abs() <= self.hx + margin && ly.abs() <= self.hy + margin
    }
}

/// Buckets each primitive into the cells its shadow on the ground may cover: its footprint swept
/// away from the sun as far as its top casts (capsule of circles along the sweep).
fn shadow_grid(prims: &[Prim], sun: [f32; 3], bounds: [f32; 4]) -> Grid {
    const CELL: f32 = 6.0;
    let horiz = sun[0].hypot(sun[1]).max(1e-6);
    let (ux, uy) = (-sun[0] / horiz, -sun[1] / horiz);
    let slope = sun[2] / horiz;
    let mut circles = Vec::new();
    for (i, p) in prims.iter().enumerate() {
        let (cx, cy, r) = p.circle();
        let reach = p.z1 / slope;
        let steps = (reach / (CELL / 2.0)).ceil().max(1.0) as usize;
        for k in 0..=steps {
            let t = reach * k as f32 / steps as f32;
            circles.push((i as u32, cx + ux * t, cy + uy * t, r));
        }
    }
    Grid::from_circles(&circles, bounds, CELL)
}

/// Builds a closed route: a star-shaped polygon whose corners are rounded with fillets.
fn gen_route(
    p: &StyleParams,
    rng: &mut ChaCha8Rng,
    clearance: f64,
    long_straights: usize,
) -> Option<Route> {
    let n = rng.random_range(p.corners.0..=p.corners.1) as usize;
    let r_mean = range(rng, p.loop_radius);
    let mut verts = Vec::with_capacity(n);
    for i in 0..n {
        let a = TAU * i as f64 / n as f64 + rng.random_range(-0.22..0.22) * TAU / n as f64;
        let r = r_mean * rng.random_range(0.72..1.22);
        verts.push((r * a.cos(), r * a.sin()));
    }
    let dir = |i: usize, j: usize| -> (f64, f64, f64) {
        let (ax, ay) = verts[i % n];
        let (bx, by) = verts[j % n];
        let (dx, dy) = (bx - ax, by - ay);
        let l = (dx * dx + dy * dy).sqrt();
        (dx / l, dy / l, l)
    };
    // Turn angle at every vertex.
    let mut phi = vec![0.0; n];
    for (i, ph) in phi.iter_mut().enumerate() {
        let (ix, iy, _) = dir(i + n - 1, i);
        let (ox, oy, _) = dir(i, i + 1);
        *ph = wrap_angle(oy.atan2(ox) - iy.atan2(ix));
        if ph.abs() < 0.2 {
            return None;
        }
    }
    let total: f64 = phi.iter().sum();
    if (total - TAU).abs() > 1e-6 {
        return None;
    }
    // Fillet radii, shrunk to fit the edges.
    let mut rad: Vec<f64> = (0..n)
        .map(|_| p.fillets[rng.random_range(0..p.fillets.len())])
        .collect();
    let min_r = p.fillets.iter().cloned().fold(f64::MAX, f64::min);
    let tan_len = |r: f64, ph: f64| r * (ph.abs() / 2.0).tan();
    for _ in 0..4 {
        for i in 0..n {
            let (_, _, l) = dir(i, i + 1);
            let j = (i + 1) % n;
            let need = tan_len(rad[i], phi[i]) + tan_len(rad[j], phi[j]) + 14.0;
            if need > l {
                rad[i] = (rad[i] * 0.8).max(min_r);
                rad[j] = (rad[j] * 0.8).max(min_r);
            }
        }
    }
    let mut segs = Vec::new();
    let mut s = 0.0;
    for i in 0..n {
        let j = (i + 1) % n;
        let (ux, uy, l) = dir(i, i + 1);
        let ti = tan_len(rad[i], phi[i]);
        let tj = tan_len(rad[j], phi[j]);
        let len = l - ti - tj;
        if len < 12.0 {
            return None;
        }
        let (vx, vy) = verts[i];
        let h = uy.atan2(ux);
        let line = Segment::new(s, len, vx + ti * ux, vy + ti * uy, h, SegKind::Line);
        let (ex, ey, _) = line.point(len);
        segs.push(line);
        s += len;
        let d = phi[j].signum();
        let (sn, cs) = h.sin_cos();
        let arc_len = rad[j] * phi[j].abs();
        segs.push(Segment::new(
            s,
            arc_len,
            ex,
            ey,
            h,
            SegKind::Arc {
                cx: ex - d * rad[j] * sn,
                cy: ey + d * rad[j] * cs,
                radius: rad[j],
                dir: d,
            },
        ));
        s += arc_len;
    }
    let route = Route { segs, length: s };
    let long = route
        .segs
        .iter()
        .filter(|g| g.kind == SegKind::Line && g.len >= 2.0 * (OBSTACLE_WINDOW + 4.0))
        .count();
    if long < long_straights || !(240.0..=560.0).contains(&route.length) {
        return None;
    }
    // Closure.
    let (x0, y0, _) = route.point(0.0);
    let last = route.segs.last()?;
    let (x1, y1, _) = last.point(last.len);
    if (x1 - x0).hypot(y1 - y0) > 1e-6 {
        return None;
    }
    // Distant parts of the route must stay apart.
    let pts = route.samples(2.0);
    for a in 0..pts.len() {
        for b in a + 1..pts.len() {
            let ds = (pts[b].0 - pts[a].0).abs();
            let ds = ds.min(route.length - ds);
            if ds > 50.0 && (pts[a].1 - pts[b].1).hypot(pts[a].2 - pts[b].2) < clearance {
                return None;
            }
        }
    }
    Some(route)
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
    pub fn pose_at(&self, s: f64, lateral: f64) -> crate::camera::Pose {
        let (x, y, h) = self.route.offset_point(s, lateral);
        crate::camera::Pose {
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

struct Builder<'a> {
    route: &'a Route,
    p: &'static StyleParams,
    rng: ChaCha8Rng,
    road_half: f64,
    sidewalk: f64,
    prims: Vec<Prim>,
    colliders: Vec<StaticCollider>,
    rects: Vec<Rect>,
    crossings: Vec<Crossing>,
}

#[allow(clippy::too_many_arguments)]
impl Builder<'_> {
    fn push_box(
        &mut self,
        r: Rect,
        z0: f64,
        z1: f64,
        tag: u8,
        color: [f32; 3],
        roof: [f32; 3],
        finish: Finish,
    ) {
        let (s, c) = r.yaw.sin_cos();
        self.prims.push(Prim {
            shape: Shape::Box {
                cx: r.cx as f32,
                cy: r.cy as f32,
                hx: r.hx as f32,
                hy: r.hy as f32,
                c: c as f32,
                s: s as f32,
            },
            z0: z0 as f32,
            z1: z1 as f32,
            tag,
            color,
            roof,
            finish,
        });
    }

    fn push_cyl(
        &mut self,
        x: f64,
        y: f64,
        r: f64,
        z0: f64,
        z1: f64,
        tag: u8,
        color: [f32; 3],
        finish: Finish,
    ) {
        self.prims.push(Prim {
            shape: Shape::Cyl {
                cx: x as f32,
                cy: y as f32,
                r: r as f32,
            },
            z0: z0 as f32,
            z1: z1 as f32,
            tag,
            color,
            roof: color,
            finish,
        });
    }

    fn push_sphere(
        &mut self,
        x: f64,
        y: f64,
        z: f64,
        r: f64,
        tag: u8,
        color: [f32; 3],
        finish: Finish,
    ) {
        self.prims.push(Prim {
            shape: Shape::Sphere {
                cx: x as f32,
                cy: y as f32,
                r: r as f32,
            },
            z0: (z - r) as f32,
            z1: (z + r) as f32,
            tag,
            color,
            roof: color,
            finish,
        });
    }

    /// Picks a random slot `(a, b)` of arc lengths and a random position in it; what is left of
    /// the slot farther than `gap` from that position stays available. `None` when no slot is left.
    fn take_slot(&mut self, slots: &mut Vec<(f64, f64)>, gap: f64) -> Option<f64> {
        if slots.is_empty() {
            return None;
        }
        let k = self.rng.random_range(0..slots.len());
        let (a, b) = slots.swap_remove(k);
        let s = if b > a {
            self.rng.random_range(a..b)
        } else {
            a
        };
        if s - gap >= a {
            slots.push((a, s - gap));
        }
        if s + gap <= b {
            slots.push((s + gap, b));
        }
        Some(s)
    }

    fn route_dist(&self, x: f64, y: f64) -> f64 {
        self.route.project(x, y).dist
    }

    fn rect_clear(&self, r: &Rect, min_dist: f64) -> bool {
        let mut pts = r.corners().to_vec();
        pts.push((r.cx, r.cy));
        let c = r.corners();
        for k in 0..4 {
            let (a, b) = (c[k], c[(k + 1) % 4]);
            pts.push(((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0));
        }
        pts.iter().all(|&(x, y)| self.route_dist(x, y) >= min_dist)
            && !self.rects.iter().any(|o| o.overlaps(r))
    }

    fn point_clear(&self, x: f64, y: f64, min_dist: f64, margin: f64) -> bool {
        self.route_dist(x, y) >= min_dist && !self.rects.iter().any(|o| o.contains(x, y, margin))
    }

    fn obstacles_and_challenges(&mut self, per_lap: u32) -> (Vec<Obstacle>, Vec<Challenge>) {
        let mut challenges = Vec::new();
        for g in &self.route.segs {
            let (kind, turn_radius, turn_angle_deg) = match g.kind {
                SegKind::Line => (ChallengeKind::Straight, None, None),
                SegKind::Arc { radius, dir, .. } => (
                    ChallengeKind::Turn,
                    Some(radius),
                    Some((dir * g.len / radius).to_degrees()),
                ),
            };
            challenges.push(Challenge {
                id: 0,
                kind,
                start_s: g.s0,
                end_s: g.s0 + g.len,
                obstacle: None,
                obstacle_kind: None,
                turn_radius,
                turn_angle_deg,
            });
        }
        // Obstacle slots on straights long enough for a full avoidance manoeuvre.
        let margin = OBSTACLE_WINDOW + 4.0;
        let mut slots: Vec<(f64, f64)> = self
            .route
            .segs
            .iter()
            .filter(|g| g.kind == SegKind::Line && g.len >= 2.0 * margin)
            .map(|g| (g.s0 + margin, g.s0 + g.len - margin))
            .collect();
        let mut positions: Vec<f64> = Vec::new();
        for _ in 0..per_lap {
            let Some(s) = self.take_slot(&mut slots, 2.0 * OBSTACLE_WINDOW + 2.0) else {
                break;
            };
            positions.push(s);
        }
        positions.sort_by(|a, b| a.total_cmp(b));
        let mix = self.p.obstacle_mix;
        let total: f32 = mix.iter().sum();
        let mut obstacles = Vec::new();
        for (i, s) in positions.into_iter().enumerate() {
            let mut u = self.rng.random_range(0.0..total);
            let mut kind = ObstacleKind::Car;
            for (k, w) in [
                ObstacleKind::Car,
                ObstacleKind::Pedestrian,
                ObstacleKind::Cones,
                ObstacleKind::Barrier,
            ]
            .into_iter()
            .zip(mix)
            {
                if u < w {
                    kind = k;
                    break;
                }
                u -= w;
            }
            let lateral = -self.road_half / 2.0 + self.rng.random_range(-0.25..0.25);
            let half_length = match kind {
                ObstacleKind::Car => 2.25,
                ObstacleKind::Pedestrian => 0.3,
                ObstacleKind::Cones => 0.2,
                ObstacleKind::Barrier => 0.25,
            };
            let o = Obstacle {
                index: i as u32,
                kind,
                s,
                lateral,
                half_length,
            };
            self.obstacle_geometry(&o);
            challenges.push(Challenge {
                id: 0,
                kind: ChallengeKind::Obstacle,
                start_s: s - OBSTACLE_WINDOW,
                end_s: s + OBSTACLE_WINDOW,
                obstacle: Some(i as u32),
                obstacle_kind: Some(kind),
                turn_radius: None,
                turn_angle_deg: None,
            });
            obstacles.push(o);
        }
        challenges.sort_by(|a, b| {
            a.start_s
                .total_cmp(&b.start_s)
                .then((a.kind as u8).cmp(&(b.kind as u8)).reverse())
        });
        for (i, c) in challenges.iter_mut().enumerate() {
            c.id = i as u32;
        }
        (obstacles, challenges)
    }

    fn obstacle_geometry(&mut self, o: &Obstacle) {
        let (x, y, h) = self.route.offset_point(o.s, o.lateral);
        let kind = ColliderKind::Obstacle(o.index);
        match o.kind {
            ObstacleKind::Car => {
                const PAINT: [[u8; 3]; 6] = [
                    [180, 30, 30],
                    [30, 60, 150],
                    [220, 220, 215],
                    [40, 40, 45],
                    [150, 150, 155],
                    [200, 160, 40],
                ];
                let paint = col(PAINT[self.rng.random_range(0..PAINT.len())]);
                let r = Rect {
                    cx: x,
                    cy: y,
                    hx: 2.2,
                    hy: 0.9,
                    yaw: h,
                };
                self.push_box(r, 0.25, 1.0, tags::CAR, paint, paint, Finish::Plain);
                let (s, c) = h.sin_cos();
                let cab = Rect {
                    cx: x - 0.3 * c,
                    cy: y - 0.3 * s,
                    hx: 1.2,
                    hy: 0.8,
                    yaw: h,
                };
                self.push_box(
                    cab,
                    1.0,
                    1.45,
                    tags::CAR,
                    [0.15, 0.18, 0.22],
                    paint,
                    Finish::Plain,
                );
                self.colliders.push(StaticCollider {
                    kind,
                    shape: ColShape::Box {
                        cx: x,
                        cy: y,
                        hx: 2.25,
                        hy: 0.9,
                        yaw: h,
                        h: 1.45,
                    },
                });
            }
            ObstacleKind::Pedestrian => {
                const CLOTH: [[u8; 3]; 5] = [
                    [200, 40, 40],
                    [40, 90, 170],
                    [230, 200, 40],
                    [60, 140, 60],
                    [240, 120, 30],
                ];
                let cloth = col(CLOTH[self.rng.random_range(0..CLOTH.len())]);
                self.push_cyl(x, y, 0.24, 0.0, 1.5, tags::PEDESTRIAN, cloth, Finish::Plain);
                self.push_sphere(
                    x,
                    y,
                    1.63,
                    0.14,
                    tags::PEDESTRIAN,
                    [0.85, 0.65, 0.5],
                    Finish::Plain,
                );
                self.colliders.push(StaticCollider {
                    kind,
                    shape: ColShape::Cyl {
                        cx: x,
                        cy: y,
                        r: 0.3,
                        h: 1.8,
                    },
                });
            }
            ObstacleKind::Cones => {
                for k in [-1.0, 0.0, 1.0] {
                    let (cx, cy, _) = self.route.offset_point(o.s, o.lateral + k);
                    self.push_cyl(
                        cx,
                        cy,
                        0.18,
                        0.0,
                        0.75,
                        tags::STATIC,
                        [1.0, 0.45, 0.05],
                        Finish::Stripes,
                    );
                    self.colliders.push(StaticCollider {
                        kind,
                        shape: ColShape::Cyl {
                            cx,
                            cy,
                            r: 0.2,
                            h: 0.75,
                        },
                    });
                }
            }
            ObstacleKind::Barrier => {
                let r = Rect {
                    cx: x,
                    cy: y,
                    hx: 0.2,
                    hy: 1.3,
                    yaw: h,
                };
                self.push_box(
                    r,
                    0.0,
                    1.0,
                    tags::STATIC,
                    [0.9, 0.1, 0.1],
                    [0.95, 0.95, 0.95],
                    Finish::Stripes,
                );
                self.colliders.push(StaticCollider {
                    kind,
                    shape: ColShape::Box {
                        cx: x,
                        cy: y,
                        hx: 0.2,
                        hy: 1.3,
                        yaw: h,
                        h: 1.0,
                    },
                });
            }
        }
    }

    /// Side streets across straights, away from turns and obstacle windows, each arm as long as
    /// the rest of the route allows (up to 45 m); kept clear of buildings and trees.
    fn crossings(&mut self, obstacles: &[Obstacle]) {
        let (lo, hi) = self.p.crossings;
        let want = self.rng.random_range(lo..=hi) as usize;
        let half_width = self.road_half;
        let keep_off = OBSTACLE_WINDOW + half_width + 1.0;
        let mut slots: Vec<(f64, f64)> = Vec::new();
        for g in &self.route.segs {
            let end_gap = half_width + self.sidewalk + 4.0;
            if g.kind != SegKind::Line || g.len < 2.0 * end_gap {
                continue;
            }
            let (mut a, b) = (g.s0 + end_gap, g.s0 + g.len - end_gap);
            // Split the straight around the obstacle windows.
            let mut near: Vec<f64> = obstacles
                .iter()
                .map(|o| o.s)
                .filter(|s| *s > a - keep_off && *s < b + keep_off)
                .collect();
            near.sort_by(|x, y| x.total_cmp(y));
            for s in near {
                if s - keep_off > a {
                    slots.push((a, s - keep_off));
                }
                a = a.max(s + keep_off);
            }
            if b > a {
                slots.push((a, b));
            }
        }
        let mut placed: Vec<Crossing> = Vec::new();
        for _ in 0..4 * want {
            if placed.len() == want {
                break;
            }
            let gap = 2.0 * (half_width + self.sidewalk) + 16.0;
            let Some(s) = self.take_slot(&mut slots, gap) else {
                break;
            };
            let (x, y, heading) = self.route.point(s);
            let arm = |side: f64| -> f64 {
                let (nx, ny) = (-heading.sin() * side, heading.cos() * side);
                let mut len = 0.0;
                let mut u = self.road_half + self.sidewalk + 1.0;
                while u <= 45.0 {
                    let (px, py) = (x + nx * u, y + ny * u);
                    let p = self.route.project(px, py);
                    let ds = (p.s - s).abs().min(self.route.length - (p.s - s).abs());
                    if ds > 20.0 && p.dist < self.road_half + self.sidewalk + 4.0 + half_width {
                        break;
                    }
                    len = u;
                    u += 1.0;
                }
                if len >= 12.0 {
                    len
                } else {
                    0.0
                }
            };
            let (left, right) = (arm(1.0), arm(-1.0));
            if left == 0.0 && right == 0.0 {
                continue;
            }
            placed.push(Crossing {
                s,
                x,
                y,
                heading,
                left,
                right,
                half_width,
                sin_cos: heading.sin_cos(),
            });
        }
        placed.sort_by(|a, b| a.s.total_cmp(&b.s));
        // The side streets and their sidewalks stay free of scenery.
        for c in &placed {
            for (side, len) in [(1.0, c.left), (-1.0, c.right)] {
                if len == 0.0 {
                    continue;
                }
                let mid = side * len / 2.0;
                let (sn, cs) = c.heading.sin_cos();
                self.rects.push(Rect {
                    cx: c.x - sn * mid,
                    cy: c.y + cs * mid,
                    hx: c.half_width + self.sidewalk + 0.5,
                    hy: len / 2.0 + 1.0,
                    yaw: c.heading,
                });
            }
        }
        self.crossings = placed;
    }

    /// Kerb colliders along both road edges (pieces of at most 2 m on arcs), open where a side
    /// street joins, and along the side streets' arms.
    fn kerbs(&mut self) {
        let mut pieces_out: Vec<(f64, f64, f64)> = Vec::new();
        for g in &self.route.segs {
            let pieces = match g.kind {
                SegKind::Line => 1,
                SegKind::Arc { .. } => (g.len / 2.0).ceil().max(1.0) as usize,
            };
            for side in [-1.0, 1.0] {
                let off = side * (self.road_half + 0.15);
                // Spans [a, b) of this edge, cut where a side street opens on this side.
                let mut spans = vec![(g.s0, g.s0 + g.len)];
                for c in &self.crossings {
                    let arm = if side > 0.0 { c.left } else { c.right };
                    if arm == 0.0 || c.s < g.s0 || c.s > g.s0 + g.len {
                        continue;
                    }
                    let (ca, cb) = (c.s - c.half_width - 0.3, c.s + c.half_width + 0.3);
                    spans = spans
                        .into_iter()
                        .flat_map(|(a, b)| {
                            let mut v = Vec::new();
                            if ca > a {
                                v.push((a, ca.min(b)));
                            }
                            if cb < b {
                                v.push((cb.max(a), b));
                            }
                            v
                        })
                        .filter(|(a, b)| b - a > 0.05)
                        .collect();
                }
                for (sa, sb) in spans {
                    let len = sb - sa;
                    let n = if pieces == 1 {
                        1
                    } else {
                        (len / 2.0).ceil().max(1.0) as usize
                    };
                    for k in 0..n {
                        let a = sa + len * k as f64 / n as f64;
                        let b = sa + len * (k + 1) as f64 / n as f64;
                        pieces_out.push((a, b, off));
                    }
                }
            }
        }
        let mut boxes: Vec<(f64, f64, f64, f64)> = Vec::new();
        for (a, b, off) in pieces_out {
            let (ax, ay, _) = self.route.offset_point(a, off);
            let (bx, by, _) = self
                .route
                .offset_point(b.min(self.route.length - 1e-9), off);
            boxes.push((ax, ay, bx, by));
        }
        // Along both sides of each side-street arm, from the route's edge to the arm's end.
        for c in &self.crossings {
            let (sn, cs) = c.heading.sin_cos();
            let at = |along: f64, across: f64| {
                (
                    c.x - sn * along + cs * across,
                    c.y + cs * along + sn * across,
                )
            };
            for (side, len) in [(1.0, c.left), (-1.0, c.right)] {
                if len == 0.0 {
                    continue;
                }
                for across in [-(c.half_width + 0.15), c.half_width + 0.15] {
                    let (ax, ay) = at(side * (self.road_half + 0.3), across);
                    let (bx, by) = at(side * len, across);
                    boxes.push((ax, ay, bx, by));
                }
            }
        }
        for (ax, ay, bx, by) in boxes {
            let len = (bx - ax).hypot(by - ay);
            self.colliders.push(StaticCollider {
                kind: ColliderKind::Kerb,
                shape: ColShape::Box {
                    cx: (ax + bx) / 2.0,
                    cy: (ay + by) / 2.0,
                    hx: len / 2.0 + 0.08,
                    hy: 0.15,
                    yaw: (by - ay).atan2(bx - ax),
                    h: 0.2,
                },
            });
        }
    }

    fn buildings(&mut self) {
        let p = self.p;
        let rows = if p.bld_height.1 > 15.0
            || p.bld_width.1 > 20.0
            || p.windows && p.bld_setback.1 < 2.0
        {
            2
        } else {
            1
        };
        let edge = self.road_half + self.sidewalk;
        for row in 0..rows {
            for side in [1.0, -1.0] {
                let mut s = self.rng.random_range(0.0..5.0);
                while s < self.route.length {
                    let w = range(&mut self.rng, p.bld_width);
                    let gap = range(&mut self.rng, p.bld_gap);
                    let dp = range(&mut self.rng, p.bld_depth);
                    let mut hgt = range(&mut self.rng, p.bld_height);
                    let sb =
                        range(&mut self.rng, p.bld_setback) + row as f64 * (p.bld_depth.1 + 3.0);
                    if row > 0 {
                        hgt *= 1.3;
                    }
                    let sc = s + w / 2.0;
                    if self.rng.random::<f64>() < p.bld_prob {
                        let (cx, cy, h) =
                            self.route.offset_point(sc, side * (edge + sb + dp / 2.0));
                        let r = Rect {
                            cx,
                            cy,
                            hx: w / 2.0,
                            hy: dp / 2.0,
                            yaw: h,
                        };
                        if self.rect_clear(&r, edge + 0.3) {
                            let facade = col(p.facade[self.rng.random_range(0..p.facade.len())]);
                            let finish = if p.windows {
                                Finish::Windows
                            } else {
                                Finish::Plain
                            };
                            self.push_box(r, 0.0, hgt, tags::BUILDING, facade, col(p.roof), finish);
                            self.colliders.push(StaticCollider {
                                kind: ColliderKind::Building,
                                shape: ColShape::Box {
                                    cx,
                                    cy,
                                    hx: w / 2.0,
                                    hy: dp / 2.0,
                                    yaw: h,
                                    h: hgt,
                                },
                            });
                            self.rects.push(r);
                        }
                    }
                    s += w + gap;
                }
            }
        }
    }

    fn fences_and_hedges(&mut self) {
        let p = self.p;
        if !p.fence && !p.hedge {
            return;
        }
        let edge = self.road_half + self.sidewalk;
        let (off, thick, height, tag, color, finish) = if p.fence {
            (
                edge + 1.2,
                0.06,
                1.8,
                tags::FENCE,
                [0.55, 0.55, 0.52],
                Finish::Plain,
            )
        } else {
            (
                edge + 0.9,
                0.7,
                1.1,
                tags::VEGETATION,
                col(p.leaves),
                Finish::Leaves,
            )
        };
        for side in [1.0, -1.0] {
            let mut s = 0.0;
            while s < self.route.length - 6.0 {
                let len = self.rng.random_range(4.0..7.0);
                if self.rng.random::<f64>() < 0.7 {
                    let (cx, cy, h) = self.route.offset_point(s + len / 2.0, side * off);
                    let r = Rect {
                        cx,
                        cy,
                        hx: len / 2.0 - 0.2,
                        hy: thick / 2.0,
                        yaw: h,
                    };
                    if self.rect_clear(&r, edge + 0.3) {
                        self.push_box(r, 0.0, height, tag, color, color, finish);
                        let kind = if p.fence {
                            ColliderKind::Fence
                        } else {
                            ColliderKind::Vegetation
                        };
                        self.colliders.push(StaticCollider {
                            kind,
                            shape: ColShape::Box {
                                cx,
                                cy,
                                hx: r.hx,
                                hy: r.hy,
                                yaw: h,
                                h: height,
                            },
                        });
                        self.rects.push(r);
                    }
                }
                s += len + self.rng.random_range(0.5..3.0);
            }
        }
    }

    fn tree(&mut self, x: f64, y: f64) {
        let p = self.p;
        let h = range(&mut self.rng, p.tree_height);
        let cr = range(&mut self.rng, p.crown).min(h * 0.45);
        let tone = self.rng.random_range(0.8..1.15f32);
        let leaves = col(p.leaves).map(|c| (c * tone).min(1.0));
        self.push_cyl(
            x,
            y,
            0.18,
            0.0,
            h - cr,
            tags::VEGETATION,
            [0.35, 0.25, 0.17],
            Finish::Plain,
        );
        self.push_sphere(x, y, h - cr, cr, tags::VEGETATION, leaves, Finish::Leaves);
        self.colliders.push(StaticCollider {
            kind: ColliderKind::Vegetation,
            shape: ColShape::Cyl {
                cx: x,
                cy: y,
                r: 0.2,
                h: h - cr,
            },
        });
    }

    fn trees(&mut self) {
        let p = self.p;
        let edge = self.road_half + self.sidewalk;
        for side in [1.0, -1.0] {
            let mut s = self.rng.random_range(0.0..p.tree_spacing);
            while s < self.route.length {
                if self.rng.random::<f64>() < p.tree_prob {
                    let lat = if self.sidewalk > 2.2 && p.bld_setback.1 < 2.0 {
                        self.road_half + self.sidewalk * 0.65
                    } else if self.sidewalk > 0.0 {
                        edge + self.rng.random_range(1.5..(1.6 + p.bld_setback.0.max(2.0)))
                    } else {
                        edge + self.rng.random_range(3.0..10.0)
                    };
                    let (x, y, _) = self.route.offset_point(s, side * lat);
                    if self.point_clear(x, y, self.road_half + 1.0, 1.0) {
                        self.tree(x, y);
                    }
                }
                s += p.tree_spacing * self.rng.random_range(0.6..1.4);
            }
        }
        let n = (p.forest as f64 * self.route.length / 100.0).round() as usize;
        for _ in 0..n {
            let s = self.rng.random_range(0.0..self.route.length);
            let side = if self.rng.random::<bool>() { 1.0 } else { -1.0 };
            let lat = edge + self.rng.random_range(8.0..35.0);
            let (x, y, _) = self.route.offset_point(s, side * lat);
            if self.point_clear(x, y, edge + 5.0, 1.5) {
                self.tree(x, y);
            }
        }
    }

    fn lamps(&mut self) {
        let p = self.p;
        if p.lamp_spacing <= 0.0 || self.sidewalk <= 0.0 {
            return;
        }
        let mut s = 3.0;
        let mut side = 1.0;
        while s < self.route.length - 3.0 {
            let (x, y, _) = self.route.offset_point(s, side * (self.road_half + 0.45));
            if self.point_clear(x, y, self.road_half + 0.3, 0.3) {
                self.push_cyl(
                    x,
                    y,
                    0.1,
                    0.0,
                    6.5,
                    tags::POLE,
                    [0.3, 0.32, 0.33],
                    Finish::Plain,
                );
                self.colliders.push(StaticCollider {
                    kind: ColliderKind::Pole,
                    shape: ColShape::Cyl {
                        cx: x,
                        cy: y,
                        r: 0.12,
                        h: 6.5,
                    },
                });
            }
            side = -side;
            s += p.lamp_spacing;
        }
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
