//! Fusion rules: how the cloud turns several private models' predictions for one scene into one
//! pseudo-label. The paper uses the median.

use std::fmt;
use std::str::FromStr;

use crate::error::TrainError;

/// A rule combining one scene's predictions.
#[derive(Clone, Debug, PartialEq)]
pub enum FusionRule {
    /// The median; for an even count, the mean of the two middle values.
    Median,
    /// The arithmetic mean.
    Mean,
    /// Mean after dropping `floor(f * n)` values from each end (sorted), `0 <= f < 0.5`.
    TrimmedMean(f64),
    /// Weighted mean with one non-negative weight per prediction (same order), not all zero.
    Weighted(Vec<f64>),
}

/// The error of a `--method` that does not parse.
fn rule_error(input: &str, detail: &str) -> TrainError {
    TrainError::FusionRule {
        input: input.to_string(),
        detail: detail.to_string(),
    }
}

impl FromStr for FusionRule {
    type Err = TrainError;

    /// Parses `median`, `mean`, `trimmed-mean:F` or `weighted:W1,W2,..`.
    fn from_str(s: &str) -> Result<Self, TrainError> {
        let err = |detail: &str| rule_error(s, detail);
        let t = s.trim();
        if t == "median" {
            return Ok(Self::Median);
        }
        if t == "mean" {
            return Ok(Self::Mean);
        }
        if let Some(f) = t.strip_prefix("trimmed-mean:") {
            let f: f64 = f
                .trim()
                .parse()
                .map_err(|_| err("fraction is not a number"))?;
            if !(0.0..0.5).contains(&f) {
                return Err(err("fraction must be in [0, 0.5)"));
            }
            return Ok(Self::TrimmedMean(f));
        }
        if let Some(ws) = t.strip_prefix("weighted:") {
            let w: Vec<f64> = ws
                .split(',')
                .map(|w| w.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|_| err("weight is not a number"))?;
            check_weights(&w).map_err(|e| err(&e))?;
            return Ok(Self::Weighted(w));
        }
        Err(err("unknown rule"))
    }
}

impl fmt::Display for FusionRule {
    /// The same syntax [`FromStr`] accepts (what goes into a fusion table's `method`).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Median => write!(f, "median"),
            Self::Mean => write!(f, "mean"),
            Self::TrimmedMean(x) => write!(f, "trimmed-mean:{x}"),
            Self::Weighted(w) => {
                let w: Vec<String> = w.iter().map(|x| x.to_string()).collect();
                write!(f, "weighted:{}", w.join(","))
            }
        }
    }
}

fn check_weights(w: &[f64]) -> Result<(), String> {
    if w.is_empty() || w.iter().any(|x| !x.is_finite() || *x < 0.0) {
        return Err("weights must be finite and non-negative".into());
    }
    if w.iter().sum::<f64>() <= 0.0 {
        return Err("weights must not all be zero".into());
    }
    Ok(())
}

/// Fuses one scene's predictions. Errors on an empty slice, any NaN/infinite value, or (weighted) a
/// weight count different from the value count. Computed in f64.
pub fn fuse(values: &[f32], rule: &FusionRule) -> Result<f32, TrainError> {
    if values.is_empty() {
        return Err(TrainError::Fusion("no predictions to fuse".into()));
    }
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(TrainError::Fusion(format!(
            "prediction {i} is {} (not a finite number)",
            values[i]
        )));
    }
    let mut v: Vec<f64> = values.iter().map(|&x| x as f64).collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let out = match rule {
        FusionRule::Median => {
            v.sort_by(f64::total_cmp);
            let n = v.len();
            if n % 2 == 1 {
                v[n / 2]
            } else {
                (v[n / 2 - 1] + v[n / 2]) / 2.0
            }
        }
        FusionRule::Mean => mean(&v),
        FusionRule::TrimmedMean(f) => {
            if !(0.0..0.5).contains(f) {
                return Err(TrainError::Fusion(format!(
                    "trim fraction {f} outside [0, 0.5)"
                )));
            }
            v.sort_by(f64::total_cmp);
            let k = (f * v.len() as f64).floor() as usize;
            mean(&v[k..v.len() - k])
        }
        FusionRule::Weighted(w) => {
            if w.len() != v.len() {
                return Err(TrainError::Fusion(format!(
                    "{} weights for {} predictions",
                    w.len(),
                    v.len()
                )));
            }
            check_weights(w).map_err(TrainError::Fusion)?;
            v.iter().zip(w).map(|(x, w)| x * w).sum::<f64>() / w.iter().sum::<f64>()
        }
    };
    Ok(out as f32)
}

/// Spread of one scene's predictions: max - min (0 for a single value). Errors like [`fuse`].
pub fn spread(values: &[f32]) -> Result<f32, TrainError> {
    fuse(values, &FusionRule::Mean)?;
    let (lo, hi) = values
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    Ok(hi - lo)
}

/// A knowledge-fusion method of `fil fuse-label`: a per-scene [`FusionRule`], or a rule that
/// needs more than one scene's predictions (the teachers' domain statistics, the other scenes of
/// a cluster, a few labelled scenes, or the withheld truth).
#[derive(Clone, Debug, PartialEq)]
pub enum FusionMethod {
    /// A rule applied to each scene's predictions alone (the paper's median among them).
    Rule(FusionRule),
    /// The weighted median, each teacher weighted at each scene by how close the scene lies to
    /// its own training domain ([`crate::domain::DomainStats::weight`] on the teacher's view).
    DomainMedian,
    /// [`FusionMethod::DomainMedian`] over the teachers whose domain score is at most `score`
    /// times their training frames' 99th percentile; a scene whose remaining teachers span more
    /// than `tau` (or that has none left) gets no label and is left out of guide training.
    Abstain {
        /// Abstention threshold, a multiple of the teacher's own 99th-percentile score.
        score: f64,
        /// Largest spread (max - min) of the remaining predictions a label is given at.
        tau: f64,
    },
    /// Label-free truth discovery (CRH, Li et al. 2014) per cluster of scenes: each teacher's
    /// reliability in a cluster is `-ln` of its share of the cluster's absolute deviations from
    /// the current labels, the labels are the reliability-weighted median, alternating
    /// `iterations` times from the median.
    Crh {
        /// Alternations of weights and labels.
        iterations: u32,
    },
    /// Each teacher weighted per cluster by its error on `scenes` labelled cloud scenes (chosen
    /// by the seed from the withheld truth): weight `1 / (MSE + 1e-4)`, the weighted mean (the
    /// least-variance combination of independent errors).
    Calibrated {
        /// Labelled scenes the cloud may use.
        scenes: usize,
    },
    /// Stacking on `scenes` labelled cloud scenes (chosen as [`FusionMethod::Calibrated`]'s):
    /// per cluster, the convex combination of the teachers (weights ≥ 0 summing to 1) with the
    /// least squared error on the cluster's labelled scenes ([`simplex_least_squares`]), so
    /// teachers wrong together in a cluster (correlated errors, a wrong majority) get no weight
    /// there; the weighted mean.
    Stacked {
        /// Labelled scenes the cloud may use.
        scenes: usize,
    },
    /// The withheld truth itself: the ceiling of fusion, not available to a real cloud.
    Oracle,
}

impl FusionMethod {
    /// Whether the method needs the teachers' domain statistics (uploads exported with `--data`).
    pub fn needs_domain(&self) -> bool {
        matches!(self, Self::DomainMedian | Self::Abstain { .. })
    }

    /// Whether the method reads the withheld truth (a calibration set, or the oracle).
    pub fn needs_truth(&self) -> bool {
        matches!(
            self,
            Self::Calibrated { .. } | Self::Stacked { .. } | Self::Oracle
        )
    }
}

impl FromStr for FusionMethod {
    type Err = TrainError;

    /// Parses a [`FusionRule`], `domain-median`, `abstain[:SCORE,TAU]`, `crh[:ITERATIONS]`,
    /// `calibrated:SCENES`, `stacked:SCENES` or `oracle`.
    fn from_str(s: &str) -> Result<Self, TrainError> {
        let err = |detail: &str| rule_error(s, detail);
        let t = s.trim();
        let (name, arg) = match t.split_once(':') {
            Some((n, a)) => (n, Some(a.trim())),
            None => (t, None),
        };
        match (name, arg) {
            ("domain-median", None) => Ok(Self::DomainMedian),
            ("abstain", None) => Ok(Self::Abstain {
                score: 1.0,
                tau: 0.3,
            }),
            ("abstain", Some(a)) => {
                let (sc, tau) = a
                    .split_once(',')
                    .ok_or_else(|| err("abstain takes SCORE,TAU"))?;
                let sc: f64 = sc
                    .trim()
                    .parse()
                    .map_err(|_| err("SCORE is not a number"))?;
                let tau: f64 = tau.trim().parse().map_err(|_| err("TAU is not a number"))?;
                if !(sc.is_finite() && sc > 0.0 && tau.is_finite() && tau >= 0.0) {
                    return Err(err("SCORE must be positive and TAU non-negative"));
                }
                Ok(Self::Abstain { score: sc, tau })
            }
            ("crh", None) => Ok(Self::Crh { iterations: 10 }),
            ("crh", Some(a)) => {
                let n: u32 = a
                    .parse()
                    .map_err(|_| err("ITERATIONS is not a whole number"))?;
                if n == 0 || n > 1000 {
                    return Err(err("ITERATIONS must be in 1..=1000"));
                }
                Ok(Self::Crh { iterations: n })
            }
            (m @ ("calibrated" | "stacked"), Some(a)) => {
                let k: usize = a.parse().map_err(|_| err("SCENES is not a whole number"))?;
                if k == 0 {
                    return Err(err("SCENES must be at least 1"));
                }
                Ok(if m == "calibrated" {
                    Self::Calibrated { scenes: k }
                } else {
                    Self::Stacked { scenes: k }
                })
            }
            (m @ ("calibrated" | "stacked"), None) => Err(err(&format!(
                "{m} takes the number of labelled scenes: {m}:K"
            ))),
            ("oracle", None) => Ok(Self::Oracle),
            _ => t.parse::<FusionRule>().map(Self::Rule),
        }
    }
}

impl fmt::Display for FusionMethod {
    /// The same syntax [`FromStr`] accepts.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Rule(r) => write!(f, "{r}"),
            Self::DomainMedian => write!(f, "domain-median"),
            Self::Abstain { score, tau } => write!(f, "abstain:{score},{tau}"),
            Self::Crh { iterations } => write!(f, "crh:{iterations}"),
            Self::Calibrated { scenes } => write!(f, "calibrated:{scenes}"),
            Self::Stacked { scenes } => write!(f, "stacked:{scenes}"),
            Self::Oracle => write!(f, "oracle"),
        }
    }
}

/// The weighted median of `values` (the smallest value at which the weights below and at it
/// reach half the total; where they reach exactly half, the mean of it and the next value).
/// Errors like [`fuse`], and on a weight that is negative or not finite, or all zero.
pub fn weighted_median(values: &[f32], weights: &[f64]) -> Result<f32, TrainError> {
    check_weighted(values, weights)?;
    let mut pairs: Vec<(f64, f64)> = values
        .iter()
        .zip(weights)
        .map(|(&v, &w)| (f64::from(v), w))
        .filter(|p| p.1 > 0.0)
        .collect();
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total: f64 = pairs.iter().map(|p| p.1).sum();
    let half = total / 2.0;
    let mut acc = 0.0;
    for (i, &(v, w)) in pairs.iter().enumerate() {
        acc += w;
        if (acc - half).abs() <= 1e-12 * total && i + 1 < pairs.len() {
            return Ok(((v + pairs[i + 1].0) / 2.0) as f32);
        }
        if acc > half {
            return Ok(v as f32);
        }
    }
    Ok(pairs.last().map_or(0.0, |p| p.0) as f32)
}

/// The checks of [`weighted_mean`] and [`weighted_median`]: finite values, as many weights, each
/// finite and non-negative, not all zero.
fn check_weighted(values: &[f32], weights: &[f64]) -> Result<(), TrainError> {
    fuse(values, &FusionRule::Mean)?;
    if weights.len() != values.len() {
        return Err(TrainError::Fusion(format!(
            "{} weights for {} predictions",
            weights.len(),
            values.len()
        )));
    }
    check_weights(weights).map_err(TrainError::Fusion)?;
    Ok(())
}

/// The weighted mean of `values`. Errors like [`weighted_median`].
pub fn weighted_mean(values: &[f32], weights: &[f64]) -> Result<f32, TrainError> {
    check_weighted(values, weights)?;
    let total: f64 = weights.iter().sum();
    let sum: f64 = values
        .iter()
        .zip(weights)
        .map(|(&v, &w)| f64::from(v) * w)
        .sum();
    Ok((sum / total) as f32)
}

/// The weights `w` (each ≥ 0, summing to 1) that minimise `Σᵢ (Σₖ wₖ xᵢₖ − yᵢ)²` over the rows
/// `x` (one prediction per teacher) and labels `y`: projected gradient descent on the simplex
/// from equal weights, step `1 / trace(XᵀX/n)` (at most the inverse of the largest eigenvalue),
/// a fixed number of steps, so the same inputs give the same bits. Equal weights where there are
/// no rows; a row of another width is an error.
pub fn simplex_least_squares(x: &[Vec<f64>], y: &[f64]) -> Result<Vec<f64>, TrainError> {
    let t = x.first().map_or(0, Vec::len);
    if x.len() != y.len() || x.iter().any(|r| r.len() != t) {
        return Err(TrainError::Fusion(format!(
            "stacking needs one label per row and rows of one width ({} rows, {} labels)",
            x.len(),
            y.len()
        )));
    }
    if t == 0 {
        return Ok(Vec::new());
    }
    let mut w = vec![1.0 / t as f64; t];
    if x.is_empty() {
        return Ok(w);
    }
    let n = x.len() as f64;
    let mut a = vec![vec![0.0; t]; t];
    let mut b = vec![0.0; t];
    for (r, &yi) in x.iter().zip(y) {
        for j in 0..t {
            b[j] += r[j] * yi / n;
            for k in 0..t {
                a[j][k] += r[j] * r[k] / n;
            }
        }
    }
    let trace: f64 = (0..t).map(|j| a[j][j]).sum();
    if !(trace.is_finite() && trace > 0.0) {
        return Ok(w);
    }
    let step = 1.0 / trace;
    for _ in 0..20_000 {
        let grad: Vec<f64> = (0..t)
            .map(|j| (0..t).map(|k| a[j][k] * w[k]).sum::<f64>() - b[j])
            .collect();
        let moved: Vec<f64> = w.iter().zip(&grad).map(|(wi, g)| wi - step * g).collect();
        w = project_to_simplex(&moved);
    }
    Ok(w)
}

/// The Euclidean projection of `v` onto the probability simplex (Duchi et al. 2008).
fn project_to_simplex(v: &[f64]) -> Vec<f64> {
    let mut u = v.to_vec();
    u.sort_by(|a, b| b.total_cmp(a));
    let (mut acc, mut theta) = (0.0, 0.0);
    for (i, ui) in u.iter().enumerate() {
        acc += ui;
        let th = (acc - 1.0) / (i + 1) as f64;
        if ui - th > 0.0 {
            theta = th;
        }
    }
    v.iter().map(|x| (x - theta).max(0.0)).collect()
}

/// What [`crh`] found: a label per scene (`None` where no teacher saw it) and each teacher's
/// reliability weight per cluster (`weights[cluster][teacher]`).
#[derive(Clone, Debug, PartialEq)]
pub struct CrhOutcome {
    /// The fused label of each scene.
    pub labels: Vec<Option<f32>>,
    /// Reliability of each teacher in each cluster (larger is more trusted).
    pub weights: Vec<Vec<f64>>,
}

/// CRH truth discovery for squared loss (Li et al., SIGMOD 2014): `preds[scene][teacher]` (None:
/// the teacher has no prediction there), `cluster[scene]` in `0..clusters`. Per cluster,
/// alternates teacher weights `w_k = -ln(e_k / Σ e)` (e_k: the teacher's mean squared deviation
/// from the labels, floored) and weighted-mean labels, starting from the median. (With absolute
/// loss and weighted medians, measured on the quickstart's cloud, the labels stay the median's
/// wherever two teachers agree; the weighted mean averages the teachers' independent errors.)
pub fn crh(
    preds: &[Vec<Option<f32>>],
    cluster: &[usize],
    clusters: usize,
    iterations: u32,
) -> Result<CrhOutcome, TrainError> {
    if preds.len() != cluster.len() {
        return Err(TrainError::Fusion(format!(
            "{} clusters for {} scenes",
            cluster.len(),
            preds.len()
        )));
    }
    if let Some(c) = cluster.iter().find(|&&c| c >= clusters) {
        return Err(TrainError::Fusion(format!("cluster {c} of {clusters}")));
    }
    let teachers = preds.iter().map(Vec::len).max().unwrap_or(0);
    let present = |p: &[Option<f32>]| -> Vec<f32> { p.iter().flatten().copied().collect() };
    let mut labels: Vec<Option<f32>> = preds
        .iter()
        .map(|p| {
            let v = present(p);
            if v.is_empty() {
                Ok(None)
            } else {
                fuse(&v, &FusionRule::Median).map(Some)
            }
        })
        .collect::<Result<_, _>>()?;
    let mut weights = vec![vec![1.0; teachers]; clusters];
    for _ in 0..iterations {
        // Weights from the deviations, per cluster.
        let mut dev = vec![vec![(0f64, 0u64); teachers]; clusters];
        for ((p, l), &c) in preds.iter().zip(&labels).zip(cluster) {
            let Some(l) = l else { continue };
            for (k, v) in p.iter().enumerate() {
                if let Some(v) = v {
                    dev[c][k].0 += f64::from(v - l).powi(2);
                    dev[c][k].1 += 1;
                }
            }
        }
        for (c, d) in dev.iter().enumerate() {
            let e: Vec<Option<f64>> = d
                .iter()
                .map(|&(s, n)| (n > 0).then(|| (s / n as f64).max(1e-8)))
                .collect();
            let total: f64 = e.iter().flatten().sum();
            let seen = e.iter().flatten().count();
            for (k, ek) in e.iter().enumerate() {
                weights[c][k] = match ek {
                    Some(ek) if seen > 1 => (-(ek / total).ln()).max(1e-6),
                    Some(_) => 1.0,
                    None => 0.0,
                };
            }
        }
        labels = preds
            .iter()
            .zip(cluster)
            .map(|(p, &c)| {
                let (v, w): (Vec<f32>, Vec<f64>) = p
                    .iter()
                    .enumerate()
                    .filter_map(|(k, v)| v.map(|v| (v, weights[c][k].max(1e-9))))
                    .unzip();
                if v.is_empty() {
                    Ok(None)
                } else {
                    weighted_mean(&v, &w).map(Some)
                }
            })
            .collect::<Result<_, _>>()?;
    }
    Ok(CrhOutcome { labels, weights })
}

#[cfg(test)]
mod tests {
    use super::*;

    const PAPER: [f32; 5] = [-0.1, -0.3, 0.4, 0.4, 0.5];

    #[test]
    fn median_of_the_papers_example_is_0_4() {
        assert_eq!(fuse(&PAPER, &FusionRule::Median).unwrap(), 0.4);
    }

    #[test]
    fn even_median_is_mean_of_middle_two() {
        assert_eq!(
            fuse(&[0.1, -0.5, 0.3, 0.9], &FusionRule::Median).unwrap(),
            0.2
        );
        assert_eq!(fuse(&[0.7], &FusionRule::Median).unwrap(), 0.7);
    }

    #[test]
    fn mean_trimmed_and_weighted() {
        assert!((fuse(&PAPER, &FusionRule::Mean).unwrap() - 0.18).abs() < 1e-6);
        // 20 % of 5 = 1 from each end: mean(-0.1, 0.4, 0.4) = 0.2333..
        assert!((fuse(&PAPER, &FusionRule::TrimmedMean(0.2)).unwrap() - 0.7 / 3.0).abs() < 1e-6);
        assert!((fuse(&PAPER, &FusionRule::TrimmedMean(0.0)).unwrap() - 0.18).abs() < 1e-6);
        let w = FusionRule::Weighted(vec![1.0, 0.0, 0.0, 0.0, 3.0]);
        assert!((fuse(&PAPER, &w).unwrap() - 0.35).abs() < 1e-6);
    }

    #[test]
    fn bad_inputs_are_rejected() {
        assert!(matches!(
            fuse(&[], &FusionRule::Median),
            Err(TrainError::Fusion(_))
        ));
        assert!(matches!(
            fuse(&[0.1, f32::NAN], &FusionRule::Median),
            Err(TrainError::Fusion(_))
        ));
        assert!(fuse(&[0.1, f32::INFINITY], &FusionRule::Mean).is_err());
        assert!(fuse(&[0.1, 0.2], &FusionRule::Weighted(vec![1.0])).is_err());
        assert!(fuse(&[0.1], &FusionRule::TrimmedMean(0.5)).is_err());
    }

    #[test]
    fn parses_and_prints_rules() {
        for s in ["median", "mean", "trimmed-mean:0.2", "weighted:1,2,1"] {
            let r: FusionRule = s.parse().unwrap();
            assert_eq!(r.to_string(), s);
        }
        assert_eq!(
            "weighted:1,2.5".parse::<FusionRule>().unwrap(),
            FusionRule::Weighted(vec![1.0, 2.5])
        );
        for bad in [
            "",
            "mode",
            "trimmed-mean:0.5",
            "trimmed-mean:x",
            "weighted:",
            "weighted:1,-1",
            "weighted:0,0",
        ] {
            assert!(
                matches!(
                    bad.parse::<FusionRule>(),
                    Err(TrainError::FusionRule { .. })
                ),
                "{bad}"
            );
        }
    }

    /// The guarantee behind robust fusion: with one of three uploads adversarial, the median lies
    /// between the two honest predictions (so its error is at most the worse honest one's), in
    /// whichever position the adversary's value comes and whatever it is; the mean does not.
    #[test]
    fn median_of_three_stays_between_the_honest_pair() {
        let grid: Vec<f32> = (-10..=10).map(|i| i as f32 / 10.0).collect();
        let adversary = [-1e6, -1.0, -0.55, 0.0, 0.33, 1.0, 1e6];
        for &a in &grid {
            for &b in &grid {
                let (lo, hi) = (a.min(b), a.max(b));
                for &x in &adversary {
                    for v in [[x, a, b], [a, x, b], [a, b, x]] {
                        let m = fuse(&v, &FusionRule::Median).unwrap();
                        assert!(lo <= m && m <= hi, "median {m} of {v:?}");
                    }
                }
            }
        }
        let mean = fuse(&[0.1, 0.2, 1e6], &FusionRule::Mean).unwrap();
        assert!(mean > 0.2);
    }

    #[test]
    fn spread_is_range() {
        assert!((spread(&PAPER).unwrap() - 0.8).abs() < 1e-6);
        assert!(spread(&[f32::NAN]).is_err());
    }

    #[test]
    fn weighted_median_follows_the_weight() {
        assert_eq!(
            weighted_median(&[0.1, 0.2, 0.9], &[1.0, 1.0, 1.0]).unwrap(),
            0.2
        );
        assert_eq!(
            weighted_median(&[0.1, 0.2, 0.9], &[1.0, 1.0, 5.0]).unwrap(),
            0.9
        );
        assert_eq!(
            weighted_median(&[0.9, 0.1, 0.2], &[0.0, 1.0, 0.0]).unwrap(),
            0.1
        );
        // Exactly half below: the mean of the two.
        assert!((weighted_median(&[0.1, 0.3], &[1.0, 1.0]).unwrap() - 0.2).abs() < 1e-6);
        // Equal weights give the plain median, odd and even.
        for v in [&PAPER[..], &[0.1, -0.5, 0.3, 0.9][..]] {
            let w = vec![1.0; v.len()];
            assert_eq!(
                weighted_median(v, &w).unwrap(),
                fuse(v, &FusionRule::Median).unwrap()
            );
        }
        assert!(weighted_median(&[0.1], &[0.0]).is_err());
        assert!(weighted_median(&[0.1], &[-1.0]).is_err());
        assert!(weighted_median(&[0.1, 0.2], &[1.0]).is_err());
        assert!(weighted_median(&[f32::NAN], &[1.0]).is_err());
    }

    /// A teacher that guesses in one cluster of scenes and is right in the other: CRH trusts it
    /// less there only, and the labels stay with the steady pair.
    #[test]
    fn stacking_gives_no_weight_to_teachers_wrong_together() {
        // Teacher 0 is the truth plus small noise; teachers 1 and 2 agree with each other and
        // are wrong (a wrong majority: the median follows them).
        let mut x = Vec::new();
        let mut y = Vec::new();
        for i in 0..60 {
            let truth = ((i * 37) % 19) as f64 / 10.0 - 0.9;
            let noise = if i % 2 == 0 { 0.01 } else { -0.01 };
            let wrong = 0.3 - truth * 0.5;
            x.push(vec![truth + noise, wrong, wrong + 0.02]);
            y.push(truth);
        }
        let w = simplex_least_squares(&x, &y).unwrap();
        assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-9, "{w:?}");
        assert!(w.iter().all(|&v| v >= 0.0), "{w:?}");
        assert!(w[0] > 0.97, "{w:?}");
        // Equal weights without rows; rows of two widths are refused.
        assert_eq!(simplex_least_squares(&[], &[]).unwrap(), Vec::<f64>::new());
        assert!(simplex_least_squares(&[vec![1.0], vec![1.0, 2.0]], &[0.0, 0.0]).is_err());
        assert!(simplex_least_squares(&[vec![1.0]], &[]).is_err());
        // The same inputs, the same bits.
        assert_eq!(simplex_least_squares(&x, &y).unwrap(), w);
    }

    #[test]
    fn simplex_projection_sums_to_one() {
        for v in [vec![0.2, 0.3, 0.5], vec![2.0, -1.0, 0.0], vec![-5.0, -5.0]] {
            let p = project_to_simplex(&v);
            assert!(
                (p.iter().sum::<f64>() - 1.0).abs() < 1e-12,
                "{v:?} -> {p:?}"
            );
            assert!(p.iter().all(|&x| x >= 0.0));
        }
        assert_eq!(project_to_simplex(&[0.2, 0.3, 0.5]), vec![0.2, 0.3, 0.5]);
    }

    #[test]
    fn crh_weights_teachers_per_cluster() {
        let mut preds = Vec::new();
        let mut cluster = Vec::new();
        for i in 0..40 {
            let t = (i as f32 / 40.0) - 0.5;
            preds.push(vec![Some(t), Some(t + 0.05), Some(t - 0.05)]);
            cluster.push(0);
            let g = if i % 2 == 0 { 0.6 } else { -0.6 };
            preds.push(vec![Some(t + g), Some(t + 0.05), Some(t - 0.05)]);
            cluster.push(1);
        }
        let out = crh(&preds, &cluster, 2, 10).unwrap();
        let w = &out.weights;
        assert!(w[1][1] > 3.0 * w[1][0] && w[1][2] > 3.0 * w[1][0], "{w:?}");
        assert!(w[0][0] > w[0][1], "{w:?}");
        for ((p, l), &c) in preds.iter().zip(&out.labels).zip(&cluster) {
            let t = p[1].unwrap() - 0.05;
            assert!(
                (l.unwrap() - t).abs() <= 0.05 + 1e-6,
                "cluster {c}: {l:?} for {t}"
            );
        }
        assert!(crh(&preds, &cluster[1..], 2, 1).is_err());
        assert!(crh(&preds, &cluster, 1, 1).is_err());
        // A scene nobody saw stays unlabelled.
        let none = crh(&[vec![None, None]], &[0], 1, 3).unwrap();
        assert_eq!(none.labels, vec![None]);
    }

    #[test]
    fn parses_and_prints_methods() {
        for s in [
            "median",
            "trimmed-mean:0.2",
            "domain-median",
            "abstain:1.5,0.2",
            "crh:10",
            "calibrated:50",
            "oracle",
        ] {
            let m: FusionMethod = s.parse().unwrap();
            assert_eq!(m.to_string(), s);
        }
        assert_eq!(
            "abstain".parse::<FusionMethod>().unwrap(),
            FusionMethod::Abstain {
                score: 1.0,
                tau: 0.3
            }
        );
        assert_eq!(
            "crh".parse::<FusionMethod>().unwrap(),
            FusionMethod::Crh { iterations: 10 }
        );
        for bad in [
            "calibrated",
            "calibrated:0",
            "abstain:1",
            "abstain:-1,0.2",
            "crh:0",
            "oracle:1",
            "mode",
        ] {
            assert!(bad.parse::<FusionMethod>().is_err(), "{bad}");
        }
    }
}
