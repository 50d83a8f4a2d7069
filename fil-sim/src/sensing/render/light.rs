//! Light: the sun and the shadows every primitive casts, the sky, and a hit's colour under the
//! weather (overcast, wet surfaces, snow cover, fog and dust, rain streaks and snow flakes).

use super::{mix, scale, Ctx, Hit, Renderer};
use crate::hash;
use crate::sensing::weather::WeatherKind;
use crate::world::scene::Shape;
use crate::world::tags;

impl Renderer<'_> {
    /// Whether the sun is hidden from the point (x, y, z) by any primitive other than `own`
    /// (ray toward the sun against the primitives whose shadow may fall in that cell).
    #[inline(always)]
    pub(super) fn in_shadow(&self, x: f32, y: f32, z: f32, own: u32) -> bool {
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
    pub(super) fn shade(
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
