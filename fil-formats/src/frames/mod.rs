//! Frame datasets: one Parquet file, one row per recorded moment.
//!
//! Columns, in order:
//!
//! | column | Arrow type | notes |
//! |---|---|---|
//! | `scene_id` | Utf8 | same value for the same moment in every sensor's dataset |
//! | `episode_index` | UInt32 | |
//! | `frame_index` | UInt32 | |
//! | `timestamp_ns` | UInt64 | simulation time |
//! | `style` | Utf8 | world style |
//! | `world_seed` | UInt64 | |
//! | `weather` | Utf8 | |
//! | `observation.images.<sensor>` | Binary | one per sensor present, canonical sensor order; layout as [`Sensor`] |
//! | `action.steering` | Float32 | labelled datasets only; in [-1, 1] (= +-0.69 rad) |
//! | `action.throttle` | Float32 | labelled only |
//! | `observation.speed` | Float32 | labelled only, m/s |
//! | `challenge` | Utf8, nullable | labelled only |
//!
//! ZSTD-compressed, row groups of at most [`MAX_ROW_GROUP_ROWS`] rows. The file key/value metadata
//! key [`DATASET_METADATA_KEY`] holds the canonical JSON of [`DatasetInfo`] (visible to pyarrow's
//! `schema.metadata`/`metadata.metadata`, DuckDB's `parquet_kv_metadata` and polars).

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use arrow_array::{
    Array, ArrayRef, BinaryArray, Float32Array, RecordBatch, StringArray, UInt32Array, UInt64Array,
};
use arrow_schema::{DataType, Schema};
use parquet::arrow::arrow_reader::{ArrowReaderMetadata, ParquetRecordBatchReaderBuilder};
use parquet::arrow::{ArrowWriter, ProjectionMask};
use parquet::file::metadata::KeyValue;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::atomic::TempFile;
use crate::error::{FormatError, Result};
use crate::json::to_canonical_string;
use crate::pq::{self, Columns};
use crate::sensor::Sensor;

pub use crate::pq::MAX_ROW_GROUP_ROWS;

mod reader;
mod writer;
pub use reader::FrameReader;
pub use writer::FrameWriter;

/// Version of the dataset layout written by this build.
pub const DATASET_SCHEMA_VERSION: u32 = 1;
/// Parquet key/value metadata key holding [`DatasetInfo`].
pub const DATASET_METADATA_KEY: &str = "fil.dataset";

const META_COLUMNS: [(&str, DataType); 7] = [
    ("scene_id", DataType::Utf8),
    ("episode_index", DataType::UInt32),
    ("frame_index", DataType::UInt32),
    ("timestamp_ns", DataType::UInt64),
    ("style", DataType::Utf8),
    ("world_seed", DataType::UInt64),
    ("weather", DataType::Utf8),
];
const LABEL_COLUMNS: [(&str, DataType, bool); 4] = [
    ("action.steering", DataType::Float32, false),
    ("action.throttle", DataType::Float32, false),
    ("observation.speed", DataType::Float32, false),
    ("challenge", DataType::Utf8, true),
];

/// Largest image side a dataset may declare: the camera renders at most 4096 x 4096.
pub const MAX_IMAGE_SIDE: u32 = 4096;
/// Most rows a dataset may declare (far beyond any recording; refuses absurd footers before
/// anything is sized from them).
pub const MAX_DATASET_ROWS: u64 = 1 << 28;
/// Most rows one row group may declare on read (our writer uses [`MAX_ROW_GROUP_ROWS`]; other
/// Parquet writers default to about a million).
pub const MAX_READ_ROW_GROUP_ROWS: u64 = 1 << 20;

/// Shape and encoding of one image column.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImageSpec {
    /// Which camera.
    pub sensor: Sensor,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Channels per pixel (3 for rgb, 1 otherwise).
    pub channels: u32,
    /// Element type (`u8` or `f32`).
    pub dtype: String,
    /// Pixel encoding (`rgb8`, `32FC1`, `mono8`).
    pub encoding: String,
}

impl ImageSpec {
    /// The spec of a `height x width` image from `sensor`.
    pub fn new(sensor: Sensor, height: u32, width: u32) -> Self {
        ImageSpec {
            sensor,
            height,
            width,
            channels: sensor.channels() as u32,
            dtype: sensor.dtype().to_string(),
            encoding: sensor.encoding().to_string(),
        }
    }

    /// Bytes per image: `height * width * bytes_per_pixel`.
    pub fn byte_len(&self) -> usize {
        self.height as usize * self.width as usize * self.sensor.bytes_per_pixel()
    }

    /// Checks that channels, dtype and encoding agree with the sensor and the size is non-zero and
    /// at most [`MAX_IMAGE_SIDE`] on each side.
    pub fn check(&self) -> std::result::Result<(), String> {
        let want = ImageSpec::new(self.sensor, self.height, self.width);
        if self != &want {
            return Err(format!(
                "image spec for {} should be channels={} dtype={} encoding={}, found channels={} dtype={} encoding={}",
                self.sensor, want.channels, want.dtype, want.encoding, self.channels, self.dtype, self.encoding
            ));
        }
        if self.height == 0 || self.width == 0 {
            return Err(format!("image spec for {} has zero size", self.sensor));
        }
        if self.height > MAX_IMAGE_SIDE || self.width > MAX_IMAGE_SIDE {
            return Err(format!(
                "image spec for {} declares {}x{} (HxW), beyond the camera's limit of {MAX_IMAGE_SIDE} per side",
                self.sensor, self.height, self.width
            ));
        }
        Ok(())
    }
}

/// The rules every labelled row obeys (checked by the writer and again by the reader): steering
/// finite and in [-1, 1], throttle finite, speed finite and not negative. `Err`: the column and the
/// rule broken.
fn check_labels(l: &FrameLabels) -> std::result::Result<(), (&'static str, String)> {
    if !(l.steering.is_finite() && (-1.0..=1.0).contains(&l.steering)) {
        return Err((
            "action.steering",
            format!("steering {} is not a finite value in [-1, 1]", l.steering),
        ));
    }
    if !l.throttle.is_finite() {
        return Err((
            "action.throttle",
            format!("throttle {} is not finite", l.throttle),
        ));
    }
    if !(l.speed.is_finite() && l.speed >= 0.0) {
        return Err((
            "observation.speed",
            format!("speed {} is not a finite value >= 0", l.speed),
        ));
    }
    Ok(())
}

/// The rule on pixel values (checked by the writer and again by the reader): depth is a distance
/// in metres, finite and >= 0, or `+inf` for no return (NaN, `-inf` and negative values are
/// refused). RGB and semantic bytes take any value.
fn check_pixels(sensor: Sensor, data: &[u8]) -> std::result::Result<(), String> {
    if sensor != Sensor::Depth {
        return Ok(());
    }
    for (i, b) in data.chunks_exact(4).enumerate() {
        let v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        if v.is_nan() || v < 0.0 {
            return Err(format!(
                "depth pixel {i} is {v} (depth must be >= 0 m, or +inf for no return)"
            ));
        }
    }
    Ok(())
}

/// Per-channel mean and standard deviation (population) of one sensor's pixels.
///
/// rgb: three channels on the 0..255 scale; depth: metres, over finite values only; semantic: over
/// tag ids. With no values, mean and std are 0.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChannelStats {
    /// Mean per channel.
    pub mean: Vec<f64>,
    /// Standard deviation per channel.
    pub std: Vec<f64>,
}

/// Dataset-level description, stored as canonical JSON under [`DATASET_METADATA_KEY`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetInfo {
    /// [`DATASET_SCHEMA_VERSION`] of the writer.
    pub schema_version: u32,
    /// Image columns present, in canonical sensor order.
    pub images: Vec<ImageSpec>,
    /// Whether the label columns are present.
    pub labelled: bool,
    /// Number of rows.
    pub rows: u64,
    /// Number of distinct `episode_index` values.
    pub episodes: u32,
    /// Normalisation statistics by sensor name.
    pub stats: BTreeMap<String, ChannelStats>,
    /// Free-form provenance from the producer (source logs, seeds, tool versions...).
    pub provenance: serde_json::Value,
    /// SHA-256 (hex) over every row in order; see [`FrameWriter`] for the exact byte stream.
    pub content_hash: String,
    /// SHA-256 (hex) of this description's canonical JSON without this key, so damage to the
    /// metadata itself (statistics, provenance, declared shapes) is caught when the file is
    /// opened. Absent in datasets written before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metadata_hash: Option<String>,
}

/// The top-level keys of a `fil.dataset` document.
const INFO_FIELDS: [&str; 9] = [
    "content_hash",
    "episodes",
    "images",
    "labelled",
    "metadata_hash",
    "provenance",
    "rows",
    "schema_version",
    "stats",
];

/// The text of the `metadata_hash` member as canonical JSON writes it (with the comma after it: the
/// key sorts before `provenance`).
fn metadata_hash_text(hash: &str) -> String {
    format!("\"metadata_hash\":\"{hash}\",")
}

/// Checks the `fil.dataset` text beyond [`DatasetInfo`]: no unknown top-level keys, and the stored
/// metadata hash (when present) against the text without it.
fn check_info_text(path: &Path, json: &str, info: &DatasetInfo) -> Result<()> {
    let value: serde_json::Value =
        serde_json::from_str(json).map_err(|e| FormatError::bad_metadata(path, e))?;
    if let Some(k) = value
        .as_object()
        .and_then(|m| m.keys().find(|k| !INFO_FIELDS.contains(&k.as_str())))
    {
        return Err(FormatError::bad_metadata(
            path,
            format!("unknown key {k:?}"),
        ));
    }
    let Some(stored) = &info.metadata_hash else {
        return Ok(());
    };
    let text = metadata_hash_text(stored);
    if json.matches(text.as_str()).count() != 1 {
        return Err(FormatError::bad_metadata(
            path,
            "metadata_hash is not in canonical form",
        ));
    }
    let computed = crate::hash::sha256_hex(json.replacen(text.as_str(), "", 1).as_bytes());
    crate::hash::check_stored(path, "metadata_hash", stored, &computed)
}

impl DatasetInfo {
    /// The image spec of `sensor`, when the dataset has that column.
    pub fn image(&self, sensor: Sensor) -> Option<&ImageSpec> {
        self.images.iter().find(|s| s.sensor == sensor)
    }

    /// Sensors present, in canonical order.
    pub fn sensors(&self) -> Vec<Sensor> {
        self.images.iter().map(|s| s.sensor).collect()
    }
}

/// Identity of one row.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameMeta {
    /// Stable id of the recorded moment.
    pub scene_id: String,
    /// Episode this frame comes from.
    pub episode_index: u32,
    /// Frame within the episode.
    pub frame_index: u32,
    /// Simulation time in ns.
    pub timestamp_ns: u64,
    /// World style.
    pub style: String,
    /// World seed.
    pub world_seed: u64,
    /// Weather name.
    pub weather: String,
}

/// Supervision for one row.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameLabels {
    /// Steering in [-1, 1].
    pub steering: f32,
    /// Throttle.
    pub throttle: f32,
    /// Speed, m/s.
    pub speed: f32,
    /// Challenge the car was in, e.g. `"turn:3"`.
    pub challenge: Option<String>,
}

/// One row: identity, optional labels and image bytes by sensor.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Identity.
    pub meta: FrameMeta,
    /// Labels (`None` in unlabelled datasets).
    pub labels: Option<FrameLabels>,
    /// Image bytes by sensor (layout as [`Sensor`]).
    pub images: BTreeMap<Sensor, Vec<u8>>,
}

#[derive(Clone)]
struct StatsAcc {
    n: Vec<u64>,
    sum: Vec<f64>,
    sumsq: Vec<f64>,
}

impl StatsAcc {
    fn new(channels: usize) -> Self {
        StatsAcc {
            n: vec![0; channels],
            sum: vec![0.0; channels],
            sumsq: vec![0.0; channels],
        }
    }

    fn add(&mut self, sensor: Sensor, data: &[u8]) {
        match sensor {
            Sensor::Rgb | Sensor::Semantic => {
                let c = sensor.channels();
                let mut s = vec![0u64; c];
                let mut q = vec![0u64; c];
                for px in data.chunks_exact(c) {
                    for (k, &v) in px.iter().enumerate() {
                        s[k] += u64::from(v);
                        q[k] += u64::from(v) * u64::from(v);
                    }
                }
                for k in 0..c {
                    self.n[k] += (data.len() / c) as u64;
                    self.sum[k] += s[k] as f64;
                    self.sumsq[k] += q[k] as f64;
                }
            }
            Sensor::Depth => {
                let (mut n, mut s, mut q) = (0u64, 0f64, 0f64);
                for b in data.chunks_exact(4) {
                    let v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                    if v.is_finite() {
                        n += 1;
                        s += f64::from(v);
                        q += f64::from(v) * f64::from(v);
                    }
                }
                self.n[0] += n;
                self.sum[0] += s;
                self.sumsq[0] += q;
            }
        }
    }

    fn finish(&self) -> ChannelStats {
        let mut mean = Vec::new();
        let mut std = Vec::new();
        for k in 0..self.n.len() {
            if self.n[k] == 0 {
                mean.push(0.0);
                std.push(0.0);
                continue;
            }
            let n = self.n[k] as f64;
            let m = self.sum[k] / n;
            mean.push(m);
            std.push((self.sumsq[k] / n - m * m).max(0.0).sqrt());
        }
        ChannelStats { mean, std }
    }
}

fn frame_schema(images: &[ImageSpec], labelled: bool) -> Arc<Schema> {
    let mut fields: Vec<(String, DataType, bool)> = META_COLUMNS
        .iter()
        .map(|(n, t)| (n.to_string(), t.clone(), false))
        .collect();
    for spec in images {
        fields.push((spec.sensor.column().to_string(), DataType::Binary, false));
    }
    if labelled {
        for (n, t, null) in LABEL_COLUMNS.iter() {
            fields.push((n.to_string(), t.clone(), *null));
        }
    }
    pq::schema(fields)
}

fn hash_bytes(h: &mut Sha256, b: &[u8]) {
    h.update((b.len() as u64).to_le_bytes());
    h.update(b);
}

/// Adds one row to the content hash (the byte stream documented on [`FrameWriter`]); `images` are
/// the dataset's image columns, in canonical order, each present in `frame`.
fn hash_row(h: &mut Sha256, images: &[ImageSpec], frame: &Frame) {
    let m = &frame.meta;
    hash_bytes(h, m.scene_id.as_bytes());
    h.update(m.episode_index.to_le_bytes());
    h.update(m.frame_index.to_le_bytes());
    h.update(m.timestamp_ns.to_le_bytes());
    hash_bytes(h, m.style.as_bytes());
    h.update(m.world_seed.to_le_bytes());
    hash_bytes(h, m.weather.as_bytes());
    for spec in images {
        hash_bytes(h, spec.sensor.name().as_bytes());
        hash_bytes(h, frame.images.get(&spec.sensor).map_or(&[][..], |d| d));
    }
    match &frame.labels {
        Some(l) => {
            h.update([1u8]);
            h.update(l.steering.to_le_bytes());
            h.update(l.throttle.to_le_bytes());
            h.update(l.speed.to_le_bytes());
            match &l.challenge {
                Some(c) => {
                    h.update([1u8]);
                    hash_bytes(h, c.as_bytes());
                }
                None => h.update([0u8]),
            }
        }
        None => h.update([0u8]),
    }
}

fn sensor_slot(s: Sensor) -> usize {
    Sensor::ALL.iter().position(|x| *x == s).unwrap_or(0)
}

/// Parses a `fil.*` metadata JSON document, checking `schema_version` before the full structure.
pub(crate) fn parse_versioned<T: serde::de::DeserializeOwned>(
    path: &Path,
    json: &str,
    version_key: &str,
    expected: u32,
) -> Result<T> {
    let value: serde_json::Value =
        serde_json::from_str(json).map_err(|e| FormatError::bad_metadata(path, e))?;
    let found = value
        .get(version_key)
        .and_then(|v| v.as_u64())
        .ok_or_else(|| FormatError::bad_metadata(path, format!("no numeric {version_key}")))?;
    if found != u64::from(expected) {
        return Err(FormatError::SchemaVersion {
            path: path.to_path_buf(),
            found: u32::try_from(found).unwrap_or(u32::MAX),
            expected,
        });
    }
    serde_json::from_value(value).map_err(|e| FormatError::bad_metadata(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{self, TestDir};
    use serde_json::json;

    fn specs() -> Vec<ImageSpec> {
        vec![
            ImageSpec::new(Sensor::Semantic, 4, 6),
            ImageSpec::new(Sensor::Rgb, 4, 6),
            ImageSpec::new(Sensor::Depth, 4, 6),
        ]
    }

    fn write(path: &Path, n: u32, specs: &[ImageSpec], labelled: bool) -> DatasetInfo {
        let mut w =
            FrameWriter::create(path, specs.to_vec(), labelled, json!({"src": "test"})).unwrap();
        for i in 0..n {
            w.push(&testutil::frame(i, specs, labelled)).unwrap();
        }
        w.finish().unwrap()
    }

    /// Copies `src` to `dst` through arrow, letting `edit` change the batch, with `kv` as the
    /// `fil.dataset` value (`None`: no metadata).
    fn rewrite(
        src: &Path,
        dst: &Path,
        edit: impl Fn(RecordBatch) -> RecordBatch,
        kv: Option<String>,
    ) {
        let file = File::open(src).unwrap();
        let reader = ParquetRecordBatchReaderBuilder::try_new(file)
            .unwrap()
            .build()
            .unwrap();
        let batches: Vec<RecordBatch> = reader.map(|b| edit(b.unwrap())).collect();
        let kvs = kv
            .map(|v| vec![KeyValue::new(DATASET_METADATA_KEY.to_string(), v)])
            .unwrap_or_default();
        let out = File::create(dst).unwrap();
        let mut w =
            ArrowWriter::try_new(out, batches[0].schema(), Some(pq::writer_properties(kvs)))
                .unwrap();
        for b in &batches {
            w.write(b).unwrap();
        }
        w.close().unwrap();
    }

    fn kv_of(path: &Path) -> String {
        let (_, meta) = pq::open(path).unwrap();
        pq::kv_value(&meta, DATASET_METADATA_KEY)
            .unwrap()
            .to_string()
    }

    fn replace_column(
        b: RecordBatch,
        name: &str,
        field: arrow_schema::Field,
        col: ArrayRef,
    ) -> RecordBatch {
        let schema = b.schema();
        let mut fields: Vec<arrow_schema::Field> = Vec::new();
        let mut cols = Vec::new();
        for (i, f) in schema.fields().iter().enumerate() {
            if f.name() == name {
                fields.push(field.clone());
                cols.push(col.clone());
            } else {
                fields.push(f.as_ref().clone());
                cols.push(b.column(i).clone());
            }
        }
        RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).unwrap()
    }

    #[test]
    fn round_trip_labelled_multi_sensor() {
        let dir = TestDir::new("fr-rt");
        let p = dir.path().join("frames.parquet");
        let info = write(&p, 600, &specs(), true);
        assert_eq!(dir.entries(), vec!["frames.parquet".to_string()]);
        assert_eq!(info.rows, 600);
        assert_eq!(info.episodes, 6);
        assert_eq!(
            info.sensors(),
            vec![Sensor::Rgb, Sensor::Depth, Sensor::Semantic]
        );
        let r = FrameReader::open(&p).unwrap();
        assert_eq!(r.info(), &info);
        assert_eq!(r.num_row_groups(), 3);
        let sorted: Vec<ImageSpec> = info.images.clone();
        let all = r.read_all(&Sensor::ALL).unwrap();
        let expected: Vec<Frame> = (0..600)
            .map(|i| testutil::frame(i, &sorted, true))
            .collect();
        assert_eq!(all, expected);
        let part = r.read_row_group(2, &[Sensor::Depth]).unwrap();
        assert_eq!(part.len(), 600 - 512);
        assert_eq!(
            part[0].images.keys().copied().collect::<Vec<_>>(),
            vec![Sensor::Depth]
        );
        assert_eq!(part[0].meta, expected[512].meta);
        let meta = r.read_meta().unwrap();
        assert_eq!(
            meta[599],
            (expected[599].meta.clone(), expected[599].labels.clone())
        );
        assert!(r.read_row_group(3, &[]).is_err());
    }

    #[test]
    fn round_trip_unlabelled_single_sensor() {
        let dir = TestDir::new("fr-unl");
        let p = dir.path().join("cloud.parquet");
        let specs = vec![ImageSpec::new(Sensor::Semantic, 2, 3)];
        let info = write(&p, 10, &specs, false);
        assert!(!info.labelled);
        let r = FrameReader::open(&p).unwrap();
        let all = r.read_all(&[Sensor::Semantic]).unwrap();
        assert_eq!(all[3], testutil::frame(3, &specs, false));
        let e = r.read_all(&[Sensor::Rgb]).unwrap_err();
        assert!(e.to_string().contains("no rgb images"), "{e}");
    }

    #[test]
    fn empty_dataset_round_trips() {
        let dir = TestDir::new("fr-empty");
        let p = dir.path().join("e.parquet");
        write(&p, 0, &specs(), true);
        let r = FrameReader::open(&p).unwrap();
        assert!(r.read_all(&Sensor::ALL).unwrap().is_empty());
    }

    #[test]
    fn stats_per_channel() {
        let dir = TestDir::new("fr-stats");
        let p = dir.path().join("s.parquet");
        let specs = vec![
            ImageSpec::new(Sensor::Rgb, 1, 2),
            ImageSpec::new(Sensor::Depth, 1, 2),
        ];
        let mut w = FrameWriter::create(&p, specs.clone(), false, json!(null)).unwrap();
        for (rgb, depth) in [
            (vec![0u8, 10, 100, 2, 10, 200], [1.0f32, f32::INFINITY]),
            (vec![4u8, 10, 100, 6, 10, 200], [3.0f32, f32::INFINITY]),
        ] {
            let mut f = testutil::frame(0, &specs, false);
            f.images.insert(Sensor::Rgb, rgb);
            f.images.insert(
                Sensor::Depth,
                depth.iter().flat_map(|v| v.to_le_bytes()).collect(),
            );
            w.push(&f).unwrap();
        }
        let info = w.finish().unwrap();
        let rgb = &info.stats["rgb"];
        assert_eq!(rgb.mean, vec![3.0, 10.0, 150.0]);
        assert!((rgb.std[0] - 5f64.sqrt()).abs() < 1e-12);
        assert_eq!(rgb.std[1], 0.0);
        assert_eq!(rgb.std[2], 50.0);
        let depth = &info.stats["depth"];
        assert_eq!(depth.mean, vec![2.0]);
        assert_eq!(depth.std, vec![1.0]);
    }

    #[test]
    fn deterministic_bytes_and_content_hash() {
        let dir = TestDir::new("fr-det");
        let (a, b, c) = (
            dir.path().join("a.parquet"),
            dir.path().join("b.parquet"),
            dir.path().join("c.parquet"),
        );
        let ia = write(&a, 300, &specs(), true);
        let ib = write(&b, 300, &specs(), true);
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        assert_eq!(ia.content_hash, ib.content_hash);
        let ic = write(&c, 299, &specs(), true);
        assert_ne!(ia.content_hash, ic.content_hash);
        // Row groups are bounded and the codec is ZSTD.
        let (_, meta) = pq::open(&a).unwrap();
        for rg in meta.metadata().row_groups() {
            assert!(rg.num_rows() as usize <= MAX_ROW_GROUP_ROWS);
            for col in rg.columns() {
                assert!(matches!(
                    col.compression(),
                    parquet::basic::Compression::ZSTD(_)
                ));
            }
        }
    }

    #[test]
    fn push_rejects_bad_rows_and_failed_write_leaves_nothing() {
        let dir = TestDir::new("fr-push");
        let p = dir.path().join("f.parquet");
        let specs = specs();
        let mut w = FrameWriter::create(&p, specs.clone(), true, json!({})).unwrap();
        let mut f = testutil::frame(0, &specs, true);
        f.images.get_mut(&Sensor::Rgb).unwrap().pop();
        assert!(matches!(w.push(&f), Err(FormatError::ImageShape { .. })));
        let mut f = testutil::frame(0, &specs, true);
        f.labels = None;
        assert!(matches!(w.push(&f), Err(FormatError::Invalid { .. })));
        let mut f = testutil::frame(0, &specs, true);
        f.images.remove(&Sensor::Depth);
        assert!(w.push(&f).is_err());
        let mut f = testutil::frame(0, &specs, true);
        f.labels.as_mut().unwrap().steering = 1.5;
        assert!(w.push(&f).is_err());
        drop(w);
        assert!(dir.entries().is_empty());
        let dup = vec![
            ImageSpec::new(Sensor::Rgb, 2, 2),
            ImageSpec::new(Sensor::Rgb, 2, 2),
        ];
        assert!(FrameWriter::create(&p, dup, true, json!({})).is_err());
        assert!(dir.entries().is_empty());
    }

    #[test]
    fn rejects_missing_column() {
        let dir = TestDir::new("fr-nocol");
        let (p, q) = (dir.path().join("a.parquet"), dir.path().join("bad.parquet"));
        write(&p, 5, &specs(), true);
        rewrite(
            &p,
            &q,
            |b| {
                let i = b.schema().index_of("weather").unwrap();
                let mut b = b;
                b.remove_column(i);
                b
            },
            Some(kv_of(&p)),
        );
        let e = FrameReader::open(&q).err().unwrap();
        assert!(
            matches!(&e, FormatError::MissingColumn { column, .. } if column == "weather"),
            "{e}"
        );
        assert!(e.to_string().contains("bad.parquet"));
    }

    #[test]
    fn rejects_wrong_type() {
        let dir = TestDir::new("fr-type");
        let (p, q) = (dir.path().join("a.parquet"), dir.path().join("bad.parquet"));
        write(&p, 5, &specs(), true);
        rewrite(
            &p,
            &q,
            |b| {
                let n = b.num_rows();
                let col: ArrayRef = Arc::new(arrow_array::Int64Array::from(vec![1i64; n]));
                let field = arrow_schema::Field::new("frame_index", DataType::Int64, false);
                replace_column(b, "frame_index", field, col)
            },
            Some(kv_of(&p)),
        );
        let e = FrameReader::open(&q).err().unwrap();
        assert!(
            matches!(&e, FormatError::WrongType { column, .. } if column == "frame_index"),
            "{e}"
        );
    }

    #[test]
    fn rejects_image_bytes_not_matching_shape() {
        let dir = TestDir::new("fr-img");
        let (p, q) = (dir.path().join("a.parquet"), dir.path().join("bad.parquet"));
        write(&p, 5, &specs(), true);
        rewrite(
            &p,
            &q,
            |b| {
                // Rows 0-2 intact (open samples row 0), rows 3 and 4 short.
                let n = b.num_rows();
                let good = testutil::image(&specs()[1], 0);
                let short = vec![0u8; 10];
                let cells: Vec<&[u8]> = (0..n)
                    .map(|r| {
                        if r < 3 {
                            good.as_slice()
                        } else {
                            short.as_slice()
                        }
                    })
                    .collect();
                let col: ArrayRef = Arc::new(BinaryArray::from_vec(cells));
                let field = arrow_schema::Field::new(Sensor::Rgb.column(), DataType::Binary, false);
                replace_column(b, Sensor::Rgb.column(), field, col)
            },
            Some(kv_of(&p)),
        );
        let r = FrameReader::open(&q).unwrap();
        // Reading without the bad column works; with it, it fails naming row and column.
        assert_eq!(r.read_all(&[Sensor::Depth]).unwrap().len(), 5);
        let e = r.read_all(&[Sensor::Rgb]).unwrap_err();
        match &e {
            FormatError::ImageShape {
                row,
                column,
                expected,
                found,
                ..
            } => {
                assert_eq!(
                    (*row, column.as_str(), *expected, *found),
                    (3, Sensor::Rgb.column(), 72, 10)
                );
            }
            other => panic!("unexpected {other}"),
        }
    }

    #[test]
    fn rejects_wrong_schema_version_and_missing_metadata() {
        let dir = TestDir::new("fr-ver");
        let (p, q) = (dir.path().join("a.parquet"), dir.path().join("bad.parquet"));
        write(&p, 3, &specs(), true);
        let kv = kv_of(&p).replace("\"schema_version\":1", "\"schema_version\":7");
        rewrite(&p, &q, |b| b, Some(kv));
        let e = FrameReader::open(&q).err().unwrap();
        assert!(
            matches!(
                e,
                FormatError::SchemaVersion {
                    found: 7,
                    expected: 1,
                    ..
                }
            ),
            "{e}"
        );
        rewrite(&p, &q, |b| b, None);
        let e = FrameReader::open(&q).err().unwrap();
        assert!(matches!(e, FormatError::NoMetadata { .. }), "{e}");
        rewrite(&p, &q, |b| b, Some("{not json".into()));
        let e = FrameReader::open(&q).err().unwrap();
        assert!(matches!(e, FormatError::BadMetadata { .. }), "{e}");
    }

    /// `kv` with every spec's height replaced, as a writer without metadata hashes would store it.
    fn with_height(kv: &str, h: u32) -> String {
        let mut info: DatasetInfo = serde_json::from_str(kv).unwrap();
        info.metadata_hash = None;
        to_canonical_string(&info)
            .unwrap()
            .replace("\"height\":4", &format!("\"height\":{h}"))
    }

    #[test]
    fn rejects_declared_sizes_beyond_the_limits_or_the_data_before_sizing_anything() {
        let dir = TestDir::new("fr-huge");
        let (p, q) = (
            dir.path().join("a.parquet"),
            dir.path().join("huge.parquet"),
        );
        write(&p, 5, &specs(), true);
        rewrite(&p, &q, |b| b, Some(with_height(&kv_of(&p), 3_000_000)));
        let e = FrameReader::open(&q).err().unwrap();
        assert!(matches!(e, FormatError::BadMetadata { .. }), "{e}");
        assert!(
            e.to_string().contains("huge.parquet") && e.to_string().contains("4096"),
            "{e}"
        );
        // Within the limits but not what the rows hold: refused at open, naming row and column.
        rewrite(&p, &q, |b| b, Some(with_height(&kv_of(&p), 8)));
        let e = FrameReader::open(&q).err().unwrap();
        assert!(
            matches!(
                &e,
                FormatError::ImageShape {
                    row: 0,
                    expected: 144,
                    found: 72,
                    ..
                }
            ),
            "{e}"
        );
        // With the hash kept, the damage is named as such.
        rewrite(
            &p,
            &q,
            |b| b,
            Some(kv_of(&p).replace("\"height\":4", "\"height\":8")),
        );
        let e = FrameReader::open(&q).err().unwrap();
        assert!(matches!(e, FormatError::HashMismatch { .. }), "{e}");
        let rows = kv_of(&p).replace("\"rows\":5", "\"rows\":1000000000000");
        rewrite(&p, &q, |b| b, Some(rows));
        let e = FrameReader::open(&q).err().unwrap();
        assert!(e.to_string().contains("limit"), "{e}");
    }

    fn with_f32_column(b: RecordBatch, name: &str, row: usize, v: f32) -> RecordBatch {
        let i = b.schema().index_of(name).unwrap();
        let col = b.column(i).as_any().downcast_ref::<Float32Array>().unwrap();
        let mut vals: Vec<f32> = col.values().to_vec();
        if row < vals.len() {
            vals[row] = v;
        }
        let field = arrow_schema::Field::new(name, DataType::Float32, false);
        replace_column(b, name, field, Arc::new(Float32Array::from(vals)))
    }

    #[test]
    fn readers_refuse_what_the_writer_refuses_naming_row_and_column() {
        let dir = TestDir::new("fr-values");
        let (p, q) = (dir.path().join("a.parquet"), dir.path().join("bad.parquet"));
        write(&p, 5, &specs(), true);
        for (col, v, rule) in [
            ("action.steering", f32::NAN, "[-1, 1]"),
            ("action.steering", 5.0, "[-1, 1]"),
            ("action.throttle", f32::INFINITY, "finite"),
            ("observation.speed", -1.0, ">= 0"),
        ] {
            rewrite(&p, &q, |b| with_f32_column(b, col, 3, v), Some(kv_of(&p)));
            let r = FrameReader::open(&q).unwrap();
            let e = r.read_meta().unwrap_err();
            let text = e.to_string();
            assert!(matches!(e, FormatError::BadValue { .. }), "{text}");
            assert!(
                text.contains("bad.parquet")
                    && text.contains(&format!("row 3, column {col}"))
                    && text.contains(rule),
                "{text}"
            );
        }
        // NaN depth: refused where the depth column is read.
        rewrite(
            &p,
            &q,
            |b| {
                let n = b.num_rows();
                let mut img = testutil::image(&ImageSpec::new(Sensor::Depth, 4, 6), 0);
                img[8..12].copy_from_slice(&f32::NAN.to_le_bytes());
                let col: ArrayRef = Arc::new(BinaryArray::from_vec(vec![img.as_slice(); n]));
                let field =
                    arrow_schema::Field::new(Sensor::Depth.column(), DataType::Binary, false);
                replace_column(b, Sensor::Depth.column(), field, col)
            },
            Some(kv_of(&p)),
        );
        let r = FrameReader::open(&q).unwrap();
        assert!(r.read_all(&[Sensor::Rgb]).is_ok());
        let e = r.read_all(&[Sensor::Depth]).unwrap_err().to_string();
        assert!(
            e.contains("depth pixel 2 is NaN") && e.contains("row 0"),
            "{e}"
        );
    }

    #[test]
    fn writer_refuses_negative_speed_and_nan_depth() {
        let dir = TestDir::new("fr-wvalues");
        let p = dir.path().join("f.parquet");
        let specs = specs();
        let mut w = FrameWriter::create(&p, specs.clone(), true, json!({})).unwrap();
        let mut f = testutil::frame(0, &specs, true);
        f.labels.as_mut().unwrap().speed = -0.5;
        assert!(matches!(w.push(&f), Err(FormatError::BadValue { .. })));
        let mut f = testutil::frame(0, &specs, true);
        f.images.get_mut(&Sensor::Depth).unwrap()[..4]
            .copy_from_slice(&f32::NEG_INFINITY.to_le_bytes());
        assert!(matches!(w.push(&f), Err(FormatError::BadValue { .. })));
        drop(w);
        assert!(dir.entries().is_empty());
    }

    #[test]
    fn verify_checks_the_content_hash_statistics_and_episodes() {
        let dir = TestDir::new("fr-verify");
        let (p, q) = (dir.path().join("a.parquet"), dir.path().join("bad.parquet"));
        write(&p, 300, &specs(), true);
        FrameReader::open(&p).unwrap().verify().unwrap();
        // A changed scene id (all values still valid): only the content hash tells.
        rewrite(
            &p,
            &q,
            |b| {
                let i = b.schema().index_of("scene_id").unwrap();
                let col = b.column(i).as_any().downcast_ref::<StringArray>().unwrap();
                let mut v: Vec<String> = (0..col.len()).map(|r| col.value(r).to_string()).collect();
                if !v.is_empty() {
                    v[0].push('x');
                }
                let field = arrow_schema::Field::new("scene_id", DataType::Utf8, false);
                replace_column(b, "scene_id", field, Arc::new(StringArray::from(v)))
            },
            Some(kv_of(&p)),
        );
        let e = FrameReader::open(&q).unwrap().verify().unwrap_err();
        assert!(
            matches!(&e, FormatError::HashMismatch { what, .. } if what == "content_hash"),
            "{e}"
        );
        assert!(e.to_string().contains("bad.parquet"), "{e}");
        // Tampered statistics or episode count (the normaliser reads the statistics).
        let info = FrameReader::open(&p).unwrap().info().clone();
        let mut t = info.clone();
        t.metadata_hash = None;
        t.stats.get_mut("rgb").unwrap().mean[0] += 1.0;
        rewrite(&p, &q, |b| b, Some(to_canonical_string(&t).unwrap()));
        let e = FrameReader::open(&q).unwrap().verify().unwrap_err();
        assert!(e.to_string().contains("rgb statistics"), "{e}");
        let mut t = info.clone();
        t.metadata_hash = None;
        t.episodes += 1;
        rewrite(&p, &q, |b| b, Some(to_canonical_string(&t).unwrap()));
        let e = FrameReader::open(&q).unwrap().verify().unwrap_err();
        assert!(e.to_string().contains("episodes"), "{e}");
    }

    #[test]
    fn metadata_hash_covers_the_description() {
        let dir = TestDir::new("fr-mdhash");
        let (p, q) = (dir.path().join("a.parquet"), dir.path().join("bad.parquet"));
        let info = write(&p, 5, &specs(), true);
        let kv = kv_of(&p);
        let stored = info.metadata_hash.clone().unwrap();
        let bare = DatasetInfo {
            metadata_hash: None,
            ..info.clone()
        };
        assert_eq!(
            stored,
            crate::hash::sha256_hex(to_canonical_string(&bare).unwrap().as_bytes())
        );
        // A changed provenance value, still valid JSON and within every rule: only the hash tells.
        let tampered = kv.replace("\"src\":\"test\"", "\"src\":\"tesu\"");
        assert_ne!(tampered, kv);
        rewrite(&p, &q, |b| b, Some(tampered));
        let e = FrameReader::open(&q).err().unwrap();
        assert!(
            matches!(&e, FormatError::HashMismatch { what, .. } if what == "metadata_hash"),
            "{e}"
        );
        // A renamed key is refused; a description without the hash (older writers) still opens.
        rewrite(
            &p,
            &q,
            |b| b,
            Some(kv.replace("\"metadata_hash\"", "\"metadata_hasi\"")),
        );
        assert!(matches!(
            FrameReader::open(&q).err().unwrap(),
            FormatError::BadMetadata { .. }
        ));
        rewrite(&p, &q, |b| b, Some(to_canonical_string(&bare).unwrap()));
        assert_eq!(FrameReader::open(&q).unwrap().info(), &bare);
    }

    #[test]
    fn rejects_non_parquet_and_truncated() {
        let dir = TestDir::new("fr-notpq");
        let p = dir.path().join("a.parquet");
        std::fs::write(&p, b"hello world, this is not parquet").unwrap();
        assert!(matches!(
            FrameReader::open(&p).err().unwrap(),
            FormatError::Corrupt { .. }
        ));
        write(&p, 3, &specs(), true);
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 100]).unwrap();
        let e = FrameReader::open(&p).err().unwrap();
        assert!(matches!(e, FormatError::Corrupt { .. }), "{e}");
        assert!(e.to_string().contains("a.parquet"));
    }
}
