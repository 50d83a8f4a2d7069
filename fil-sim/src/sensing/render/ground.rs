//! The ground: what lies at a point of the road plane (the route's carriageway and lines, side
//! streets, sidewalks and kerbs, terrain), its colour, and where a ray meets it.

use super::{mix, scale, Ctx, Hit, Renderer, KERB_H, NEAR};
use crate::hash;
use crate::sensing::weather::WeatherKind;
use crate::world::route::{SegKind, Segment};
use crate::world::tags;

/// A route segment as the ground lookup sees it: the values `Segment::project` computes with, so
/// that [`SegView::near`] gives its lateral offset and distance bit for bit, mostly without the
/// atan2 it takes on arcs.
pub(super) enum SegView {
    Line {
        x0: f64,
        y0: f64,
        /// sin and cos of the heading.
        sc: (f64, f64),
        len: f64,
    },
    Arc {
        cx: f64,
        cy: f64,
        radius: f64,
        dir: f64,
        ends: [(f64, f64); 2],
        /// Unit tangents at the start and the end, for arcs of less than half a turn.
        wedge: Option<[(f64, f64); 2]>,
        /// The segment, for the exact projection near the sweep's edges.
        seg: Segment,
    },
}

impl SegView {
    pub(super) fn new(g: &Segment) -> SegView {
        match g.kind {
            SegKind::Line => SegView::Line {
                x0: g.x0,
                y0: g.y0,
                sc: g.h0.sin_cos(),
                len: g.len,
            },
            SegKind::Arc {
                cx,
                cy,
                radius,
                dir,
            } => {
                let (bx, by, _) = g.point(g.len);
                let sweep = g.len / radius;
                let tangent = |h: f64| {
                    let (s, c) = h.sin_cos();
                    (c, s)
                };
                SegView::Arc {
                    cx,
                    cy,
                    radius,
                    dir,
                    ends: [(g.x0, g.y0), (bx, by)],
                    wedge: (sweep < 3.0).then(|| [tangent(g.h0), tangent(g.h0 + dir * sweep)]),
                    seg: g.clone(),
                }
            }
        }
    }

    /// (lateral offset, distance) of (x, y) from the segment: `Segment::project`'s values.
    #[inline(always)]
    pub(super) fn near(&self, x: f64, y: f64) -> (f64, f64) {
        match *self {
            SegView::Line { x0, y0, sc, len } => {
                let (s, c) = sc;
                let dx = x - x0;
                let dy = y - y0;
                let along = dx * c + dy * s;
                let lat = -dx * s + dy * c;
                if along < 0.0 {
                    (lat, (dx * dx + dy * dy).sqrt())
                } else if along > len {
                    let ex = dx - len * c;
                    let ey = dy - len * s;
                    (lat, (ex * ex + ey * ey).sqrt())
                } else {
                    (lat, lat.abs())
                }
            }
            SegView::Arc {
                cx,
                cy,
                radius,
                dir,
                ends,
                wedge,
                ref seg,
            } => {
                let vx = x - cx;
                let vy = y - cy;
                let r = (vx * vx + vy * vy).sqrt();
                let lat = dir * (radius - r);
                // Whether the foot lies in the sweep: `project` measures the angle of the
                // direction of travel at the foot, w (v turned a quarter in the arc's sense),
                // from the start with an atan2. The signs of the cross products of w with the
                // start and end tangents tell the same unless w is within 1e-9 rad of either
                // (where the exact angle decides).
                let inside = wedge.and_then(|[(tx, ty), (ex, ey)]| {
                    let (wx, wy) = if dir > 0.0 { (-vy, vx) } else { (vy, -vx) };
                    let m = 1e-9 * r;
                    let from_start = dir * (tx * wy - ty * wx);
                    let to_end = dir * (wx * ey - wy * ex);
                    if from_start < -m || (from_start > m && to_end < -m) {
                        Some(false)
                    } else if from_start > m && to_end > m {
                        Some(true)
                    } else {
                        None
                    }
                });
                match inside {
                    Some(true) => (lat, lat.abs()),
                    Some(false) => {
                        let [(ax, ay), (bx, by)] = ends;
                        let da = ((x - ax).powi(2) + (y - ay).powi(2)).sqrt();
                        let db = ((x - bx).powi(2) + (y - by).powi(2)).sqrt();
                        (lat, if da < db { da } else { db })
                    }
                    None => {
                        let (_, lat, dist) = seg.project(x, y);
                        (lat, dist)
                    }
                }
            }
        }
    }
}

/// What the ground is at a point of the road plane.
#[derive(Clone, Copy)]
struct Ground {
    x: f32,
    y: f32,
    /// CARLA tag.
    tag: u8,
    surface: Surface,
    /// Lower bound of the distance to the nearest road/raised boundary (m).
    bound: f32,
}

/// The kinds of ground, each with its own colour.
#[derive(Clone, Copy)]
enum Surface {
    /// The route's centre line (or edge line).
    RouteLine { centre: bool },
    /// The route's carriageway, in a lane's wheel track (less snow) or not.
    Road { track: bool },
    /// A side street's zebra crossing (or centre line).
    SideLine { zebra: bool },
    /// A side street's carriageway.
    SideRoad,
    /// Sidewalk: its kerb band or its tiles.
    Sidewalk { kerb: bool },
    /// Verge and terrain.
    Terrain,
}

impl Renderer<'_> {
    /// The ground hit of a ray that meets the road plane at `tg`: the raised surface (sidewalks,
    /// verges, terrain: everything but the carriageway, [`KERB_H`] up) where the ray reaches it
    /// first, else the kerb's vertical face where the ray passes under the raised edge, else the
    /// road. Only the surface that is shown gets a colour, and only when RGB is rendered.
    #[inline(always)]
    pub(super) fn ground_hit(&self, ctx: &Ctx, dx: f32, dy: f32, v: f32, tg: f32) -> Hit {
        let t_raised = ((ctx.oz - KERB_H) / -v).max(NEAR);
        let is_road = |tag: u8| tag == tags::ROAD || tag == tags::ROAD_LINE;
        let g = self.ground_at(ctx, dx, dy, tg);
        // Both plane points classify alike when the boundary is farther than their spacing
        // (distances to it change at most as fast as the ray moves): one lookup decides.
        let spacing = (tg - t_raised) * (dx * dx + dy * dy).sqrt();
        let same = g.bound > spacing + 0.01;
        if same {
            // The raised surface is met first, or the road: shade it with what lies at `tg`.
            return self.flat(ctx, if is_road(g.tag) { tg } else { t_raised }, &g);
        }
        let r = self.ground_at(ctx, dx, dy, t_raised);
        if !is_road(r.tag) {
            // The raised surface is met first; shade it with what lies there.
            return self.flat(ctx, t_raised, &r);
        }
        if is_road(g.tag) {
            return self.flat(ctx, tg, &g);
        }
        // Under the raised edge: the ray meets the kerb face between the two planes. Bisect for
        // the road/raised boundary (a few centimetres).
        let (mut a, mut b) = (t_raised, tg);
        for _ in 0..4 {
            let m = 0.5 * (a + b);
            if is_road(self.ground_at(ctx, dx, dy, m).tag) {
                a = m;
            } else {
                b = m;
            }
        }
        let n = (dx * dx + dy * dy).sqrt().max(1e-6);
        Hit {
            t: b,
            tag: g.tag,
            albedo: [0.66, 0.66, 0.64],
            normal: [-dx / n, -dy / n, 0.0],
            ground: true,
            sky: false,
            prim: u32::MAX,
        }
    }

    /// A hit at `t` on the flat ground `g` (coloured only when RGB is rendered).
    #[inline(always)]
    fn flat(&self, ctx: &Ctx, t: f32, g: &Ground) -> Hit {
        Hit {
            t,
            tag: g.tag,
            albedo: if ctx.want_rgb {
                self.ground_colour(ctx, g)
            } else {
                [0.0; 3]
            },
            normal: [0.0, 0.0, 1.0],
            ground: true,
            sky: false,
            prim: u32::MAX,
        }
    }

    /// [`Renderer::ground`] at `t` along the ray with planar direction (dx, dy).
    #[inline(always)]
    fn ground_at(&self, ctx: &Ctx, dx: f32, dy: f32, t: f32) -> Ground {
        self.ground(ctx.ox + t * dx, ctx.oy + t * dy)
    }

    /// What the ground is at (x, y); [`Renderer::ground_colour`] gives its colour.
    #[inline(always)]
    fn ground(&self, x: f32, y: f32) -> Ground {
        let world = self.world;
        let (xd, yd) = (x as f64, y as f64);
        let cands = world.seg_grid.at(xd, yd);
        let at = |tag: u8, surface: Surface, bound: f32| Ground {
            x,
            y,
            tag,
            surface,
            bound,
        };
        // Off the route's reach (no candidate segments) the road edge is over 0.5 m away.
        let mut terrain_edge = 0.5f32;
        // Whether a side street may cover (x, y), and whether it was already looked up.
        let (mut near_crossing, mut side_tried) = (false, false);
        if !cands.is_empty() {
            // The nearest candidate (the first of equally near ones), as `Route::project_on`
            // ranks them.
            let (mut bk, mut best) = (cands[0] as usize, self.segs[cands[0] as usize].near(xd, yd));
            for &k in &cands[1..] {
                let p = self.segs[k as usize].near(xd, yd);
                if p.1 < best.1 {
                    (bk, best) = (k as usize, p);
                }
            }
            let a = best.1 as f32;
            let rh = world.road_half as f32;
            // A side street opening on this side of the route, if (x, y) is in its mouth.
            let mut mouth = false;
            let mut opening = false;
            // Lower bound of the distance to the nearest road/raised boundary.
            let mut bound = (a - rh).abs();
            for c in &world.crossings {
                if let Some((along, across)) = c.local(xd, yd, c.half_width + world.sidewalk) {
                    bound = 0.0;
                    near_crossing = true;
                    if c.on_arm(along) && across.abs() < c.half_width + world.sidewalk {
                        mouth = true;
                        opening |= across.abs() < c.half_width + 0.3;
                    }
                }
            }
            if a < rh {
                let params = world.params;
                // The foot's arc length is needed only here (it may take an atan2).
                let centre = a < 0.08
                    && (!params.centre_dashed
                        || (world.route.project_on(bk, xd, yd).s as f32).rem_euclid(6.0) < 3.0);
                let edge = params.edge_lines && a > rh - 0.32 && a < rh - 0.17 && !opening;
                if centre || edge {
                    return at(tags::ROAD_LINE, Surface::RouteLine { centre }, bound);
                }
                let lat = best.0 as f32;
                // Wheel tracks of the lanes (for snow).
                let track = ((lat.abs() - rh / 2.0).abs() - 0.8).abs() < 0.35;
                return at(tags::ROAD, Surface::Road { track }, bound);
            }
            if mouth {
                side_tried = true;
                if let Some((tag, surface)) = self.side_street(xd, yd) {
                    return at(tag, surface, 0.0);
                }
            }
            let sw = world.sidewalk as f32;
            if a < rh + sw {
                let kerb = a < rh + 0.2;
                return at(tags::SIDEWALK, Surface::Sidewalk { kerb }, bound);
            }
            terrain_edge = bound;
        } else if world.crossings.iter().any(|c| {
            c.local(xd, yd, c.half_width + world.sidewalk + 1.0)
                .is_some()
        }) {
            terrain_edge = 0.0;
            near_crossing = true;
        }
        // (`side_street` finds nothing where no crossing is near.)
        if near_crossing && !side_tried {
            if let Some((tag, surface)) = self.side_street(xd, yd) {
                return at(tag, surface, 0.0);
            }
        }
        at(tags::TERRAIN, Surface::Terrain, terrain_edge)
    }

    /// The colour of the ground `g`: its surface's, textured at its point, under snow.
    #[inline(always)]
    fn ground_colour(&self, ctx: &Ctx, g: &Ground) -> [f32; 3] {
        let world = self.world;
        let (x, y) = (g.x, g.y);
        let snow = if ctx.kind == WeatherKind::Snow {
            ctx.sev
        } else {
            0.0
        };
        let tex = || hash::lattice(world.texture_seed, x * 3.0, y * 3.0);
        let road = |cover: f32| {
            let base = scale(self.road, 0.92 + 0.16 * tex());
            mix(base, [0.9, 0.91, 0.94], snow * cover)
        };
        let line = |c: [f32; 3]| mix(c, [0.93, 0.94, 0.97], snow * 0.6);
        match g.surface {
            Surface::RouteLine { centre: true } => line(self.line),
            Surface::RouteLine { centre: false } => line(self.edge_line),
            Surface::Road { track } => road(if track { 0.15 } else { 0.75 }),
            Surface::SideLine { zebra: true } => line([0.9, 0.9, 0.88]),
            Surface::SideLine { zebra: false } => line(self.line),
            Surface::SideRoad => road(0.75),
            Surface::Sidewalk { kerb } => {
                let base = if kerb {
                    [0.72, 0.72, 0.7]
                } else {
                    let tile = hash::lattice(world.texture_seed ^ 7, x / 1.2, y / 1.2);
                    scale(self.sidewalk, 0.9 + 0.15 * tile)
                };
                mix(base, [0.92, 0.93, 0.96], snow * 0.85)
            }
            Surface::Terrain => {
                let tex = tex();
                let patch = hash::lattice(world.texture_seed ^ 3, x / 7.0, y / 7.0);
                let base = scale(self.terrain, 0.8 + 0.2 * tex + 0.15 * patch);
                mix(base, [0.93, 0.94, 0.97], snow * 0.92)
            }
        }
    }

    /// The side street at (x, y), when the point lies on one: carriageway with a dashed centre
    /// line and a zebra crossing at the mouth, sidewalks with a kerb band.
    #[inline(always)]
    fn side_street(&self, x: f64, y: f64) -> Option<(u8, Surface)> {
        let world = self.world;
        let sw = world.sidewalk;
        let rh = world.road_half;
        for c in &world.crossings {
            let Some((along, across)) = c.local(x, y, c.half_width + sw) else {
                continue;
            };
            let w = across.abs();
            if !c.on_arm(along) || w >= c.half_width + sw || along.abs() < rh {
                continue;
            }
            if w < c.half_width {
                let u = along.abs() - rh;
                let zebra = (0.8..3.8).contains(&u)
                    && (across + c.half_width).rem_euclid(1.0) < 0.5
                    && w < c.half_width - 0.3;
                let centre = w < 0.08 && u > 5.0 && u.rem_euclid(6.0) < 3.0;
                if zebra || centre {
                    return Some((tags::ROAD_LINE, Surface::SideLine { zebra }));
                }
                return Some((tags::ROAD, Surface::SideRoad));
            }
            let kerb = w < c.half_width + 0.2;
            return Some((tags::SIDEWALK, Surface::Sidewalk { kerb }));
        }
        None
    }
}
