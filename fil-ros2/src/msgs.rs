//! The ROS 2 messages an import reads, as serde structs decoded from CDR by `cdr-encoding`, and the
//! message types they are known by.
//!
//! A rosbag2 MCAP channel has message encoding `cdr` and a schema whose encoding is `ros2msg` or
//! `ros2idl`; only the schema's *name* is needed here (`sensor_msgs/msg/Image`, ...): the layouts are
//! the fixed ones below. A payload starts with the 4-byte CDR encapsulation header (`00 00`: plain
//! CDR big-endian, `00 01`: little-endian, then two option bytes); the body after it is decoded by
//! `cdr_encoding` in that byte order, with alignment counted from the body's start as CDR says.

use byteorder::{BigEndian, LittleEndian};
use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch (0 for negative times).
    pub fn ns(&self) -> u64 {
        if self.sec < 0 {
            return 0;
        }
        self.sec as u64 * 1_000_000_000 + u64::from(self.nanosec)
    }
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Acquisition time.
    pub stamp: Time,
    /// Coordinate frame.
    pub frame_id: String,
}

/// Any stamped message read only as far as its header (the header comes first in every stamped
/// type).
#[derive(Debug, Deserialize)]
pub struct HeaderOnly {
    /// The header.
    pub header: Header,
}

/// `sensor_msgs/msg/Image`; `data` borrowed from the payload.
#[derive(Debug, Serialize, Deserialize)]
pub struct Image<'a> {
    /// Header.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`rgb8`, `16UC1`, ...).
    pub encoding: String,
    /// Whether multi-byte pixels are big-endian.
    pub is_bigendian: u8,
    /// Bytes per row.
    pub step: u32,
    /// Pixels.
    #[serde(borrow)]
    pub data: &'a [u8],
}

/// `sensor_msgs/msg/CompressedImage`; `data` borrowed from the payload.
#[derive(Debug, Serialize, Deserialize)]
pub struct CompressedImage<'a> {
    /// Header.
    pub header: Header,
    /// `jpeg`, `png`, or image_transport's `"<enc>; jpeg compressed <enc>"`.
    pub format: String,
    /// The compressed file.
    #[serde(borrow)]
    pub data: &'a [u8],
}

/// `ackermann_msgs/msg/AckermannDrive`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AckermannDrive {
    /// Front-wheel angle, rad, positive to the left.
    pub steering_angle: f32,
    /// rad/s.
    pub steering_angle_velocity: f32,
    /// m/s, negative in reverse.
    pub speed: f32,
    /// m/s^2.
    pub acceleration: f32,
    /// m/s^3.
    pub jerk: f32,
}

/// `ackermann_msgs/msg/AckermannDriveStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AckermannDriveStamped {
    /// Header.
    pub header: Header,
    /// The command.
    pub drive: AckermannDrive,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/Twist`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// m/s; x forward.
    pub linear: Vector3,
    /// rad/s; z counter-clockwise (to the left).
    pub angular: Vector3,
}

/// `geometry_msgs/msg/TwistStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistStamped {
    /// Header.
    pub header: Header,
    /// The velocity.
    pub twist: Twist,
}

/// The message types an import reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum MsgType {
    /// `sensor_msgs/msg/Image`.
    Image,
    /// `sensor_msgs/msg/CompressedImage`.
    CompressedImage,
    /// `ackermann_msgs/msg/AckermannDriveStamped`.
    AckermannDriveStamped,
    /// `ackermann_msgs/msg/AckermannDrive`.
    AckermannDrive,
    /// `geometry_msgs/msg/TwistStamped`.
    TwistStamped,
    /// `geometry_msgs/msg/Twist`.
    Twist,
}

/// The supported types, as their names.
pub const SUPPORTED_TYPES: [(&str, MsgType); 6] = [
    ("sensor_msgs/msg/Image", MsgType::Image),
    ("sensor_msgs/msg/CompressedImage", MsgType::CompressedImage),
    (
        "ackermann_msgs/msg/AckermannDriveStamped",
        MsgType::AckermannDriveStamped,
    ),
    ("ackermann_msgs/msg/AckermannDrive", MsgType::AckermannDrive),
    ("geometry_msgs/msg/TwistStamped", MsgType::TwistStamped),
    ("geometry_msgs/msg/Twist", MsgType::Twist),
];

/// The schema encodings whose names are read (`ros2msg`: .msg text, `ros2idl`: IDL text).
pub const SCHEMA_ENCODINGS: [&str; 2] = ["ros2msg", "ros2idl"];

impl MsgType {
    /// The canonical type name, `pkg/msg/Type`.
    pub fn name(self) -> &'static str {
        SUPPORTED_TYPES
            .iter()
            .find(|(_, t)| *t == self)
            .map(|(n, _)| *n)
            .unwrap_or("?")
    }

    /// The type a schema name denotes: `pkg/msg/Type`, also written `pkg::msg::Type` (IDL) or
    /// `pkg/Type`; `None` for any other type.
    pub fn from_schema_name(name: &str) -> Option<MsgType> {
        let canon = canonical_type_name(name);
        SUPPORTED_TYPES
            .iter()
            .find(|(n, _)| *n == canon)
            .map(|(_, t)| *t)
    }

    /// Whether the type is an image (`Image` or `CompressedImage`).
    pub fn is_image(self) -> bool {
        matches!(self, MsgType::Image | MsgType::CompressedImage)
    }

    /// Whether the type is a drive command (Ackermann or Twist, stamped or not).
    pub fn is_command(self) -> bool {
        !self.is_image()
    }

    /// Whether the type starts with a `std_msgs/Header`.
    pub fn has_header(self) -> bool {
        !matches!(self, MsgType::AckermannDrive | MsgType::Twist)
    }
}

/// `pkg/msg/Type` from `pkg::msg::Type`, `pkg/Type` or `pkg/msg/Type`.
pub fn canonical_type_name(name: &str) -> String {
    let n = name.trim().replace("::", "/");
    let parts: Vec<&str> = n.split('/').filter(|p| !p.is_empty()).collect();
    match parts.as_slice() {
        [pkg, ty] => format!("{pkg}/msg/{ty}"),
        _ => parts.join("/"),
    }
}

/// The names of the CDR encapsulation kinds (the header's second byte), for messages.
fn encapsulation_name(kind: u8) -> &'static str {
    match kind {
        0x00 => "CDR_BE",
        0x01 => "CDR_LE",
        0x02 => "PL_CDR_BE",
        0x03 => "PL_CDR_LE",
        0x06 => "CDR2_BE",
        0x07 => "CDR2_LE",
        0x08 => "D_CDR2_BE",
        0x09 => "D_CDR2_LE",
        0x0a => "PL_CDR2_BE",
        0x0b => "PL_CDR2_LE",
        _ => "unknown",
    }
}

/// Whether a payload is big-endian CDR (its encapsulation header says `00 00`).
pub fn is_big_endian(payload: &[u8]) -> bool {
    payload.len() >= 2 && payload[0] == 0 && payload[1] == 0
}

/// Decodes a CDR payload (encapsulation header + body) into `T`. `Err`: why not, in words.
pub fn decode<'a, T: Deserialize<'a>>(payload: &'a [u8]) -> Result<T, String> {
    if payload.len() < 4 {
        return Err(format!(
            "{} bytes: shorter than the 4-byte CDR encapsulation header",
            payload.len()
        ));
    }
    let body = &payload[4..];
    let decoded = match (payload[0], payload[1]) {
        (0, 0) => cdr_encoding::from_bytes::<T, BigEndian>(body),
        (0, 1) => cdr_encoding::from_bytes::<T, LittleEndian>(body),
        (a, b) => {
            return Err(format!(
                "CDR encapsulation {a:02x} {b:02x} ({}) is not supported (ROS 2 messages are plain CDR: 00 00 big-endian or 00 01 little-endian)",
                encapsulation_name(b)
            ))
        }
    };
    decoded
        .map(|(v, _)| v)
        .map_err(|e| format!("bad CDR ({} bytes): {e}", payload.len()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::cdr as encode;

    #[test]
    fn names_in_every_spelling() {
        assert_eq!(
            MsgType::from_schema_name("sensor_msgs/msg/Image"),
            Some(MsgType::Image)
        );
        assert_eq!(
            MsgType::from_schema_name("sensor_msgs::msg::CompressedImage"),
            Some(MsgType::CompressedImage)
        );
        assert_eq!(
            MsgType::from_schema_name("geometry_msgs/Twist"),
            Some(MsgType::Twist)
        );
        assert_eq!(MsgType::from_schema_name("tf2_msgs/msg/TFMessage"), None);
        for (n, t) in SUPPORTED_TYPES {
            assert_eq!(t.name(), n);
        }
    }

    #[test]
    fn both_byte_orders_decode_the_same_message() {
        let m = TwistStamped {
            header: Header {
                stamp: Time {
                    sec: 12,
                    nanosec: 345,
                },
                frame_id: "base_link".into(),
            },
            twist: Twist {
                linear: Vector3 {
                    x: 2.5,
                    y: 0.0,
                    z: 0.0,
                },
                angular: Vector3 {
                    x: 0.0,
                    y: 0.0,
                    z: -0.3,
                },
            },
        };
        let le = encode(&m, false);
        let be = encode(&m, true);
        assert_ne!(le, be);
        assert!(is_big_endian(&be) && !is_big_endian(&le));
        assert_eq!(decode::<TwistStamped>(&le).unwrap(), m);
        assert_eq!(decode::<TwistStamped>(&be).unwrap(), m);
        // Alignment is counted from the body: the f64s after a 9-byte frame_id sit at 8-byte
        // offsets of the body, not of the payload.
        assert_eq!(decode::<HeaderOnly>(&be).unwrap().header, m.header);
    }

    #[test]
    fn an_image_borrows_its_pixels() {
        let pixels: Vec<u8> = (0..24).collect();
        let img = Image {
            header: Header::default(),
            height: 2,
            width: 4,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 12,
            data: &pixels,
        };
        let bytes = encode(&img, false);
        let back: Image<'_> = decode(&bytes).unwrap();
        assert_eq!(back.data, &pixels[..]);
        assert_eq!((back.height, back.width, back.step), (2, 4, 12));
        assert_eq!(back.encoding, "rgb8");
    }

    #[test]
    fn damaged_payloads_are_refused_in_words() {
        let m = AckermannDriveStamped::default();
        let mut bytes = encode(&m, false);
        assert!(decode::<AckermannDriveStamped>(&bytes[..3])
            .unwrap_err()
            .contains("encapsulation header"));
        assert!(decode::<AckermannDriveStamped>(&bytes[..10])
            .unwrap_err()
            .contains("bad CDR"));
        bytes[1] = 0x07;
        assert!(decode::<AckermannDriveStamped>(&bytes)
            .unwrap_err()
            .contains("CDR2_LE"));
        // A sequence length far past the payload is refused, not allocated.
        let img = Image {
            header: Header::default(),
            height: 1,
            width: 1,
            encoding: "mono8".into(),
            is_bigendian: 0,
            step: 1,
            data: &[7],
        };
        let mut bytes = encode(&img, false);
        let n = bytes.len();
        bytes[n - 5..n - 1].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode::<Image<'_>>(&bytes).is_err());
    }
}
