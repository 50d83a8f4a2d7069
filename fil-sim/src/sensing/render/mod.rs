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
//!
//! By surface: this module holds the frame and its columns, the primitives' hits and the pixel
//! loop; [`ground`] the road plane (what lies at a point, its colour, the kerb); [`light`] the sun,
//! shadows, sky and weather shading; [`degrade`] the semantic camera's weather degradation.

mod degrade;
mod ground;
mod light;
#[cfg(test)]
mod tests;

use super::camera::{CameraConfig, SensorFrame};
use super::weather::{Degradation, Weather, WeatherKind};
use crate::hash;
use crate::world::scene::{Finish, Shape};
use crate::world::{tags, Pose, World};
use degrade::degrade_semantic;
use fil_sensor::Sensor;
use ground::SegView;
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
}
