//! Offline metrics of `fil evaluate --data`: a policy's steering on labelled frames against the
//! expert's, MAE and RMSE overall and per challenge kind of the frames' `challenge` label
//! (obstacle windows, turns, straights), with the points of its trace.

use crate::error::{Context, Result};
use crate::stats::errors;
use fil_formats::ChallengeKind;
use fil_formats::FrameReader;
use fil_train::{frame_kind, Policy};
use std::collections::BTreeMap;
use std::path::Path;

/// The expert's steering and the challenge kind of every labelled frame, by scene id.
pub struct Truth {
    by_scene: BTreeMap<String, (f32, Option<ChallengeKind>)>,
}

impl Truth {
    /// The labels of the frames at `path` (opened as `reader`); refuses a dataset without labels.
    pub fn read(reader: &FrameReader, path: &Path) -> Result<Truth> {
        let by_scene: BTreeMap<String, (f32, Option<ChallengeKind>)> = reader
            .read_meta()
            .with_context(|| format!("reading {}", path.display()))?
            .into_iter()
            .filter_map(|(m, l)| {
                l.map(|l| {
                    let kind = frame_kind(l.challenge.as_deref());
                    (m.scene_id, (l.steering, kind))
                })
            })
            .collect();
        if by_scene.is_empty() {
            crate::bail!("{}: no labels for offline metrics", path.display());
        }
        Ok(Truth { by_scene })
    }
}

/// The errors over the frames of one challenge kind.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KindErrors {
    /// The kind.
    pub kind: ChallengeKind,
    /// Mean absolute error; `None` without a frame of the kind.
    pub mae: Option<f64>,
    /// Root-mean-square error; `None` without a frame of the kind.
    pub rmse: Option<f64>,
    /// Frames of the kind.
    pub frames: usize,
}

/// A model's offline metrics.
#[derive(Clone, Debug, PartialEq)]
pub struct OfflineMetrics {
    /// Mean absolute error over every labelled frame (NaN without one).
    pub mae: f64,
    /// Root-mean-square error over every labelled frame (NaN without one).
    pub rmse: f64,
    /// Labelled frames scored.
    pub frames: usize,
    /// Per kind, in [`ChallengeKind::ALL`] order.
    pub by_kind: Vec<KindErrors>,
}

/// What scoring a model gives: its metrics, and its trace over the labelled frames in dataset
/// order (frame index, predicted, expert steering).
pub struct Offline {
    /// The metrics.
    pub metrics: OfflineMetrics,
    /// The trace's points.
    pub trace: Vec<(f64, f64, f64)>,
}

/// Runs `policy` (model id `model_id`) on every frame of `reader` (the dataset at `path`, on the
/// current rayon pool) and scores it against `truth`.
pub fn score(
    policy: &Policy,
    model_id: &str,
    reader: &FrameReader,
    path: &Path,
    truth: &Truth,
) -> Result<Offline> {
    let preds = fil_train::predict_dataset(policy, reader, 64)
        .with_context(|| format!("running {model_id} on {}", path.display()))?;
    let pairs: Vec<(f32, f32, Option<ChallengeKind>)> = preds
        .iter()
        .filter_map(|(s, p)| truth.by_scene.get(s).map(|(t, k)| (*p, *t, *k)))
        .collect();
    let (mae, rmse, frames) = errors(pairs.iter().map(|(p, t, _)| (*p, *t)));
    let by_kind = ChallengeKind::ALL
        .into_iter()
        .map(|kind| {
            let (mae, rmse, n) = errors(
                pairs
                    .iter()
                    .filter(|(_, _, k)| *k == Some(kind))
                    .map(|(p, t, _)| (*p, *t)),
            );
            KindErrors {
                kind,
                mae: (n > 0).then_some(mae),
                rmse: (n > 0).then_some(rmse),
                frames: n,
            }
        })
        .collect();
    let trace = preds
        .iter()
        .enumerate()
        .filter_map(|(i, (s, p))| {
            truth
                .by_scene
                .get(s)
                .map(|(t, _)| (i as f64, f64::from(*p), f64::from(*t)))
        })
        .collect();
    Ok(Offline {
        metrics: OfflineMetrics {
            mae,
            rmse,
            frames,
            by_kind,
        },
        trace,
    })
}

impl OfflineMetrics {
    /// As the results table stores them: `{"mae", "rmse", "frames", "by_kind": {kind: {"mae",
    /// "rmse", "frames"}}}`, a missing (or non-finite) error as `null` (JSON has no NaN).
    pub fn to_json(&self) -> serde_json::Value {
        let mut by_kind = serde_json::Map::new();
        for k in &self.by_kind {
            by_kind.insert(
                k.kind.name().to_string(),
                serde_json::json!({"mae": k.mae, "rmse": k.rmse, "frames": k.frames}),
            );
        }
        serde_json::json!({"mae": self.mae, "rmse": self.rmse, "frames": self.frames, "by_kind": by_kind})
    }

    /// The metrics of `model` as one line: overall, then per challenge kind.
    pub fn line(&self, model: &str) -> String {
        let num = |x: Option<f64>| {
            x.filter(|x| x.is_finite())
                .map_or("-".to_string(), |x| format!("{x:.4}"))
        };
        let kinds: Vec<String> = self
            .by_kind
            .iter()
            .map(|k| format!("{} MAE {} over {}", k.kind.name(), num(k.mae), k.frames))
            .collect();
        format!(
            "offline {model}: MAE {} RMSE {} over {} frames ({})",
            num(Some(self.mae)),
            num(Some(self.rmse)),
            self.frames,
            kinds.join(", ")
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn metrics() -> OfflineMetrics {
        OfflineMetrics {
            mae: 0.125,
            rmse: 0.25,
            frames: 3,
            by_kind: vec![
                KindErrors {
                    kind: ChallengeKind::Obstacle,
                    mae: None,
                    rmse: None,
                    frames: 0,
                },
                KindErrors {
                    kind: ChallengeKind::Turn,
                    mae: Some(0.5),
                    rmse: Some(0.75),
                    frames: 2,
                },
            ],
        }
    }

    #[test]
    fn metrics_store_a_missing_error_as_null() {
        let v = metrics().to_json();
        assert_eq!(v["mae"], 0.125);
        assert_eq!(v["frames"], 3);
        assert!(v["by_kind"]["obstacle"]["mae"].is_null());
        assert_eq!(v["by_kind"]["turn"]["rmse"], 0.75);
        let none = OfflineMetrics {
            mae: f64::NAN,
            ..metrics()
        };
        assert!(none.to_json()["mae"].is_null());
    }

    #[test]
    fn the_line_gives_every_kind() {
        assert_eq!(
            metrics().line("m"),
            "offline m: MAE 0.1250 RMSE 0.2500 over 3 frames (obstacle MAE - over 0, turn MAE 0.5000 over 2)"
        );
        let none = OfflineMetrics {
            mae: f64::NAN,
            ..metrics()
        };
        assert!(none.line("m").starts_with("offline m: MAE - RMSE"));
    }
}
