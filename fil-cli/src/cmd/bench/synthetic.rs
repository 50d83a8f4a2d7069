//! The synthetic frame datasets `fil bench fuse` and `fil bench exchange` run on: random images
//! per sensor, seeded.

use anyhow::Result;
use fil_formats::{Frame, FrameMeta, FrameWriter, ImageSpec, Sensor};
use std::collections::BTreeMap;

/// Writes a frame dataset of `scenes` random images per sensor (depth in a plausible range,
/// semantic from a few tags; labelled with random steering if `labelled`), seeded by `seed`.
pub(crate) fn synthetic_frames(
    path: &std::path::Path,
    sensors: &[Sensor],
    (h, w): (u32, u32),
    scenes: usize,
    labelled: bool,
    seed: u64,
) -> Result<()> {
    let specs: Vec<ImageSpec> = sensors.iter().map(|s| ImageSpec::new(*s, h, w)).collect();
    let mut wr = FrameWriter::create(
        path,
        specs.clone(),
        labelled,
        serde_json::json!({"bench": true}),
    )?;
    let mut x = seed | 1;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 56) as u8
    };
    for i in 0..scenes {
        let mut images = BTreeMap::new();
        for s in &specs {
            let mut bytes = vec![0u8; s.byte_len()];
            for b in bytes.iter_mut() {
                *b = next();
            }
            if s.sensor == Sensor::Depth {
                for c in bytes.chunks_mut(4) {
                    c.copy_from_slice(&(5.0f32 + f32::from(c[0]) / 4.0).to_le_bytes());
                }
            }
            if s.sensor == Sensor::Semantic {
                for b in bytes.iter_mut() {
                    *b = [1u8, 2, 3, 9, 10, 11, 14, 24][(*b % 8) as usize];
                }
            }
            images.insert(s.sensor, bytes);
        }
        let meta = FrameMeta {
            scene_id: format!("bench-{i:06}"),
            episode_index: 0,
            frame_index: i as u32,
            timestamp_ns: i as u64 * 100_000_000,
            style: "town".into(),
            world_seed: 0,
            weather: "clear".into(),
        };
        let labels = labelled.then(|| fil_formats::FrameLabels {
            steering: f32::from(next()) / 127.5 - 1.0,
            throttle: 0.5,
            speed: 8.0,
            challenge: None,
        });
        wr.push(&Frame {
            meta,
            labels,
            images,
        })?;
    }
    wr.finish()?;
    Ok(())
}
