//! The judge: decides, for any drive, whether each challenge of each lap was passed.
//!
//! - **Obstacle**: failed on a collision with that obstacle ("collision"), or when the car leaves
//!   the road or hits something else before it has got past the obstacle.
//! - **Turn**: failed when off the drivable road ("off-road": kerb contact or the body centre past
//!   the road edge), on any collision ("collision"), or when not through the turn within twice the
//!   expert's time ("timeout"; the expert's time through each stretch is measured by driving it
//!   once on the same world, [`ExpertTimes`], and handed to the judge).
//! - **Straight**: failed on a lane departure ("lane-departure": |lateral offset from the ego-lane
//!   centre| beyond lane/2 - car/2 for more than 0.5 s, not counted inside obstacle windows, where
//!   the avoidance manoeuvre uses the other lane), off-road, or a collision with anything but an
//!   obstacle (those count for the obstacle). Side-street crossings lie inside straights: the
//!   route goes straight through, and turning into the side street is off-road.
//!
//! After a failure the car is put back on the ego lane at the next checkpoint (the next challenge
//! boundary that is not inside an obstacle window) and the drive goes on; each such reset is an
//! intervention. A car making no progress for 10 s fails its active challenges with "timeout".

use super::physics::{HALF_LENGTH, HALF_WIDTH};
use crate::world::{ChallengeKind, ColliderKind, World};
use serde::{Deserialize, Serialize};

const LANE_DEPARTURE_S: f64 = 0.5;
const STUCK_S: f64 = 10.0;

/// Arc length (m) where every drive starts, on the ego lane.
pub(crate) const START_S: f64 = 0.5;

/// The judge's verdict on one challenge in one lap.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChallengeOutcome {
    /// Challenge id.
    pub challenge_id: u32,
    /// Its kind.
    pub kind: ChallengeKind,
    /// Lap (0-based).
    pub lap: u32,
    /// Whether it was passed.
    pub passed: bool,
    /// Why not: "collision", "off-road", "lane-departure" or "timeout".
    pub reason: Option<String>,
}

/// Seconds the expert takes through each challenge of one world (in the order of
/// [`World::challenges`]): what the judge's turn time-out is measured against (twice the expert's
/// time). Measured once per world by [`super::expert::measure_expert_times`] and shared by every drive
/// of that world.
#[derive(Clone, Debug, PartialEq)]
pub struct ExpertTimes {
    secs: Vec<f64>,
}

impl ExpertTimes {
    /// Times in seconds, one per challenge.
    pub(crate) fn new(secs: Vec<f64>) -> Self {
        ExpertTimes { secs }
    }

    /// Seconds through challenge `ch` (an index into [`World::challenges`]); NaN past the end.
    pub fn get(&self, ch: usize) -> f64 {
        self.secs.get(ch).copied().unwrap_or(f64::NAN)
    }

    /// Number of challenges timed.
    pub fn len(&self) -> usize {
        self.secs.len()
    }

    /// Whether no challenge was timed.
    pub fn is_empty(&self) -> bool {
        self.secs.is_empty()
    }
}

/// The car's arc length along the route, unwrapped over laps (it keeps growing past the lap
/// length), from the car's projected position on the lap at every step.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Odometer {
    lap_length: f64,
    /// Total arc length driven from the route's origin (m).
    pub s_total: f64,
    s_lap: f64,
}

impl Odometer {
    /// At `s0` (within the first lap) on a route of `lap_length`.
    pub fn new(lap_length: f64, s0: f64) -> Self {
        Odometer {
            lap_length,
            s_total: s0,
            s_lap: s0,
        }
    }

    /// Moves on to the car's projected lap position `s_lap`.
    pub fn track(&mut self, s_lap: f64) {
        let l = self.lap_length;
        let mut d = s_lap - self.s_lap;
        if d > l / 2.0 {
            d -= l;
        } else if d < -l / 2.0 {
            d += l;
        }
        self.s_total += d;
        self.s_lap = s_lap;
    }

    /// Puts the car at total arc length `s_total` (after a reset).
    pub fn place(&mut self, s_total: f64) {
        self.s_total = s_total;
        self.s_lap = s_total.rem_euclid(self.lap_length);
    }
}

struct Inst {
    ch: usize,
    lap: u32,
    start: f64,
    end: f64,
    entered: Option<f64>,
    failed: Option<&'static str>,
    /// Its outcome has been pushed.
    reported: bool,
}

pub(crate) struct Judge<'w> {
    world: &'w World,
    expert: &'w ExpertTimes,
    insts: Vec<Inst>,
    /// Every instance before this index is finished (sorted by start).
    lo: usize,
    boundaries: Vec<f64>,
    odometer: Odometer,
    lane_timer: f64,
    best_s: f64,
    best_t: f64,
    pub interventions: u32,
    pub outcomes: Vec<ChallengeOutcome>,
    pub goal: f64,
}

impl<'w> Judge<'w> {
    /// A judge for `laps` laps starting at `s0` (within the first lap), with the expert's times
    /// through `world`'s challenges.
    pub fn new(world: &'w World, expert: &'w ExpertTimes, laps: u32, s0: f64) -> Judge<'w> {
        let l = world.route_length();
        let mut insts = Vec::new();
        for lap in 0..laps {
            for (ch, c) in world.challenges().iter().enumerate() {
                let off = lap as f64 * l;
                insts.push(Inst {
                    ch,
                    lap,
                    start: off + c.start_s,
                    end: off + c.end_s,
                    entered: None,
                    failed: None,
                    reported: false,
                });
            }
        }
        let windows: Vec<(f64, f64)> = insts
            .iter()
            .filter(|i| world.challenges()[i.ch].kind == ChallengeKind::Obstacle)
            .map(|i| (i.start, i.end))
            .collect();
        let mut boundaries: Vec<f64> = insts
            .iter()
            .flat_map(|i| [i.start, i.end])
            .filter(|b| !windows.iter().any(|(a, e)| b > a && b < e))
            .collect();
        boundaries.sort_by(|a, b| a.total_cmp(b));
        boundaries.dedup();
        Judge {
            world,
            expert,
            insts,
            lo: 0,
            boundaries,
            odometer: Odometer::new(l, s0),
            lane_timer: 0.0,
            best_s: s0,
            best_t: 0.0,
            interventions: 0,
            outcomes: Vec::new(),
            goal: laps as f64 * l,
        }
    }

    /// Indices of the instances that may contain `s`.
    fn open(&self, s: f64) -> std::ops::Range<usize> {
        let mut hi = self.lo;
        while hi < self.insts.len() && self.insts[hi].start <= s {
            hi += 1;
        }
        self.lo..hi
    }

    /// Total arc length driven, unwrapped over laps (m).
    pub fn s_total(&self) -> f64 {
        self.odometer.s_total
    }

    /// Lap the car is on.
    pub fn lap(&self) -> u32 {
        (self.s_total() / self.world.route_length())
            .floor()
            .max(0.0) as u32
    }

    /// Label of the most specific challenge the car is in (obstacle before turn/straight).
    pub fn current_label(&self) -> Option<String> {
        let s = self.s_total();
        let mut best: Option<&Inst> = None;
        for i in &self.insts[self.open(s)] {
            if i.start <= s && s < i.end {
                let k = self.world.challenges()[i.ch].kind;
                if best.is_none() || k == ChallengeKind::Obstacle {
                    best = Some(i);
                }
            }
        }
        best.map(|i| self.world.challenges()[i.ch].label())
    }

    /// True inside any obstacle window.
    pub fn in_obstacle_window(&self) -> bool {
        let s = self.s_total();
        self.insts[self.open(s)].iter().any(|i| {
            self.world.challenges()[i.ch].kind == ChallengeKind::Obstacle
                && i.start <= s
                && s < i.end
        })
    }

    /// Updates the arc-length tracking from the car's projected lap position.
    pub fn track(&mut self, s_lap: f64) {
        self.odometer.track(s_lap);
    }

    /// Sets the tracked position after a reset.
    pub fn place(&mut self, s_total: f64, t: f64) {
        self.odometer.place(s_total);
        self.lane_timer = 0.0;
        self.best_s = s_total;
        self.best_t = t;
    }

    /// Scores one physics step. `lat` is the body centre's offset from the centreline. Returns the
    /// checkpoint (total arc length) to reset the car to after a failure.
    pub fn update(&mut self, t: f64, dt: f64, lat: f64, started: &[ColliderKind]) -> Option<f64> {
        let world = self.world;
        let s = self.s_total();
        let mut failed_any = false;
        let off_road = lat.abs() > world.road_half || started.contains(&ColliderKind::Kerb);
        let other_hit = started
            .iter()
            .any(|k| !matches!(k, ColliderKind::Kerb | ColliderKind::Obstacle(_)));
        let obstacle_hits: Vec<u32> = started
            .iter()
            .filter_map(|k| {
                if let ColliderKind::Obstacle(i) = k {
                    Some(*i)
                } else {
                    None
                }
            })
            .collect();
        let in_window = self.in_obstacle_window();
        let lane_limit = world.road_half / 2.0 - HALF_WIDTH;
        let lane_out = (lat - world.ego_lane_offset()).abs() > lane_limit;
        if lane_out && !in_window {
            self.lane_timer += dt;
        } else {
            self.lane_timer = 0.0;
        }
        if s > self.best_s + 1.0 {
            self.best_s = s;
            self.best_t = t;
        }
        let stuck = t - self.best_t > STUCK_S;
        let range = self.open(s);
        for inst in self.insts[range].iter_mut() {
            if !(inst.start <= s && s < inst.end) {
                continue;
            }
            let c = &world.challenges()[inst.ch];
            inst.entered.get_or_insert(t);
            let mut reason: Option<&'static str> = None;
            match c.kind {
                ChallengeKind::Obstacle => {
                    let o = &world.obstacles()[c.obstacle.unwrap_or(0) as usize];
                    let passed = s > inst.start + (o.s - c.start_s) + o.half_length + HALF_LENGTH;
                    if c.obstacle.is_some_and(|i| obstacle_hits.contains(&i)) {
                        reason = Some("collision");
                    } else if !passed && off_road {
                        reason = Some("off-road");
                    } else if !passed && other_hit {
                        reason = Some("collision");
                    }
                }
                ChallengeKind::Turn => {
                    let limit = 2.0 * self.expert.get(inst.ch);
                    if off_road {
                        reason = Some("off-road");
                    } else if other_hit || !obstacle_hits.is_empty() {
                        reason = Some("collision");
                    } else if t - inst.entered.unwrap_or(t) > limit {
                        reason = Some("timeout");
                    }
                }
                ChallengeKind::Straight => {
                    if off_road {
                        reason = Some("off-road");
                    } else if other_hit {
                        reason = Some("collision");
                    } else if self.lane_timer > LANE_DEPARTURE_S {
                        reason = Some("lane-departure");
                    }
                }
            }
            if reason.is_none() && stuck {
                reason = Some("timeout");
            }
            if let Some(r) = reason {
                failed_any = true;
                if inst.failed.is_none() {
                    inst.failed = Some(r);
                    inst.reported = true;
                    self.outcomes.push(ChallengeOutcome {
                        challenge_id: c.id,
                        kind: c.kind,
                        lap: inst.lap,
                        passed: false,
                        reason: Some(r.to_string()),
                    });
                }
            }
        }
        // Failing again where the challenges are already lost (or before the first one) still
        // needs a reset.
        if off_road || other_hit || !obstacle_hits.is_empty() || stuck {
            failed_any = true;
        }
        self.complete(s);
        if !failed_any {
            return None;
        }
        self.interventions += 1;
        let next = self
            .boundaries
            .iter()
            .copied()
            .find(|b| *b > s + 0.5)
            .unwrap_or(self.goal);
        Some(next)
    }

    /// Marks every challenge that ends before `s` as done.
    fn complete(&mut self, s: f64) {
        let range = self.open(s);
        for inst in self.insts[range].iter_mut() {
            if !inst.reported && inst.end <= s {
                inst.reported = true;
                let c = &self.world.challenges()[inst.ch];
                self.outcomes.push(ChallengeOutcome {
                    challenge_id: c.id,
                    kind: c.kind,
                    lap: inst.lap,
                    passed: inst.failed.is_none(),
                    reason: inst.failed.map(str::to_string),
                });
            }
        }
        while self.lo < self.insts.len()
            && self.insts[self.lo].reported
            && self.insts[self.lo].end <= s
        {
            self.lo += 1;
        }
    }

    /// Finishes the drive. With `strict`, challenges not completed fail with "timeout"; otherwise
    /// they are left out (a recording that stops mid-lap). Outcomes sorted by (lap, id).
    pub fn finish(mut self, strict: bool) -> (Vec<ChallengeOutcome>, u32) {
        let s = self.s_total();
        self.complete(s);
        for inst in self.insts.iter_mut().filter(|i| strict && !i.reported) {
            let c = &self.world.challenges()[inst.ch];
            self.outcomes.push(ChallengeOutcome {
                challenge_id: c.id,
                kind: c.kind,
                lap: inst.lap,
                passed: false,
                reason: Some("timeout".to_string()),
            });
        }
        self.outcomes.sort_by_key(|o| (o.lap, o.challenge_id));
        (self.outcomes, self.interventions)
    }
}
