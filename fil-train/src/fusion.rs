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

impl FromStr for FusionRule {
    type Err = TrainError;

    /// Parses `median`, `mean`, `trimmed-mean:F` or `weighted:W1,W2,..`.
    fn from_str(s: &str) -> Result<Self, TrainError> {
        let err = |detail: &str| TrainError::FusionRule {
            input: s.to_string(),
            detail: detail.to_string(),
        };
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
}
