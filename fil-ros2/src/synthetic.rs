//! Small rosbag2-style MCAP files written in Rust, for the unit tests and the throughput example
//! (`examples/bench_import.rs`): CDR payloads of the message structs in either byte order, on
//! channels with `ros2msg` schemas, through the `mcap` crate's writer. The end-to-end tests use
//! bags from third-party Python writers instead (`tests/interop/write_ros2_bags.py`).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use byteorder::{BigEndian, LittleEndian};
use serde::Serialize;

use crate::msgs::{
    AckermannDrive, AckermannDriveStamped, CompressedImage, Header, Image, Time, Twist, Vector3,
};

/// A CDR payload: the encapsulation header (`00 00` big-endian, `00 01` little-endian, two zero
/// option bytes), then `cdr_encoding`'s serialisation of `v`.
pub fn cdr<T: Serialize>(v: &T, big_endian: bool) -> Vec<u8> {
    let mut out = if big_endian {
        vec![0, 0, 0, 0]
    } else {
        vec![0, 1, 0, 0]
    };
    let body = if big_endian {
        cdr_encoding::to_vec::<T, BigEndian>(v)
    } else {
        cdr_encoding::to_vec::<T, LittleEndian>(v)
    }
    .expect("the message structs serialise");
    out.extend(body);
    out
}

/// A header stamped `t_ns`.
pub fn header(t_ns: u64) -> Header {
    Header {
        stamp: Time {
            sec: (t_ns / 1_000_000_000) as i32,
            nanosec: (t_ns % 1_000_000_000) as u32,
        },
        frame_id: "camera".into(),
    }
}

/// A `sensor_msgs/msg/Image` payload (packed rows).
pub fn image(t_ns: u64, h: u32, w: u32, encoding: &str, data: &[u8], big_endian: bool) -> Vec<u8> {
    let step = (data.len() as u32).checked_div(h).unwrap_or(0);
    cdr(
        &Image {
            header: header(t_ns),
            height: h,
            width: w,
            encoding: encoding.into(),
            is_bigendian: u8::from(big_endian),
            step,
            data,
        },
        big_endian,
    )
}

/// A `sensor_msgs/msg/CompressedImage` payload.
pub fn compressed(t_ns: u64, format: &str, data: &[u8]) -> Vec<u8> {
    cdr(
        &CompressedImage {
            header: header(t_ns),
            format: format.into(),
            data,
        },
        false,
    )
}

/// A `geometry_msgs/msg/Twist` payload.
pub fn twist(v: f64, w: f64, big_endian: bool) -> Vec<u8> {
    cdr(
        &Twist {
            linear: Vector3 {
                x: v,
                y: 0.0,
                z: 0.0,
            },
            angular: Vector3 {
                x: 0.0,
                y: 0.0,
                z: w,
            },
        },
        big_endian,
    )
}

/// An `ackermann_msgs/msg/AckermannDriveStamped` payload.
pub fn ackermann(t_ns: u64, steering_angle: f32, speed: f32, big_endian: bool) -> Vec<u8> {
    cdr(
        &AckermannDriveStamped {
            header: header(t_ns),
            drive: AckermannDrive {
                steering_angle,
                speed,
                ..AckermannDrive::default()
            },
        },
        big_endian,
    )
}

/// One channel of [`write_bag`]: topic, type name, `(log time, payload)` messages.
pub type Channel<'a> = (&'a str, &'a str, Vec<(u64, Vec<u8>)>);

/// Writes an MCAP file of `(topic, type, [(log time, payload)])` channels, messages in log-time
/// order, zstd chunks. Panics on I/O errors (tests and examples only).
pub fn write_bag(path: &Path, channels: &[Channel<'_>]) {
    let file = BufWriter::new(File::create(path).expect("create bag"));
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .profile("ros2")
        .create(file)
        .expect("mcap writer");
    let mut ids = Vec::new();
    for (topic, ty, _) in channels {
        let schema = w
            .add_schema(ty, "ros2msg", b"# definition not needed by fil")
            .expect("schema");
        ids.push(
            w.add_channel(schema, topic, "cdr", &BTreeMap::new())
                .expect("channel"),
        );
    }
    let mut all: Vec<(u64, usize, usize)> = Vec::new();
    for (c, (_, _, msgs)) in channels.iter().enumerate() {
        for (k, (t, _)) in msgs.iter().enumerate() {
            all.push((*t, c, k));
        }
    }
    all.sort();
    for (seq, (t, c, k)) in all.into_iter().enumerate() {
        let header = mcap::records::MessageHeader {
            channel_id: ids[c],
            sequence: seq as u32,
            log_time: t,
            publish_time: t,
        };
        w.write_to_known_channel(&header, &channels[c].2[k].1)
            .expect("message");
    }
    w.finish().expect("finish bag");
}
