//! What a robot tells the cloud about the domain it was trained on, and how far a scene lies from it.
//!
//! A robot describes its training frames in its own network's feature space (the output of a hidden
//! fully connected layer, 100 floats for PilotNet's `fc0`): the mean, a PCA basis of the `k`
//! directions of largest variance with their variances, the mean squared residual outside that
//! basis, and the quantiles of its own frames' scores. That is a few KB of statistics, never a
//! frame. The cloud scores each of its scenes on the teacher's own sensor view:
//!
//! ```text
//! score(f) = ( Σ_i (u_i·(f-μ))² / λ_i  +  |f-μ - Σ_i (u_i·(f-μ)) u_i|² / ρ ) / (k + 1)
//! ```
//!
//! a Mahalanobis distance inside the basis plus the residual outside it, each scaled by its own
//! mean over the training frames, so a training frame scores 1 on average whatever the layer's
//! width. Scores far above the training frames' own quantiles mark scenes the teacher has never
//! seen anything like, where its steering is a guess.
//!
//! Everything is computed in f64 in a fixed order (covariance, cyclic Jacobi rotations, sorted
//! eigenpairs with a fixed sign), so the same features give the same bytes.

use serde::{Deserialize, Serialize};

use crate::error::TrainError;

/// Directions kept by default.
pub const DEFAULT_DIRECTIONS: usize = 16;

/// The smallest variance a direction is divided by (features are ELU outputs of order 1).
const MIN_VARIANCE: f64 = 1e-6;

/// A robot's description of its training domain in its network's feature space.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DomainStats {
    /// The hidden fully connected layer whose output is the feature (`fc{layer}`).
    pub layer: usize,
    /// Training frames described.
    pub frames: u64,
    /// Mean feature.
    pub mean: Vec<f32>,
    /// Unit directions of largest variance, largest first (`k` rows of the feature's width).
    pub basis: Vec<Vec<f32>>,
    /// Variance along each direction.
    pub variances: Vec<f32>,
    /// Mean squared distance from the mean outside the basis, per training frame.
    pub residual: f32,
    /// The 50th, 90th and 99th percentiles of the training frames' own scores.
    pub quantiles: [f32; 3],
}

impl DomainStats {
    /// Fits the statistics to `n` features of width `dim` (`feats` row-major), keeping `k`
    /// directions (fewer where the width is smaller).
    pub fn fit(feats: &[f32], dim: usize, k: usize, layer: usize) -> Result<Self, TrainError> {
        if dim == 0 || feats.is_empty() || !feats.len().is_multiple_of(dim) {
            return Err(TrainError::Domain(format!(
                "{} feature values do not make whole rows of width {dim}",
                feats.len()
            )));
        }
        let n = feats.len() / dim;
        if n < 2 {
            return Err(TrainError::Domain(format!(
                "{n} training frame(s): at least 2 are needed to describe a domain"
            )));
        }
        if let Some(v) = feats.iter().find(|v| !v.is_finite()) {
            return Err(TrainError::Domain(format!("a feature value is {v}")));
        }
        let k = k.min(dim).max(1);
        let mut mean = vec![0f64; dim];
        for row in feats.chunks_exact(dim) {
            for (m, &v) in mean.iter_mut().zip(row) {
                *m += f64::from(v);
            }
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let mut cov = vec![0f64; dim * dim];
        let mut d = vec![0f64; dim];
        for row in feats.chunks_exact(dim) {
            for ((di, &v), m) in d.iter_mut().zip(row).zip(&mean) {
                *di = f64::from(v) - m;
            }
            for i in 0..dim {
                let di = d[i];
                for j in i..dim {
                    cov[i * dim + j] += di * d[j];
                }
            }
        }
        for i in 0..dim {
            for j in i..dim {
                let c = cov[i * dim + j] / (n - 1) as f64;
                cov[i * dim + j] = c;
                cov[j * dim + i] = c;
            }
        }
        let (vals, vecs) = symmetric_eigen(&cov, dim);
        let mut order: Vec<usize> = (0..dim).collect();
        order.sort_by(|&a, &b| vals[b].total_cmp(&vals[a]).then(a.cmp(&b)));
        let mut basis = Vec::with_capacity(k);
        let mut variances = Vec::with_capacity(k);
        for &c in order.iter().take(k) {
            let mut u: Vec<f64> = (0..dim).map(|r| vecs[r * dim + c]).collect();
            // A fixed sign: the component of largest magnitude is positive.
            let big = u
                .iter()
                .enumerate()
                .fold((0, 0f64), |(bi, bv), (i, &v)| {
                    if v.abs() > bv {
                        (i, v.abs())
                    } else {
                        (bi, bv)
                    }
                })
                .0;
            if u[big] < 0.0 {
                u.iter_mut().for_each(|v| *v = -*v);
            }
            basis.push(u.iter().map(|&v| v as f32).collect::<Vec<f32>>());
            variances.push(vals[c].max(MIN_VARIANCE) as f32);
        }
        let mut stats = DomainStats {
            layer,
            frames: n as u64,
            mean: mean.iter().map(|&m| m as f32).collect(),
            basis,
            variances,
            residual: 1.0,
            quantiles: [1.0; 3],
        };
        // The residual's scale: its mean over the training frames.
        let resid: f64 = feats
            .chunks_exact(dim)
            .map(|row| stats.parts(row).1)
            .sum::<f64>()
            / n as f64;
        stats.residual = resid.max(MIN_VARIANCE) as f32;
        let mut scores: Vec<f32> = feats
            .chunks_exact(dim)
            .map(|row| stats.score(row))
            .collect();
        scores.sort_by(f32::total_cmp);
        let q = |p: f64| scores[((p * (n - 1) as f64).round() as usize).min(n - 1)];
        stats.quantiles = [q(0.5), q(0.9), q(0.99)];
        Ok(stats)
    }

    /// The width of the features these statistics describe.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Checks the statistics' own consistency (what a reader of an upload must before use).
    pub fn check(&self) -> Result<(), TrainError> {
        let bad = |d: String| Err(TrainError::Domain(d));
        let dim = self.dim();
        if dim == 0 || self.basis.is_empty() || self.basis.len() != self.variances.len() {
            return bad(format!(
                "{} directions with {} variances over features of width {dim}",
                self.basis.len(),
                self.variances.len()
            ));
        }
        if self.basis.iter().any(|u| u.len() != dim) {
            return bad(format!("a direction is not of the features' width {dim}"));
        }
        let all = self
            .mean
            .iter()
            .chain(self.basis.iter().flatten())
            .chain(&self.variances)
            .chain(&self.quantiles)
            .chain(std::iter::once(&self.residual));
        if all.clone().any(|v| !v.is_finite()) {
            return bad("a value is not finite".into());
        }
        if self.variances.iter().any(|&v| v <= 0.0) || self.residual <= 0.0 {
            return bad("a variance or the residual is not positive".into());
        }
        if !(self.quantiles[0] > 0.0
            && self.quantiles[0] <= self.quantiles[1]
            && self.quantiles[1] <= self.quantiles[2])
        {
            return bad(format!(
                "quantiles {:?} are not positive and rising",
                self.quantiles
            ));
        }
        Ok(())
    }

    /// Mahalanobis term inside the basis and squared residual outside it, for one feature.
    fn parts(&self, f: &[f32]) -> (f64, f64) {
        let d: Vec<f64> = f
            .iter()
            .zip(&self.mean)
            .map(|(&v, &m)| f64::from(v) - f64::from(m))
            .collect();
        let total: f64 = d.iter().map(|v| v * v).sum();
        let (mut maha, mut inside) = (0f64, 0f64);
        for (u, &var) in self.basis.iter().zip(&self.variances) {
            let z: f64 = u.iter().zip(&d).map(|(&a, b)| f64::from(a) * b).sum();
            maha += z * z / f64::from(var);
            inside += z * z;
        }
        (maha, (total - inside).max(0.0))
    }

    /// How far feature `f` lies from the training domain: 1 on average over the training frames.
    pub fn score(&self, f: &[f32]) -> f32 {
        let (maha, resid) = self.parts(f);
        ((maha + resid / f64::from(self.residual)) / (self.basis.len() + 1) as f64) as f32
    }

    /// The weight of a teacher at a scene of score `s`: `1 / (1 + (s / q90)^4)`, a half at the
    /// training frames' own 90th percentile, falling steeply beyond it (but never to zero, so the
    /// least strange teacher still decides where every teacher is out of its domain).
    pub fn weight(&self, s: f32) -> f64 {
        let r = f64::from(s) / f64::from(self.quantiles[1]).max(1e-12);
        1.0 / (1.0 + r.powi(4))
    }
}

/// Eigen-decomposition of a symmetric `n × n` matrix (row-major) by cyclic Jacobi rotations:
/// `(eigenvalues, eigenvectors as columns, row-major)`.
fn symmetric_eigen(a: &[f64], n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut a = a.to_vec();
    let mut v = vec![0f64; n * n];
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    let norm: f64 = a.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-300);
    for _sweep in 0..64 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i * n + j] * a[i * n + j])
            .sum::<f64>()
            .sqrt();
        if off <= 1e-13 * norm {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p * n + q];
                if apq.abs() <= 1e-300 {
                    continue;
                }
                let (app, aqq) = (a[p * n + p], a[q * n + q]);
                let theta = (aqq - app) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..n {
                    let (akp, akq) = (a[k * n + p], a[k * n + q]);
                    a[k * n + p] = c * akp - s * akq;
                    a[k * n + q] = s * akp + c * akq;
                }
                for k in 0..n {
                    let (apk, aqk) = (a[p * n + k], a[q * n + k]);
                    a[p * n + k] = c * apk - s * aqk;
                    a[q * n + k] = s * apk + c * aqk;
                }
                for k in 0..n {
                    let (vkp, vkq) = (v[k * n + p], v[k * n + q]);
                    v[k * n + p] = c * vkp - s * vkq;
                    v[k * n + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    ((0..n).map(|i| a[i * n + i]).collect(), v)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Features with a known spread: a large variance along (1,1,0,0)/√2, a small one elsewhere.
    fn features(n: usize, shift: f32) -> Vec<f32> {
        let mut out = Vec::new();
        let mut x = 0x1234_5678u64;
        let mut unif = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f32 / (1u64 << 53) as f32 * 2.0 - 1.0
        };
        for _ in 0..n {
            let a = 3.0 * unif();
            let b = [unif(), unif(), unif(), unif()];
            out.extend([
                shift + a / 2f32.sqrt() + 0.1 * b[0],
                a / 2f32.sqrt() + 0.1 * b[1],
                0.1 * b[2],
                0.1 * b[3],
            ]);
        }
        out
    }

    #[test]
    fn eigen_of_a_known_matrix() {
        let a = [2.0, 1.0, 1.0, 2.0];
        let (vals, vecs) = symmetric_eigen(&a, 2);
        let mut v = vals.clone();
        v.sort_by(f64::total_cmp);
        assert!(
            (v[0] - 1.0).abs() < 1e-12 && (v[1] - 3.0).abs() < 1e-12,
            "{vals:?}"
        );
        // Columns are unit and orthogonal.
        let dot = vecs[0] * vecs[1] + vecs[2] * vecs[3];
        assert!(dot.abs() < 1e-12);
    }

    #[test]
    fn training_frames_score_about_one_and_strangers_far_more() {
        let train = features(2000, 0.0);
        let s = DomainStats::fit(&train, 4, 2, 0).unwrap();
        s.check().unwrap();
        // The first direction is (1,1,0,0)/√2 with variance 3²/3/... ≈ 3.
        let u = &s.basis[0];
        assert!((u[0] - u[1]).abs() < 0.05 && u[0] > 0.6, "{u:?}");
        assert!(
            s.variances[0] > 2.5 && s.variances[0] < 3.5,
            "{:?}",
            s.variances
        );
        let mean: f32 = train.chunks(4).map(|f| s.score(f)).sum::<f32>() / 2000.0;
        assert!((mean - 1.0).abs() < 0.05, "mean training score {mean}");
        // A shift across the big direction is far outside; along it, much less so.
        let across = s.score(&[1.0, -1.0, 0.0, 0.0]);
        let along = s.score(&[1.0, 1.0, 0.0, 0.0]);
        assert!(
            across > 20.0 * s.quantiles[1],
            "{across} vs {:?}",
            s.quantiles
        );
        assert!(along < s.quantiles[2], "{along} vs {:?}", s.quantiles);
        assert!(s.weight(across) < 1e-4 && s.weight(along) > 0.5);
    }

    #[test]
    fn fit_is_deterministic_and_checks_its_input() {
        let train = features(500, 0.5);
        assert_eq!(
            DomainStats::fit(&train, 4, 3, 1).unwrap(),
            DomainStats::fit(&train, 4, 3, 1).unwrap()
        );
        assert!(DomainStats::fit(&train[..5], 4, 3, 1).is_err());
        assert!(DomainStats::fit(&train[..4], 4, 3, 1).is_err());
        let mut bad = train.clone();
        bad[7] = f32::NAN;
        assert!(DomainStats::fit(&bad, 4, 3, 1).is_err());
        let mut s = DomainStats::fit(&train, 4, 3, 1).unwrap();
        s.quantiles = [2.0, 1.0, 3.0];
        assert!(s.check().is_err());
    }
}
