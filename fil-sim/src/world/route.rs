//! The route centreline: a closed chain of straight lines and circular arcs, parametrised by
//! arc length `s`; and its generation ([`gen_route`]).

use super::style::StyleParams;
use super::{range, OBSTACLE_WINDOW};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{PI, TAU};

/// Wraps an angle into (-pi, pi].
pub(crate) fn wrap_angle(a: f64) -> f64 {
    let mut x = a % TAU;
    if x <= -PI {
        x += TAU;
    } else if x > PI {
        x -= TAU;
    }
    x
}

/// Shape of one route piece.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum SegKind {
    /// A straight line.
    Line,
    /// A circular arc; `dir` = +1 turns left (counter-clockwise), -1 right.
    Arc {
        cx: f64,
        cy: f64,
        radius: f64,
        dir: f64,
    },
}

/// One route piece starting at arc length `s0`.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Segment {
    pub s0: f64,
    pub len: f64,
    pub x0: f64,
    pub y0: f64,
    pub h0: f64,
    pub kind: SegKind,
    /// sin and cos of `h0`, and both end points (cached: projections are the renderer's
    /// innermost ground lookup).
    sc0: (f64, f64),
    ends: [(f64, f64); 2],
}

/// Where a point lies relative to the route.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Projection {
    /// Arc length of the foot point, in [0, length).
    pub s: f64,
    /// Signed lateral distance, left of the driving direction positive.
    pub lat: f64,
    /// Distance to the centreline (|lat| unless the foot is clamped to an end).
    pub dist: f64,
}

impl Segment {
    /// A segment of `len` metres from (x0, y0) with heading `h0`, starting at arc length `s0`.
    pub fn new(s0: f64, len: f64, x0: f64, y0: f64, h0: f64, kind: SegKind) -> Segment {
        let mut g = Segment {
            s0,
            len,
            x0,
            y0,
            h0,
            kind,
            sc0: h0.sin_cos(),
            ends: [(x0, y0); 2],
        };
        let (bx, by, _) = g.point(len);
        g.ends[1] = (bx, by);
        g
    }

    /// Position and heading at `ds` metres into the segment.
    pub fn point(&self, ds: f64) -> (f64, f64, f64) {
        match self.kind {
            SegKind::Line => {
                let (s, c) = self.sc0;
                (self.x0 + ds * c, self.y0 + ds * s, self.h0)
            }
            SegKind::Arc {
                cx,
                cy,
                radius,
                dir,
            } => {
                let h = self.h0 + dir * ds / radius;
                let (s, c) = h.sin_cos();
                (cx + dir * radius * s, cy - dir * radius * c, h)
            }
        }
    }

    /// Curvature (1/m, left positive).
    pub fn curvature(&self) -> f64 {
        match self.kind {
            SegKind::Line => 0.0,
            SegKind::Arc { radius, dir, .. } => dir / radius,
        }
    }

    /// Projects a point onto this segment: (ds clamped, lateral, distance).
    pub fn project(&self, x: f64, y: f64) -> (f64, f64, f64) {
        match self.kind {
            SegKind::Line => {
                let (s, c) = self.sc0;
                let dx = x - self.x0;
                let dy = y - self.y0;
                let along = dx * c + dy * s;
                let lat = -dx * s + dy * c;
                if along < 0.0 {
                    (0.0, lat, (dx * dx + dy * dy).sqrt())
                } else if along > self.len {
                    let ex = dx - self.len * c;
                    let ey = dy - self.len * s;
                    (self.len, lat, (ex * ex + ey * ey).sqrt())
                } else {
                    (along, lat, lat.abs())
                }
            }
            SegKind::Arc {
                cx,
                cy,
                radius,
                dir,
            } => {
                let vx = x - cx;
                let vy = y - cy;
                let r = (vx * vx + vy * vy).sqrt();
                let h = if dir > 0.0 {
                    vx.atan2(-vy)
                } else {
                    (-vx).atan2(vy)
                };
                let mut ang = dir * (h - self.h0);
                ang = ang.rem_euclid(TAU);
                let sweep = self.len / radius;
                let lat = dir * (radius - r);
                if ang <= sweep {
                    (ang * radius, lat, lat.abs())
                } else {
                    // Outside the arc's sweep: nearer end.
                    let [(ax, ay), (bx, by)] = self.ends;
                    let da = ((x - ax).powi(2) + (y - ay).powi(2)).sqrt();
                    let db = ((x - bx).powi(2) + (y - by).powi(2)).sqrt();
                    if da < db {
                        (0.0, lat, da)
                    } else {
                        (self.len, lat, db)
                    }
                }
            }
        }
    }
}

/// A closed route.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Route {
    pub segs: Vec<Segment>,
    pub length: f64,
}

impl Route {
    /// Index of the segment holding arc length `s` (wrapped into the lap).
    pub fn seg_at(&self, s: f64) -> usize {
        let s = s.rem_euclid(self.length);
        match self
            .segs
            .binary_search_by(|g| g.s0.partial_cmp(&s).unwrap_or(std::cmp::Ordering::Less))
        {
            Ok(i) => i,
            Err(i) => i.saturating_sub(1),
        }
    }

    /// Position and heading of the centreline at `s`.
    pub fn point(&self, s: f64) -> (f64, f64, f64) {
        let s = s.rem_euclid(self.length);
        let g = &self.segs[self.seg_at(s)];
        g.point((s - g.s0).clamp(0.0, g.len))
    }

    /// Centreline curvature at `s`.
    pub fn curvature(&self, s: f64) -> f64 {
        self.segs[self.seg_at(s)].curvature()
    }

    /// Point at `s` shifted `lat` metres to the left.
    pub fn offset_point(&self, s: f64, lat: f64) -> (f64, f64, f64) {
        let (x, y, h) = self.point(s);
        let (sn, cs) = h.sin_cos();
        (x - lat * sn, y + lat * cs, h)
    }

    /// Projects a point onto segment `i`.
    pub fn project_on(&self, i: usize, x: f64, y: f64) -> Projection {
        let g = &self.segs[i];
        let (ds, lat, dist) = g.project(x, y);
        // s0 + ds lies in [0, length] (+ rounding): wrap without fmod.
        let s = g.s0 + ds;
        Projection {
            s: if s >= self.length { s - self.length } else { s },
            lat,
            dist,
        }
    }

    /// Nearest projection over all segments.
    pub fn project(&self, x: f64, y: f64) -> Projection {
        let mut best = self.project_on(0, x, y);
        for i in 1..self.segs.len() {
            let p = self.project_on(i, x, y);
            if p.dist < best.dist {
                best = p;
            }
        }
        best
    }

    /// Samples the centreline every `step` metres.
    pub fn samples(&self, step: f64) -> Vec<(f64, f64, f64)> {
        let n = (self.length / step).ceil() as usize;
        (0..n)
            .map(|i| {
                let s = i as f64 * self.length / n as f64;
                let (x, y, _) = self.point(s);
                (s, x, y)
            })
            .collect()
    }
}

/// Builds a closed route: a star-shaped polygon whose corners are rounded with fillets.
pub(super) fn gen_route(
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

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> Route {
        // A 20 m straight, a left quarter arc of radius 10, repeated four times.
        let mut segs = Vec::new();
        let (mut x, mut y, mut h, mut s) = (0.0, 0.0, 0.0f64, 0.0);
        for _ in 0..4 {
            let line = Segment::new(s, 20.0, x, y, h, SegKind::Line);
            let (x1, y1, _) = line.point(20.0);
            segs.push(line);
            s += 20.0;
            let (sn, cs) = h.sin_cos();
            let arc = Segment::new(
                s,
                10.0 * PI / 2.0,
                x1,
                y1,
                h,
                SegKind::Arc {
                    cx: x1 - 10.0 * sn,
                    cy: y1 + 10.0 * cs,
                    radius: 10.0,
                    dir: 1.0,
                },
            );
            let (x2, y2, h2) = arc.point(arc.len);
            s += arc.len;
            segs.push(arc);
            x = x2;
            y = y2;
            h = h2;
        }
        Route { segs, length: s }
    }

    #[test]
    fn closes_and_projects() {
        let r = square();
        let (x, y, h) = r.point(r.length - 1e-9);
        assert!(x.abs() < 1e-6 && y.abs() < 1e-6, "{x} {y}");
        assert!(wrap_angle(h - TAU).abs() < 1e-6);
        for i in 0..200 {
            let s = i as f64 * r.length / 200.0;
            for lat in [-3.0, 0.0, 2.5] {
                let (px, py, _) = r.offset_point(s, lat);
                let p = r.project(px, py);
                let ds = wrap_angle((p.s - s) / r.length * TAU) / TAU * r.length;
                assert!(ds.abs() < 1e-6, "s {s} got {}", p.s);
                assert!((p.lat - lat).abs() < 1e-6, "lat {lat} got {}", p.lat);
            }
        }
    }
}
