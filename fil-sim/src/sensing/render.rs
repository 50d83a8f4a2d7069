//! The ray caster: one ray per pixel through a pinhole camera without pitch, so every pixel of a
//! column shares one horizontal direction. Each column walks the 2D grid once, collecting the
//! intervals of the prisms (boxes, cylinders) and spheres it crosses; each pixel then resolves its
//! nearest hit against those intervals and the analytic ground (road and markings on the road
//! plane; sidewalks, verges and terrain raised by a kerb of [`KERB_H`]; side streets), lit by the
//! sun with shadows cast by every primitive. RGB, depth and semantic come from the same hit.
//!
//! Only what the requested sensors need is computed: colours (textures, finishes, sun and shadow,
//! weather tints) only for RGB. The columns are compiled twice, for baseline x86-64 and for
//! x86-64-v3 (picked at run time); both run the same IEEE operations in the same order (Rust never
//! fuses a multiply and an add), so every path gives the same bytes.

use super::camera::{CameraConfig, SensorFrame};
use super::weather::{Degradation, Weather, WeatherKind};
use crate::hash;
use crate::world::route::{SegKind, Segment};
use crate::world::scene::{Finish, Shape};
use crate::world::{tags, Pose, World};
use fil_sensor::Sensor;
use rayon::prelude::*;

const NEAR: f32 = 0.05;
/// Height of the kerb: sidewalks, verges and terrain sit this far above the carriageway (m).
pub(crate) const KERB_H: f32 = 0.15;

/// The `noise_key` of [`Renderer::render`] for frame `frame` of episode `episode` rendered with
/// `seed`: `seed ^ episode * 0xD1B5_4A32_D192_ED03 ^ frame * 0x9E37_79B9_7F4A_7C15` (wrapping
/// multiplications). `fil render` passes each log's index among its inputs; `fil record` writes one
/// episode and passes 0, for which the key reduces to `seed ^ frame * 0x9E37_79B9_7F4A_7C15`, the
/// formula `record` has always used, so both commands keep their bytes. With the same seed,
/// rendering a log as the first input gives the same sensor noise as the frames `record` embedded.
pub fn noise_key(seed: u64, episode: u64, frame: u32) -> u64 {
    seed ^ episode.wrapping_mul(0xD1B5_4A32_D192_ED03)
        ^ u64::from(frame).wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

/// Renders sensor frames of one world.
pub struct Renderer<'w> {
    world: &'w World,
    cam: CameraConfig,
    col_u: Vec<f32>,
    row_v: Vec<f32>,
    road: [f32; 3],
    line: [f32; 3],
    edge_line: [f32; 3],
    sidewalk: [f32; 3],
    terrain: [f32; 3],
    c_rgb: Vec<u8>,
    c_depth: Vec<f32>,
    c_sem: Vec<u8>,
    /// Horizontal unit direction toward the sun and the rise of a sun ray per metre of it.
    sun_h: [f32; 2],
    sun_slope: f32,
    /// The route's segments, for the ground lookup.
    segs: Vec<SegView>,
    /// Per primitive, its footprint's bounding circle (x, y, radius) and its top.
    shadow_bounds: Vec<[f32; 4]>,
    /// Columns on rayon's threads (true) or all on the calling thread.
    parallel: bool,
    /// The calling thread's scratch, kept between serial frames.
    scratch: Option<Scratch>,
    /// Whether the CPU runs the x86-64-v3 build of the columns.
    #[cfg(target_arch = "x86_64")]
    v3: bool,
}

#[derive(Clone, Copy)]
struct Iv {
    t0: f32,
    t1: f32,
    idx: u32,
    n: [f32; 2],
}

struct Scratch {
    stamp: Vec<u32>,
    cur: u32,
    ivs: Vec<Iv>,
}

/// A route segment as the ground lookup sees it: the values `Segment::project` computes with, so
/// that [`SegView::near`] gives its lateral offset and distance bit for bit, mostly without the
/// atan2 it takes on arcs.
enum SegView {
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
    fn new(g: &Segment) -> SegView {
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
    fn near(&self, x: f64, y: f64) -> (f64, f64) {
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

/// Per-frame constants.
struct Ctx {
    ox: f32,
    oy: f32,
    oz: f32,
    cy: f32,
    sy: f32,
    kind: WeatherKind,
    sev: f32,
    beta: f32,
    vis: f32,
    airlight: [f32; 3],
    degrade: bool,
    key: u64,
    want_rgb: bool,
    /// Depth, semantic requested (their weather degradation is computed only then).
    want_depth: bool,
    want_semantic: bool,
    far: f32,
}

fn c3(c: [u8; 3]) -> [f32; 3] {
    [
        c[0] as f32 / 255.0,
        c[1] as f32 / 255.0,
        c[2] as f32 / 255.0,
    ]
}

#[inline]
fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

#[inline]
fn scale(a: [f32; 3], k: f32) -> [f32; 3] {
    [a[0] * k, a[1] * k, a[2] * k]
}

/// What a pixel's ray hit.
struct Hit {
    t: f32,
    tag: u8,
    albedo: [f32; 3],
    normal: [f32; 3],
    /// Ground (and not an object).
    ground: bool,
    sky: bool,
    /// Primitive hit (`u32::MAX` for ground and sky).
    prim: u32,
}

impl<'w> Renderer<'w> {
    /// A renderer for `world` seen through `camera`.
    pub fn new(world: &'w World, camera: CameraConfig) -> Self {
        let f = camera.focal();
        let w = camera.width as usize;
        let h = camera.height as usize;
        let cx = camera.width as f32 / 2.0;
        let cy = camera.horizon * camera.height as f32;
        let col_u = (0..w).map(|i| (cx - (i as f32 + 0.5)) / f).collect();
        let row_v = (0..h).map(|j| (cy - (j as f32 + 0.5)) / f).collect();
        let p = world.params;
        Renderer {
            world,
            cam: camera,
            col_u,
            row_v,
            road: c3(p.road),
            line: c3(p.centre_line),
            edge_line: [0.92, 0.92, 0.9],
            sidewalk: c3(p.sidewalk_col),
            terrain: c3(p.terrain),
            c_rgb: vec![0; w * h * 3],
            c_depth: vec![0.0; w * h],
            c_sem: vec![0; w * h],
            sun_h: {
                let horiz = world.sun[0].hypot(world.sun[1]).max(1e-6);
                [world.sun[0] / horiz, world.sun[1] / horiz]
            },
            sun_slope: world.sun[2] / world.sun[0].hypot(world.sun[1]).max(1e-6),
            segs: world.route.segs.iter().map(SegView::new).collect(),
            shadow_bounds: world
                .prims
                .iter()
                .map(|p| {
                    let (x, y, r) = p.circle();
                    [x, y, r, p.z1]
                })
                .collect(),
            parallel: true,
            scratch: None,
            #[cfg(target_arch = "x86_64")]
            v3: std::is_x86_feature_detected!("avx2")
                && std::is_x86_feature_detected!("bmi1")
                && std::is_x86_feature_detected!("bmi2")
                && std::is_x86_feature_detected!("lzcnt")
                && std::is_x86_feature_detected!("popcnt")
                && std::is_x86_feature_detected!("sse4.1")
                && std::is_x86_feature_detected!("sse4.2"),
        }
    }

    /// Whether [`render`](Self::render) spreads a frame's columns over rayon's threads (the
    /// default) or renders them all on the calling thread, for callers that run many renderers in
    /// parallel. Every pixel is the same either way.
    pub fn set_parallel(&mut self, parallel: bool) {
        self.parallel = parallel;
    }

    /// The camera this renderer uses.
    pub fn camera(&self) -> &CameraConfig {
        &self.cam
    }

    /// Renders the requested modalities from the car at `pose`. Deterministic in
    /// (world, pose, weather, degradation, noise_key); `noise_key` seeds particles and sensor noise.
    pub fn render(
        &mut self,
        pose: &Pose,
        modalities: &[Sensor],
        weather: &Weather,
        degradation: Degradation,
        noise_key: u64,
    ) -> SensorFrame {
        let (w, h) = (self.cam.width as usize, self.cam.height as usize);
        let (sy, cy) = (pose.yaw.sin() as f32, pose.yaw.cos() as f32);
        let sev = weather.severity.clamp(0.0, 1.0);
        let kind = if sev <= 0.0 {
            WeatherKind::Clear
        } else {
            weather.kind
        };
        let vis = if kind == WeatherKind::Clear {
            f32::INFINITY
        } else {
            weather.visibility_m()
        };
        let airlight = match kind {
            WeatherKind::Fog => [0.74, 0.76, 0.78],
            WeatherKind::Dust => [0.70, 0.56, 0.38],
            WeatherKind::Snow => [0.82, 0.84, 0.87],
            WeatherKind::Rain => [0.52, 0.55, 0.58],
            WeatherKind::Clear => [0.78, 0.85, 0.95],
        };
        let ctx = Ctx {
            ox: (pose.x + self.cam.mount_forward as f64 * pose.yaw.cos()) as f32,
            oy: (pose.y + self.cam.mount_forward as f64 * pose.yaw.sin()) as f32,
            oz: pose.z as f32 + self.cam.mount_height,
            cy,
            sy,
            kind,
            sev,
            beta: if vis.is_finite() {
                3.912 / vis
            } else {
                1.0 / 900.0
            },
            vis,
            airlight,
            degrade: degradation == Degradation::SensorPlausible && kind != WeatherKind::Clear,
            key: noise_key,
            want_rgb: modalities.contains(&Sensor::Rgb),
            want_depth: modalities.contains(&Sensor::Depth),
            want_semantic: modalities.contains(&Sensor::Semantic),
            far: self.cam.far_m,
        };
        let nprims = self.world.prims.len();
        let new_scratch = || Scratch {
            stamp: vec![0; nprims],
            cur: 0,
            ivs: Vec::with_capacity(64),
        };
        if !self.parallel {
            let mut rgb = std::mem::take(&mut self.c_rgb);
            let mut dep = std::mem::take(&mut self.c_depth);
            let mut sem = std::mem::take(&mut self.c_sem);
            let mut scr = self.scratch.take().unwrap_or_else(new_scratch);
            for i in 0..w {
                self.column(
                    &ctx,
                    i,
                    &mut scr,
                    &mut rgb[i * h * 3..(i + 1) * h * 3],
                    &mut dep[i * h..(i + 1) * h],
                    &mut sem[i * h..(i + 1) * h],
                );
            }
            self.scratch = Some(scr);
            self.c_rgb = rgb;
            self.c_depth = dep;
            self.c_sem = sem;
        } else {
            let mut rgb = std::mem::take(&mut self.c_rgb);
            let mut dep = std::mem::take(&mut self.c_depth);
            let mut sem = std::mem::take(&mut self.c_sem);
            let this = &*self;
            let chunk = 8usize;
            rgb.par_chunks_mut(h * 3 * chunk)
                .zip(dep.par_chunks_mut(h * chunk))
                .zip(sem.par_chunks_mut(h * chunk))
                .enumerate()
                .for_each_init(new_scratch, |scr, (ci, ((r, d), s))| {
                    let n = d.len() / h;
                    for k in 0..n {
                        let i = ci * chunk + k;
                        this.column(
                            &ctx,
                            i,
                            scr,
                            &mut r[k * h * 3..(k + 1) * h * 3],
                            &mut d[k * h..(k + 1) * h],
                            &mut s[k * h..(k + 1) * h],
                        );
                    }
                });
            self.c_rgb = rgb;
            self.c_depth = dep;
            self.c_sem = sem;
        }
        let mut frame = SensorFrame::default();
        if modalities.contains(&Sensor::Rgb) {
            let mut out = vec![0u8; w * h * 3];
            for i in 0..w {
                for j in 0..h {
                    let src = (i * h + j) * 3;
                    let dst = (j * w + i) * 3;
                    out[dst..dst + 3].copy_from_slice(&self.c_rgb[src..src + 3]);
                }
            }
            frame.rgb = Some(out);
        }
        if modalities.contains(&Sensor::Depth) {
            let mut out = vec![0f32; w * h];
            for i in 0..w {
                for j in 0..h {
                    out[j * w + i] = self.c_depth[i * h + j];
                }
            }
            frame.depth = Some(out);
        }
        if modalities.contains(&Sensor::Semantic) {
            let mut out = vec![0u8; w * h];
            for i in 0..w {
                for j in 0..h {
                    out[j * w + i] = self.c_sem[i * h + j];
                }
            }
            if ctx.degrade {
                degrade_semantic(&mut out, w, h, &ctx);
            }
            frame.semantic = Some(out);
        }
        frame
    }

    /// One column of the frame: [`Renderer::column_body`] compiled for the best instruction set the
    /// CPU has (the same IEEE operations in the same order, so the same pixels on every path).
    #[inline]
    fn column(
        &self,
        ctx: &Ctx,
        i: usize,
        scr: &mut Scratch,
        rgb: &mut [u8],
        dep: &mut [f32],
        sem: &mut [u8],
    ) {
        #[cfg(target_arch = "x86_64")]
        if self.v3 {
            // SAFETY: `v3` is set only when the CPU has these features.
            unsafe { self.column_v3(ctx, i, scr, rgb, dep, sem) };
            return;
        }
        self.column_body(ctx, i, scr, rgb, dep, sem)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,bmi1,bmi2,lzcnt,popcnt,sse4.1,sse4.2")]
    unsafe fn column_v3(
        &self,
        ctx: &Ctx,
        i: usize,
        scr: &mut Scratch,
        rgb: &mut [u8],
        dep: &mut [f32],
        sem: &mut [u8],
    ) {
        self.column_body(ctx, i, scr, rgb, dep, sem)
    }

    #[inline(always)]
    fn column_body(
        &self,
        ctx: &Ctx,
        i: usize,
        scr: &mut Scratch,
        rgb: &mut [u8],
        dep: &mut [f32],
        sem: &mut [u8],
    ) {
        let world = self.world;
        let u = self.col_u[i];
        let dx = ctx.cy - u * ctx.sy;
        let dy = ctx.sy + u * ctx.cy;
        scr.cur = scr.cur.wrapping_add(1);
        if scr.cur == 0 {
            scr.stamp.iter_mut().for_each(|s| *s = 0);
            scr.cur = 1;
        }
        scr.ivs.clear();
        let prims = &world.prims;
        {
            let Scratch { stamp, cur, ivs } = scr;
            let cur = *cur;
            world.grid.walk(ctx.ox, ctx.oy, dx, dy, ctx.far, |items| {
                for &k in items {
                    let k = k as usize;
                    if stamp[k] == cur {
                        continue;
                    }
                    stamp[k] = cur;
                    if let Some((t0, t1, n)) = prims[k].interval(ctx.ox, ctx.oy, dx, dy) {
                        if t1 > NEAR && t0 < ctx.far {
                            ivs.push(Iv {
                                t0,
                                t1,
                                idx: k as u32,
                                n,
                            });
                        }
                    }
                }
            });
            ivs.sort_unstable_by(|a, b| a.t0.total_cmp(&b.t0));
        }
        let len_h = (1.0 + u * u).sqrt();
        let h = self.row_v.len();
        for j in 0..h {
            let v = self.row_v[j];
            let hit = self.trace(ctx, dx, dy, v, &scr.ivs);
            let ray_len = (len_h * len_h + v * v).sqrt();
            let range = hit.t * ray_len;
            // Particles: rain streaks and snow flakes, in image space.
            let ph = if ctx.kind == WeatherKind::Clear {
                0
            } else {
                hash::hash3(ctx.key, i as u64, j as u64)
            };
            let particle = match ctx.kind {
                WeatherKind::Rain => {
                    let len = (h / 9).max(3);
                    let slant = i + j / 3;
                    let off = (hash::mix(ctx.key ^ slant as u64) % len as u64) as usize;
                    let seg = (j + off) / len;
                    hash::unit(hash::hash3(ctx.key, slant as u64, seg as u64)) < 0.05 * ctx.sev
                }
                WeatherKind::Snow => hash::unit(ph) < 0.03 * ctx.sev,
                _ => false,
            };
            // Depth and semantic.
            let mut d = hit.t.min(ctx.far);
            let mut tag = hit.tag;
            if ctx.degrade && ctx.want_depth {
                let (p_drop, sigma) = match ctx.kind {
                    WeatherKind::Rain => (0.10 * ctx.sev, 0.01 + 0.03 * ctx.sev),
                    WeatherKind::Snow => (0.14 * ctx.sev, 0.01 + 0.04 * ctx.sev),
                    WeatherKind::Dust => (0.08 * ctx.sev, 0.01 + 0.03 * ctx.sev),
                    WeatherKind::Fog => (0.02 * ctx.sev, 0.005 + 0.02 * ctx.sev),
                    WeatherKind::Clear => (0.0, 0.0),
                };
                let h2 = hash::mix(ph ^ 0xD1);
                if particle {
                    d = 0.5 + 2.5 * hash::unit(h2);
                } else if range > ctx.vis || hit.sky || hash::unit(h2) < p_drop {
                    d = ctx.far;
                } else {
                    d = (d * (1.0 + sigma * hash::normal(hash::mix(h2)))).clamp(NEAR, ctx.far);
                }
            }
            if ctx.degrade && ctx.want_semantic {
                if particle {
                    tag = tags::UNLABELED;
                } else if range > 0.7 * ctx.vis && !hit.sky {
                    tag = if v > 0.0 { tags::SKY } else { tags::UNLABELED };
                }
            }
            dep[j] = d;
            sem[j] = tag;
            if ctx.want_rgb {
                let c = self.shade(ctx, &hit, dx, dy, v, ray_len, range, particle, ph);
                // In [0.5, 255.5] (0 for NaN): through i32 truncates to the same byte as
                // `as u8`, without the saturation checks.
                let px = &mut rgb[j * 3..j * 3 + 3];
                for (p, c) in px.iter_mut().zip(c) {
                    *p = (c.clamp(0.0, 1.0) * 255.0 + 0.5) as i32 as u8;
                }
            }
        }
    }

    /// Nearest hit of the ray with planar direction (dx, dy) and vertical slope v.
    #[inline(always)]
    fn trace(&self, ctx: &Ctx, dx: f32, dy: f32, v: f32, ivs: &[Iv]) -> Hit {
        let world = self.world;
        let tg = if v < -1e-6 {
            ctx.oz / -v
        } else {
            f32::INFINITY
        };
        let mut best_t = tg;
        let mut best: Option<(u32, [f32; 3])> = None;
        for iv in ivs {
            if iv.t0 >= best_t {
                break;
            }
            let p = &world.prims[iv.idx as usize];
            match p.shape {
                Shape::Sphere { cx, cy, r } => {
                    let cz = 0.5 * (p.z0 + p.z1);
                    let fx = ctx.ox - cx;
                    let fy = ctx.oy - cy;
                    let fz = ctx.oz - cz;
                    let a = dx * dx + dy * dy + v * v;
                    let b = fx * dx + fy * dy + fz * v;
                    let c = fx * fx + fy * fy + fz * fz - r * r;
                    let disc = b * b - a * c;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / a;
                        if t > NEAR && t < best_t {
                            best_t = t;
                            let inv = 1.0 / r;
                            best = Some((
                                iv.idx,
                                [(fx + t * dx) * inv, (fy + t * dy) * inv, (fz + t * v) * inv],
                            ));
                        }
                    }
                }
                _ => {
                    let ta = iv.t0.max(NEAR);
                    if ta > iv.t1 {
                        continue;
                    }
                    let za = ctx.oz + v * ta;
                    if za >= p.z0 && za <= p.z1 {
                        if ta < best_t {
                            best_t = ta;
                            best = Some((iv.idx, [iv.n[0], iv.n[1], 0.0]));
                        }
                    } else if za > p.z1 && v < 0.0 {
                        let tt = (p.z1 - ctx.oz) / v;
                        if tt <= iv.t1 && tt < best_t {
                            best_t = tt;
                            best = Some((iv.idx, [0.0, 0.0, 1.0]));
                        }
                    } else if za < p.z0 && v > 0.0 {
                        let tb = (p.z0 - ctx.oz) / v;
                        if tb <= iv.t1 && tb < best_t {
                            best_t = tb;
                            best = Some((iv.idx, [0.0, 0.0, -1.0]));
                        }
                    }
                }
            }
        }
        // The raised surfaces (everything but the carriageway) sit KERB_H above the road plane:
        // a ray may meet them before the prim found against the road plane.
        if best.is_some() && tg.is_finite() {
            let t_raised = (ctx.oz - KERB_H) / -v;
            if best_t > t_raised {
                let g = self.ground_hit(ctx, dx, dy, v, tg);
                if g.t < best_t {
                    return g;
                }
            }
        }
        match best {
            Some((idx, normal)) => {
                let p = &world.prims[idx as usize];
                let x = ctx.ox + best_t * dx;
                let y = ctx.oy + best_t * dy;
                let z = ctx.oz + best_t * v;
                let top = normal[2] > 0.5;
                let mut albedo = if top { p.roof } else { p.color };
                match p.finish {
                    // The finishes only colour RGB.
                    _ if !ctx.want_rgb => {}
                    Finish::Windows if !top && normal[2].abs() < 0.5 => {
                        // Coordinate along the facade.
                        let along = x * -normal[1] + y * normal[0];
                        let fu = (along / 3.1).rem_euclid(1.0);
                        let fz = (z / 3.2).rem_euclid(1.0);
                        if z > 1.0
                            && z < p.z1 - 0.6
                            && (0.22..0.72).contains(&fu)
                            && (0.3..0.78).contains(&fz)
                        {
                            albedo = [0.2, 0.25, 0.32];
                        }
                    }
                    Finish::Leaves => {
                        let n =
                            hash::lattice(world.texture_seed, x * 2.3 + z * 1.7, y * 2.3 - z * 1.3);
                        albedo = scale(albedo, 0.75 + 0.5 * n);
                    }
                    Finish::Stripes if (z / 0.22).rem_euclid(2.0) < 1.0 && z > 0.1 => {
                        albedo = [0.95, 0.95, 0.95];
                    }
                    _ => {}
                }
                Hit {
                    t: best_t,
                    tag: p.tag,
                    albedo,
                    normal,
                    ground: false,
                    sky: false,
                    prim: idx,
                }
            }
            None if tg.is_finite() => self.ground_hit(ctx, dx, dy, v, tg),
            None => Hit {
                t: ctx.far,
                tag: tags::SKY,
                albedo: [0.0; 3],
                normal: [0.0; 3],
                ground: false,
                sky: true,
                prim: u32::MAX,
            },
        }
    }

    /// The ground hit of a ray that meets the road plane at `tg`: the raised surface (sidewalks,
    /// verges, terrain: everything but the carriageway, [`KERB_H`] up) where the ray reaches it
    /// first, else the kerb's vertical face where the ray passes under the raised edge, else the
    /// road. Only the surface that is shown gets a colour, and only when RGB is rendered.
    #[inline(always)]
    fn ground_hit(&self, ctx: &Ctx, dx: f32, dy: f32, v: f32, tg: f32) -> Hit {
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

    /// Whether the sun is hidden from the point (x, y, z) by any primitive other than `own`
    /// (ray toward the sun against the primitives whose shadow may fall in that cell).
    #[inline(always)]
    fn in_shadow(&self, x: f32, y: f32, z: f32, own: u32) -> bool {
        let world = self.world;
        let sun = world.sun;
        let [hx, hy] = self.sun_h;
        let slope = self.sun_slope;
        for &k in world.shadow_grid.items_at(x, y) {
            if k == own {
                continue;
            }
            // A cheap, conservative rejection on the footprint's bounding circle: the sun ray
            // passes beside it, it lies behind the point, or the ray is above its top where it
            // could first reach it (5 cm of slack for the rounding of the exact tests below).
            let [bx, by, br, top] = self.shadow_bounds[k as usize];
            let (fx, fy) = (x - bx, y - by);
            let along = -(fx * hx + fy * hy);
            let beside = (fx * hy - fy * hx).abs();
            if beside > br + 0.05
                || along + br < -0.05
                || z + slope * (along - br - 0.05).max(0.0) > top + 0.05
            {
                continue;
            }
            let p = &world.prims[k as usize];
            let hit = match p.shape {
                Shape::Sphere { cx, cy, r } => {
                    let (fx, fy, fz) = (x - cx, y - cy, z - 0.5 * (p.z0 + p.z1));
                    let b = fx * sun[0] + fy * sun[1] + fz * sun[2];
                    let disc = b * b - (fx * fx + fy * fy + fz * fz - r * r);
                    disc >= 0.0 && -b + disc.sqrt() > 0.0
                }
                _ => match p.interval(x, y, hx, hy) {
                    Some((t0, t1, _)) if t1 >= 0.0 => {
                        let za = z + slope * t0.max(0.0);
                        let zb = z + slope * t1;
                        za <= p.z1 && zb >= p.z0
                    }
                    _ => false,
                },
            };
            if hit {
                return true;
            }
        }
        false
    }

    #[inline(always)]
    fn sky(&self, ctx: &Ctx, dx: f32, dy: f32, v: f32, ray_len: f32) -> [f32; 3] {
        let el = (v / ray_len).max(0.0);
        let sun = self.world.sun;
        let cos_sun = (dx * sun[0] + dy * sun[1] + v * sun[2]) / ray_len;
        let mut c = mix([0.75, 0.84, 0.95], [0.32, 0.52, 0.86], el.sqrt());
        let glow = cos_sun.max(0.0).powi(24) * 0.35 + if cos_sun > 0.9993 { 1.0 } else { 0.0 };
        c = mix(c, [1.0, 0.97, 0.9], glow.min(1.0));
        let overcast = match ctx.kind {
            WeatherKind::Clear => 0.0,
            WeatherKind::Dust => 0.5 * ctx.sev,
            _ => (0.4 + 0.6 * ctx.sev).min(1.0),
        };
        mix(c, scale(ctx.airlight, 1.0 - 0.15 * el), overcast)
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn shade(
        &self,
        ctx: &Ctx,
        hit: &Hit,
        dx: f32,
        dy: f32,
        v: f32,
        ray_len: f32,
        range: f32,
        particle: bool,
        ph: u64,
    ) -> [f32; 3] {
        let mut c = if hit.sky {
            self.sky(ctx, dx, dy, v, ray_len)
        } else {
            let sun = self.world.sun;
            let mut ndl =
                (hit.normal[0] * sun[0] + hit.normal[1] * sun[1] + hit.normal[2] * sun[2]).max(0.0);
            if ndl > 0.0 {
                let n = hit.normal;
                let x = ctx.ox + hit.t * dx + 0.03 * n[0];
                let y = ctx.oy + hit.t * dy + 0.03 * n[1];
                let z = ctx.oz + hit.t * v + 0.03 * n[2];
                if self.in_shadow(x, y, z, hit.prim) {
                    ndl = 0.0;
                }
            }
            let sun_k = match ctx.kind {
                WeatherKind::Clear => 1.0,
                WeatherKind::Dust => 1.0 - 0.4 * ctx.sev,
                _ => 1.0 - 0.7 * ctx.sev,
            };
            let mut albedo = hit.albedo;
            if ctx.kind == WeatherKind::Snow
                && !hit.ground
                && (hit.normal[2] > 0.5 || hit.tag == tags::VEGETATION)
            {
                let k = if hit.normal[2] > 0.5 {
                    0.9
                } else {
                    0.45 * hit.normal[2].max(0.0) + 0.2
                };
                albedo = mix(albedo, [0.92, 0.93, 0.96], ctx.sev * k);
            }
            let mut c = scale(albedo, 0.55 + 0.65 * ndl * sun_k);
            if ctx.kind == WeatherKind::Rain {
                c = scale(c, 1.0 - 0.35 * ctx.sev);
                if hit.tag == tags::ROAD || hit.tag == tags::ROAD_LINE || hit.tag == tags::SIDEWALK
                {
                    // Wet surfaces reflect the overcast sky.
                    let refl = self.sky(ctx, dx, dy, -v, ray_len);
                    c = mix(scale(c, 0.7), refl, 0.35 * ctx.sev);
                }
            }
            c
        };
        match ctx.kind {
            WeatherKind::Dust => {
                let k = ctx.sev;
                c = [c[0], c[1] * (1.0 - 0.08 * k), c[2] * (1.0 - 0.25 * k)];
            }
            WeatherKind::Snow => {}
            _ => {}
        }
        if !hit.sky {
            let f = (-ctx.beta * range).exp();
            c = mix(ctx.airlight, c, f);
        }
        if particle {
            c = match ctx.kind {
                WeatherKind::Rain => mix(c, [0.82, 0.84, 0.88], 0.45),
                _ => mix(c, [0.97, 0.97, 0.98], 0.85 + 0.15 * hash::unit(ph)),
            };
        }
        c
    }
}

/// Semantic degradation a perception model would show: flipped blobs and noisy boundaries.
fn degrade_semantic(img: &mut [u8], w: usize, h: usize, ctx: &Ctx) {
    let (p_blob, p_edge) = match ctx.kind {
        WeatherKind::Fog => (0.02 * ctx.sev, 0.2 * ctx.sev),
        WeatherKind::Clear => (0.0, 0.0),
        _ => (0.05 * ctx.sev, 0.4 * ctx.sev),
    };
    let src = img.to_vec();
    // Noisy boundaries: take a neighbour's label.
    for j in 1..h {
        for i in 1..w {
            let k = j * w + i;
            let (l, u) = (src[k - 1], src[k - w]);
            if l != src[k] || u != src[k] {
                let hh = hash::hash3(ctx.key ^ 0xB0, i as u64, j as u64);
                if hash::unit(hh) < p_edge {
                    img[k] = if hh & 1 == 0 { l } else { u };
                }
            }
        }
    }
    // Blobs: discs of a wrong label.
    const CONFUSE: [u8; 6] = [
        tags::ROAD,
        tags::SIDEWALK,
        tags::TERRAIN,
        tags::BUILDING,
        tags::VEGETATION,
        tags::UNLABELED,
    ];
    let cell = 6usize;
    for bj in 0..h.div_ceil(cell) {
        for bi in 0..w.div_ceil(cell) {
            let hh = hash::hash3(ctx.key ^ 0xB10B, bi as u64, bj as u64);
            if hash::unit(hh) >= p_blob {
                continue;
            }
            let label = CONFUSE[(hash::mix(hh) % CONFUSE.len() as u64) as usize];
            let r = 1.5 + 2.0 * hash::unit(hash::mix(hh ^ 1));
            let cx = (bi * cell) as f32 + cell as f32 * hash::unit(hash::mix(hh ^ 2));
            let cy = (bj * cell) as f32 + cell as f32 * hash::unit(hash::mix(hh ^ 3));
            let (i0, i1) = ((cx - r).max(0.0) as usize, ((cx + r) as usize + 1).min(w));
            let (j0, j1) = ((cy - r).max(0.0) as usize, ((cy + r) as usize + 1).min(h));
            for j in j0..j1 {
                for i in i0..i1 {
                    let ddx = i as f32 + 0.5 - cx;
                    let ddy = j as f32 + 0.5 - cy;
                    if ddx * ddx + ddy * ddy <= r * r {
                        img[j * w + i] = label;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensing::palette::CARLA_TAGS;
    use crate::world::style::Style;
    use crate::world::WorldSpec;

    const ALL: [Sensor; 3] = [Sensor::Rgb, Sensor::Depth, Sensor::Semantic];

    fn scene() -> (World, Pose) {
        let w = World::generate(&WorldSpec::new(Style::Town, 5)).unwrap();
        let s = w.obstacles()[0].s - 14.0;
        let p = w.pose_at(s, w.ego_lane_offset());
        (w, p)
    }

    fn luma_std(rgb: &[u8]) -> f64 {
        let l: Vec<f64> = rgb
            .chunks(3)
            .map(|c| 0.3 * c[0] as f64 + 0.59 * c[1] as f64 + 0.11 * c[2] as f64)
            .collect();
        let m = l.iter().sum::<f64>() / l.len() as f64;
        (l.iter().map(|x| (x - m).powi(2)).sum::<f64>() / l.len() as f64).sqrt()
    }

    fn mean(rgb: &[u8], ch: usize) -> f64 {
        rgb.chunks(3).map(|c| c[ch] as f64).sum::<f64>() / (rgb.len() / 3) as f64
    }

    #[test]
    fn noise_key_of_episode_0_is_records_formula() {
        for (seed, frame) in [(0u64, 0u32), (7, 1), (u64::MAX, 12_345)] {
            assert_eq!(
                noise_key(seed, 0, frame),
                seed ^ u64::from(frame).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            );
        }
        // Pinned: a change here changes every rendered dataset and recorded camera frame.
        assert_eq!(noise_key(7, 2, 3), 0x79cc_f949_defa_ae3e);
        assert_ne!(noise_key(7, 1, 3), noise_key(7, 2, 3));
    }

    #[test]
    fn same_inputs_same_bytes() {
        let (w, p) = scene();
        let mut r = Renderer::new(&w, CameraConfig::default());
        let rain = Weather::new(WeatherKind::Rain);
        let a = r.render(&p, &ALL, &rain, Degradation::SensorPlausible, 7);
        let b = r.render(&p, &ALL, &rain, Degradation::SensorPlausible, 7);
        assert_eq!(a, b);
        let mut r2 = Renderer::new(&w, CameraConfig::default());
        assert_eq!(
            a,
            r2.render(&p, &ALL, &rain, Degradation::SensorPlausible, 7)
        );
        let c = r.render(&p, &ALL, &rain, Degradation::SensorPlausible, 8);
        assert_ne!(a.rgb, c.rgb, "particles follow the noise key");
    }

    #[test]
    fn ground_projection_matches_the_routes_bit_for_bit() {
        let mut arcs = 0;
        for style in Style::ALL {
            let w = World::generate(&WorldSpec::new(style, 9)).unwrap();
            let r = Renderer::new(&w, CameraConfig::default());
            let mut x = 0x2545_F491_4F6C_DD1Du64;
            let mut next = move || {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x >> 11) as f64 / (1u64 << 53) as f64
            };
            for (g, view) in w.route.segs.iter().zip(&r.segs) {
                let mut pts = Vec::new();
                for _ in 0..200 {
                    let (px, py, _) = g.point(next() * g.len);
                    pts.push((px + 30.0 * (next() - 0.5), py + 30.0 * (next() - 0.5)));
                }
                if let SegKind::Arc { cx, cy, .. } = g.kind {
                    arcs += 1;
                    // Points on the rays through the arc's ends, where the sweep test is closest.
                    for end in [0.0, g.len] {
                        for eps in [-1e-3, -1e-9, -1e-12, 0.0, 1e-12, 1e-9, 1e-3] {
                            let (ex, ey, _) = g.point(end + eps);
                            for k in [0.2, 0.9, 1.0, 1.1, 3.0] {
                                pts.push((cx + k * (ex - cx), cy + k * (ey - cy)));
                            }
                        }
                    }
                    pts.push((cx, cy));
                }
                for (px, py) in pts {
                    let (_, lat, dist) = g.project(px, py);
                    let (l, d) = view.near(px, py);
                    assert_eq!(
                        (l.to_bits(), d.to_bits()),
                        (lat.to_bits(), dist.to_bits()),
                        "{style} at ({px}, {py})"
                    );
                }
            }
        }
        assert!(arcs > 10, "{arcs}");
    }

    /// `Renderer::in_shadow` without its bounding-circle rejection: the exact tests alone.
    fn in_shadow_exact(r: &Renderer, x: f32, y: f32, z: f32) -> bool {
        let world = r.world;
        let sun = world.sun;
        let [hx, hy] = r.sun_h;
        world.shadow_grid.items_at(x, y).iter().any(|&k| {
            let p = &world.prims[k as usize];
            match p.shape {
                Shape::Sphere { cx, cy, r } => {
                    let (fx, fy, fz) = (x - cx, y - cy, z - 0.5 * (p.z0 + p.z1));
                    let b = fx * sun[0] + fy * sun[1] + fz * sun[2];
                    let disc = b * b - (fx * fx + fy * fy + fz * fz - r * r);
                    disc >= 0.0 && -b + disc.sqrt() > 0.0
                }
                _ => match p.interval(x, y, hx, hy) {
                    Some((t0, t1, _)) if t1 >= 0.0 => {
                        z + r.sun_slope * t0.max(0.0) <= p.z1 && z + r.sun_slope * t1 >= p.z0
                    }
                    _ => false,
                },
            }
        })
    }

    #[test]
    fn shadow_rejection_changes_no_verdict() {
        let mut shadowed = 0;
        for style in Style::ALL {
            let w = World::generate(&WorldSpec::new(style, 4)).unwrap();
            let r = Renderer::new(&w, CameraConfig::default());
            let [x0, y0, x1, y1] = w.bounds;
            let mut h = 0x9E37_79B9u64;
            let mut next = move || {
                h = crate::hash::mix(h);
                crate::hash::unit(h)
            };
            for _ in 0..40_000 {
                let x = (x0 + (x1 - x0) * next() as f64) as f32;
                let y = (y0 + (y1 - y0) * next() as f64) as f32;
                let z = [0.03, KERB_H + 0.03, 1.0, 6.0][(next() * 4.0) as usize];
                let want = in_shadow_exact(&r, x, y, z);
                assert_eq!(
                    r.in_shadow(x, y, z, u32::MAX),
                    want,
                    "{style} ({x}, {y}, {z})"
                );
                shadowed += usize::from(want);
            }
        }
        assert!(shadowed > 1000, "{shadowed}");
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn every_instruction_set_renders_the_same_pixels() {
        let (w, p) = scene();
        let mut r = Renderer::new(&w, CameraConfig::default());
        if !r.v3 {
            return;
        }
        for weather in WeatherKind::ALL.map(Weather::new) {
            r.v3 = true;
            let a = r.render(&p, &ALL, &weather, Degradation::SensorPlausible, 4);
            r.v3 = false;
            let b = r.render(&p, &ALL, &weather, Degradation::SensorPlausible, 4);
            assert_eq!(a, b, "{weather}");
        }
    }

    #[test]
    fn serial_and_parallel_frames_are_the_same_and_only_what_was_asked() {
        let (w, p) = scene();
        let mut r = Renderer::new(&w, CameraConfig::default());
        let snow = Weather::new(WeatherKind::Snow);
        let all = r.render(&p, &ALL, &snow, Degradation::SensorPlausible, 2);
        r.set_parallel(false);
        assert_eq!(
            all,
            r.render(&p, &ALL, &snow, Degradation::SensorPlausible, 2)
        );
        for m in ALL {
            let one = r.render(&p, &[m], &snow, Degradation::SensorPlausible, 2);
            assert_eq!(one.rgb.is_some(), m == Sensor::Rgb);
            assert_eq!(one.depth.is_some(), m == Sensor::Depth);
            assert_eq!(one.semantic.is_some(), m == Sensor::Semantic);
            // One sensor's image is the same as in the three-sensor frame.
            assert!(one.rgb.is_none() || one.rgb == all.rgb);
            assert!(one.depth.is_none() || one.depth == all.depth);
            assert!(one.semantic.is_none() || one.semantic == all.semantic);
        }
    }

    #[test]
    fn every_size_renders_valid_images() {
        let (w, p) = scene();
        for (h, wd) in [
            (32, 64),
            (33, 65),
            (48, 97),
            (66, 200),
            (120, 320),
            (200, 64),
        ] {
            let cam = CameraConfig::new(h, wd).unwrap();
            let mut r = Renderer::new(&w, cam);
            for weather in WeatherKind::ALL.map(Weather::new) {
                let f = r.render(&p, &ALL, &weather, Degradation::SensorPlausible, 1);
                let n = (h * wd) as usize;
                assert_eq!(f.rgb.as_ref().unwrap().len(), 3 * n);
                let d = f.depth.as_ref().unwrap();
                assert_eq!(d.len(), n);
                assert!(d
                    .iter()
                    .all(|v| *v > 0.0 && *v <= crate::sensing::camera::DEPTH_FAR_M));
                let s = f.semantic.as_ref().unwrap();
                assert_eq!(s.len(), n);
                assert!(s.iter().all(|t| (*t as usize) < CARLA_TAGS.len()));
            }
        }
    }

    #[test]
    fn scene_holds_road_sky_and_the_obstacle() {
        let (w, p) = scene();
        let mut r = Renderer::new(&w, CameraConfig::default());
        let f = r.render(&p, &ALL, &Weather::CLEAR, Degradation::GroundTruth, 0);
        let s = f.semantic.unwrap();
        let count = |t: u8| s.iter().filter(|x| **x == t).count();
        assert!(count(tags::ROAD) > s.len() / 6);
        assert!(count(tags::SKY) > 0);
        assert!(count(tags::ROAD_LINE) > 0);
        let obstacle_tags = [tags::CAR, tags::PEDESTRIAN, tags::STATIC];
        assert!(
            s.iter().any(|t| obstacle_tags.contains(t)),
            "obstacle 14 m ahead is visible"
        );
        // Bottom-centre pixel is road a few metres ahead.
        let (h, wd) = (66usize, 200usize);
        assert_eq!(s[(h - 1) * wd + wd / 2], tags::ROAD);
        let d = f.depth.unwrap();
        assert!(d[(h - 1) * wd + wd / 2] < 5.0);
    }

    #[test]
    fn side_streets_are_road_with_a_zebra_crossing() {
        let w = World::generate(&WorldSpec::new(Style::Town, 5)).unwrap();
        let c = w
            .crossings()
            .iter()
            .find(|c| c.left > 20.0 || c.right > 20.0)
            .unwrap();
        let side = if c.left >= c.right { 1.0 } else { -1.0 };
        // From the crossing's centre, look down the side street.
        let pose = Pose {
            x: c.x,
            y: c.y,
            z: 0.0,
            yaw: c.heading + side * std::f64::consts::FRAC_PI_2,
        };
        let mut r = Renderer::new(&w, CameraConfig::default());
        let f = r.render(&pose, &ALL, &Weather::CLEAR, Degradation::GroundTruth, 0);
        let (s, d) = (f.semantic.unwrap(), f.depth.unwrap());
        let (h, wd) = (66usize, 200usize);
        let (mut ground, mut road, mut lines) = (0, 0, 0);
        for row in h / 2..h {
            for col in wd / 2 - 10..wd / 2 + 10 {
                let i = row * wd + col;
                if d[i] > w.road_half as f32 + 1.0 && d[i] < 10.0 {
                    ground += 1;
                    road += usize::from(s[i] == tags::ROAD || s[i] == tags::ROAD_LINE);
                    lines += usize::from(s[i] == tags::ROAD_LINE);
                }
            }
        }
        assert!(ground > 50, "{ground}");
        assert_eq!(road, ground, "the side street ahead is road");
        assert!(lines > 5, "zebra stripes: {lines}");
        // Looking the same way from the middle of a straight without a crossing: no road there.
        let far = w
            .challenges()
            .iter()
            .filter(|ch| ch.kind == crate::world::ChallengeKind::Straight)
            .flat_map(|ch| (0..(ch.length() as usize)).map(move |k| ch.start_s + k as f64))
            .find(|s| w.crossings().iter().all(|x| (x.s - s).abs() > 20.0))
            .unwrap();
        let mut p2 = w.pose_at(far, 0.0);
        p2.yaw += side * std::f64::consts::FRAC_PI_2;
        let f2 = r.render(&p2, &ALL, &Weather::CLEAR, Degradation::GroundTruth, 0);
        let (s2, d2) = (f2.semantic.unwrap(), f2.depth.unwrap());
        let road2 = (h / 2..h)
            .flat_map(|row| (wd / 2 - 10..wd / 2 + 10).map(move |col| row * wd + col))
            .filter(|&i| d2[i] > w.road_half as f32 + 1.0 && d2[i] < 10.0 && s2[i] == tags::ROAD)
            .count();
        assert_eq!(road2, 0);
    }

    #[test]
    fn buildings_cast_shadows_away_from_the_sun() {
        let w = World::generate(&WorldSpec::new(Style::Downtown, 3)).unwrap();
        let r = Renderer::new(&w, CameraConfig::default());
        let sun = w.sun;
        let horiz = sun[0].hypot(sun[1]);
        let (ux, uy) = (sun[0] / horiz, sun[1] / horiz);
        let mut checked = 0;
        for (i, p) in w.prims.iter().enumerate() {
            if p.tag != tags::BUILDING || p.z1 < 8.0 {
                continue;
            }
            let (cx, cy, rad) = p.circle();
            // Just beyond the footprint on the side away from the sun: in its shadow.
            let (x, y) = (cx - ux * (rad + 0.5), cy - uy * (rad + 0.5));
            assert!(r.in_shadow(x, y, 0.0, u32::MAX), "building {i}");
            checked += 1;
        }
        assert!(checked > 5);
        // Far outside the scene nothing hides the sun.
        let [x0, y0, _, _] = w.bounds;
        assert!(!r.in_shadow(x0 as f32 - 30.0, y0 as f32 - 30.0, 0.0, u32::MAX));
    }

    #[test]
    fn kerbs_raise_the_sidewalk_in_depth() {
        let (w, p) = scene();
        let mut r = Renderer::new(&w, CameraConfig::default());
        let f = r.render(&p, &ALL, &Weather::CLEAR, Degradation::GroundTruth, 0);
        let (s, d) = (f.semantic.unwrap(), f.depth.unwrap());
        let (h, wd) = (66usize, 200usize);
        let mut rows = 0;
        for row in (h * 3 / 4)..h {
            let px = |t: u8| {
                (0..wd)
                    .filter(|&c| s[row * wd + c] == t)
                    .map(|c| d[row * wd + c])
                    .collect::<Vec<f32>>()
            };
            let (road, side) = (px(tags::ROAD), px(tags::SIDEWALK));
            if road.is_empty() || side.len() < 3 {
                continue;
            }
            // Flat road: one planar depth per row. The sidewalk, KERB_H higher, is nearer.
            let r0 = road[0];
            assert!(road.iter().all(|x| (x - r0).abs() < 1e-3 * r0), "row {row}");
            let want = r0 * (r.cam.mount_height - KERB_H) / r.cam.mount_height;
            let on_top = side
                .iter()
                .filter(|x| (**x - want).abs() < 1e-3 * r0)
                .count();
            assert!(
                on_top * 2 > side.len(),
                "row {row}: {on_top} of {} at {want}",
                side.len()
            );
            rows += 1;
        }
        assert!(rows > 3, "{rows}");
    }

    #[test]
    fn ground_truth_mode_changes_only_rgb() {
        let (w, p) = scene();
        let mut r = Renderer::new(&w, CameraConfig::default());
        let clear = r.render(&p, &ALL, &Weather::CLEAR, Degradation::GroundTruth, 3);
        for kind in WeatherKind::ALL.into_iter().skip(1) {
            let f = r.render(&p, &ALL, &Weather::new(kind), Degradation::GroundTruth, 3);
            assert_eq!(f.depth, clear.depth, "{kind}");
            assert_eq!(f.semantic, clear.semantic, "{kind}");
            assert_ne!(f.rgb, clear.rgb, "{kind}");
            let g = r.render(
                &p,
                &ALL,
                &Weather::new(kind),
                Degradation::SensorPlausible,
                3,
            );
            assert_ne!(g.depth, clear.depth, "{kind}: plausible depth degrades");
            assert_ne!(
                g.semantic, clear.semantic,
                "{kind}: plausible semantic degrades"
            );
        }
    }

    #[test]
    fn weathers_change_image_statistics_the_right_way() {
        let (w, p) = scene();
        let mut r = Renderer::new(&w, CameraConfig::default());
        let gt = Degradation::GroundTruth;
        let clear = r.render(&p, &ALL, &Weather::CLEAR, gt, 3).rgb.unwrap();
        let fog_l = r
            .render(
                &p,
                &ALL,
                &Weather::with_severity(WeatherKind::Fog, 0.3),
                gt,
                3,
            )
            .rgb
            .unwrap();
        let fog_h = r
            .render(
                &p,
                &ALL,
                &Weather::with_severity(WeatherKind::Fog, 0.9),
                gt,
                3,
            )
            .rgb
            .unwrap();
        assert!(luma_std(&fog_h) < luma_std(&fog_l) && luma_std(&fog_l) < luma_std(&clear));
        let rain = r
            .render(
                &p,
                &ALL,
                &Weather::with_severity(WeatherKind::Rain, 0.8),
                gt,
                3,
            )
            .rgb
            .unwrap();
        assert!(mean(&rain, 1) < mean(&clear, 1) * 0.9, "rain darkens");
        let snow = r
            .render(
                &p,
                &ALL,
                &Weather::with_severity(WeatherKind::Snow, 0.8),
                gt,
                3,
            )
            .rgb
            .unwrap();
        assert!(mean(&snow, 1) > mean(&clear, 1) * 1.15, "snow brightens");
        let dust = r
            .render(
                &p,
                &ALL,
                &Weather::with_severity(WeatherKind::Dust, 0.8),
                gt,
                3,
            )
            .rgb
            .unwrap();
        let ratio = |img: &[u8]| mean(img, 2) / mean(img, 0);
        assert!(ratio(&dust) < ratio(&clear) * 0.85, "dust tints brown");
        // Fog contrast falls with distance: far ground is closer to the airlight than near ground.
        let fd = r.render(
            &p,
            &ALL,
            &Weather::with_severity(WeatherKind::Fog, 0.8),
            gt,
            3,
        );
        let depth = r.render(&p, &ALL, &Weather::CLEAR, gt, 3).depth.unwrap();
        let img = fd.rgb.unwrap();
        let air = [0.74f64 * 255.0, 0.76 * 255.0, 0.78 * 255.0];
        let dist = |k: usize| {
            (0..3)
                .map(|c| (img[k * 3 + c] as f64 - air[c]).abs())
                .sum::<f64>()
        };
        let (mut near, mut far) = ((0.0, 0), (0.0, 0));
        for (k, d) in depth.iter().enumerate() {
            if *d < 8.0 {
                near = (near.0 + dist(k), near.1 + 1);
            } else if *d > 30.0 && *d < 99.0 {
                far = (far.0 + dist(k), far.1 + 1);
            }
        }
        assert!(near.1 > 0 && far.1 > 0);
        assert!(far.0 / (far.1 as f64) < 0.5 * near.0 / (near.1 as f64));
    }

    #[test]
    fn plausible_fog_loses_returns_past_visibility() {
        let (w, p) = scene();
        let mut r = Renderer::new(&w, CameraConfig::default());
        let far = |d: &[f32]| {
            d.iter()
                .filter(|v| **v >= crate::sensing::camera::DEPTH_FAR_M)
                .count()
        };
        let clear = r.render(&p, &ALL, &Weather::CLEAR, Degradation::SensorPlausible, 3);
        let fog = r.render(
            &p,
            &ALL,
            &Weather::with_severity(WeatherKind::Fog, 0.9),
            Degradation::SensorPlausible,
            3,
        );
        assert!(far(fog.depth.as_ref().unwrap()) > far(clear.depth.as_ref().unwrap()) + 200);
        let unl = |s: &[u8]| s.iter().filter(|t| **t == tags::UNLABELED).count();
        assert!(unl(fog.semantic.as_ref().unwrap()) > unl(clear.semantic.as_ref().unwrap()));
    }
}
