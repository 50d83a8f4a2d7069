//! The one adapter between the simulator's types and the datasets': a rendered frame gives each
//! sensor's image in the dataset's bytes (the sensor itself is one type, `fil_sensor::Sensor`).

use fil_formats::Sensor;

/// Takes the raw bytes of `sensor` out of a rendered frame, in the dataset's byte layout
/// (rgb8 HxWx3, depth f32 little-endian HxW, semantic u8 HxW); `None` if it was not rendered.
pub fn frame_bytes(frame: &fil_sim::SensorFrame, sensor: Sensor) -> Option<Vec<u8>> {
    match sensor {
        Sensor::Rgb => frame.rgb.clone(),
        Sensor::Semantic => frame.semantic.clone(),
        Sensor::Depth => frame.depth_le_bytes(),
    }
}
