//! Weather kinds, severities and how depth/semantic sensors degrade under them.

use crate::error::SimError;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// The five weathers of the paper's Table 2.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WeatherKind {
    /// No effect.
    Clear,
    /// Darkening, wet road reflecting the sky, streaks, light haze.
    Rain,
    /// Snow cover on ground/roofs/trees, flakes, haze.
    Snow,
    /// Distance attenuation toward a grey airlight.
    Fog,
    /// Brown tint and haze toward a dusty airlight.
    Dust,
}

impl WeatherKind {
    /// Every kind, in a fixed order.
    pub const ALL: [WeatherKind; 5] = [
        WeatherKind::Clear,
        WeatherKind::Rain,
        WeatherKind::Snow,
        WeatherKind::Fog,
        WeatherKind::Dust,
    ];

    /// The lowercase name.
    pub fn name(self) -> &'static str {
        match self {
            WeatherKind::Clear => "clear",
            WeatherKind::Rain => "rain",
            WeatherKind::Snow => "snow",
            WeatherKind::Fog => "fog",
            WeatherKind::Dust => "dust",
        }
    }

    /// Severity used when none is given: 0 for clear, 0.6 otherwise.
    pub fn default_severity(self) -> f32 {
        match self {
            WeatherKind::Clear => 0.0,
            _ => 0.6,
        }
    }
}

impl fmt::Display for WeatherKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for WeatherKind {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        let t = s.trim().to_ascii_lowercase();
        WeatherKind::ALL
            .into_iter()
            .find(|k| k.name() == t)
            .ok_or_else(|| SimError::Parse {
                what: "weather",
                value: s.to_string(),
                choices: WeatherKind::ALL.map(|k| k.name()).join(", "),
            })
    }
}

/// A weather kind with a severity in [0, 1].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Weather {
    /// Which weather.
    pub kind: WeatherKind,
    /// 0 = barely any, 1 = the worst this simulator renders.
    pub severity: f32,
}

impl Weather {
    /// Clear weather.
    pub const CLEAR: Weather = Weather {
        kind: WeatherKind::Clear,
        severity: 0.0,
    };

    /// A weather of `kind` at its default severity.
    pub fn new(kind: WeatherKind) -> Self {
        Weather {
            kind,
            severity: kind.default_severity(),
        }
    }

    /// A weather with an explicit severity (clamped to [0, 1]).
    pub fn with_severity(kind: WeatherKind, severity: f32) -> Self {
        Weather {
            kind,
            severity: severity.clamp(0.0, 1.0),
        }
    }

    /// Meteorological visibility in metres (distance at which contrast falls to 2%);
    /// infinite for clear weather.
    pub fn visibility_m(&self) -> f32 {
        let s = self.severity.clamp(0.0, 1.0);
        let lerp = |a: f32, b: f32| a + (b - a) * s;
        match self.kind {
            WeatherKind::Clear => f32::INFINITY,
            WeatherKind::Rain => lerp(400.0, 70.0),
            WeatherKind::Snow => lerp(300.0, 45.0),
            WeatherKind::Fog => lerp(200.0, 14.0),
            WeatherKind::Dust => lerp(250.0, 20.0),
        }
    }
}

impl Default for Weather {
    fn default() -> Self {
        Weather::CLEAR
    }
}

impl fmt::Display for Weather {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.severity == self.kind.default_severity() {
            write!(f, "{}", self.kind)
        } else {
            write!(f, "{}:{}", self.kind, self.severity)
        }
    }
}

impl FromStr for Weather {
    type Err = SimError;
    /// `fog` (default severity) or `fog:0.7`.
    fn from_str(s: &str) -> Result<Self, SimError> {
        let (k, sev) = match s.split_once(':') {
            Some((k, v)) => (k, Some(v)),
            None => (s, None),
        };
        let kind: WeatherKind = k.parse()?;
        match sev {
            None => Ok(Weather::new(kind)),
            Some(v) => {
                let bad = || SimError::Parse {
                    what: "weather severity",
                    value: s.to_string(),
                    choices: "a number in [0, 1] after ':' (e.g. fog:0.7)".to_string(),
                };
                let x: f32 = v.trim().parse().map_err(|_| bad())?;
                if !(0.0..=1.0).contains(&x) {
                    return Err(bad());
                }
                Ok(Weather { kind, severity: x })
            }
        }
    }
}

/// How depth and semantic images react to weather. RGB always changes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Degradation {
    /// Depth gets range noise, drop-outs under particles and lost returns past visibility;
    /// semantic gets unlabeled/sky past visibility, flipped blobs and noisy boundaries.
    #[default]
    SensorPlausible,
    /// Depth and semantic stay ground truth (what CARLA and AirSim do).
    GroundTruth,
}

impl Degradation {
    /// The kebab-case name.
    pub fn name(self) -> &'static str {
        match self {
            Degradation::SensorPlausible => "sensor-plausible",
            Degradation::GroundTruth => "ground-truth",
        }
    }
}

impl fmt::Display for Degradation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Degradation {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, SimError> {
        match s.trim().to_ascii_lowercase().as_str() {
            "sensor-plausible" => Ok(Degradation::SensorPlausible),
            "ground-truth" => Ok(Degradation::GroundTruth),
            _ => Err(SimError::Parse {
                what: "degradation",
                value: s.to_string(),
                choices: "sensor-plausible, ground-truth".to_string(),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weather_parses_and_round_trips() {
        let w: Weather = "fog:0.7".parse().unwrap();
        assert_eq!(
            w,
            Weather {
                kind: WeatherKind::Fog,
                severity: 0.7
            }
        );
        assert_eq!(w.to_string().parse::<Weather>().unwrap(), w);
        let d: Weather = "rain".parse().unwrap();
        assert_eq!(d.severity, 0.6);
        assert_eq!(d.to_string(), "rain");
        assert!("fog:2".parse::<Weather>().is_err());
        assert!("hail".parse::<Weather>().is_err());
        assert!("fog:x".parse::<Weather>().is_err());
    }

    #[test]
    fn degradation_parses() {
        for d in [Degradation::SensorPlausible, Degradation::GroundTruth] {
            assert_eq!(d.to_string().parse::<Degradation>().unwrap(), d);
        }
        assert!("magic".parse::<Degradation>().is_err());
    }

    #[test]
    fn visibility_falls_with_severity() {
        for k in WeatherKind::ALL.into_iter().skip(1) {
            let a = Weather::with_severity(k, 0.1).visibility_m();
            let b = Weather::with_severity(k, 0.9).visibility_m();
            assert!(b < a, "{k}");
        }
    }
}
