//! Render geometry: vertical prisms (oriented boxes, cylinders) and spheres, bucketed in a uniform
//! 2D grid, plus a coarse grid of route segments for classifying ground points.

use super::route::Route;

/// Footprint of a primitive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Shape {
    /// Box rotated about z: centre, half extents along its own axes, (cos, sin) of its yaw.
    Box {
        cx: f32,
        cy: f32,
        hx: f32,
        hy: f32,
        c: f32,
        s: f32,
    },
    /// Vertical cylinder.
    Cyl { cx: f32, cy: f32, r: f32 },
    /// Sphere centred at (cx, cy, cz) = (cx, cy, (z0 + z1) / 2).
    Sphere { cx: f32, cy: f32, r: f32 },
}

/// Surface finish of a primitive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Finish {
    Plain,
    /// Facade with a window grid.
    Windows,
    /// Leaves: speckled.
    Leaves,
    /// Cone/barrier stripes.
    Stripes,
}

/// One renderable primitive, spanning `z0..z1` vertically.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Prim {
    pub shape: Shape,
    pub z0: f32,
    pub z1: f32,
    pub tag: u8,
    pub color: [f32; 3],
    pub roof: [f32; 3],
    pub finish: Finish,
}

impl Prim {
    /// Bounding circle (centre, radius) of the footprint.
    pub fn circle(&self) -> (f32, f32, f32) {
        match self.shape {
            Shape::Box { cx, cy, hx, hy, .. } => (cx, cy, (hx * hx + hy * hy).sqrt()),
            Shape::Cyl { cx, cy, r } | Shape::Sphere { cx, cy, r } => (cx, cy, r),
        }
    }

    /// Interval of the 2D ray `o + t d` inside the footprint, with the entry face normal (2D).
    #[inline]
    pub fn interval(&self, ox: f32, oy: f32, dx: f32, dy: f32) -> Option<(f32, f32, [f32; 2])> {
        match self.shape {
            Shape::Box {
                cx,
                cy,
                hx,
                hy,
                c,
                s,
            } => {
                // Into the box frame.
                let px = (ox - cx) * c + (oy - cy) * s;
                let py = -(ox - cx) * s + (oy - cy) * c;
                let qx = dx * c + dy * s;
                let qy = -dx * s + dy * c;
                let (mut t0, mut t1) = (f32::NEG_INFINITY, f32::INFINITY);
                let mut n = [0.0f32, 0.0];
                if qx.abs() < 1e-12 {
                    if px.abs() > hx {
                        return None;
                    }
                } else {
                    let inv = 1.0 / qx;
                    let a = (-hx - px) * inv;
                    let b = (hx - px) * inv;
                    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
                    t0 = lo;
                    t1 = hi;
                    let sx = if qx > 0.0 { -1.0 } else { 1.0 };
                    n = [sx * c, sx * s];
                }
                if qy.abs() < 1e-12 {
                    if py.abs() > hy {
                        return None;
                    }
                } else {
                    let inv = 1.0 / qy;
                    let a = (-hy - py) * inv;
                    let b = (hy - py) * inv;
                    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
                    if lo > t0 {
                        t0 = lo;
                        let sy = if qy > 0.0 { -1.0 } else { 1.0 };
                        n = [-sy * s, sy * c];
                    }
                    t1 = t1.min(hi);
                }
                (t0 <= t1).then_some((t0, t1, n))
            }
            Shape::Cyl { cx, cy, r } | Shape::Sphere { cx, cy, r } => {
                let fx = ox - cx;
                let fy = oy - cy;
                let a = dx * dx + dy * dy;
                let b = fx * dx + fy * dy;
                let cc = fx * fx + fy * fy - r * r;
                let disc = b * b - a * cc;
                if disc < 0.0 {
                    return None;
                }
                let sq = disc.sqrt();
                let t0 = (-b - sq) / a;
                let t1 = (-b + sq) / a;
                let hx = fx + dx * t0;
                let hy = fy + dy * t0;
                Some((t0, t1, [hx / r, hy / r]))
            }
        }
    }
}

/// Lists, one per cell, packed one after the other: cell `k`'s items are
/// `items[start[k]..start[k + 1]]`, so a lookup reads two adjacent offsets and the items, not a
/// separate allocation per cell.
pub(crate) struct Packed<T> {
    start: Vec<u32>,
    items: Vec<T>,
}

impl<T: Copy> Packed<T> {
    /// Packs `lists` in their order.
    pub fn new(lists: &[Vec<T>]) -> Packed<T> {
        let mut start = Vec::with_capacity(lists.len() + 1);
        let mut items = Vec::with_capacity(lists.iter().map(Vec::len).sum());
        start.push(0);
        for l in lists {
            items.extend_from_slice(l);
            start.push(items.len() as u32);
        }
        Packed { start, items }
    }

    /// The items of cell `k`.
    #[inline]
    pub fn cell(&self, k: usize) -> &[T] {
        &self.items[self.start[k] as usize..self.start[k + 1] as usize]
    }
}

/// Uniform 2D grid of primitive indices.
pub(crate) struct Grid {
    pub x0: f32,
    pub y0: f32,
    pub cell: f32,
    pub nx: usize,
    pub ny: usize,
    lists: Packed<u32>,
}

impl Grid {
    /// Buckets every primitive into the cells its bounding circle touches.
    pub fn build(prims: &[Prim], bounds: [f32; 4], cell: f32) -> Grid {
        let circles: Vec<(u32, f32, f32, f32)> = prims
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let (cx, cy, r) = p.circle();
                (i as u32, cx, cy, r)
            })
            .collect();
        Grid::from_circles(&circles, bounds, cell)
    }

    /// Buckets items into the cells their circles `(item, cx, cy, r)` touch; an item may come
    /// with several circles (consecutive entries), and is listed once per cell.
    pub fn from_circles(circles: &[(u32, f32, f32, f32)], bounds: [f32; 4], cell: f32) -> Grid {
        let [x0, y0, x1, y1] = bounds;
        let nx = (((x1 - x0) / cell).ceil() as usize).max(1);
        let ny = (((y1 - y0) / cell).ceil() as usize).max(1);
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); nx * ny];
        for &(i, cx, cy, r) in circles {
            let ia = (((cx - r - x0) / cell).floor().max(0.0) as usize).min(nx - 1);
            let ib = (((cx + r - x0) / cell).floor().max(0.0) as usize).min(nx - 1);
            let ja = (((cy - r - y0) / cell).floor().max(0.0) as usize).min(ny - 1);
            let jb = (((cy + r - y0) / cell).floor().max(0.0) as usize).min(ny - 1);
            for j in ja..=jb {
                for ii in ia..=ib {
                    let l = &mut lists[j * nx + ii];
                    if l.last() != Some(&i) {
                        l.push(i);
                    }
                }
            }
        }
        Grid {
            x0,
            y0,
            cell,
            nx,
            ny,
            lists: Packed::new(&lists),
        }
    }

    /// Items of cell (i, j).
    #[inline]
    pub fn cell_items(&self, i: usize, j: usize) -> &[u32] {
        self.lists.cell(j * self.nx + i)
    }

    /// Items of the cell holding (x, y); none outside the grid.
    #[inline]
    pub fn items_at(&self, x: f32, y: f32) -> &[u32] {
        let fx = (x - self.x0) / self.cell;
        let fy = (y - self.y0) / self.cell;
        if !(fx >= 0.0 && fy >= 0.0 && (fx as usize) < self.nx && (fy as usize) < self.ny) {
            return &[];
        }
        self.cell_items(fx as usize, fy as usize)
    }

    /// Walks the cells crossed by the 2D ray `o + t d` for t in [0, t_max] (DDA), calling `f`
    /// with each cell's items.
    pub fn walk(&self, ox: f32, oy: f32, dx: f32, dy: f32, t_max: f32, mut f: impl FnMut(&[u32])) {
        let fx = (ox - self.x0) / self.cell;
        let fy = (oy - self.y0) / self.cell;
        let gx = dx / self.cell;
        let gy = dy / self.cell;
        // Clip the ray to the grid box.
        let (mut ta, mut tb) = (0.0f32, t_max);
        for (f0, g, n) in [(fx, gx, self.nx as f32), (fy, gy, self.ny as f32)] {
            if g.abs() < 1e-12 {
                if f0 < 0.0 || f0 >= n {
                    return;
                }
            } else {
                let a = (0.0 - f0) / g;
                let b = (n - f0) / g;
                ta = ta.max(a.min(b));
                tb = tb.min(a.max(b));
            }
        }
        if ta > tb {
            return;
        }
        let px = fx + gx * ta;
        let py = fy + gy * ta;
        let mut i = (px.floor() as i64).clamp(0, self.nx as i64 - 1);
        let mut j = (py.floor() as i64).clamp(0, self.ny as i64 - 1);
        let step_i: i64 = if gx > 0.0 { 1 } else { -1 };
        let step_j: i64 = if gy > 0.0 { 1 } else { -1 };
        let next = |p: f32, g: f32, c: i64| -> (f32, f32) {
            if g.abs() < 1e-12 {
                (f32::INFINITY, f32::INFINITY)
            } else if g > 0.0 {
                (((c + 1) as f32 - p) / g, 1.0 / g)
            } else {
                ((c as f32 - p) / g, -1.0 / g)
            }
        };
        let (mut tx, dtx) = next(px, gx, i);
        let (mut ty, dty) = next(py, gy, j);
        tx += ta;
        ty += ta;
        loop {
            f(self.cell_items(i as usize, j as usize));
            let t_next = tx.min(ty);
            if t_next > tb {
                break;
            }
            if tx < ty {
                tx += dtx;
                i += step_i;
                if i < 0 || i >= self.nx as i64 {
                    break;
                }
            } else {
                ty += dty;
                j += step_j;
                if j < 0 || j >= self.ny as i64 {
                    break;
                }
            }
        }
    }
}

/// Coarse grid listing, per cell, the route segments that may be within `reach` metres.
pub(crate) struct SegGrid {
    x0: f64,
    y0: f64,
    /// `1 / cell`; the cell size is a power of two, so `(x - x0) * inv_cell` is exactly
    /// `(x - x0) / cell` (both round the same real number) without the division.
    inv_cell: f64,
    nx: usize,
    ny: usize,
    lists: Packed<u16>,
}

impl SegGrid {
    /// Lists, for each cell of `cell` metres (a power of two) over `bounds`, the segments whose
    /// distance from the cell's centre is at most `reach` plus half its diagonal.
    pub fn build(route: &Route, bounds: [f64; 4], cell: f64, reach: f64) -> SegGrid {
        assert!(
            cell > 0.0 && cell.log2().fract() == 0.0,
            "segment grid cell {cell} m is not a power of two"
        );
        let [x0, y0, x1, y1] = bounds;
        let nx = (((x1 - x0) / cell).ceil() as usize).max(1);
        let ny = (((y1 - y0) / cell).ceil() as usize).max(1);
        let half_diag = cell * std::f64::consts::FRAC_1_SQRT_2;
        let mut lists = vec![Vec::new(); nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let cx = x0 + (i as f64 + 0.5) * cell;
                let cy = y0 + (j as f64 + 0.5) * cell;
                for k in 0..route.segs.len() {
                    if route.project_on(k, cx, cy).dist <= reach + half_diag {
                        lists[j * nx + i].push(k as u16);
                    }
                }
            }
        }
        SegGrid {
            x0,
            y0,
            inv_cell: 1.0 / cell,
            nx,
            ny,
            lists: Packed::new(&lists),
        }
    }

    /// Candidate segments near (x, y).
    #[inline]
    pub fn at(&self, x: f64, y: f64) -> &[u16] {
        let fi = ((x - self.x0) * self.inv_cell).floor();
        let fj = ((y - self.y0) * self.inv_cell).floor();
        if fi < 0.0 || fj < 0.0 || fi >= self.nx as f64 || fj >= self.ny as f64 {
            return &[];
        }
        self.lists.cell(fj as usize * self.nx + fi as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_box(cx: f32, cy: f32, yaw: f32) -> Prim {
        Prim {
            shape: Shape::Box {
                cx,
                cy,
                hx: 1.0,
                hy: 0.5,
                c: yaw.cos(),
                s: yaw.sin(),
            },
            z0: 0.0,
            z1: 1.0,
            tag: 3,
            color: [0.5; 3],
            roof: [0.5; 3],
            finish: Finish::Plain,
        }
    }

    #[test]
    fn box_interval_matches_axis_aligned_case() {
        let p = unit_box(10.0, 0.0, 0.0);
        let (t0, t1, n) = p.interval(0.0, 0.0, 1.0, 0.0).unwrap();
        assert!((t0 - 9.0).abs() < 1e-5 && (t1 - 11.0).abs() < 1e-5);
        assert!((n[0] + 1.0).abs() < 1e-6);
        assert!(p.interval(0.0, 2.0, 1.0, 0.0).is_none());
        // Rotated 90 degrees: now 1 m wide along x.
        let q = unit_box(10.0, 0.0, std::f32::consts::FRAC_PI_2);
        let (t0, t1, _) = q.interval(0.0, 0.0, 1.0, 0.0).unwrap();
        assert!(
            (t0 - 9.5).abs() < 1e-4 && (t1 - 10.5).abs() < 1e-4,
            "{t0} {t1}"
        );
    }

    #[test]
    fn grid_walk_finds_the_box() {
        let prims = vec![unit_box(30.0, 30.0, 0.3), unit_box(-30.0, 10.0, 0.0)];
        let g = Grid::build(&prims, [-50.0, -50.0, 50.0, 50.0], 8.0);
        let mut seen = Vec::new();
        g.walk(0.0, 0.0, 1.0, 1.0, 100.0, |items| {
            seen.extend_from_slice(items)
        });
        assert!(seen.contains(&0));
        assert!(!seen.contains(&1));
        // From outside the grid, pointing in.
        let mut seen = Vec::new();
        g.walk(-80.0, 10.0, 1.0, 0.0, 200.0, |items| {
            seen.extend_from_slice(items)
        });
        assert!(seen.contains(&1));
    }
}
