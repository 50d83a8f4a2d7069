//! Balanced training: per-sample loss weights by challenge kind and steering magnitude.
//!
//! Driving data is mostly straight lane keeping; the swerve around an obstacle and the steering of
//! a turn are a small share of the frames, so plain behavioural cloning under-fits exactly where
//! the driving challenges are. With a [`Balance`] other than `none`, every training row falls in a
//! bin (its challenge kind, its |steering| band, or both) and gets the weight
//! `sqrt(N / (B * n_bin))` (N training rows, B non-empty bins, n_bin rows in its bin), clamped to
//! [`MIN_WEIGHT`, `MAX_WEIGHT`] and rescaled so the weights of the training rows average 1. The
//! square root tempers inverse-frequency weighting, which would otherwise let a few rare frames
//! dominate the gradient. The step's loss is then `sum w (p - y)^2 / sum w` over the batch.

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use fil_formats::ChallengeKind;

use crate::error::TrainError;

/// Smallest weight before rescaling.
pub const MIN_WEIGHT: f64 = 0.2;
/// Largest weight before rescaling.
pub const MAX_WEIGHT: f64 = 5.0;
/// Upper edges of the |steering| bands (the last band is open).
pub const STEER_BANDS: [f32; 3] = [0.05, 0.15, 0.3];

/// The challenge kind of a frame, from its `challenge` label (`obstacle:3`, `turn:1`, ...): `None`
/// without a label of a known kind (e.g. the cloud's unlabeled scenes).
pub fn frame_kind(label: Option<&str>) -> Option<ChallengeKind> {
    label.and_then(ChallengeKind::of_label)
}

/// Index of a frame's kind into per-kind arrays: [`ChallengeKind::ALL`] order, `None` last.
pub(crate) fn kind_index(kind: Option<ChallengeKind>) -> usize {
    kind.map_or(ChallengeKind::ALL.len(), |k| k as usize)
}

/// How training rows are weighted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Balance {
    /// Every row weighs 1 (plain behavioural cloning).
    #[default]
    None,
    /// Bins by challenge kind.
    Kind,
    /// Bins by |steering| band.
    Steer,
    /// Bins by challenge kind and |steering| band together.
    KindSteer,
}

impl FromStr for Balance {
    type Err = TrainError;

    /// `none`, `kind`, `steer` or `kind-steer`.
    fn from_str(s: &str) -> Result<Self, TrainError> {
        match s.trim() {
            "none" => Ok(Self::None),
            "kind" => Ok(Self::Kind),
            "steer" => Ok(Self::Steer),
            "kind-steer" => Ok(Self::KindSteer),
            _ => Err(TrainError::Config(format!(
                "balance `{s}`: expected none | kind | steer | kind-steer"
            ))),
        }
    }
}

impl fmt::Display for Balance {
    /// The syntax [`FromStr`] accepts.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::None => "none",
            Self::Kind => "kind",
            Self::Steer => "steer",
            Self::KindSteer => "kind-steer",
        })
    }
}

/// Bin of a row: (kind index or 0, steering band or 0).
type Bin = (usize, usize);

fn band(y: f32) -> usize {
    STEER_BANDS
        .iter()
        .position(|&e| y.abs() < e)
        .unwrap_or(STEER_BANDS.len())
}

/// Weights per bin, fitted on the training rows.
#[derive(Clone, Debug)]
pub struct Weights {
    balance: Balance,
    table: BTreeMap<Bin, f32>,
}

impl Weights {
    fn bin(balance: Balance, kind: Option<ChallengeKind>, y: f32) -> Bin {
        match balance {
            Balance::None => (0, 0),
            Balance::Kind => (kind_index(kind), 0),
            Balance::Steer => (0, band(y)),
            Balance::KindSteer => (kind_index(kind), band(y)),
        }
    }

    /// Fits the weights on the training rows' (kind, target) pairs (see the module docs).
    pub fn fit(
        balance: Balance,
        rows: impl IntoIterator<Item = (Option<ChallengeKind>, f32)>,
    ) -> Self {
        let mut counts: BTreeMap<Bin, u64> = BTreeMap::new();
        for (k, y) in rows {
            *counts.entry(Self::bin(balance, k, y)).or_default() += 1;
        }
        let n: u64 = counts.values().sum();
        let bins = counts.len().max(1) as f64;
        let raw: BTreeMap<Bin, f64> = counts
            .iter()
            .map(|(b, &c)| {
                let w = (n as f64 / (bins * c as f64)).sqrt();
                (*b, w.clamp(MIN_WEIGHT, MAX_WEIGHT))
            })
            .collect();
        let total: f64 = counts.iter().map(|(b, &c)| raw[b] * c as f64).sum();
        let scale = if total > 0.0 { n as f64 / total } else { 1.0 };
        let table = raw
            .into_iter()
            .map(|(b, w)| (b, (w * scale) as f32))
            .collect();
        Weights { balance, table }
    }

    /// The weight of a row (1 for a bin never seen in fitting, e.g. a validation-only bin).
    pub fn weight(&self, kind: Option<ChallengeKind>, y: f32) -> f32 {
        if self.balance == Balance::None {
            return 1.0;
        }
        self.table
            .get(&Self::bin(self.balance, kind, y))
            .copied()
            .unwrap_or(1.0)
    }

    /// Whether every weight is 1.
    pub fn is_uniform(&self) -> bool {
        self.balance == Balance::None
    }

    /// The weight table as JSON (`"kind/band": weight`), for the model's provenance.
    pub fn to_json(&self) -> serde_json::Value {
        let kinds = ["obstacle", "turn", "straight", "unknown"];
        let mut m = serde_json::Map::new();
        for (&(k, b), &w) in &self.table {
            let kind = match self.balance {
                Balance::Kind | Balance::KindSteer => kinds[k],
                _ => "any",
            };
            let band = match self.balance {
                Balance::Steer | Balance::KindSteer => match b {
                    0 => "<0.05".to_string(),
                    i if i < STEER_BANDS.len() => {
                        format!("{}-{}", STEER_BANDS[i - 1], STEER_BANDS[i])
                    }
                    _ => format!(">={}", STEER_BANDS[STEER_BANDS.len() - 1]),
                },
                _ => "any".to_string(),
            };
            m.insert(format!("{kind}/{band}"), serde_json::json!(w));
        }
        serde_json::Value::Object(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_parse_from_labels() {
        use ChallengeKind::*;
        assert_eq!(frame_kind(Some("obstacle:3")), Some(Obstacle));
        assert_eq!(frame_kind(Some("turn:0")), Some(Turn));
        assert_eq!(frame_kind(Some("straight:12")), Some(Straight));
        assert_eq!(frame_kind(None), None);
        assert_eq!(frame_kind(Some("bogus")), None);
        let idx: Vec<usize> = [Some(Obstacle), Some(Turn), Some(Straight), None]
            .into_iter()
            .map(kind_index)
            .collect();
        assert_eq!(idx, [0, 1, 2, 3]);
    }

    #[test]
    fn rare_bins_weigh_more_and_weights_average_one() {
        let mut rows = vec![(Some(ChallengeKind::Straight), 0.0f32); 900];
        rows.extend(vec![(Some(ChallengeKind::Obstacle), 0.4f32); 100]);
        let w = Weights::fit(Balance::Kind, rows.iter().copied());
        let (ws, wo) = (
            w.weight(Some(ChallengeKind::Straight), 0.0),
            w.weight(Some(ChallengeKind::Obstacle), 0.4),
        );
        assert!(wo > 2.5 * ws, "{wo} vs {ws}");
        let mean: f64 = rows
            .iter()
            .map(|&(k, y)| w.weight(k, y) as f64)
            .sum::<f64>()
            / 1000.0;
        assert!((mean - 1.0).abs() < 1e-5, "{mean}");
        // Steering bands: the large-steer rows weigh more than the straight ones.
        let s = Weights::fit(Balance::Steer, rows.iter().copied());
        assert!(
            s.weight(Some(ChallengeKind::Straight), 0.5)
                > s.weight(Some(ChallengeKind::Straight), 0.01)
        );
        // None is uniform.
        let n = Weights::fit(Balance::None, rows.iter().copied());
        assert!(n.is_uniform());
        assert_eq!(n.weight(Some(ChallengeKind::Obstacle), 0.9), 1.0);
    }

    #[test]
    fn balance_parses_and_prints() {
        for b in [
            Balance::None,
            Balance::Kind,
            Balance::Steer,
            Balance::KindSteer,
        ] {
            assert_eq!(b.to_string().parse::<Balance>().unwrap(), b);
        }
        assert!("all".parse::<Balance>().is_err());
    }
}
