//! Bags on disk: what a `BAG` argument names (one `.mcap` file, or a rosbag2 folder whose
//! `metadata.yaml` lists its `.mcap` files), and each file's messages streamed in file order with
//! the byte offset reached, through the `mcap` crate's sans-I/O linear reader (chunk CRCs checked,
//! zstd chunks decompressed; memory stays at one chunk whatever the bag's size).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use serde::Deserialize;
use sha2::{Digest, Sha256};

use crate::error::{Result, Ros2Error};
use crate::msgs::{MsgType, SCHEMA_ENCODINGS, SUPPORTED_TYPES};

/// One bag: a name and its MCAP files in order.
#[derive(Clone, Debug)]
pub struct Bag {
    /// What the user named (a file or a folder).
    pub path: PathBuf,
    /// The bag's name: the folder's name, or the file's name without `.mcap`.
    pub name: String,
    /// Its MCAP files, in recording order.
    pub files: Vec<PathBuf>,
}

#[derive(Deserialize)]
struct Metadata {
    rosbag2_bagfile_information: BagInfo,
}

#[derive(Deserialize)]
struct BagInfo {
    #[serde(default)]
    storage_identifier: String,
    #[serde(default)]
    relative_file_paths: Vec<String>,
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| p.display().to_string())
}

impl Bag {
    /// The bag `path` names: an MCAP file, or a folder with `metadata.yaml` (storage `mcap`, its
    /// `relative_file_paths`); a folder without one is read as its `.mcap` files in name order.
    pub fn open(path: &Path) -> Result<Bag> {
        let meta = std::fs::metadata(path).map_err(|e| Ros2Error::io(path, e))?;
        if !meta.is_dir() {
            let name = file_name(path);
            let name = name.strip_suffix(".mcap").unwrap_or(&name).to_string();
            return Ok(Bag {
                path: path.to_path_buf(),
                name,
                files: vec![path.to_path_buf()],
            });
        }
        let yaml = path.join("metadata.yaml");
        let bad = |detail: String| Ros2Error::BadBag {
            path: yaml.clone(),
            detail,
        };
        let files = if yaml.is_file() {
            let text = std::fs::read_to_string(&yaml).map_err(|e| Ros2Error::io(&yaml, e))?;
            let m: Metadata = serde_yaml_ng::from_str(&text)
                .map_err(|e| bad(format!("not rosbag2 metadata: {e}")))?;
            let info = m.rosbag2_bagfile_information;
            if !info.storage_identifier.is_empty() && info.storage_identifier != "mcap" {
                return Err(Ros2Error::Unsupported {
                    path: path.to_path_buf(),
                    what: format!("storage `{}`", info.storage_identifier),
                    supported: "mcap (rosbag2's default since Iron; convert others with `ros2 bag convert`)".into(),
                });
            }
            if info.relative_file_paths.is_empty() {
                return Err(bad("relative_file_paths lists no file".into()));
            }
            let mut files = Vec::new();
            for rel in &info.relative_file_paths {
                let rel_path = Path::new(rel);
                if rel_path.is_absolute()
                    || rel_path
                        .components()
                        .any(|c| matches!(c, std::path::Component::ParentDir))
                {
                    return Err(bad(format!("file {rel:?} is outside the bag folder")));
                }
                let f = path.join(rel_path);
                if !f.is_file() {
                    return Err(bad(format!("lists {rel}, which is not in the folder")));
                }
                files.push(f);
            }
            files
        } else {
            let mut files: Vec<PathBuf> = std::fs::read_dir(path)
                .map_err(|e| Ros2Error::io(path, e))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "mcap"))
                .collect();
            files.sort();
            if files.is_empty() {
                return Err(Ros2Error::BadBag {
                    path: path.to_path_buf(),
                    detail: "no metadata.yaml and no .mcap file".into(),
                });
            }
            files
        };
        Ok(Bag {
            path: path.to_path_buf(),
            name: file_name(path),
            files,
        })
    }
}

/// A channel of an MCAP file: its topic and what its messages are.
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelInfo {
    /// Topic.
    pub topic: String,
    /// Message encoding (`cdr` for ROS 2).
    pub message_encoding: String,
    /// The schema's name (the ROS type), empty without a schema.
    pub type_name: String,
    /// The schema's encoding (`ros2msg`, `ros2idl`).
    pub schema_encoding: String,
}

impl ChannelInfo {
    /// The message type, if the channel is one this importer reads: CDR messages with a
    /// `ros2msg`/`ros2idl` schema of a supported type. `Err`: what is unsupported about it, and
    /// what is supported.
    pub fn msg_type(&self) -> std::result::Result<MsgType, (String, String)> {
        if self.message_encoding != "cdr" {
            return Err((
                format!(
                    "message encoding `{}` of topic {}",
                    self.message_encoding, self.topic
                ),
                "cdr".into(),
            ));
        }
        if !SCHEMA_ENCODINGS.contains(&self.schema_encoding.as_str()) {
            return Err((
                format!(
                    "schema encoding `{}` of topic {}",
                    self.schema_encoding, self.topic
                ),
                SCHEMA_ENCODINGS.join(", "),
            ));
        }
        MsgType::from_schema_name(&self.type_name).ok_or_else(|| {
            (
                format!("message type `{}` of topic {}", self.type_name, self.topic),
                SUPPORTED_TYPES
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", "),
            )
        })
    }
}

/// One message as the stream meets it.
pub struct RawMessage<'a> {
    /// Its channel.
    pub channel: &'a Arc<ChannelInfo>,
    /// MCAP log time (ns).
    pub log_time: u64,
    /// The payload.
    pub data: &'a [u8],
    /// Bytes of the file read so far.
    pub offset: u64,
}

/// What a topic holds: its type name and message count (for the error that lists a bag's topics).
pub type Topics = BTreeMap<String, (String, u64)>;

/// The topics of `topics` as one line: `/a (sensor_msgs/msg/Image, 40 messages), ...`.
pub fn topic_list(topics: &Topics) -> String {
    if topics.is_empty() {
        return "none".into();
    }
    topics
        .iter()
        .map(|(t, (ty, n))| format!("{t} ({ty}, {n} messages)"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The largest record the reader takes (a raw 4K RGB image is 25 MB; chunks hold several).
const RECORD_LIMIT: usize = 1 << 30;

/// Streams `path`'s messages in file order to `f`, with `sha` fed every byte read. Refuses a
/// file that is not MCAP, ends inside a record or without its end magic, fails a chunk CRC or
/// holds a record that does not parse, naming the byte offset reached.
pub fn stream(
    path: &Path,
    mut sha: Option<&mut Sha256>,
    mut f: impl FnMut(RawMessage<'_>) -> Result<()>,
) -> Result<()> {
    let mut file = File::open(path).map_err(|e| Ros2Error::io(path, e))?;
    let mut head = [0u8; 16];
    let n = read_full(&mut file, &mut head).map_err(|e| Ros2Error::io(path, e))?;
    if n < mcap::MAGIC.len() || head[..mcap::MAGIC.len()] != *mcap::MAGIC {
        let detail = if head[..n].starts_with(b"SQLite format 3") {
            "a rosbag2 sqlite3 file: only the mcap storage is read; convert it with `ros2 bag convert`".to_string()
        } else if n < mcap::MAGIC.len() {
            format!("{n} bytes, shorter than the MCAP magic")
        } else {
            "bad magic bytes".to_string()
        };
        return Err(Ros2Error::NotMcap {
            path: path.to_path_buf(),
            detail,
        });
    }
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(RECORD_LIMIT),
    );
    file.seek(SeekFrom::Start(0))
        .map_err(|e| Ros2Error::io(path, e))?;
    let mut offset = 0u64;
    let mut schemas: BTreeMap<u16, (String, String)> = BTreeMap::new();
    let mut channels: BTreeMap<u16, Arc<ChannelInfo>> = BTreeMap::new();
    let corrupt = |offset: u64, detail: String| Ros2Error::Corrupt {
        path: path.to_path_buf(),
        offset,
        detail,
    };
    while let Some(event) = reader.next_event() {
        let event = event.map_err(|e| match e {
            mcap::McapError::UnsupportedCompression(c) => Ros2Error::Unsupported {
                path: path.to_path_buf(),
                what: format!("chunk compression `{c}` (at byte offset {offset})"),
                supported: "zstd, uncompressed (rosbag2's mcap defaults)".into(),
            },
            e => corrupt(offset, mcap_detail(&e)),
        })?;
        match event {
            LinearReadEvent::ReadRequest(need) => {
                let buf = reader.insert(need);
                let got = file.read(buf).map_err(|e| Ros2Error::io(path, e))?;
                if let Some(h) = sha.as_deref_mut() {
                    h.update(&buf[..got]);
                }
                offset += got as u64;
                reader.notify_read(got);
            }
            LinearReadEvent::Record { opcode, data } => {
                let record = mcap::parse_record(opcode, data)
                    .map_err(|e| corrupt(offset, mcap_detail(&e)))?;
                match record {
                    mcap::records::Record::Schema { header, .. } => {
                        schemas.insert(header.id, (header.name, header.encoding));
                    }
                    mcap::records::Record::Channel(c) => {
                        let (type_name, schema_encoding) = if c.schema_id == 0 {
                            (String::new(), String::new())
                        } else {
                            schemas.get(&c.schema_id).cloned().ok_or_else(|| {
                                corrupt(
                                    offset,
                                    format!(
                                        "channel {} ({}) names schema {}, which no record before it defines",
                                        c.id, c.topic, c.schema_id
                                    ),
                                )
                            })?
                        };
                        let info = ChannelInfo {
                            topic: c.topic,
                            message_encoding: c.message_encoding,
                            type_name,
                            schema_encoding,
                        };
                        if channels.get(&c.id).is_none_or(|old| **old != info) {
                            channels.insert(c.id, Arc::new(info));
                        }
                    }
                    mcap::records::Record::Message { header, data } => {
                        let channel = channels.get(&header.channel_id).ok_or_else(|| {
                            corrupt(
                                offset,
                                format!(
                                    "a message names channel {}, which no record before it defines",
                                    header.channel_id
                                ),
                            )
                        })?;
                        f(RawMessage {
                            channel,
                            log_time: header.log_time,
                            data: &data,
                            offset,
                        })?;
                    }
                    _ => {}
                }
            }
        }
    }
    Ok(())
}

/// Reads until `buf` is full or the file ends; the bytes read.
fn read_full(file: &mut File, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match file.read(&mut buf[n..])? {
            0 => break,
            k => n += k,
        }
    }
    Ok(n)
}

/// The mcap crate's error in words, truncation said plainly.
fn mcap_detail(e: &mcap::McapError) -> String {
    match e {
        mcap::McapError::UnexpectedEof => {
            "the file ends inside a record or before its footer and end magic (truncated)".into()
        }
        mcap::McapError::UnexpectedEoc => "a chunk ends inside a record".into(),
        other => other.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unknown_chunk_compression_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("lz4.mcap");
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .create(std::io::BufWriter::new(File::create(&path).unwrap()))
            .unwrap();
        let schema = w
            .add_schema("geometry_msgs/msg/Twist", "ros2msg", b"")
            .unwrap();
        let ch = w
            .add_channel(schema, "/cmd_vel", "cdr", &BTreeMap::new())
            .unwrap();
        let header = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 0,
            log_time: 1,
            publish_time: 1,
        };
        w.write_to_known_channel(&header, &crate::synthetic::twist(1.0, 0.0, false))
            .unwrap();
        w.finish().unwrap();
        drop(w);
        // No writer here makes lz4 chunks: name the uncompressed chunk's compression `lz4`.
        let mut bytes = std::fs::read(&path).unwrap();
        let header_len = u64::from_le_bytes(bytes[9..17].try_into().unwrap()) as usize;
        let chunk = 17 + header_len;
        assert_eq!(bytes[chunk], 0x06);
        let body = chunk + 9;
        // message_start_time, message_end_time, uncompressed_size (8 each), uncompressed_crc (4).
        let name_at = body + 28;
        assert_eq!(&bytes[name_at..name_at + 4], &[0, 0, 0, 0]);
        // Replace the empty name by "lz4" (3 more bytes) and grow the record length to match.
        bytes.splice(name_at..name_at + 4, [3u8, 0, 0, 0, b'l', b'z', b'4']);
        let len = u64::from_le_bytes(bytes[chunk + 1..chunk + 9].try_into().unwrap()) + 3;
        bytes[chunk + 1..chunk + 9].copy_from_slice(&len.to_le_bytes());
        std::fs::write(&path, &bytes).unwrap();
        let e = stream(&path, None, |_| Ok(())).unwrap_err();
        let text = e.to_string();
        assert!(
            matches!(e, Ros2Error::Unsupported { .. }) && text.contains("`lz4`"),
            "{text}"
        );
    }
}
