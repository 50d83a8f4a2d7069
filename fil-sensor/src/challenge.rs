//! The kinds of challenge the judge scores and the frames' `challenge` labels name: one type for
//! the simulator (its challenges), the training loader (a frame's kind) and the report (the
//! evaluation rows' `challenge_kind`).

use std::fmt;

use serde::{Deserialize, Serialize};

/// A kind of challenge: a stretch of route the judge scores.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ChallengeKind {
    /// Pass an obstacle in the ego lane without hitting it.
    Obstacle,
    /// Drive through a corner or curve.
    Turn,
    /// Keep the lane on a straight.
    Straight,
}

impl ChallengeKind {
    /// Every kind, in report order.
    pub const ALL: [ChallengeKind; 3] = [
        ChallengeKind::Obstacle,
        ChallengeKind::Turn,
        ChallengeKind::Straight,
    ];

    /// The lowercase name (`obstacle`, `turn`, `straight`), as labels and tables write it.
    pub fn name(self) -> &'static str {
        match self {
            ChallengeKind::Obstacle => "obstacle",
            ChallengeKind::Turn => "turn",
            ChallengeKind::Straight => "straight",
        }
    }

    /// The kind a name names (see [`ChallengeKind::name`]).
    pub fn from_name(name: &str) -> Option<ChallengeKind> {
        ChallengeKind::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The `challenge` label of challenge `id` of this kind: `kind:id` (`obstacle:3`).
    pub fn label(self, id: u32) -> String {
        format!("{}:{id}", self.name())
    }

    /// The kind of a `challenge` label (`obstacle:3` → obstacle; a bare name too); `None` for
    /// a label of no known kind.
    pub fn of_label(label: &str) -> Option<ChallengeKind> {
        ChallengeKind::from_name(label.split_once(':').map_or(label, |(kind, _)| kind))
    }
}

impl fmt::Display for ChallengeKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_round_trip_and_unknown_kinds_are_none() {
        for k in ChallengeKind::ALL {
            assert_eq!(ChallengeKind::of_label(&k.label(7)), Some(k));
            assert_eq!(ChallengeKind::of_label(k.name()), Some(k));
            assert_eq!(serde_json::to_string(&k).unwrap(), format!("\"{k}\""));
        }
        assert_eq!(ChallengeKind::Obstacle.label(3), "obstacle:3");
        assert_eq!(ChallengeKind::of_label("parking:1"), None);
        assert_eq!(ChallengeKind::of_label(""), None);
        assert_eq!(format!("{:<6}|", ChallengeKind::Turn), "turn  |");
    }
}
