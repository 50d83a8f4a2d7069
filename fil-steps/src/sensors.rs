//! The one adapter between the simulator's types and the datasets': a dataset sensor is a
//! simulator modality, and a rendered frame gives each sensor's image in the dataset's bytes.

use fil_formats::Sensor;

/// Maps a dataset sensor onto the simulator's modality.
pub fn modality(s: Sensor) -> fil_sim::Modality {
    match s {
        Sensor::Rgb => fil_sim::Modality::Rgb,
        Sensor::Depth => fil_sim::Modality::Depth,
        Sensor::Semantic => fil_sim::Modality::Semantic,
    }
}

/// Takes the raw bytes of `sensor` out of a rendered frame, in the dataset's byte layout
/// (rgb8 HxWx3, depth f32 little-endian HxW, semantic u8 HxW); `None` if it was not rendered.
pub fn frame_bytes(frame: &fil_sim::SensorFrame, sensor: Sensor) -> Option<Vec<u8>> {
    match sensor {
        Sensor::Rgb => frame.rgb.clone(),
        Sensor::Semantic => frame.semantic.clone(),
        Sensor::Depth => frame
            .depth
            .as_ref()
            .map(|d| d.iter().flat_map(|v| v.to_le_bytes()).collect()),
    }
}
