//! Policy models: safetensors files.
//!
//! Tensor names are the model's variable paths, stored sorted by name, as `F32` (or `F16` when
//! exported so). The header's `__metadata__` holds exactly one key, [`MODEL_METADATA_KEY`], whose
//! value is the canonical JSON (sorted keys) of [`ModelMeta`] — one key, because the safetensors
//! crate writes its metadata map in random order, so several keys would make files differ byte-wise
//! between runs.
//!
//! **Integrity.** Besides the fields of [`ModelMeta`], the `fil` JSON holds one more key,
//! `integrity`, written by [`write_model`]: `{"metadata_hash": M, "model_hash": H}`, where `H` is
//! [`model_hash`] of the tensors as stored (an F16 file hashes its rounded values) and `M` is the
//! SHA-256 (hex) of the canonical `fil` JSON without the `integrity` key. [`read_model`] recomputes
//! both and refuses a file whose weights or metadata differ from them, refuses NaN and infinite
//! values, and refuses unknown top-level keys. Files written before integrity existed (no
//! `integrity` key) are read without the hash checks (see [`read_model_integrity`]).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt;
use std::path::Path;
use std::str::FromStr;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::atomic::write_bytes_atomic;
use crate::error::{FormatError, Result};
use crate::frames::{parse_versioned, ImageSpec};
use crate::json::to_canonical_string;
use crate::sensor::Sensor;

/// The top-level `fil` JSON key holding the stored hashes.
pub const INTEGRITY_KEY: &str = "integrity";

/// The hashes a model file stores about itself (the `integrity` key of its `fil` JSON).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Integrity {
    /// SHA-256 (hex) of the canonical `fil` JSON without the `integrity` key.
    pub metadata_hash: String,
    /// [`model_hash`] of the stored tensors.
    pub model_hash: String,
}

/// The top-level keys of a `fil` JSON document besides [`INTEGRITY_KEY`].
const META_FIELDS: [&str; 11] = [
    "architecture",
    "format_version",
    "frozen",
    "input",
    "model_id",
    "normalisation",
    "output",
    "params",
    "provenance",
    "role",
    "sensor",
];

/// Version of the model metadata written by this build.
pub const MODEL_FORMAT_VERSION: u32 = 1;
/// The single `__metadata__` key.
pub const MODEL_METADATA_KEY: &str = "fil";

/// What a policy is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// A robot's policy trained on its own data.
    Private,
    /// A cloud policy trained on fused labels.
    Guide,
    /// A guide policy fine-tuned by layer transfer.
    Transferred,
    /// A policy trained from scratch with the transfer budget (baseline).
    Standard,
}

impl Role {
    /// Every role.
    pub const ALL: [Role; 4] = [
        Role::Private,
        Role::Guide,
        Role::Transferred,
        Role::Standard,
    ];

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Role::Private => "private",
            Role::Guide => "guide",
            Role::Transferred => "transferred",
            Role::Standard => "standard",
        }
    }
}

impl fmt::Display for Role {
    /// The name, padded to the formatter's width (tables align roles as they align strings).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(self.name())
    }
}

/// Error parsing a [`Role`] name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown role {0:?} (expected one of: private, guide, transferred, standard)")]
pub struct ParseRoleError(pub String);

impl FromStr for Role {
    type Err = ParseRoleError;

    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        Role::ALL
            .into_iter()
            .find(|r| r.name() == s)
            .ok_or_else(|| ParseRoleError(s.to_string()))
    }
}

/// Everything needed to rebuild, normalise for and trace a policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelMeta {
    /// [`MODEL_FORMAT_VERSION`].
    pub format_version: u32,
    /// Unique id of this model.
    pub model_id: String,
    /// Role.
    pub role: Role,
    /// Sensor the policy sees.
    pub sensor: Sensor,
    /// What the net eats (sensor, height, width).
    pub input: ImageSpec,
    /// Architecture spec (fil-train's `PolicySpec`), enough to rebuild the net.
    pub architecture: serde_json::Value,
    /// Declared parameter names and shapes; the stored tensors must match exactly.
    pub params: BTreeMap<String, Vec<usize>>,
    /// Input normalisation.
    pub normalisation: serde_json::Value,
    /// Output definition.
    pub output: serde_json::Value,
    /// Training provenance: dataset_hash, seed, epochs, steps, parent_model_hash, ...
    pub provenance: serde_json::Value,
    /// Names of parameters frozen during training (transfer).
    pub frozen: Vec<String>,
}

impl ModelMeta {
    /// Total number of scalar parameters declared.
    pub fn num_parameters(&self) -> u64 {
        self.params
            .values()
            .map(|s| s.iter().product::<usize>() as u64)
            .sum()
    }
}

/// One named f32 tensor, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedTensor {
    /// Variable path, e.g. `"conv1.weight"`.
    pub name: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Row-major values, `shape.iter().product()` long.
    pub data: Vec<f32>,
}

/// Element type used on disk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StoreDtype {
    /// 32-bit float.
    F32,
    /// IEEE 754 half precision (round to nearest even), for compact exports.
    F16,
}

/// Converts to IEEE half precision, rounding to nearest even (overflow gives +-inf, NaN stays NaN).
pub fn f32_to_f16(value: f32) -> u16 {
    let x = value.to_bits();
    let sign = ((x >> 16) & 0x8000) as u16;
    let exp = ((x >> 23) & 0xff) as i32;
    let mant = x & 0x007f_ffff;
    if exp == 0xff {
        // inf or NaN (keep NaN quiet and non-zero).
        return sign
            | 0x7c00
            | if mant != 0 {
                0x0200 | (mant >> 13) as u16
            } else {
                0
            };
    }
    let e = exp - 127 + 15;
    if e >= 0x1f {
        return sign | 0x7c00;
    }
    if e <= 0 {
        if e < -10 {
            return sign;
        }
        // Subnormal half: shift the full mantissa (with implicit bit) into place.
        let m = mant | 0x0080_0000;
        let shift = (14 - e) as u32;
        let half = m >> shift;
        let rem = m & ((1 << shift) - 1);
        let midpoint = 1 << (shift - 1);
        let round = rem > midpoint || (rem == midpoint && (half & 1) == 1);
        return sign | (half + round as u32) as u16;
    }
    let half = ((e as u32) << 10) | (mant >> 13);
    let rem = mant & 0x1fff;
    let round = rem > 0x1000 || (rem == 0x1000 && (half & 1) == 1);
    // A carry out of the mantissa correctly bumps the exponent (up to inf).
    sign | (half + round as u32) as u16
}

/// Converts IEEE half precision to f32 (exact).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = u32::from(h & 0x8000) << 16;
    let exp = u32::from((h >> 10) & 0x1f);
    let mant = u32::from(h & 0x3ff);
    let bits = match (exp, mant) {
        (0, 0) => sign,
        (0, m) => {
            // Subnormal: normalise.
            let mut e = 127 - 15 + 1;
            let mut m = m;
            while m & 0x400 == 0 {
                m <<= 1;
                e -= 1;
            }
            sign | ((e as u32) << 23) | ((m & 0x3ff) << 13)
        }
        (0x1f, 0) => sign | 0x7f80_0000,
        (0x1f, m) => sign | 0x7f80_0000 | (m << 13),
        (e, m) => sign | ((e + 127 - 15) << 23) | (m << 13),
    };
    f32::from_bits(bits)
}

fn check_tensors(path: &Path, meta: &ModelMeta, tensors: &[NamedTensor]) -> Result<()> {
    let mut seen = BTreeSet::new();
    for t in tensors {
        if !seen.insert(t.name.as_str()) {
            return Err(FormatError::invalid(
                path,
                format!("tensor {} given twice", t.name),
            ));
        }
        let n: usize = t.shape.iter().product();
        if n != t.data.len() {
            return Err(FormatError::invalid(
                path,
                format!(
                    "tensor {} has shape {:?} ({n} values) but {} values",
                    t.name,
                    t.shape,
                    t.data.len()
                ),
            ));
        }
        match meta.params.get(&t.name) {
            None => {
                return Err(FormatError::TensorShape {
                    path: path.to_path_buf(),
                    tensor: t.name.clone(),
                    expected: vec![],
                    found: t.shape.clone(),
                })
            }
            Some(shape) if shape != &t.shape => {
                return Err(FormatError::TensorShape {
                    path: path.to_path_buf(),
                    tensor: t.name.clone(),
                    expected: shape.clone(),
                    found: t.shape.clone(),
                })
            }
            Some(_) => {}
        }
    }
    for (name, shape) in &meta.params {
        if !seen.contains(name.as_str()) {
            return Err(FormatError::TensorShape {
                path: path.to_path_buf(),
                tensor: name.clone(),
                expected: shape.clone(),
                found: vec![],
            });
        }
    }
    check_meta(path, meta)
}

fn check_meta(path: &Path, meta: &ModelMeta) -> Result<()> {
    if meta.input.sensor != meta.sensor {
        return Err(FormatError::bad_metadata(
            path,
            format!(
                "input sensor {} differs from sensor {}",
                meta.input.sensor, meta.sensor
            ),
        ));
    }
    meta.input
        .check()
        .map_err(|d| FormatError::bad_metadata(path, d))?;
    for f in &meta.frozen {
        if !meta.params.contains_key(f) {
            return Err(FormatError::bad_metadata(
                path,
                format!("frozen parameter {f} is not declared in params"),
            ));
        }
    }
    Ok(())
}

/// Writes a model atomically. `tensors` must match `meta.params` exactly (names and shapes);
/// they are stored sorted by name in `dtype`.
pub fn write_model(
    path: &Path,
    meta: &ModelMeta,
    tensors: &[NamedTensor],
    dtype: StoreDtype,
) -> Result<()> {
    if meta.format_version != MODEL_FORMAT_VERSION {
        return Err(FormatError::invalid(
            path,
            format!(
                "format_version {} (this build writes {MODEL_FORMAT_VERSION})",
                meta.format_version
            ),
        ));
    }
    check_tensors(path, meta, tensors)?;
    let mut sorted: Vec<&NamedTensor> = tensors.iter().collect();
    sorted.sort_by(|a, b| a.name.cmp(&b.name));
    // The values as they will be stored (F16 rounds), which must all be finite.
    let stored: Vec<NamedTensor> = sorted
        .iter()
        .map(|t| NamedTensor {
            name: t.name.clone(),
            shape: t.shape.clone(),
            data: match dtype {
                StoreDtype::F32 => t.data.clone(),
                StoreDtype::F16 => t.data.iter().map(|&v| f16_to_f32(f32_to_f16(v))).collect(),
            },
        })
        .collect();
    for (t, s) in sorted.iter().zip(&stored) {
        if let Some(i) = s.data.iter().position(|v| !v.is_finite()) {
            let why = if t.data[i].is_finite() {
                format!("{} does not fit in f16", t.data[i])
            } else {
                format!("{} (every parameter must be finite)", t.data[i])
            };
            return Err(FormatError::bad_value(
                path,
                format!("tensor {}, element {i}", t.name),
                why,
            ));
        }
    }
    let json = meta_json_with_integrity(path, meta, &model_hash(&stored))?;
    let bytes: Vec<Vec<u8>> = sorted
        .iter()
        .map(|t| match dtype {
            StoreDtype::F32 => t.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            StoreDtype::F16 => t
                .data
                .iter()
                .flat_map(|&v| f32_to_f16(v).to_le_bytes())
                .collect(),
        })
        .collect();
    let st_dtype = match dtype {
        StoreDtype::F32 => Dtype::F32,
        StoreDtype::F16 => Dtype::F16,
    };
    let mut views = Vec::with_capacity(sorted.len());
    for (t, b) in sorted.iter().zip(&bytes) {
        let view = TensorView::new(st_dtype, t.shape.clone(), b)
            .map_err(|e| FormatError::invalid(path, format!("tensor {}: {e}", t.name)))?;
        views.push((t.name.clone(), view));
    }
    let mut info = HashMap::new();
    info.insert(MODEL_METADATA_KEY.to_string(), json);
    let out = safetensors::tensor::serialize(views, Some(info))
        .map_err(|e| FormatError::invalid(path, format!("safetensors: {e}")))?;
    write_bytes_atomic(path, &out)
}

/// The `fil` JSON of `meta` with its `integrity` key: the metadata hash covers the canonical JSON
/// without that key, and removing the key's text from the result gives exactly that JSON back.
fn meta_json_with_integrity(path: &Path, meta: &ModelMeta, weights_hash: &str) -> Result<String> {
    let bare = to_canonical_string(meta).map_err(|e| FormatError::invalid(path, e))?;
    let integrity = Integrity {
        metadata_hash: crate::hash::sha256_hex(bare.as_bytes()),
        model_hash: weights_hash.to_string(),
    };
    let mut v = serde_json::to_value(meta).map_err(|e| FormatError::invalid(path, e))?;
    let serde_json::Value::Object(map) = &mut v else {
        return Err(FormatError::invalid(
            path,
            "model metadata is not a JSON object",
        ));
    };
    map.insert(
        INTEGRITY_KEY.to_string(),
        serde_json::to_value(&integrity).map_err(|e| FormatError::invalid(path, e))?,
    );
    let json = to_canonical_string(&v).map_err(|e| FormatError::invalid(path, e))?;
    if strip_integrity(&json, &integrity).as_deref() != Some(bare.as_str()) {
        return Err(FormatError::invalid(
            path,
            "internal: the integrity key does not sit where the metadata hash expects it",
        ));
    }
    Ok(json)
}

/// The text of the `integrity` member as canonical JSON writes it (with the comma after it: the
/// key sorts before `model_id`).
fn integrity_text(i: &Integrity) -> String {
    format!(
        "\"{INTEGRITY_KEY}\":{{\"metadata_hash\":\"{}\",\"model_hash\":\"{}\"}},",
        i.metadata_hash, i.model_hash
    )
}

/// `json` with the text of the `integrity` member removed, when it occurs exactly once.
fn strip_integrity(json: &str, i: &Integrity) -> Option<String> {
    let text = integrity_text(i);
    (json.matches(text.as_str()).count() == 1).then(|| json.replacen(text.as_str(), "", 1))
}

fn is_hex64(s: &str) -> bool {
    s.len() == 64
        && s.bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

/// Reads and validates a model: the single `fil` metadata key, its format version and structure,
/// the tensors against `meta.params` (no missing, no extra, same shapes; F32 or F16), every value
/// finite, and the stored hashes (see the module docs). Tensors are returned as f32, sorted by
/// name; the returned metadata is what the writer was given (without the `integrity` key).
pub fn read_model(path: &Path) -> Result<(ModelMeta, Vec<NamedTensor>)> {
    let (meta, tensors, _) = read_model_integrity(path)?;
    Ok((meta, tensors))
}

/// [`read_model`], also returning the stored hashes: `None` for a file written before they
/// existed, whose weights and metadata therefore could not be checked.
pub fn read_model_integrity(
    path: &Path,
) -> Result<(ModelMeta, Vec<NamedTensor>, Option<Integrity>)> {
    let buf = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    read_model_bytes(path, &buf)
}

pub(crate) fn read_model_bytes(
    path: &Path,
    buf: &[u8],
) -> Result<(ModelMeta, Vec<NamedTensor>, Option<Integrity>)> {
    let st = SafeTensors::deserialize(buf)
        .map_err(|e| FormatError::corrupt(path, format!("not a valid safetensors file: {e}")))?;
    let (_, header) = SafeTensors::read_metadata(buf)
        .map_err(|e| FormatError::corrupt(path, format!("not a valid safetensors file: {e}")))?;
    let md = header
        .metadata()
        .as_ref()
        .ok_or_else(|| FormatError::NoMetadata {
            path: path.to_path_buf(),
        })?;
    let json = md
        .get(MODEL_METADATA_KEY)
        .ok_or_else(|| FormatError::NoMetadata {
            path: path.to_path_buf(),
        })?;
    if md.len() != 1 {
        let mut keys: Vec<&String> = md.keys().collect();
        keys.sort();
        return Err(FormatError::bad_metadata(
            path,
            format!("expected exactly one __metadata__ key \"fil\", found {keys:?}"),
        ));
    }
    let meta: ModelMeta = parse_versioned(path, json, "format_version", MODEL_FORMAT_VERSION)?;
    let integrity = check_metadata_text(path, json)?;
    check_meta(path, &meta)?;
    let mut tensors = Vec::with_capacity(st.len());
    for (name, view) in st.tensors() {
        let data: Vec<f32> = match view.dtype() {
            Dtype::F32 => view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
            Dtype::F16 => view
                .data()
                .chunks_exact(2)
                .map(|b| f16_to_f32(u16::from_le_bytes([b[0], b[1]])))
                .collect(),
            other => {
                return Err(FormatError::invalid(
                    path,
                    format!("tensor {name} has dtype {other:?} (expected F32 or F16)"),
                ))
            }
        };
        tensors.push(NamedTensor {
            name,
            shape: view.shape().to_vec(),
            data,
        });
    }
    tensors.sort_by(|a, b| a.name.cmp(&b.name));
    check_tensors(path, &meta, &tensors)?;
    for t in &tensors {
        if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
            return Err(FormatError::bad_value(
                path,
                format!("tensor {}, element {i}", t.name),
                format!("{} (every parameter must be finite)", t.data[i]),
            ));
        }
    }
    if let Some(stored) = &integrity {
        crate::hash::check_stored(
            path,
            "model_hash",
            &stored.model_hash,
            &model_hash(&tensors),
        )?;
    }
    Ok((meta, tensors, integrity))
}

/// Checks the `fil` JSON text beyond [`ModelMeta`]: no unknown top-level keys, and, when the
/// `integrity` key is present, its form and the metadata hash. Returns the stored hashes.
fn check_metadata_text(path: &Path, json: &str) -> Result<Option<Integrity>> {
    let value: serde_json::Value =
        serde_json::from_str(json).map_err(|e| FormatError::bad_metadata(path, e))?;
    let serde_json::Value::Object(map) = &value else {
        return Err(FormatError::bad_metadata(
            path,
            "fil metadata is not a JSON object",
        ));
    };
    if let Some(k) = map
        .keys()
        .find(|k| k.as_str() != INTEGRITY_KEY && !META_FIELDS.contains(&k.as_str()))
    {
        return Err(FormatError::bad_metadata(
            path,
            format!("unknown key {k:?}"),
        ));
    }
    let Some(v) = map.get(INTEGRITY_KEY) else {
        return Ok(None);
    };
    let integrity: Integrity = serde_json::from_value(v.clone())
        .map_err(|e| FormatError::bad_metadata(path, format!("{INTEGRITY_KEY}: {e}")))?;
    if !is_hex64(&integrity.metadata_hash) || !is_hex64(&integrity.model_hash) {
        return Err(FormatError::bad_metadata(
            path,
            format!("{INTEGRITY_KEY}: hashes must be 64 lower-case hex digits"),
        ));
    }
    let bare = strip_integrity(json, &integrity).ok_or_else(|| {
        FormatError::bad_metadata(path, format!("{INTEGRITY_KEY} is not in canonical form"))
    })?;
    let computed = crate::hash::sha256_hex(bare.as_bytes());
    crate::hash::check_stored(path, "metadata_hash", &integrity.metadata_hash, &computed)?;
    Ok(Some(integrity))
}

/// SHA-256 (hex) identifying a set of weights: over the tensors in name order, each as name
/// (u64 LE length + UTF-8), rank (u64 LE), dims (u64 LE each), then values as f32 LE.
/// Independent of the storage dtype of the file they came from only up to rounding: an F16 file
/// hashes its rounded values.
pub fn model_hash(tensors: &[NamedTensor]) -> String {
    let mut sorted: Vec<&NamedTensor> = tensors.iter().collect();
    sorted.sort_by(|a, b| a.name.cmp(&b.name));
    let mut h = Sha256::new();
    for t in sorted {
        h.update((t.name.len() as u64).to_le_bytes());
        h.update(t.name.as_bytes());
        h.update((t.shape.len() as u64).to_le_bytes());
        for &d in &t.shape {
            h.update((d as u64).to_le_bytes());
        }
        for v in &t.data {
            h.update(v.to_le_bytes());
        }
    }
    crate::hash::hex(&h.finalize())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{self, TestDir};

    fn raw_safetensors(
        path: &Path,
        tensors: &[(&str, Vec<usize>, Vec<f32>)],
        md: Option<HashMap<String, String>>,
    ) {
        let bytes: Vec<Vec<u8>> = tensors
            .iter()
            .map(|(_, _, d)| d.iter().flat_map(|v| v.to_le_bytes()).collect())
            .collect();
        let views: Vec<(String, TensorView<'_>)> = tensors
            .iter()
            .zip(&bytes)
            .map(|((n, s, _), b)| {
                (
                    n.to_string(),
                    TensorView::new(Dtype::F32, s.clone(), b).unwrap(),
                )
            })
            .collect();
        std::fs::write(path, safetensors::tensor::serialize(views, md).unwrap()).unwrap();
    }

    fn fil_md(meta: &ModelMeta) -> Option<HashMap<String, String>> {
        let mut m = HashMap::new();
        m.insert("fil".to_string(), to_canonical_string(meta).unwrap());
        Some(m)
    }

    fn as_raw(tensors: &[NamedTensor]) -> Vec<(&str, Vec<usize>, Vec<f32>)> {
        tensors
            .iter()
            .map(|t| (t.name.as_str(), t.shape.clone(), t.data.clone()))
            .collect()
    }

    #[test]
    fn round_trip_f32_sorted_one_metadata_key() {
        let dir = TestDir::new("m-rt");
        let p = dir.path().join("m.safetensors");
        let (meta, tensors) = testutil::model();
        write_model(&p, &meta, &tensors, StoreDtype::F32).unwrap();
        let (m2, t2) = read_model(&p).unwrap();
        assert_eq!(m2, meta);
        let mut sorted = tensors.clone();
        sorted.sort_by(|a, b| a.name.cmp(&b.name));
        assert_eq!(t2, sorted);
        let buf = std::fs::read(&p).unwrap();
        let (_, header) = SafeTensors::read_metadata(&buf).unwrap();
        let md = header.metadata().as_ref().unwrap();
        assert_eq!(md.keys().collect::<Vec<_>>(), vec!["fil"]);
        // Canonical JSON: keys sorted at every level.
        let fil = &md["fil"];
        assert!(fil.find("\"a_first\"").unwrap() < fil.find("\"z_last\"").unwrap());
        assert!(fil.starts_with("{\"architecture\""));
        assert_eq!(
            header.offset_keys(),
            vec!["conv1.weight", "fc.bias", "fc.weight"]
        );
    }

    #[test]
    fn round_trip_f16() {
        let dir = TestDir::new("m-f16");
        let p = dir.path().join("m.safetensors");
        let (meta, tensors) = testutil::model();
        write_model(&p, &meta, &tensors, StoreDtype::F16).unwrap();
        let (_, t2) = read_model(&p).unwrap();
        // Every sample value is exactly representable in f16.
        for t in &t2 {
            let orig = tensors.iter().find(|o| o.name == t.name).unwrap();
            assert_eq!(t, orig);
        }
        let st = std::fs::read(&p).unwrap();
        let s = SafeTensors::deserialize(&st).unwrap();
        assert_eq!(s.tensor("fc.weight").unwrap().dtype(), Dtype::F16);
    }

    #[test]
    fn deterministic_bytes() {
        let dir = TestDir::new("m-det");
        let (a, b) = (
            dir.path().join("a.safetensors"),
            dir.path().join("b.safetensors"),
        );
        let (meta, mut tensors) = testutil::model();
        write_model(&a, &meta, &tensors, StoreDtype::F32).unwrap();
        tensors.reverse();
        write_model(&b, &meta, &tensors, StoreDtype::F32).unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    }

    #[test]
    fn hash_is_order_independent_and_value_sensitive() {
        let (_, mut t) = testutil::model();
        let h = model_hash(&t);
        t.reverse();
        assert_eq!(model_hash(&t), h);
        t[0].data[0] += 1.0;
        assert_ne!(model_hash(&t), h);
        assert_eq!(h.len(), 64);
    }

    #[test]
    fn writer_rejects_tensors_contradicting_params() {
        let dir = TestDir::new("m-wbad");
        let p = dir.path().join("m.safetensors");
        let (meta, mut tensors) = testutil::model();
        tensors[0].shape = vec![3, 2];
        assert!(matches!(
            write_model(&p, &meta, &tensors, StoreDtype::F32),
            Err(FormatError::TensorShape { .. })
        ));
        let (meta, mut tensors) = testutil::model();
        tensors.pop();
        assert!(write_model(&p, &meta, &tensors, StoreDtype::F32).is_err());
        let (meta, mut tensors) = testutil::model();
        tensors[0].data.pop();
        assert!(write_model(&p, &meta, &tensors, StoreDtype::F32).is_err());
        assert!(dir.entries().is_empty());
    }

    #[test]
    fn rejects_file_without_our_metadata() {
        let dir = TestDir::new("m-nomd");
        let p = dir.path().join("m.safetensors");
        let (_, tensors) = testutil::model();
        raw_safetensors(&p, &as_raw(&tensors), None);
        let e = read_model(&p).unwrap_err();
        assert!(matches!(e, FormatError::NoMetadata { .. }), "{e}");
        assert!(e.to_string().contains("m.safetensors"));
        let mut other = HashMap::new();
        other.insert("format".to_string(), "pt".to_string());
        raw_safetensors(&p, &as_raw(&tensors), Some(other));
        assert!(matches!(
            read_model(&p).unwrap_err(),
            FormatError::NoMetadata { .. }
        ));
    }

    #[test]
    fn rejects_invalid_metadata_and_extra_keys() {
        let dir = TestDir::new("m-badmd");
        let p = dir.path().join("m.safetensors");
        let (meta, tensors) = testutil::model();
        let mut md = HashMap::new();
        md.insert(
            "fil".to_string(),
            "{\"format_version\":1,\"model_id\":3}".to_string(),
        );
        raw_safetensors(&p, &as_raw(&tensors), Some(md));
        assert!(matches!(
            read_model(&p).unwrap_err(),
            FormatError::BadMetadata { .. }
        ));
        let mut md = fil_md(&meta).unwrap();
        md.insert("extra".to_string(), "x".to_string());
        raw_safetensors(&p, &as_raw(&tensors), Some(md));
        assert!(matches!(
            read_model(&p).unwrap_err(),
            FormatError::BadMetadata { .. }
        ));
    }

    #[test]
    fn rejects_wrong_format_version() {
        let dir = TestDir::new("m-ver");
        let p = dir.path().join("m.safetensors");
        let (mut meta, tensors) = testutil::model();
        meta.format_version = 9;
        raw_safetensors(&p, &as_raw(&tensors), fil_md(&meta));
        let e = read_model(&p).unwrap_err();
        assert!(
            matches!(
                e,
                FormatError::SchemaVersion {
                    found: 9,
                    expected: 1,
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn rejects_tensor_shape_contradicting_params() {
        let dir = TestDir::new("m-shape");
        let p = dir.path().join("m.safetensors");
        let (meta, tensors) = testutil::model();
        let mut raw = as_raw(&tensors);
        raw[0].1 = vec![3, 2];
        raw_safetensors(&p, &raw, fil_md(&meta));
        match read_model(&p).unwrap_err() {
            FormatError::TensorShape {
                tensor,
                expected,
                found,
                ..
            } => {
                assert_eq!(
                    (tensor.as_str(), expected, found),
                    ("fc.weight", vec![2, 3], vec![3, 2])
                );
            }
            other => panic!("unexpected {other}"),
        }
        let mut raw = as_raw(&tensors);
        raw.pop();
        raw_safetensors(&p, &raw, fil_md(&meta));
        match read_model(&p).unwrap_err() {
            FormatError::TensorShape { tensor, found, .. } => {
                assert_eq!((tensor.as_str(), found), ("fc.bias", vec![]));
            }
            other => panic!("unexpected {other}"),
        }
    }

    #[test]
    fn rejects_garbage_and_truncated() {
        let dir = TestDir::new("m-garbage");
        let p = dir.path().join("m.safetensors");
        std::fs::write(&p, b"\x10\x00\x00\x00\x00\x00\x00\x00{oops").unwrap();
        assert!(matches!(
            read_model(&p).unwrap_err(),
            FormatError::Corrupt { .. }
        ));
        let (meta, tensors) = testutil::model();
        write_model(&p, &meta, &tensors, StoreDtype::F32).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 3]).unwrap();
        assert!(matches!(
            read_model(&p).unwrap_err(),
            FormatError::Corrupt { .. }
        ));
    }

    /// The `fil` JSON stored in a model file.
    fn fil_json(path: &Path) -> String {
        let buf = std::fs::read(path).unwrap();
        let (_, header) = SafeTensors::read_metadata(&buf).unwrap();
        header.metadata().as_ref().unwrap()["fil"].clone()
    }

    #[test]
    fn stored_hashes_cover_weights_and_metadata() {
        let dir = TestDir::new("m-integrity");
        let p = dir.path().join("m.safetensors");
        let (meta, tensors) = testutil::model();
        write_model(&p, &meta, &tensors, StoreDtype::F32).unwrap();
        let json = fil_json(&p);
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(v["integrity"]["model_hash"], model_hash(&tensors));
        let (m2, _, integrity) = read_model_integrity(&p).unwrap();
        assert_eq!(m2, meta);
        let integrity = integrity.unwrap();
        assert_eq!(
            integrity.metadata_hash,
            crate::hash::sha256_hex(to_canonical_string(&meta).unwrap().as_bytes())
        );
        // Every single flipped bit of the file is refused: in the weights by the model hash, in
        // the metadata by the metadata hash, elsewhere by the structure checks.
        let good = std::fs::read(&p).unwrap();
        let q = dir.path().join("flipped.safetensors");
        for i in 0..good.len() {
            let mut bad = good.clone();
            bad[i] ^= 1 << (i % 8);
            std::fs::write(&q, &bad).unwrap();
            let e = read_model(&q).expect_err(&format!("byte {i} flipped was accepted"));
            assert!(e.to_string().contains("flipped.safetensors"), "{e}");
        }
        // A changed provenance value, written as valid JSON: the metadata hash tells.
        let tampered = json.replace("\"seed\":3", "\"seed\":4");
        assert_ne!(tampered, json);
        let mut md = HashMap::new();
        md.insert("fil".to_string(), tampered);
        raw_safetensors(&q, &as_raw(&tensors), Some(md));
        let e = read_model(&q).unwrap_err();
        assert!(
            matches!(&e, FormatError::HashMismatch { what, .. } if what == "metadata_hash"),
            "{e}"
        );
        // Other weights under the same metadata: the model hash tells.
        let mut other = as_raw(&tensors);
        other[0].2[0] = 9.0;
        let mut md = HashMap::new();
        md.insert("fil".to_string(), json.clone());
        raw_safetensors(&q, &other, Some(md));
        let e = read_model(&q).unwrap_err();
        assert!(
            matches!(&e, FormatError::HashMismatch { what, .. } if what == "model_hash"),
            "{e}"
        );
        // Unknown keys are refused; a file without the integrity key (older writers) still reads.
        let mut md = HashMap::new();
        md.insert(
            "fil".to_string(),
            json.replacen("\"integrity\"", "\"integritz\"", 1),
        );
        raw_safetensors(&q, &as_raw(&tensors), Some(md));
        assert!(matches!(
            read_model(&q).unwrap_err(),
            FormatError::BadMetadata { .. }
        ));
        raw_safetensors(&q, &as_raw(&tensors), fil_md(&meta));
        let (_, _, none) = read_model_integrity(&q).unwrap();
        assert!(none.is_none());
    }

    #[test]
    fn f16_files_hash_their_rounded_values() {
        let dir = TestDir::new("m-f16-hash");
        let p = dir.path().join("m.safetensors");
        let (meta, mut tensors) = testutil::model();
        tensors[0].data[0] = 0.1; // not exact in f16
        write_model(&p, &meta, &tensors, StoreDtype::F16).unwrap();
        let (_, stored, integrity) = read_model_integrity(&p).unwrap();
        assert_eq!(integrity.unwrap().model_hash, model_hash(&stored));
        assert_ne!(model_hash(&stored), model_hash(&tensors));
    }

    #[test]
    fn non_finite_values_are_refused_on_write_and_read_naming_the_tensor() {
        let dir = TestDir::new("m-nan");
        let p = dir.path().join("m.safetensors");
        let (meta, mut tensors) = testutil::model();
        tensors[2].data[1] = f32::NAN;
        let e = write_model(&p, &meta, &tensors, StoreDtype::F32).unwrap_err();
        assert!(e.to_string().contains("tensor fc.bias, element 1"), "{e}");
        let (meta, mut big) = testutil::model();
        big[0].data[0] = 1e6;
        let e = write_model(&p, &meta, &big, StoreDtype::F16).unwrap_err();
        assert!(e.to_string().contains("does not fit in f16"), "{e}");
        assert!(dir.entries().is_empty());
        raw_safetensors(&p, &as_raw(&tensors), fil_md(&meta));
        let e = read_model(&p).unwrap_err();
        assert!(matches!(e, FormatError::BadValue { .. }), "{e}");
        assert!(
            e.to_string().contains("m.safetensors") && e.to_string().contains("fc.bias"),
            "{e}"
        );
    }

    #[test]
    fn f16_conversion() {
        assert_eq!(f32_to_f16(1.0), 0x3c00);
        assert_eq!(f32_to_f16(-2.0), 0xc000);
        assert_eq!(f32_to_f16(65504.0), 0x7bff);
        assert_eq!(f32_to_f16(65520.0), 0x7c00);
        assert_eq!(f32_to_f16(f32::NEG_INFINITY), 0xfc00);
        assert!(f16_to_f32(f32_to_f16(f32::NAN)).is_nan());
        assert_eq!(f32_to_f16(2f32.powi(-24)), 0x0001);
        assert_eq!(f32_to_f16(2f32.powi(-26)), 0x0000);
        assert_eq!(f32_to_f16(2f32.powi(-14)), 0x0400);
        // 1 + 2^-11 is a tie between 1 and 1 + 2^-10: rounds to even (1).
        assert_eq!(f32_to_f16(1.0 + 2f32.powi(-11)), 0x3c00);
        assert_eq!(f32_to_f16(1.0 + 3.0 * 2f32.powi(-11)), 0x3c02);
        for h in 0..=u16::MAX {
            let f = f16_to_f32(h);
            if !f.is_nan() {
                assert_eq!(f32_to_f16(f), h, "{h:#06x}");
            }
        }
    }

    #[test]
    fn role_names() {
        for r in Role::ALL {
            assert_eq!(r.to_string().parse::<Role>().unwrap(), r);
        }
        assert!("cloud"
            .parse::<Role>()
            .unwrap_err()
            .to_string()
            .contains("guide"));
        // Padded like the strings the tables aligned before roles were typed.
        assert_eq!(
            format!("{:<8}|{:>8}|", Role::Guide, Role::Private),
            "guide   | private|"
        );
    }
}
