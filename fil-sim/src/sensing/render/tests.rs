//! The renderer's tests: determinism, every instruction set and size, the scene's surfaces,
//! shadows and weathers.

use super::*;
use crate::sensing::palette::CARLA_TAGS;
use crate::world::route::SegKind;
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
