//! The scenery of a world: the [`Builder`] that places side-street crossings, kerbs, buildings,
//! fences and hedges, trees and street lamps along a generated route (render primitives and
//! static colliders), and the shadow grid of what it placed. Obstacles and challenges are placed
//! by the same builder, in [`super::challenges`].

use super::range;
use super::route::{Route, SegKind};
use super::scene::{Finish, Grid, Prim, Shape};
use super::style::StyleParams;
use super::tags;
use super::{ColShape, ColliderKind, Crossing, Obstacle, StaticCollider, OBSTACLE_WINDOW};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// An RGB colour of bytes as floats in [0, 1].
pub(super) fn col(c: [u8; 3]) -> [f32; 3] {
    [
        c[0] as f32 / 255.0,
        c[1] as f32 / 255.0,
        c[2] as f32 / 255.0,
    ]
}

/// An oriented rectangle for overlap tests.
#[derive(Clone, Copy)]
pub(super) struct Rect {
    pub(super) cx: f64,
    pub(super) cy: f64,
    pub(super) hx: f64,
    pub(super) hy: f64,
    pub(super) yaw: f64,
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
pub(super) fn shadow_grid(prims: &[Prim], sun: [f32; 3], bounds: [f32; 4]) -> Grid {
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

/// Everything placed so far while a world is generated.
pub(super) struct Builder<'a> {
    pub(super) route: &'a Route,
    pub(super) p: &'static StyleParams,
    pub(super) rng: ChaCha8Rng,
    pub(super) road_half: f64,
    pub(super) sidewalk: f64,
    pub(super) prims: Vec<Prim>,
    pub(super) colliders: Vec<StaticCollider>,
    pub(super) rects: Vec<Rect>,
    pub(super) crossings: Vec<Crossing>,
}

#[allow(clippy::too_many_arguments)]
impl Builder<'_> {
    pub(super) fn push_box(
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

    pub(super) fn push_cyl(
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

    pub(super) fn push_sphere(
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
    pub(super) fn take_slot(&mut self, slots: &mut Vec<(f64, f64)>, gap: f64) -> Option<f64> {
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

    /// Side streets across straights, away from turns and obstacle windows, each arm as long as
    /// the rest of the route allows (up to 45 m); kept clear of buildings and trees.
    pub(super) fn crossings(&mut self, obstacles: &[Obstacle]) {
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
    pub(super) fn kerbs(&mut self) {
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

    pub(super) fn buildings(&mut self) {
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

    pub(super) fn fences_and_hedges(&mut self) {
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

    pub(super) fn trees(&mut self) {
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

    pub(super) fn lamps(&mut self) {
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
