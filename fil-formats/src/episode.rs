//! Episode logs: one MCAP file per recording run.
//!
//! Layout: chunked, zstd-compressed, with summary section, chunk/message/metadata indexes and CRCs.
//! Every message is JSON (`message_encoding = "json"`) with a `jsonschema` schema;
//! `log_time = publish_time = simulation time in ns`.
//!
//! | topic | schema | written by |
//! |---|---|---|
//! | `/vehicle/state` | `fil.VehicleState` | [`EpisodeWriter::write_state`] (required on read) |
//! | `/tf` | `foxglove.FrameTransform` (`world` -> `base_link`) | [`EpisodeWriter::write_state`] |
//! | `/vehicle/control` | `fil.ControlCommand` | [`EpisodeWriter::write_control`] |
//! | `/camera/rgb`, `/camera/depth`, `/camera/semantic` | `foxglove.RawImage` | [`EpisodeWriter::write_camera`] |
//!
//! One MCAP `Metadata` record named [`EPISODE_METADATA_NAME`] holds string keys `schema_version`,
//! `world`, `recording` and `challenges` (the last three canonical JSON documents).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};
use serde::{Deserialize, Serialize};

use crate::atomic::TempFile;
use crate::error::{FormatError, Result};
use crate::foxglove::{self, FrameTransform, Quaternion, RawImage, Time, Vector3};
use crate::json::to_canonical_string;
use crate::sensor::Sensor;

/// Version of the episode layout written by this build (stored in the metadata record).
pub const EPISODE_SCHEMA_VERSION: u32 = 1;
/// Name of the MCAP metadata record holding the [`EpisodeHeader`].
pub const EPISODE_METADATA_NAME: &str = "fil.episode";
/// Topic of vehicle states (required).
pub const STATE_TOPIC: &str = "/vehicle/state";
/// Topic of control commands.
pub const CONTROL_TOPIC: &str = "/vehicle/control";
/// Topic of `world -> base_link` transforms.
pub const TF_TOPIC: &str = "/tf";
/// Schema name of [`VehicleState`] messages.
pub const VEHICLE_STATE_NAME: &str = "fil.VehicleState";
/// Schema name of [`ControlCommand`] messages.
pub const CONTROL_COMMAND_NAME: &str = "fil.ControlCommand";
/// Target uncompressed chunk size in bytes.
pub const CHUNK_SIZE: u64 = 1 << 20;

/// JSON schema of `fil.VehicleState`.
pub const VEHICLE_STATE_SCHEMA: &str = r##"{
  "title": "fil.VehicleState",
  "description": "Vehicle state at one simulation step. Steering values are in [-1, 1] (= +-0.69 rad at the front wheels).",
  "type": "object",
  "properties": {
    "t_ns": {"type": "integer", "minimum": 0, "description": "Simulation time in ns"},
    "frame_index": {"type": "integer", "minimum": 0, "description": "Step index within the episode"},
    "x": {"type": "number", "description": "World x position, m"},
    "y": {"type": "number", "description": "World y position, m"},
    "z": {"type": "number", "description": "World z position, m"},
    "yaw": {"type": "number", "description": "Heading about +z, rad"},
    "speed": {"type": "number", "description": "Forward speed, m/s"},
    "yaw_rate": {"type": "number", "description": "Yaw rate, rad/s"},
    "steer": {"type": "number", "minimum": -1, "maximum": 1, "description": "Applied steering"},
    "throttle": {"type": "number", "minimum": 0, "maximum": 1, "description": "Applied throttle"},
    "brake": {"type": "number", "minimum": 0, "maximum": 1, "description": "Applied brake"},
    "expert_steer": {"type": "number", "minimum": -1, "maximum": 1, "description": "Expert steering label"},
    "route_s": {"type": "number", "description": "Arc length along the route, m"},
    "lap": {"type": "integer", "minimum": 0, "description": "Lap number"},
    "lateral_offset": {"type": "number", "description": "Signed distance from the lane centre, m"},
    "challenge": {"type": ["string", "null"], "description": "Challenge the car is in, e.g. turn:3"},
    "noise_active": {"type": "boolean", "description": "Whether steering noise is being injected"},
    "collision": {"type": "boolean", "description": "Whether the car is in collision"}
  },
  "required": ["t_ns", "frame_index", "x", "y", "z", "yaw", "speed", "yaw_rate", "steer", "throttle", "brake",
               "expert_steer", "route_s", "lap", "lateral_offset", "challenge", "noise_active", "collision"]
}
"##;

/// JSON schema of `fil.ControlCommand`.
pub const CONTROL_COMMAND_SCHEMA: &str = r##"{
  "title": "fil.ControlCommand",
  "description": "Control command sent to the vehicle",
  "type": "object",
  "properties": {
    "t_ns": {"type": "integer", "minimum": 0, "description": "Simulation time in ns"},
    "steer": {"type": "number", "minimum": -1, "maximum": 1, "description": "Steering command"},
    "throttle": {"type": "number", "minimum": 0, "maximum": 1, "description": "Throttle command"},
    "brake": {"type": "number", "minimum": 0, "maximum": 1, "description": "Brake command"},
    "source": {"type": "string", "description": "Who issued it: expert, policy id, ..."}
  },
  "required": ["t_ns", "steer", "throttle", "brake", "source"]
}
"##;

/// World spec, recording parameters and challenge list: enough to re-render the run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeHeader {
    /// World spec (generator, style, seed, layout).
    pub world: serde_json::Value,
    /// Recording parameters.
    pub recording: serde_json::Value,
    /// Challenges on the route.
    pub challenges: serde_json::Value,
}

/// Vehicle state at one simulation step (`/vehicle/state`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VehicleState {
    /// Simulation time in ns.
    pub t_ns: u64,
    /// Step index within the episode.
    pub frame_index: u32,
    /// World x, m.
    pub x: f64,
    /// World y, m.
    pub y: f64,
    /// World z, m.
    pub z: f64,
    /// Heading about +z, rad.
    pub yaw: f64,
    /// Forward speed, m/s.
    pub speed: f32,
    /// Yaw rate, rad/s.
    pub yaw_rate: f32,
    /// Applied steering in [-1, 1].
    pub steer: f32,
    /// Applied throttle in [0, 1].
    pub throttle: f32,
    /// Applied brake in [0, 1].
    pub brake: f32,
    /// Expert steering label in [-1, 1].
    pub expert_steer: f32,
    /// Arc length along the route, m.
    pub route_s: f64,
    /// Lap number.
    pub lap: u32,
    /// Signed distance from the lane centre, m.
    pub lateral_offset: f32,
    /// Challenge the car is in, e.g. `"turn:3"`, `"obstacle:7"`, `"straight:2"`.
    pub challenge: Option<String>,
    /// Whether steering noise is being injected.
    pub noise_active: bool,
    /// Whether the car is in collision.
    pub collision: bool,
}

/// A control command (`/vehicle/control`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControlCommand {
    /// Simulation time in ns.
    pub t_ns: u64,
    /// Steering in [-1, 1].
    pub steer: f32,
    /// Throttle in [0, 1].
    pub throttle: f32,
    /// Brake in [0, 1].
    pub brake: f32,
    /// Who issued it (`"expert"`, a model id, ...).
    pub source: String,
}

/// One camera image; `data` uses the layout documented on [`Sensor`].
#[derive(Clone, Debug, PartialEq)]
pub struct CameraFrame {
    /// Simulation time in ns.
    pub t_ns: u64,
    /// Which camera.
    pub sensor: Sensor,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Pixel bytes, `height * width * sensor.bytes_per_pixel()` long.
    pub data: Vec<u8>,
}

/// Streams an episode into a temporary MCAP file; [`EpisodeWriter::finish`] writes the summary and
/// renames it into place. Dropping the writer without `finish` removes the temporary file.
pub struct EpisodeWriter {
    // Field order matters: the MCAP writer (which finishes itself on drop) must go before the
    // temporary file guard removes the file.
    writer: Option<Writer<BufWriter<File>>>,
    temp: TempFile,
    path: PathBuf,
    state_channel: u16,
    control_channel: u16,
    tf_channel: u16,
    image_schema: u16,
    camera_channels: BTreeMap<Sensor, u16>,
    sequences: BTreeMap<u16, u32>,
}

fn mcap_err(path: &Path, e: mcap::McapError) -> FormatError {
    match e {
        mcap::McapError::Io(source) => FormatError::io(path, source),
        other => FormatError::invalid(path, format!("MCAP write failed: {other}")),
    }
}

fn finite(path: &Path, what: &str, values: &[(&str, f64)]) -> Result<()> {
    for (name, v) in values {
        if !v.is_finite() {
            return Err(FormatError::invalid(
                path,
                format!("{what}: field {name} is not finite ({v})"),
            ));
        }
    }
    Ok(())
}

/// The rules every vehicle state obeys (checked by the writer and again by the reader): every
/// number finite, steering and expert steering in [-1, 1], speed not negative.
fn check_state(path: &Path, s: &VehicleState) -> Result<()> {
    finite(
        path,
        "vehicle state",
        &[
            ("x", s.x),
            ("y", s.y),
            ("z", s.z),
            ("yaw", s.yaw),
            ("speed", s.speed.into()),
            ("yaw_rate", s.yaw_rate.into()),
            ("steer", s.steer.into()),
            ("throttle", s.throttle.into()),
            ("brake", s.brake.into()),
            ("expert_steer", s.expert_steer.into()),
            ("route_s", s.route_s),
            ("lateral_offset", s.lateral_offset.into()),
        ],
    )?;
    let at = || format!("vehicle state at frame {}", s.frame_index);
    for (name, v) in [("steer", s.steer), ("expert_steer", s.expert_steer)] {
        if !(-1.0..=1.0).contains(&v) {
            return Err(FormatError::bad_value(
                path,
                at(),
                format!("{name} {v} is outside [-1, 1]"),
            ));
        }
    }
    if s.speed < 0.0 {
        return Err(FormatError::bad_value(
            path,
            at(),
            format!("speed {} is negative", s.speed),
        ));
    }
    Ok(())
}

/// Checks a camera image's declared size against the camera's limits before anything is sized
/// from it.
fn check_camera_size(width: u32, height: u32) -> std::result::Result<(), String> {
    let max = crate::frames::MAX_IMAGE_SIDE;
    if width == 0 || height == 0 || width > max || height > max {
        return Err(format!(
            "image {width}x{height} (WxH) is outside the camera's sizes (1 to {max} per side)"
        ));
    }
    Ok(())
}

impl EpisodeWriter {
    /// Creates the temporary file next to `path` and writes the header metadata record.
    pub fn create(path: &Path, header: &EpisodeHeader) -> Result<Self> {
        let temp = TempFile::create(path)?;
        let file = temp.try_clone_file()?;
        let options = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_threads(0)
            .chunk_size(Some(CHUNK_SIZE));
        let err = |e| mcap_err(path, e);
        let mut writer = options.create(BufWriter::new(file)).map_err(err)?;
        let no_meta = BTreeMap::new();
        let state_schema = writer
            .add_schema(
                VEHICLE_STATE_NAME,
                "jsonschema",
                VEHICLE_STATE_SCHEMA.as_bytes(),
            )
            .map_err(err)?;
        let control_schema = writer
            .add_schema(
                CONTROL_COMMAND_NAME,
                "jsonschema",
                CONTROL_COMMAND_SCHEMA.as_bytes(),
            )
            .map_err(err)?;
        let tf_schema = writer
            .add_schema(
                foxglove::FRAME_TRANSFORM_NAME,
                "jsonschema",
                foxglove::FRAME_TRANSFORM_SCHEMA.as_bytes(),
            )
            .map_err(err)?;
        let image_schema = writer
            .add_schema(
                foxglove::RAW_IMAGE_NAME,
                "jsonschema",
                foxglove::RAW_IMAGE_SCHEMA.as_bytes(),
            )
            .map_err(err)?;
        let state_channel = writer
            .add_channel(state_schema, STATE_TOPIC, "json", &no_meta)
            .map_err(err)?;
        let control_channel = writer
            .add_channel(control_schema, CONTROL_TOPIC, "json", &no_meta)
            .map_err(err)?;
        let tf_channel = writer
            .add_channel(tf_schema, TF_TOPIC, "json", &no_meta)
            .map_err(err)?;
        let json = |v: &serde_json::Value| {
            to_canonical_string(v).map_err(|e| FormatError::invalid(path, e))
        };
        let mut metadata = BTreeMap::new();
        metadata.insert(
            "schema_version".to_string(),
            EPISODE_SCHEMA_VERSION.to_string(),
        );
        metadata.insert("world".to_string(), json(&header.world)?);
        metadata.insert("recording".to_string(), json(&header.recording)?);
        metadata.insert("challenges".to_string(), json(&header.challenges)?);
        writer
            .write_metadata(&Metadata {
                name: EPISODE_METADATA_NAME.to_string(),
                metadata,
            })
            .map_err(err)?;
        Ok(EpisodeWriter {
            writer: Some(writer),
            temp,
            path: path.to_path_buf(),
            state_channel,
            control_channel,
            tf_channel,
            image_schema,
            camera_channels: BTreeMap::new(),
            sequences: BTreeMap::new(),
        })
    }

    fn write(&mut self, channel: u16, t_ns: u64, data: &[u8]) -> Result<()> {
        let seq = self.sequences.entry(channel).or_insert(0);
        let header = MessageHeader {
            channel_id: channel,
            sequence: *seq,
            log_time: t_ns,
            publish_time: t_ns,
        };
        *seq = seq.wrapping_add(1);
        let writer = self
            .writer
            .as_mut()
            .ok_or_else(|| FormatError::invalid(&self.path, "episode writer already finished"))?;
        writer
            .write_to_known_channel(&header, data)
            .map_err(|e| mcap_err(&self.path, e))
    }

    fn to_json<T: Serialize>(&self, v: &T) -> Result<Vec<u8>> {
        serde_json::to_vec(v).map_err(|e| FormatError::invalid(&self.path, e))
    }

    /// Writes a vehicle state and the matching `world -> base_link` transform on `/tf`.
    /// Rejects non-finite numbers (JSON cannot hold them).
    pub fn write_state(&mut self, s: &VehicleState) -> Result<()> {
        check_state(&self.path, s)?;
        let state = self.to_json(s)?;
        self.write(self.state_channel, s.t_ns, &state)?;
        let tf = FrameTransform {
            timestamp: Time::from_ns(s.t_ns),
            parent_frame_id: "world".to_string(),
            child_frame_id: "base_link".to_string(),
            translation: Vector3 {
                x: s.x,
                y: s.y,
                z: s.z,
            },
            rotation: Quaternion::from_yaw(s.yaw),
        };
        let tf = self.to_json(&tf)?;
        self.write(self.tf_channel, s.t_ns, &tf)
    }

    /// Writes a control command on `/vehicle/control`.
    pub fn write_control(&mut self, c: &ControlCommand) -> Result<()> {
        finite(
            &self.path,
            "control command",
            &[
                ("steer", c.steer.into()),
                ("throttle", c.throttle.into()),
                ("brake", c.brake.into()),
            ],
        )?;
        let data = self.to_json(c)?;
        self.write(self.control_channel, c.t_ns, &data)
    }

    /// Writes a camera image as `foxglove.RawImage` on `/camera/<sensor>` (channel created on the
    /// first image of that sensor). Rejects data whose length does not match the shape.
    pub fn write_camera(&mut self, f: &CameraFrame) -> Result<()> {
        check_camera_size(f.width, f.height).map_err(|d| FormatError::invalid(&self.path, d))?;
        let bpp = f.sensor.bytes_per_pixel();
        let expected = f.width as usize * f.height as usize * bpp;
        if f.data.len() != expected {
            return Err(FormatError::invalid(
                &self.path,
                format!(
                    "{} image {}x{} needs {expected} bytes, got {}",
                    f.sensor,
                    f.width,
                    f.height,
                    f.data.len()
                ),
            ));
        }
        let channel = match self.camera_channels.get(&f.sensor) {
            Some(&c) => c,
            None => {
                let writer = self.writer.as_mut().ok_or_else(|| {
                    FormatError::invalid(&self.path, "episode writer already finished")
                })?;
                let c = writer
                    .add_channel(
                        self.image_schema,
                        f.sensor.topic(),
                        "json",
                        &BTreeMap::new(),
                    )
                    .map_err(|e| mcap_err(&self.path, e))?;
                self.camera_channels.insert(f.sensor, c);
                c
            }
        };
        let msg = RawImage {
            timestamp: Time::from_ns(f.t_ns),
            frame_id: format!("camera_{}", f.sensor.name()),
            width: f.width,
            height: f.height,
            encoding: f.sensor.encoding().to_string(),
            step: f.width * bpp as u32,
            data: foxglove::base64_encode(&f.data),
        };
        let data = self.to_json(&msg)?;
        self.write(channel, f.t_ns, &data)
    }

    /// Writes the summary section and footer, then atomically renames the file into place.
    pub fn finish(mut self) -> Result<()> {
        let mut writer = self
            .writer
            .take()
            .ok_or_else(|| FormatError::invalid(&self.path, "episode writer already finished"))?;
        writer.finish().map_err(|e| mcap_err(&self.path, e))?;
        let buf = writer.into_inner();
        buf.into_inner()
            .map_err(|e| FormatError::io(&self.path, e.into_error()))?;
        let EpisodeWriter { temp, .. } = self;
        temp.commit()
    }
}

/// A decoded episode log (camera images are read separately with [`read_camera_frames`]).
#[derive(Clone, Debug)]
pub struct Episode {
    /// Header from the `fil.episode` metadata record.
    pub header: EpisodeHeader,
    /// Vehicle states in log-time order.
    pub states: Vec<VehicleState>,
    /// Control commands in log-time order.
    pub controls: Vec<ControlCommand>,
    /// Message count per topic (every channel in the file, including those with no messages).
    pub channel_counts: BTreeMap<String, u64>,
}

/// A validated, fully loaded MCAP file.
struct McapFile {
    path: PathBuf,
    bytes: Vec<u8>,
    summary: mcap::Summary,
    header: EpisodeHeader,
}

/// Most bytes one chunk may declare it decompresses to: far above what [`EpisodeWriter`] writes
/// (chunks of a few MB), and checked before anything is decompressed, so a corrupted header
/// cannot make the reader reserve exabytes.
const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// Walks the file's top-level records and, inside each chunk, the records' lengths, refusing a
/// chunk that declares more than [`MAX_CHUNK_BYTES`] decompressed bytes, decompresses to another
/// size, or holds a record longer than what follows it. The mcap crate's message stream trusts
/// those lengths and reserves what they say, so they are checked before it runs.
fn check_chunks(path: &Path, bytes: &[u8]) -> Result<()> {
    let records = mcap::read::LinearReader::new(bytes)
        .map_err(|e| FormatError::corrupt(path, format!("MCAP records: {e}")))?;
    for (i, r) in records.enumerate() {
        let r = r.map_err(|e| FormatError::corrupt(path, format!("MCAP record {i}: {e}")))?;
        let mcap::records::Record::Chunk { header, data } = r else {
            continue;
        };
        let bad =
            |what: String| FormatError::corrupt(path, format!("MCAP record {i} (a chunk): {what}"));
        if header.uncompressed_size > MAX_CHUNK_BYTES {
            return Err(bad(format!(
                "declares {} decompressed bytes (at most {MAX_CHUNK_BYTES})",
                header.uncompressed_size
            )));
        }
        let raw: std::borrow::Cow<'_, [u8]> = match header.compression.as_str() {
            "" => data,
            "zstd" => zstd::bulk::decompress(&data, header.uncompressed_size as usize)
                .map_err(|e| bad(format!("zstd: {e}")))?
                .into(),
            // Refused by the message stream itself.
            _ => continue,
        };
        if raw.len() as u64 != header.uncompressed_size {
            return Err(bad(format!(
                "decompresses to {} bytes, declares {}",
                raw.len(),
                header.uncompressed_size
            )));
        }
        let mut at = 0usize;
        while at < raw.len() {
            let rest = raw.len() - at;
            if rest < 9 {
                return Err(bad(format!("truncated record header at byte {at}")));
            }
            let mut len = [0u8; 8];
            len.copy_from_slice(&raw[at + 1..at + 9]);
            let len = u64::from_le_bytes(len);
            if len > (rest - 9) as u64 {
                return Err(bad(format!(
                    "a record at byte {at} declares {len} bytes, {} follow",
                    rest - 9
                )));
            }
            at += 9 + len as usize;
        }
    }
    Ok(())
}

fn open_mcap(path: &Path) -> Result<McapFile> {
    let bytes = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    if bytes.len() < mcap::MAGIC.len() || !bytes.starts_with(mcap::MAGIC) {
        return Err(FormatError::NotMcap {
            path: path.to_path_buf(),
        });
    }
    if bytes.len() < 2 * mcap::MAGIC.len() || !bytes.ends_with(mcap::MAGIC) {
        return Err(FormatError::corrupt(
            path,
            "truncated MCAP file (no end magic)",
        ));
    }
    check_chunks(path, &bytes)?;
    let summary = mcap::Summary::read(&bytes)
        .map_err(|e| FormatError::corrupt(path, format!("summary section: {e}")))?
        .ok_or_else(|| FormatError::corrupt(path, "MCAP file has no summary section"))?;
    let index = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == EPISODE_METADATA_NAME)
        .ok_or_else(|| FormatError::NoMetadata {
            path: path.to_path_buf(),
        })?;
    // The mcap crate adds offset and length unchecked and slices with them.
    if index
        .offset
        .checked_add(index.length)
        .is_none_or(|end| end > bytes.len() as u64)
    {
        return Err(FormatError::corrupt(
            path,
            format!(
                "metadata index points at bytes {}+{}, outside the {}-byte file",
                index.offset,
                index.length,
                bytes.len()
            ),
        ));
    }
    let record = mcap::read::metadata(&bytes, index)
        .map_err(|e| FormatError::corrupt(path, format!("metadata record: {e}")))?;
    let header = parse_header(path, &record.metadata)?;
    let file = McapFile {
        path: path.to_path_buf(),
        bytes,
        summary,
        header,
    };
    let has_state = file.summary.channels.values().any(|c| {
        c.topic == STATE_TOPIC
            && c.message_encoding == "json"
            && c.schema
                .as_ref()
                .is_some_and(|s| s.name == VEHICLE_STATE_NAME)
    });
    if !has_state {
        return Err(FormatError::MissingChannel {
            path: path.to_path_buf(),
            channel: STATE_TOPIC.to_string(),
        });
    }
    Ok(file)
}

fn parse_header(path: &Path, meta: &BTreeMap<String, String>) -> Result<EpisodeHeader> {
    let get = |key: &str| {
        meta.get(key).ok_or_else(|| {
            FormatError::bad_metadata(path, format!("{EPISODE_METADATA_NAME} lacks key {key}"))
        })
    };
    let version = get("schema_version")?;
    let found: u32 = version.parse().map_err(|_| {
        FormatError::bad_metadata(path, format!("schema_version {version:?} is not a number"))
    })?;
    if found != EPISODE_SCHEMA_VERSION {
        return Err(FormatError::SchemaVersion {
            path: path.to_path_buf(),
            found,
            expected: EPISODE_SCHEMA_VERSION,
        });
    }
    let json = |key: &str| -> Result<serde_json::Value> {
        serde_json::from_str(get(key)?)
            .map_err(|e| FormatError::bad_metadata(path, format!("{key}: {e}")))
    };
    Ok(EpisodeHeader {
        world: json("world")?,
        recording: json("recording")?,
        challenges: json("challenges")?,
    })
}

impl McapFile {
    /// Visits every message in log order, validating chunk CRCs.
    fn for_each_message(&self, mut f: impl FnMut(&mcap::Message<'_>) -> Result<()>) -> Result<()> {
        let stream = mcap::MessageStream::new_with_options(
            &self.bytes,
            mcap::read::Options::ValidateChunkCrcs.into(),
        )
        .map_err(|e| FormatError::corrupt(&self.path, e))?;
        for msg in stream {
            let msg = msg.map_err(|e| FormatError::corrupt(&self.path, e))?;
            f(&msg)?;
        }
        Ok(())
    }

    fn decode<'a, T: Deserialize<'a>>(&self, msg: &'a mcap::Message<'_>) -> Result<T> {
        serde_json::from_slice(&msg.data).map_err(|e| {
            FormatError::corrupt(
                &self.path,
                format!(
                    "message {} on {}: bad JSON: {e}",
                    msg.sequence, msg.channel.topic
                ),
            )
        })
    }
}

/// Reads and validates an episode log: magic bytes, chunk CRCs, the `fil.episode` metadata record
/// and its schema version, and the required `/vehicle/state` channel.
pub fn read_episode(path: &Path) -> Result<Episode> {
    let file = open_mcap(path)?;
    let mut channel_counts: BTreeMap<String, u64> = file
        .summary
        .channels
        .values()
        .map(|c| (c.topic.clone(), 0))
        .collect();
    let mut states = Vec::new();
    let mut controls = Vec::new();
    file.for_each_message(|msg| {
        *channel_counts.entry(msg.channel.topic.clone()).or_insert(0) += 1;
        match msg.channel.topic.as_str() {
            STATE_TOPIC => {
                let s = file.decode::<VehicleState>(msg)?;
                check_state(path, &s)?;
                states.push(s);
            }
            CONTROL_TOPIC => controls.push(file.decode::<ControlCommand>(msg)?),
            _ => {}
        }
        Ok(())
    })?;
    Ok(Episode {
        header: file.header.clone(),
        states,
        controls,
        channel_counts,
    })
}

/// Reads every image of one camera from a validated episode log (empty when the log has no such
/// camera). Checks each image's encoding and byte length against its declared shape.
pub fn read_camera_frames(path: &Path, sensor: Sensor) -> Result<Vec<CameraFrame>> {
    let file = open_mcap(path)?;
    let mut frames = Vec::new();
    file.for_each_message(|msg| {
        if msg.channel.topic != sensor.topic() {
            return Ok(());
        }
        let img: RawImage = file.decode(msg)?;
        let bad = |detail: String| {
            FormatError::corrupt(
                path,
                format!("message {} on {}: {detail}", msg.sequence, sensor.topic()),
            )
        };
        if img.encoding != sensor.encoding() {
            return Err(bad(format!(
                "encoding {} (expected {})",
                img.encoding,
                sensor.encoding()
            )));
        }
        check_camera_size(img.width, img.height).map_err(bad)?;
        let bpp = sensor.bytes_per_pixel();
        if img.step as usize != img.width as usize * bpp {
            return Err(bad(format!("step {} for width {}", img.step, img.width)));
        }
        let data = foxglove::base64_decode(&img.data).ok_or_else(|| bad("bad base64".into()))?;
        let expected = img.width as usize * img.height as usize * bpp;
        if data.len() != expected {
            return Err(bad(format!(
                "image {}x{} has {} bytes, expected {expected}",
                img.width,
                img.height,
                data.len()
            )));
        }
        frames.push(CameraFrame {
            t_ns: msg.log_time,
            sensor,
            width: img.width,
            height: img.height,
            data,
        });
        Ok(())
    })?;
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{self, TestDir};

    fn controls(n: u32) -> Vec<ControlCommand> {
        (0..n)
            .map(|i| ControlCommand {
                t_ns: u64::from(i) * 100_000_000,
                steer: 0.1,
                throttle: 0.4,
                brake: 0.0,
                source: "expert".into(),
            })
            .collect()
    }

    fn camera(i: u32, sensor: Sensor) -> CameraFrame {
        let spec = crate::frames::ImageSpec::new(sensor, 3, 4);
        CameraFrame {
            t_ns: u64::from(i) * 100_000_000,
            sensor,
            width: 4,
            height: 3,
            data: testutil::image(&spec, i),
        }
    }

    fn write_sample(path: &Path, n: u32) {
        let mut w = EpisodeWriter::create(path, &testutil::header()).unwrap();
        for (i, c) in (0..n).zip(controls(n)) {
            w.write_state(&testutil::state(i)).unwrap();
            w.write_control(&c).unwrap();
            w.write_camera(&camera(i, Sensor::Rgb)).unwrap();
            w.write_camera(&camera(i, Sensor::Depth)).unwrap();
        }
        w.finish().unwrap();
    }

    /// Writes an MCAP by hand, with the given metadata version and optionally the state channel.
    fn write_raw(path: &Path, version: &str, with_state: bool) {
        let file = std::fs::File::create(path).unwrap();
        let mut w = WriteOptions::new()
            .create(std::io::BufWriter::new(file))
            .unwrap();
        let topic = if with_state { STATE_TOPIC } else { "/other" };
        let schema = w
            .add_schema(
                VEHICLE_STATE_NAME,
                "jsonschema",
                VEHICLE_STATE_SCHEMA.as_bytes(),
            )
            .unwrap();
        let ch = w
            .add_channel(schema, topic, "json", &BTreeMap::new())
            .unwrap();
        let mut metadata = BTreeMap::new();
        metadata.insert("schema_version".to_string(), version.to_string());
        for k in ["world", "recording", "challenges"] {
            metadata.insert(k.to_string(), "{}".to_string());
        }
        w.write_metadata(&Metadata {
            name: EPISODE_METADATA_NAME.into(),
            metadata,
        })
        .unwrap();
        let data = serde_json::to_vec(&testutil::state(0)).unwrap();
        let header = MessageHeader {
            channel_id: ch,
            sequence: 0,
            log_time: 0,
            publish_time: 0,
        };
        w.write_to_known_channel(&header, &data).unwrap();
        w.finish().unwrap();
    }

    #[test]
    fn round_trip() {
        let dir = TestDir::new("ep-rt");
        let p = dir.path().join("run.mcap");
        write_sample(&p, 12);
        assert_eq!(dir.entries(), vec!["run.mcap".to_string()]);
        let ep = read_episode(&p).unwrap();
        assert_eq!(ep.header, testutil::header());
        assert_eq!(ep.states, (0..12).map(testutil::state).collect::<Vec<_>>());
        assert_eq!(ep.controls, controls(12));
        let counts: Vec<(&str, u64)> = ep
            .channel_counts
            .iter()
            .map(|(k, v)| (k.as_str(), *v))
            .collect();
        assert_eq!(
            counts,
            vec![
                ("/camera/depth", 12),
                ("/camera/rgb", 12),
                ("/tf", 12),
                ("/vehicle/control", 12),
                ("/vehicle/state", 12)
            ]
        );
        let rgb = read_camera_frames(&p, Sensor::Rgb).unwrap();
        assert_eq!(
            rgb,
            (0..12).map(|i| camera(i, Sensor::Rgb)).collect::<Vec<_>>()
        );
        let depth = read_camera_frames(&p, Sensor::Depth).unwrap();
        assert_eq!(depth[5], camera(5, Sensor::Depth));
        assert!(read_camera_frames(&p, Sensor::Semantic).unwrap().is_empty());
    }

    #[test]
    fn file_is_chunked_zstd_with_indexes() {
        let dir = TestDir::new("ep-layout");
        let p = dir.path().join("run.mcap");
        write_sample(&p, 4);
        let bytes = std::fs::read(&p).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert!(!summary.chunk_indexes.is_empty());
        assert!(summary
            .chunk_indexes
            .iter()
            .all(|c| c.compression == "zstd"));
        assert_eq!(summary.stats.as_ref().unwrap().message_count, 20);
        assert_eq!(summary.metadata_indexes.len(), 1);
        let tf = summary
            .channels
            .values()
            .find(|c| c.topic == TF_TOPIC)
            .unwrap();
        let schema = tf.schema.as_ref().unwrap();
        assert_eq!(schema.name, "foxglove.FrameTransform");
        assert_eq!(schema.encoding, "jsonschema");
    }

    #[test]
    fn deterministic_bytes() {
        let dir = TestDir::new("ep-det");
        let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
        write_sample(&a, 30);
        write_sample(&b, 30);
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    }

    #[test]
    fn drop_without_finish_leaves_nothing() {
        let dir = TestDir::new("ep-drop");
        let p = dir.path().join("run.mcap");
        let mut w = EpisodeWriter::create(&p, &testutil::header()).unwrap();
        w.write_state(&testutil::state(0)).unwrap();
        drop(w);
        assert!(dir.entries().is_empty());
    }

    #[test]
    fn rejects_bad_values_on_write() {
        let dir = TestDir::new("ep-badval");
        let p = dir.path().join("run.mcap");
        let mut w = EpisodeWriter::create(&p, &testutil::header()).unwrap();
        let mut s = testutil::state(0);
        s.speed = f32::NAN;
        assert!(matches!(
            w.write_state(&s),
            Err(FormatError::Invalid { .. })
        ));
        let mut c = camera(0, Sensor::Rgb);
        c.data.pop();
        assert!(matches!(
            w.write_camera(&c),
            Err(FormatError::Invalid { .. })
        ));
        drop(w);
        assert!(dir.entries().is_empty());
    }

    #[test]
    fn rejects_non_mcap() {
        let dir = TestDir::new("ep-notmcap");
        let p = dir.path().join("x.mcap");
        std::fs::write(&p, b"PAR1 definitely not an mcap").unwrap();
        let e = read_episode(&p).unwrap_err();
        assert!(matches!(e, FormatError::NotMcap { .. }), "{e}");
        assert!(e.to_string().contains("x.mcap"));
    }

    #[test]
    fn rejects_truncated() {
        let dir = TestDir::new("ep-trunc");
        let p = dir.path().join("run.mcap");
        write_sample(&p, 12);
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        let e = read_episode(&p).unwrap_err();
        assert!(matches!(e, FormatError::Corrupt { .. }), "{e}");
        assert!(e.to_string().contains("run.mcap") && e.to_string().contains("truncated"));
    }

    #[test]
    fn rejects_crc_mismatch_inside_chunk() {
        let dir = TestDir::new("ep-crc");
        let p = dir.path().join("run.mcap");
        write_sample(&p, 12);
        let mut bytes = std::fs::read(&p).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let chunk = &summary.chunk_indexes[0];
        // Flip a byte in the middle of the chunk's compressed records.
        let start =
            (chunk.chunk_start_offset + chunk.chunk_length - chunk.compressed_size) as usize;
        let at = start + chunk.compressed_size as usize / 2;
        bytes[at] ^= 0x55;
        std::fs::write(&p, &bytes).unwrap();
        let e = read_episode(&p).unwrap_err();
        assert!(matches!(e, FormatError::Corrupt { .. }), "{e}");
        assert!(e.to_string().contains("run.mcap"));
    }

    #[test]
    fn rejects_missing_state_channel() {
        let dir = TestDir::new("ep-nochan");
        let p = dir.path().join("run.mcap");
        write_raw(&p, "1", false);
        let e = read_episode(&p).unwrap_err();
        match &e {
            FormatError::MissingChannel { channel, .. } => assert_eq!(channel, STATE_TOPIC),
            other => panic!("unexpected {other}"),
        }
        assert!(e.to_string().contains("run.mcap"));
    }

    #[test]
    fn rejects_wrong_schema_version() {
        let dir = TestDir::new("ep-ver");
        let p = dir.path().join("run.mcap");
        write_raw(&p, "2", true);
        let e = read_episode(&p).unwrap_err();
        assert!(
            matches!(
                e,
                FormatError::SchemaVersion {
                    found: 2,
                    expected: 1,
                    ..
                }
            ),
            "{e}"
        );
        // The same hand-written file with the right version reads fine.
        write_raw(&p, "1", true);
        assert_eq!(read_episode(&p).unwrap().states.len(), 1);
    }
}
