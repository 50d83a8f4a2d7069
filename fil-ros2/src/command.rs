//! Drive commands to labels, and the pairing of images with them.
//!
//! - Ackermann (`AckermannDrive[Stamped]`): steering = `steering_angle / max_steer` (rad over
//!   `--max-steer-deg` in rad); speed = `|speed|`.
//! - Twist (`Twist[Stamped]`): the kinematic bicycle model, front-wheel angle
//!   `delta = atan(wheelbase * angular.z / linear.x)` (`--wheelbase`, m; right for reversing too),
//!   steering = `delta / max_steer`; speed = `|linear.x|`. A command with `|linear.x|` below
//!   [`MIN_TWIST_SPEED`] has no defined wheel angle: frames paired with one are dropped
//!   (counted as `stopped`).
//!
//! Both follow REP 103: positive is to the left, as fil's steering is. Steering is clamped to
//! [-1, 1] and the clamped frames counted. Each image takes the command nearest in time (the earlier
//! on a tie) if it is within `--max-skew`, else it is dropped (counted as `unpaired`).

use crate::msgs::{self, AckermannDrive, AckermannDriveStamped, MsgType, Twist, TwistStamped};

/// Below this forward speed (m/s) a Twist gives no wheel angle.
pub const MIN_TWIST_SPEED: f64 = 0.05;

/// How commands become steering.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Steering {
    /// The wheel angle that is steering 1 (rad).
    pub max_steer_rad: f64,
    /// Wheelbase for Twist commands (m).
    pub wheelbase_m: f64,
}

/// One command as a label.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Command {
    /// When (ns, on the import's clock).
    pub t_ns: u64,
    /// Steering before clamping; `None` when undefined (a Twist at standstill).
    pub steering: Option<f64>,
    /// Speed, m/s, >= 0.
    pub speed: f64,
}

/// Decodes a command payload of type `ty`: (steering before clamping or `None`, speed, header
/// stamp if the type has one).
pub fn decode(
    ty: MsgType,
    payload: &[u8],
    s: Steering,
) -> Result<(Option<f64>, f64, Option<u64>), String> {
    let ackermann = |d: AckermannDrive| -> Result<(Option<f64>, f64), String> {
        if !(d.steering_angle.is_finite() && d.speed.is_finite()) {
            return Err(format!(
                "steering_angle {} / speed {} not finite",
                d.steering_angle, d.speed
            ));
        }
        Ok((
            Some(f64::from(d.steering_angle) / s.max_steer_rad),
            f64::from(d.speed).abs(),
        ))
    };
    let twist = |t: Twist| -> Result<(Option<f64>, f64), String> {
        let (v, w) = (t.linear.x, t.angular.z);
        if !(v.is_finite() && w.is_finite()) {
            return Err(format!("linear.x {v} / angular.z {w} not finite"));
        }
        let steer =
            (v.abs() >= MIN_TWIST_SPEED).then(|| (s.wheelbase_m * w / v).atan() / s.max_steer_rad);
        Ok((steer, v.abs()))
    };
    Ok(match ty {
        MsgType::AckermannDriveStamped => {
            let m: AckermannDriveStamped = msgs::decode(payload)?;
            let (st, sp) = ackermann(m.drive)?;
            (st, sp, Some(m.header.stamp.ns()))
        }
        MsgType::AckermannDrive => {
            let (st, sp) = ackermann(msgs::decode(payload)?)?;
            (st, sp, None)
        }
        MsgType::TwistStamped => {
            let m: TwistStamped = msgs::decode(payload)?;
            let (st, sp) = twist(m.twist)?;
            (st, sp, Some(m.header.stamp.ns()))
        }
        MsgType::Twist => {
            let (st, sp) = twist(msgs::decode(payload)?)?;
            (st, sp, None)
        }
        other => return Err(format!("{} is not a command type", other.name())),
    })
}

/// The index of the element of sorted `times` nearest to `t` (the earlier on a tie) and its
/// distance; `None` when empty.
pub fn nearest(times: &[u64], t: u64) -> Option<(usize, u64)> {
    if times.is_empty() {
        return None;
    }
    let i = times.partition_point(|&x| x < t);
    let mut best: Option<(usize, u64)> = None;
    for j in [i.checked_sub(1), Some(i)].into_iter().flatten() {
        if let Some(&x) = times.get(j) {
            let d = x.abs_diff(t);
            if best.is_none_or(|(_, bd)| d < bd) {
                best = Some((j, d));
            }
        }
    }
    best
}

/// The frames `--fps` keeps of sorted times `times`: for each tick `t0 + k / fps` up to the last
/// time, the frame nearest the tick if it is within half a period and not already kept.
pub fn resample(times: &[u64], fps: f64) -> Vec<usize> {
    let Some(&t0) = times.first() else {
        return Vec::new();
    };
    let last = *times.last().unwrap_or(&t0);
    let period = 1e9 / fps;
    let mut kept: Vec<usize> = Vec::new();
    let mut k = 0u64;
    loop {
        let tick = t0 as f64 + k as f64 * period;
        if tick > last as f64 {
            break;
        }
        let tick_ns = tick.round() as u64;
        if let Some((i, d)) = nearest(times, tick_ns) {
            if (d as f64) <= period / 2.0 && kept.last() != Some(&i) {
                kept.push(i);
            }
        }
        k += 1;
    }
    kept
}

/// Median, 95th percentile and maximum of the pairing skews (ms), nearest-rank.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct SkewStats {
    /// Median (ms).
    pub median_ms: f64,
    /// 95th percentile (ms).
    pub p95_ms: f64,
    /// Maximum (ms).
    pub max_ms: f64,
}

impl SkewStats {
    /// The statistics of `skews_ns`; `None` when empty.
    pub fn of(skews_ns: &[u64]) -> Option<SkewStats> {
        if skews_ns.is_empty() {
            return None;
        }
        let mut s = skews_ns.to_vec();
        s.sort_unstable();
        let rank = |q: f64| s[((q * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1];
        let ms = |ns: u64| ns as f64 / 1e6;
        Some(SkewStats {
            median_ms: ms(rank(0.5)),
            p95_ms: ms(rank(0.95)),
            max_ms: ms(*s.last().unwrap_or(&0)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::{Header, Vector3};
    use crate::synthetic::cdr as encode;

    const S: Steering = Steering {
        max_steer_rad: 0.5,
        wheelbase_m: 2.0,
    };

    #[test]
    fn ackermann_steering_is_the_angle_over_the_maximum() {
        let m = AckermannDriveStamped {
            header: Header::default(),
            drive: AckermannDrive {
                steering_angle: 0.25,
                speed: -3.0,
                ..Default::default()
            },
        };
        let (st, sp, stamp) = decode(MsgType::AckermannDriveStamped, &encode(&m, true), S).unwrap();
        assert_eq!((st, sp, stamp), (Some(0.5), 3.0, Some(0)));
    }

    #[test]
    fn twist_steering_follows_the_bicycle_model() {
        let t = |v: f64, w: f64| Twist {
            linear: Vector3 {
                x: v,
                y: 0.0,
                z: 0.0,
            },
            angular: Vector3 {
                x: 0.0,
                y: 0.0,
                z: w,
            },
        };
        // delta = atan(2 * 0.5 / 2) = atan(0.5); steering = delta / 0.5.
        let (st, sp, _) = decode(MsgType::Twist, &encode(&t(2.0, 0.5), false), S).unwrap();
        assert!((st.unwrap() - 0.5f64.atan() / 0.5).abs() < 1e-12);
        assert_eq!(sp, 2.0);
        // Reversing while turning left (w > 0, v < 0): the wheels point right.
        let (st, sp, _) = decode(MsgType::Twist, &encode(&t(-2.0, 0.5), false), S).unwrap();
        assert!(st.unwrap() < 0.0);
        assert_eq!(sp, 2.0);
        let (st, _, _) = decode(MsgType::Twist, &encode(&t(0.0, 0.5), false), S).unwrap();
        assert_eq!(st, None);
        let bad = decode(MsgType::Twist, &encode(&t(f64::NAN, 0.0), false), S);
        assert!(bad.unwrap_err().contains("not finite"));
    }

    #[test]
    fn nearest_takes_the_earlier_on_a_tie() {
        let ts = [10, 20, 30];
        assert_eq!(nearest(&ts, 0), Some((0, 10)));
        assert_eq!(nearest(&ts, 15), Some((0, 5)));
        assert_eq!(nearest(&ts, 16), Some((1, 4)));
        assert_eq!(nearest(&ts, 99), Some((2, 69)));
        assert_eq!(nearest(&[], 5), None);
    }

    #[test]
    fn resample_keeps_one_frame_per_tick() {
        // 30 Hz camera (33.3 ms) to 10 fps: every third frame.
        let ts: Vec<u64> = (0..30).map(|i| i * 33_333_333).collect();
        assert_eq!(
            resample(&ts, 10.0),
            vec![0, 3, 6, 9, 12, 15, 18, 21, 24, 27]
        );
        // Asking for more than the camera gives: each frame once.
        let slow: Vec<u64> = (0..5).map(|i| i * 100_000_000).collect();
        assert_eq!(resample(&slow, 30.0), vec![0, 1, 2, 3, 4]);
    }

    #[test]
    fn skew_statistics_by_nearest_rank() {
        let s = SkewStats::of(&[1_000_000, 2_000_000, 3_000_000, 4_000_000]).unwrap();
        assert_eq!((s.median_ms, s.p95_ms, s.max_ms), (2.0, 4.0, 4.0));
        assert_eq!(SkewStats::of(&[]), None);
    }
}
