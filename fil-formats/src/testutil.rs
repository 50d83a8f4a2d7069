//! Test helpers: unique scratch directories removed on drop.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// A fresh, empty directory under the system temp dir, deleted with its contents on drop.
pub struct TestDir(PathBuf);

impl TestDir {
    /// Creates `fil-formats-<tag>-<pid>-<n>`.
    pub fn new(tag: &str) -> Self {
        let n = COUNTER.fetch_add(1, Ordering::SeqCst);
        let p = std::env::temp_dir().join(format!("fil-formats-{tag}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TestDir(p)
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.0
    }

    /// Names of the entries in the directory, sorted.
    pub fn entries(&self) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(&self.0)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }
}

impl Drop for TestDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

use std::collections::BTreeMap;

use serde_json::json;

use crate::episode::{EpisodeHeader, VehicleState};
use crate::frames::{Frame, FrameLabels, FrameMeta, ImageSpec};
use crate::model::{ModelMeta, NamedTensor, Role, MODEL_FORMAT_VERSION};
use crate::sensor::Sensor;

/// A small episode header.
pub fn header() -> EpisodeHeader {
    EpisodeHeader {
        world: json!({"generator": "loop", "style": "town", "seed": 7, "layout": {"lanes": 2}}),
        recording: json!({"hz": 10, "cameras": ["rgb", "depth"]}),
        challenges: json!([{"id": 0, "kind": "turn"}, {"id": 1, "kind": "obstacle"}]),
    }
}

/// A vehicle state whose fields depend on `i`.
pub fn state(i: u32) -> VehicleState {
    let f = i as f32;
    VehicleState {
        t_ns: u64::from(i) * 100_000_000,
        frame_index: i,
        x: 1.5 * f64::from(i),
        y: -0.25 * f64::from(i),
        z: 0.0,
        yaw: 0.01 * f64::from(i),
        speed: 3.0 + 0.1 * f,
        yaw_rate: 0.02,
        steer: (0.05 * f).min(1.0),
        throttle: 0.5,
        brake: 0.0,
        expert_steer: (0.04 * f).min(1.0),
        route_s: 1.5 * f64::from(i),
        lap: i / 5,
        lateral_offset: 0.1,
        challenge: i.is_multiple_of(3).then(|| format!("turn:{}", i / 3)),
        noise_active: i.is_multiple_of(2),
        collision: false,
    }
}

/// Deterministic image bytes for `spec`, varied by `seed`.
pub fn image(spec: &ImageSpec, seed: u32) -> Vec<u8> {
    let n = spec.height as usize * spec.width as usize;
    match spec.sensor {
        Sensor::Rgb => (0..n * 3)
            .map(|k| ((k as u32 * 7 + seed * 13) % 256) as u8)
            .collect(),
        Sensor::Semantic => (0..n).map(|k| ((k as u32 + seed) % 23) as u8).collect(),
        Sensor::Depth => (0..n)
            .flat_map(|k| {
                let v = if k % 5 == 4 {
                    f32::INFINITY
                } else {
                    0.5 + (k as f32) * 0.25 + seed as f32
                };
                v.to_le_bytes()
            })
            .collect(),
    }
}

/// Row `i` of a dataset with `specs`, labelled or not.
pub fn frame(i: u32, specs: &[ImageSpec], labelled: bool) -> Frame {
    Frame {
        meta: FrameMeta {
            scene_id: format!("s7-e{}-f{:05}", i / 100, i),
            episode_index: i / 100,
            frame_index: i % 100,
            timestamp_ns: u64::from(i) * 100_000_000,
            style: "town".into(),
            world_seed: 7,
            weather: if i.is_multiple_of(2) {
                "clear".into()
            } else {
                "rain".into()
            },
        },
        labels: labelled.then(|| FrameLabels {
            steering: ((i % 21) as f32 - 10.0) / 10.0,
            throttle: 0.5,
            speed: 3.0 + (i % 7) as f32,
            challenge: i.is_multiple_of(4).then(|| format!("turn:{}", i / 4)),
        }),
        images: specs.iter().map(|s| (s.sensor, image(s, i))).collect(),
    }
}

/// A two-layer model's metadata and tensors.
pub fn model() -> (ModelMeta, Vec<NamedTensor>) {
    let tensors = vec![
        NamedTensor {
            name: "fc.weight".into(),
            shape: vec![2, 3],
            data: vec![0.5, -1.0, 2.0, 0.25, 1.5, -0.125],
        },
        NamedTensor {
            name: "conv1.weight".into(),
            shape: vec![1, 1, 2, 2],
            data: vec![1.0, 2.0, -3.0, 4.0],
        },
        NamedTensor {
            name: "fc.bias".into(),
            shape: vec![2],
            data: vec![0.0, -0.5],
        },
    ];
    let params: BTreeMap<String, Vec<usize>> = tensors
        .iter()
        .map(|t| (t.name.clone(), t.shape.clone()))
        .collect();
    let meta = ModelMeta {
        format_version: MODEL_FORMAT_VERSION,
        model_id: "private_rgb_r0".into(),
        role: Role::Private,
        sensor: Sensor::Rgb,
        input: ImageSpec::new(Sensor::Rgb, 4, 6),
        architecture: json!({"conv": [{"out": 1, "k": 2}], "fc": [2], "z_last": true, "a_first": 1}),
        params,
        normalisation: json!({"mean": [127.5, 127.5, 127.5], "std": [64.0, 64.0, 64.0]}),
        output: json!({"name": "steering", "range": [-1.0, 1.0], "rad_per_unit": 0.69}),
        provenance: json!({"dataset_hash": "ab12", "seed": 3, "steps": 100}),
        frozen: vec!["conv1.weight".into()],
    };
    (meta, tensors)
}
