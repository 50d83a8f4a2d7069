//! Scene clusters for the fusion rules that weigh teachers per cluster (`crh`, `calibrated`,
//! `stacked`): the scenes' world styles (the cloud recorded its own scenes), or clusters of cheap
//! image statistics ([`SceneStatistics`], [`kmeans`]) for a cloud that knows nothing of its
//! scenes but their pixels.
//!
//! The statistics of one scene, per sensor the dataset holds (in [`Sensor::ALL`] order):
//! - rgb: each channel's mean over the top and the bottom half of the image, and each channel's
//!   standard deviation over the whole (9 values, in 0..1 units);
//! - depth: the share of pixels with no return (non-finite, not positive, at or beyond the far
//!   plane), and the mean of `min(d, far) / far` over the returns of the top and the bottom half
//!   (3 values);
//! - semantic: the share of each CARLA tag `0..SEMANTIC_CLASSES` ([`SEMANTIC_CLASSES`] values).
//!
//! `drive:K` clusters each drive's mean statistics ([`group_means`]) instead of each scene's: the
//! weather and the view change from scene to scene, the world's look stays for a whole drive.
//!
//! [`kmeans`] standardises every statistic over the scenes, scales each sensor's block to the
//! same total variance (a sensor with many statistics does not outvote one with few), seeds the
//! centres by k-means++ from a seeded generator and runs Lloyd's iterations to a fixed point (at
//! most [`KMEANS_ITERATIONS`]), [`KMEANS_RESTARTS`] times, keeping the run of least inertia. Sums run in f64 in scene order: the same statistics and seed give
//! the same clusters, bit for bit.

use std::fmt;
use std::str::FromStr;

use fil_formats::Sensor;

use crate::error::TrainError;
use crate::preprocess::SEMANTIC_CLASSES;

/// Most Lloyd iterations of one [`kmeans`] run.
pub const KMEANS_ITERATIONS: usize = 100;
/// Seedings [`kmeans`] runs, keeping the one of least inertia (k-means finds a local optimum).
pub const KMEANS_RESTARTS: usize = 10;
/// Most clusters `image:K` may ask for.
pub const MAX_CLUSTERS: usize = 256;
/// Depth readings at or beyond this (metres) are no return (fil-sim's far plane).
const DEPTH_FAR_M: f32 = 100.0;

/// Where the clusters of the per-cluster fusion rules come from (`fil fuse-label --clusters`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Clusters {
    /// The scenes' world styles, from the dataset's `style` column.
    #[default]
    Style,
    /// `k` clusters of the scenes' image statistics ([`kmeans`]): of each scene's own
    /// (`image:K`), or of each drive's mean (`drive:K`: the scenes of one drive, the dataset's
    /// `episode_index`, share its cluster).
    Image {
        /// Number of clusters.
        k: usize,
        /// Cluster the drives' mean statistics, not the scenes'.
        per_drive: bool,
        /// The sensors whose statistics are clustered, a bit per [`Sensor::ALL`] entry; 0: the
        /// default ([`Clusters::sensors`]).
        sensors: u8,
    },
}

impl Clusters {
    /// The sensors whose statistics `image:K` clusters, of those a dataset holds: the ones named,
    /// or by default the semantic view's class shares where the dataset has one (on the
    /// quickstart's cloud they separated the world styles best: 70 % purity at K = 5, against
    /// 35 % for every sensor's statistics together), else every sensor it holds.
    pub fn sensors(&self, held: &[Sensor]) -> Result<Vec<Sensor>, TrainError> {
        let Clusters::Image { sensors, .. } = *self else {
            return Ok(Vec::new());
        };
        if sensors == 0 {
            return Ok(if held.contains(&Sensor::Semantic) {
                vec![Sensor::Semantic]
            } else {
                Sensor::ALL
                    .into_iter()
                    .filter(|s| held.contains(s))
                    .collect()
            });
        }
        let named: Vec<Sensor> = Sensor::ALL
            .into_iter()
            .enumerate()
            .filter(|(i, _)| sensors & (1 << i) != 0)
            .map(|(_, s)| s)
            .collect();
        if let Some(s) = named.iter().find(|s| !held.contains(s)) {
            return Err(TrainError::Config(format!(
                "--clusters {self} clusters {s} images, which the dataset does not hold"
            )));
        }
        Ok(named)
    }
}

impl fmt::Display for Clusters {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Clusters::Style => f.write_str("style"),
            Clusters::Image {
                k,
                sensors: 0,
                per_drive,
            } => write!(f, "{}:{k}", if *per_drive { "drive" } else { "image" }),
            Clusters::Image {
                k,
                sensors,
                per_drive,
            } => {
                let names: Vec<&str> = Sensor::ALL
                    .into_iter()
                    .enumerate()
                    .filter(|(i, _)| sensors & (1 << i) != 0)
                    .map(|(_, s)| s.name())
                    .collect();
                let what = if *per_drive { "drive" } else { "image" };
                write!(f, "{what}:{k}:{}", names.join("+"))
            }
        }
    }
}

impl FromStr for Clusters {
    type Err = TrainError;

    /// Parses `style`, `image:K`, `drive:K`, or either with `:SENSOR[+SENSOR..]`
    /// (`1 <= K <= MAX_CLUSTERS`).
    fn from_str(s: &str) -> Result<Self, TrainError> {
        let err = |detail: &str| TrainError::Config(format!("--clusters `{s}`: {detail}"));
        match s.trim() {
            "style" => Ok(Clusters::Style),
            t => {
                let (per_drive, rest) =
                    match (t.strip_prefix("image:"), t.strip_prefix("drive:")) {
                        (Some(r), _) => (false, r),
                        (_, Some(r)) => (true, r),
                        _ => return Err(err(
                            "expected `style`, `image:K`, `drive:K` or either with `:SENSOR+..`",
                        )),
                    };
                let (k, names) = match rest.split_once(':') {
                    Some((k, n)) => (k, Some(n)),
                    None => (rest, None),
                };
                let k: usize = k
                    .trim()
                    .parse()
                    .map_err(|_| err("K is not a whole number"))?;
                if k == 0 || k > MAX_CLUSTERS {
                    return Err(err(&format!("K must be in 1..={MAX_CLUSTERS}")));
                }
                let mut sensors = 0u8;
                for n in names.into_iter().flat_map(|n| n.split('+')) {
                    let sensor: Sensor = n.trim().parse().map_err(|e| err(&format!("{e}")))?;
                    let bit = Sensor::ALL.iter().position(|&x| x == sensor).unwrap_or(0);
                    sensors |= 1 << bit;
                }
                Ok(Clusters::Image {
                    k,
                    sensors,
                    per_drive,
                })
            }
        }
    }
}

/// Accumulates the image statistics of one scene, sensor by sensor.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SceneStatistics {
    /// The statistics so far, in the order the sensors were added.
    pub values: Vec<f64>,
    /// `(first index, count)` of each sensor's block in `values`.
    pub blocks: Vec<(usize, usize)>,
}

impl SceneStatistics {
    /// The number of statistics a sensor adds.
    pub fn width(sensor: Sensor) -> usize {
        match sensor {
            Sensor::Rgb => 9,
            Sensor::Depth => 3,
            Sensor::Semantic => SEMANTIC_CLASSES,
        }
    }

    /// Adds the statistics of one `height x width` raw image of `sensor` (the dataset's layout:
    /// rgb8 interleaved, depth f32 little-endian metres, semantic u8 tags).
    pub fn add(
        &mut self,
        sensor: Sensor,
        raw: &[u8],
        height: usize,
        width: usize,
    ) -> Result<(), TrainError> {
        let pixels = height * width;
        let want = pixels * sensor.bytes_per_pixel();
        if raw.len() != want || pixels == 0 {
            return Err(TrainError::RawLength {
                sensor,
                expected: want,
                found: raw.len(),
                bpp: sensor.bytes_per_pixel(),
                h: height as u32,
                w: width as u32,
            });
        }
        let start = self.values.len();
        let top = (height / 2).max(1) * width;
        match sensor {
            Sensor::Rgb => {
                let (mut half, mut sum, mut sq) = ([[0f64; 3]; 2], [0f64; 3], [0f64; 3]);
                for (p, px) in raw.chunks_exact(3).enumerate() {
                    let h = usize::from(p >= top);
                    for c in 0..3 {
                        let v = f64::from(px[c]) / 255.0;
                        half[h][c] += v;
                        sum[c] += v;
                        sq[c] += v * v;
                    }
                }
                let (nt, nb) = (top as f64, (pixels - top).max(1) as f64);
                self.values.extend(half[0].iter().map(|v| v / nt));
                self.values.extend(half[1].iter().map(|v| v / nb));
                let n = pixels as f64;
                for c in 0..3 {
                    let m = sum[c] / n;
                    self.values.push((sq[c] / n - m * m).max(0.0).sqrt());
                }
            }
            Sensor::Depth => {
                let (mut none, mut s, mut c) = (0u64, [0f64; 2], [0u64; 2]);
                for (p, b) in raw.chunks_exact(4).enumerate() {
                    let d = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                    if !d.is_finite() || d <= 0.0 || d >= DEPTH_FAR_M {
                        none += 1;
                        continue;
                    }
                    let h = usize::from(p >= top);
                    s[h] += f64::from(d / DEPTH_FAR_M);
                    c[h] += 1;
                }
                self.values.push(none as f64 / pixels as f64);
                for h in 0..2 {
                    // A half with no return reads as far as the far plane.
                    self.values
                        .push(if c[h] == 0 { 1.0 } else { s[h] / c[h] as f64 });
                }
            }
            Sensor::Semantic => {
                let mut hist = [0u64; SEMANTIC_CLASSES];
                for &t in raw {
                    if let Some(h) = hist.get_mut(usize::from(t)) {
                        *h += 1;
                    }
                }
                self.values
                    .extend(hist.iter().map(|&h| h as f64 / pixels as f64));
            }
        }
        self.blocks.push((start, self.values.len() - start));
        Ok(())
    }
}

/// The mean statistics of each group of scenes (a drive: the dataset's `episode_index`), in order
/// of first appearance, and each scene's group.
pub fn group_means(
    scenes: &[SceneStatistics],
    groups: &[u64],
) -> (Vec<SceneStatistics>, Vec<usize>) {
    let mut index: std::collections::BTreeMap<u64, usize> = std::collections::BTreeMap::new();
    let mut sums: Vec<(SceneStatistics, u64)> = Vec::new();
    let mut of = Vec::with_capacity(scenes.len());
    for (s, g) in scenes.iter().zip(groups) {
        let i = *index.entry(*g).or_insert_with(|| {
            sums.push((
                SceneStatistics {
                    values: vec![0.0; s.values.len()],
                    blocks: s.blocks.clone(),
                },
                0,
            ));
            sums.len() - 1
        });
        let (acc, n) = &mut sums[i];
        if acc.blocks == s.blocks {
            for (a, v) in acc.values.iter_mut().zip(&s.values) {
                *a += v;
            }
        } else {
            // Another set of sensors in one drive: kept apart, so that kmeans refuses it.
            acc.blocks.clone_from(&s.blocks);
        }
        *n += 1;
        of.push(i);
    }
    let means = sums
        .into_iter()
        .map(|(mut s, n)| {
            s.values.iter_mut().for_each(|v| *v /= n.max(1) as f64);
            s
        })
        .collect();
    (means, of)
}

/// One step of splitmix64: the seeded generator of the k-means++ draws.
fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn distance2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// One k-means run from a k-means++ seeding drawn from `(seed, restart)`: its inertia (the sum of
/// squared distances to the centres) and each point's cluster.
fn lloyd(points: &[Vec<f64>], k: usize, seed: u64, restart: u64) -> (f64, Vec<usize>) {
    let dim = points[0].len();
    let mut rng = seed ^ 0x5EED_C1A5_7E55_0001 ^ restart.wrapping_mul(0xD1B5_4A32_D192_ED03);
    let first = (splitmix(&mut rng) % points.len() as u64) as usize;
    let mut centres: Vec<Vec<f64>> = vec![points[first].clone()];
    let mut nearest: Vec<f64> = points.iter().map(|p| distance2(p, &centres[0])).collect();
    while centres.len() < k {
        let total: f64 = nearest.iter().sum();
        if total <= 0.0 {
            break; // every point sits on a centre already
        }
        let u = (splitmix(&mut rng) >> 11) as f64 / (1u64 << 53) as f64 * total;
        let mut acc = 0.0;
        let mut pick = points.len() - 1;
        for (i, d) in nearest.iter().enumerate() {
            acc += d;
            if acc > u {
                pick = i;
                break;
            }
        }
        let c = points[pick].clone();
        for (d, p) in nearest.iter_mut().zip(points) {
            *d = d.min(distance2(p, &c));
        }
        centres.push(c);
    }
    // Lloyd's iterations to a fixed point; an emptied cluster keeps its centre.
    let assign = |centres: &[Vec<f64>]| -> (f64, Vec<usize>) {
        let mut inertia = 0.0;
        let of = points
            .iter()
            .map(|p| {
                let mut best = (f64::INFINITY, 0);
                for (j, c) in centres.iter().enumerate() {
                    let d = distance2(p, c);
                    if d < best.0 {
                        best = (d, j);
                    }
                }
                inertia += best.0;
                best.1
            })
            .collect();
        (inertia, of)
    };
    let (mut inertia, mut of) = assign(&centres);
    for _ in 0..KMEANS_ITERATIONS {
        let mut sums = vec![(vec![0f64; dim], 0u64); centres.len()];
        for (p, &c) in points.iter().zip(&of) {
            for (s, v) in sums[c].0.iter_mut().zip(p) {
                *s += v;
            }
            sums[c].1 += 1;
        }
        for (centre, (s, m)) in centres.iter_mut().zip(sums) {
            if m > 0 {
                *centre = s.into_iter().map(|x| x / m as f64).collect();
            }
        }
        let (i, next) = assign(&centres);
        inertia = i;
        if next == of {
            break;
        }
        of = next;
    }
    (inertia, of)
}

/// Clusters the scenes' statistics into at most `k` clusters (fewer where there are fewer
/// distinct scenes): each scene's cluster, numbered by first appearance in scene order.
///
/// Every scene must have the same blocks (the same sensors, in the same order).
pub fn kmeans(scenes: &[SceneStatistics], k: usize, seed: u64) -> Result<Vec<usize>, TrainError> {
    let bad = |d: String| TrainError::Fusion(format!("image clusters: {d}"));
    let Some(first) = scenes.first() else {
        return Ok(Vec::new());
    };
    if k == 0 {
        return Err(bad("K must be at least 1".into()));
    }
    let dim = first.values.len();
    if let Some((i, _)) = scenes
        .iter()
        .enumerate()
        .find(|(_, s)| s.blocks != first.blocks || s.values.len() != dim)
    {
        return Err(bad(format!(
            "scene {i} has other statistics than scene 0 (another set of sensors)"
        )));
    }
    if let Some((i, _)) = scenes
        .iter()
        .enumerate()
        .find(|(_, s)| s.values.iter().any(|v| !v.is_finite()))
    {
        return Err(bad(format!("scene {i} has a non-finite statistic")));
    }
    // Standardise each statistic; scale each block to unit total variance.
    let n = scenes.len() as f64;
    let mut mean = vec![0f64; dim];
    for s in scenes {
        for (m, v) in mean.iter_mut().zip(&s.values) {
            *m += v;
        }
    }
    mean.iter_mut().for_each(|m| *m /= n);
    let mut var = vec![0f64; dim];
    for s in scenes {
        for ((q, v), m) in var.iter_mut().zip(&s.values).zip(&mean) {
            *q += (v - m) * (v - m);
        }
    }
    let mut scale = vec![0f64; dim];
    for &(start, len) in &first.blocks {
        let live = (start..start + len).filter(|&j| var[j] > 1e-18).count();
        for j in start..start + len {
            if var[j] > 1e-18 {
                scale[j] = 1.0 / ((var[j] / n).sqrt() * (live as f64).sqrt());
            }
        }
    }
    let points: Vec<Vec<f64>> = scenes
        .iter()
        .map(|s| {
            s.values
                .iter()
                .zip(&mean)
                .zip(&scale)
                .map(|((v, m), c)| (v - m) * c)
                .collect()
        })
        .collect();
    // k-means++ seedings, each run to its fixed point; the one of least inertia is kept.
    let mut best: Option<(f64, Vec<usize>)> = None;
    for restart in 0..KMEANS_RESTARTS {
        let (inertia, of) = lloyd(&points, k, seed, restart as u64);
        if best.as_ref().is_none_or(|(b, _)| inertia < *b) {
            best = Some((inertia, of));
        }
    }
    let of = best.map(|b| b.1).unwrap_or_default();
    // Number the clusters by first appearance.
    let mut order: Vec<Option<usize>> = vec![None; k];
    let mut next = 0;
    Ok(of
        .into_iter()
        .map(|c| {
            *order[c].get_or_insert_with(|| {
                next += 1;
                next - 1
            })
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rgb_scene(r: u8, g: u8, b: u8, noise: u8) -> SceneStatistics {
        let (h, w) = (4, 6);
        let raw: Vec<u8> = (0..h * w)
            .flat_map(|p| {
                let n = (p as u8).wrapping_mul(37) % (noise + 1);
                [r.saturating_add(n), g.saturating_add(n), b]
            })
            .collect();
        let mut s = SceneStatistics::default();
        s.add(Sensor::Rgb, &raw, h, w).unwrap();
        s
    }

    #[test]
    fn clusters_parse_and_print() {
        assert_eq!("style".parse::<Clusters>().unwrap(), Clusters::Style);
        assert_eq!(
            "image:5".parse::<Clusters>().unwrap(),
            Clusters::Image {
                k: 5,
                sensors: 0,
                per_drive: false
            }
        );
        let drives: Clusters = "drive:4:semantic".parse().unwrap();
        assert_eq!(drives.to_string(), "drive:4:semantic");
        assert_eq!(
            "drive:4".parse::<Clusters>().unwrap().to_string(),
            "drive:4"
        );
        let two: Clusters = "image:7:depth+rgb".parse().unwrap();
        assert_eq!(two.to_string(), "image:7:rgb+depth", "canonical order");
        assert_eq!(two.to_string().parse::<Clusters>().unwrap(), two);
        let all = [Sensor::Rgb, Sensor::Depth, Sensor::Semantic];
        assert_eq!(two.sensors(&all).unwrap(), vec![Sensor::Rgb, Sensor::Depth]);
        assert!(two.sensors(&[Sensor::Rgb]).is_err(), "depth not held");
        let default: Clusters = "image:3".parse().unwrap();
        assert_eq!(default.sensors(&all).unwrap(), vec![Sensor::Semantic]);
        assert_eq!(
            default.sensors(&[Sensor::Depth, Sensor::Rgb]).unwrap(),
            vec![Sensor::Rgb, Sensor::Depth]
        );
        for bad in [
            "image:0",
            "image:x",
            "pixels",
            "image:100000",
            "image:3:lidar",
            "image:3:",
        ] {
            assert!(bad.parse::<Clusters>().is_err(), "{bad}");
        }
    }

    #[test]
    fn statistics_have_each_sensors_width() {
        let mut s = SceneStatistics::default();
        let (h, w) = (3, 5);
        s.add(Sensor::Rgb, &vec![255; h * w * 3], h, w).unwrap();
        let depth: Vec<u8> = (0..h * w)
            .flat_map(|p| if p == 0 { f32::NAN } else { 50.0f32 }.to_le_bytes())
            .collect();
        s.add(Sensor::Depth, &depth, h, w).unwrap();
        s.add(Sensor::Semantic, &vec![7; h * w], h, w).unwrap();
        assert_eq!(
            s.blocks,
            vec![(0, 9), (9, 3), (12, SEMANTIC_CLASSES)],
            "blocks"
        );
        assert_eq!(&s.values[..6], &[1.0; 6], "white means");
        assert_eq!(&s.values[6..9], &[0.0; 3], "no spread");
        assert!((s.values[9] - 1.0 / 15.0).abs() < 1e-12, "one no-return");
        assert!((s.values[10] - 0.5).abs() < 1e-9 && (s.values[11] - 0.5).abs() < 1e-9);
        assert_eq!(s.values[12 + 7], 1.0);
        assert!(s.add(Sensor::Rgb, &[0; 5], h, w).is_err(), "short image");
    }

    #[test]
    fn kmeans_separates_distinct_looks_and_is_deterministic() {
        let mut scenes = Vec::new();
        for i in 0..30u8 {
            scenes.push(match i % 3 {
                0 => rgb_scene(200, 40, 40, i % 5),
                1 => rgb_scene(40, 200, 40, i % 5),
                _ => rgb_scene(40, 40, 200, i % 5),
            });
        }
        let of = kmeans(&scenes, 3, 1).unwrap();
        assert_eq!(&of[..3], &[0, 1, 2], "numbered by first appearance");
        for (i, c) in of.iter().enumerate() {
            assert_eq!(*c, i % 3, "scene {i}");
        }
        for seed in 0..5 {
            let a = kmeans(&scenes, 3, seed).unwrap();
            assert_eq!(a, kmeans(&scenes, 3, seed).unwrap(), "seed {seed}");
            assert_eq!(a, of, "three looks, any seed");
        }
        // More clusters than distinct scenes: no more clusters than there are looks to split.
        let same = vec![rgb_scene(1, 2, 3, 0); 4];
        assert_eq!(kmeans(&same, 3, 0).unwrap(), vec![0; 4]);
        // Drives: the mean of each group, each scene's group.
        let groups: Vec<u64> = (0..30).map(|i| [7, 3, 9][i % 3]).collect();
        let (means, of) = group_means(&scenes, &groups);
        assert_eq!(means.len(), 3);
        assert_eq!(&of[..4], &[0, 1, 2, 0]);
        let red: Vec<f64> = scenes.iter().step_by(3).map(|s| s.values[0]).collect();
        let want = red.iter().sum::<f64>() / red.len() as f64;
        assert!((means[0].values[0] - want).abs() < 1e-12);
        let mut mixed = scenes.clone();
        mixed.push(SceneStatistics::default());
        assert!(kmeans(&mixed, 3, 0).is_err(), "another set of sensors");
    }
}
