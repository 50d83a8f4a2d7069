//! Obstacles in the ego lane and the challenge annotations along a generated route: one turn or
//! straight per route segment, one obstacle window per obstacle, numbered in order of `start_s`.

use super::route::SegKind;
use super::scene::Finish;
use super::scenery::{col, Builder, Rect};
use super::tags;
use super::{
    Challenge, ChallengeKind, ColShape, ColliderKind, Obstacle, ObstacleKind, StaticCollider,
    OBSTACLE_WINDOW,
};
use rand::Rng;

impl Builder<'_> {
    pub(super) fn obstacles_and_challenges(
        &mut self,
        per_lap: u32,
    ) -> (Vec<Obstacle>, Vec<Challenge>) {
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
}
