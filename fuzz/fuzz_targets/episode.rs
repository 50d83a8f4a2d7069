//! MCAP episode logs: `read_episode`, the embedded camera frames of each sensor, and `inspect`.
#![no_main]

use fil_formats::{inspect, read_camera_frames, read_episode, Sensor};
use libfuzzer_sys::fuzz_target;

mod common;

fuzz_target!(|data: &[u8]| {
    let path = common::scratch(data, "mcap");
    let _ = read_episode(&path);
    for s in [Sensor::Rgb, Sensor::Depth, Sensor::Semantic] {
        let _ = read_camera_frames(&path, s);
    }
    let _ = inspect(&path);
});
