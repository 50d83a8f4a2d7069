//! `--classes`: how a label image's class ids (mono8 or 16UC1) become fil's semantic ids, the CARLA
//! tags 0..=28 of fil-sim's palette (`fil_sim::CARLA_TAGS`: 0 unlabeled, 1 road, 2 sidewalk, ...,
//! 14 car, 24 road line, ...).
//!
//! The file is one JSON object: each key a robot class id in decimal (`"0"`..`"65535"`), each value
//! the fil id it becomes (an integer 0..=28); the optional key `"*"` gives the fil id of every id
//! the file does not list (default 0, unlabeled). Example: `{"7": 1, "8": 2, "26": 14, "*": 0}`.
//! Without a file, ids 0..=28 stay as they are and every other id becomes 0. Pixels that fall to
//! the default are counted in the import's summary.

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{Result, Ros2Error};

/// fil's semantic ids: CARLA tags 0..=28.
pub const FIL_CLASSES: u16 = 29;

/// A complete map from robot class ids (u16) to fil ids.
#[derive(Clone, Debug, PartialEq)]
pub struct ClassMap {
    table: Vec<u8>,
    listed: Vec<bool>,
    /// The mapping as given (robot id -> fil id) and the default, for provenance.
    pub entries: BTreeMap<u16, u8>,
    /// The fil id of ids not listed.
    pub default: u8,
}

impl Default for ClassMap {
    /// Ids 0..=28 kept, others to 0.
    fn default() -> Self {
        let entries = (0..FIL_CLASSES).map(|i| (i, i as u8)).collect();
        ClassMap::from_entries(entries, 0)
    }
}

impl ClassMap {
    fn from_entries(entries: BTreeMap<u16, u8>, default: u8) -> Self {
        let mut table = vec![default; 1 << 16];
        let mut listed = vec![false; 1 << 16];
        for (&k, &v) in &entries {
            table[k as usize] = v;
            listed[k as usize] = true;
        }
        ClassMap {
            table,
            listed,
            entries,
            default,
        }
    }

    /// Reads a mapping file (format in the module docs).
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Ros2Error::io(path, e))?;
        Self::parse(&text).map_err(|detail| Ros2Error::Classes {
            path: path.to_path_buf(),
            detail,
        })
    }

    /// Parses the mapping text; `Err`: what is wrong.
    pub fn parse(text: &str) -> std::result::Result<Self, String> {
        let v: serde_json::Value =
            serde_json::from_str(text).map_err(|e| format!("not JSON: {e}"))?;
        let obj = v
            .as_object()
            .ok_or("not a JSON object {\"robot id\": fil id, ...}")?;
        let fil_id = |key: &str, v: &serde_json::Value| -> std::result::Result<u8, String> {
            v.as_u64()
                .filter(|&n| n < u64::from(FIL_CLASSES))
                .map(|n| n as u8)
                .ok_or_else(|| {
                    format!(
                        "{key:?}: {v} is not a fil class id (an integer 0..={})",
                        FIL_CLASSES - 1
                    )
                })
        };
        let mut entries = BTreeMap::new();
        let mut default = 0;
        for (k, val) in obj {
            if k == "*" {
                default = fil_id(k, val)?;
                continue;
            }
            let id: u16 = k
                .trim()
                .parse()
                .map_err(|_| format!("key {k:?} is not a class id 0..=65535 (or \"*\")"))?;
            if entries.insert(id, fil_id(k, val)?).is_some() {
                return Err(format!("class id {id} is listed twice"));
            }
        }
        Ok(Self::from_entries(entries, default))
    }

    /// The fil id of robot id `id`, and whether the map lists it.
    #[inline]
    pub fn map(&self, id: u16) -> (u8, bool) {
        (self.table[id as usize], self.listed[id as usize])
    }

    /// The mapping as JSON (for provenance).
    pub fn to_json(&self) -> serde_json::Value {
        let mut m = serde_json::Map::new();
        for (k, v) in &self.entries {
            m.insert(k.to_string(), (*v).into());
        }
        m.insert("*".into(), self.default.into());
        serde_json::Value::Object(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_keeps_carla_ids() {
        let m = ClassMap::default();
        assert_eq!(m.map(1), (1, true));
        assert_eq!(m.map(28), (28, true));
        assert_eq!(m.map(29), (0, false));
        assert_eq!(m.map(65535), (0, false));
    }

    #[test]
    fn a_file_maps_its_ids_and_the_rest_to_its_default() {
        let m = ClassMap::parse(r#"{"7": 1, "300": 14, "*": 22}"#).unwrap();
        assert_eq!(m.map(7), (1, true));
        assert_eq!(m.map(300), (14, true));
        assert_eq!(m.map(1), (22, false));
        assert_eq!(m.to_json()["300"], 14);
        for bad in [
            "[1]",
            r#"{"x": 1}"#,
            r#"{"1": 29}"#,
            r#"{"1": -1}"#,
            r#"{"70000": 1}"#,
            r#"{"1": "road"}"#,
            "{",
        ] {
            assert!(ClassMap::parse(bad).is_err(), "{bad}");
        }
    }
}
