//! Writes one of each FIL artifact into a directory, plus `expected.json` describing what a
//! reader must find, for the interop check (`tests/interop/check_artifacts.py`).
//!
//! ```text
//! cargo run -p fil-formats --example write_samples -- DIR
//! python3 tests/interop/check_artifacts.py DIR
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use fil_formats::{
    write_eval, write_fusion, write_model, write_traffic, write_train_log, CameraFrame,
    ControlCommand, EpisodeHeader, EpisodeWriter, EvalRow, Frame, FrameLabels, FrameMeta,
    FrameWriter, FusionRow, FusionTable, ImageSpec, ModelMeta, NamedTensor, Role, Sensor,
    StoreDtype, TrafficRow, TrainLogRow, VehicleState, MODEL_FORMAT_VERSION,
};
use serde_json::json;

const H: u32 = 6;
const W: u32 = 8;
const FRAMES: u32 = 300;
const STEPS: u32 = 20;

fn image(sensor: Sensor, i: u32) -> Vec<u8> {
    let n = (H * W) as usize;
    match sensor {
        Sensor::Rgb => (0..n * 3)
            .map(|k| ((k as u32 * 5 + i * 11) % 256) as u8)
            .collect(),
        Sensor::Semantic => (0..n).map(|k| ((k as u32 + i) % 23) as u8).collect(),
        Sensor::Depth => (0..n)
            .flat_map(|k| (0.5 + 0.25 * k as f32 + i as f32).to_le_bytes())
            .collect(),
    }
}

fn write_all(dir: &Path) -> fil_formats::Result<()> {
    // Episode log.
    let header = EpisodeHeader {
        world: json!({"generator": "loop", "style": "town", "seed": 7}),
        recording: json!({"hz": 10, "cameras": ["rgb", "depth"]}),
        challenges: json!([{"id": 0, "kind": "turn"}]),
    };
    let mut ep = EpisodeWriter::create(&dir.join("episode.mcap"), &header)?;
    for i in 0..STEPS {
        let t_ns = u64::from(i) * 100_000_000;
        ep.write_state(&VehicleState {
            t_ns,
            frame_index: i,
            x: f64::from(i),
            y: 0.5,
            z: 0.0,
            yaw: 0.1 * f64::from(i),
            speed: 5.0,
            yaw_rate: 0.1,
            steer: 0.2,
            throttle: 0.5,
            brake: 0.0,
            expert_steer: 0.25,
            route_s: f64::from(i),
            lap: 0,
            lateral_offset: 0.05,
            challenge: Some("turn:0".into()),
            noise_active: false,
            collision: false,
        })?;
        ep.write_control(&ControlCommand {
            t_ns,
            steer: 0.2,
            throttle: 0.5,
            brake: 0.0,
            source: "expert".into(),
        })?;
        for sensor in [Sensor::Rgb, Sensor::Depth] {
            ep.write_camera(&CameraFrame {
                t_ns,
                sensor,
                width: W,
                height: H,
                data: image(sensor, i),
            })?;
        }
    }
    ep.finish()?;

    // Frame dataset (3 sensors, labelled, 2 row groups).
    let specs: Vec<ImageSpec> = Sensor::ALL
        .iter()
        .map(|&s| ImageSpec::new(s, H, W))
        .collect();
    let mut fw = FrameWriter::create(
        &dir.join("frames.parquet"),
        specs,
        true,
        json!({"source": "write_samples"}),
    )?;
    for i in 0..FRAMES {
        fw.push(&Frame {
            meta: FrameMeta {
                scene_id: format!("s7-e0-f{i:05}"),
                episode_index: 0,
                frame_index: i,
                timestamp_ns: u64::from(i) * 100_000_000,
                style: "town".into(),
                world_seed: 7,
                weather: "clear".into(),
            },
            labels: Some(FrameLabels {
                steering: ((i % 21) as f32 - 10.0) / 10.0,
                throttle: 0.5,
                speed: 5.0,
                challenge: (i % 2 == 0).then(|| "turn:0".into()),
            }),
            images: Sensor::ALL.iter().map(|&s| (s, image(s, i))).collect(),
        })?;
    }
    let info = fw.finish()?;

    // Model.
    let tensors = vec![
        NamedTensor {
            name: "conv1.weight".into(),
            shape: vec![2, 3, 3, 3],
            data: (0..54).map(|k| k as f32 * 0.01 - 0.2).collect(),
        },
        NamedTensor {
            name: "conv1.bias".into(),
            shape: vec![2],
            data: vec![0.1, -0.1],
        },
        NamedTensor {
            name: "fc.weight".into(),
            shape: vec![1, 8],
            data: (0..8).map(|k| k as f32 * 0.125).collect(),
        },
    ];
    let params: BTreeMap<String, Vec<usize>> = tensors
        .iter()
        .map(|t| (t.name.clone(), t.shape.clone()))
        .collect();
    let meta = ModelMeta {
        format_version: MODEL_FORMAT_VERSION,
        model_id: "private_rgb_sample".into(),
        role: Role::Private,
        sensor: Sensor::Rgb,
        input: ImageSpec::new(Sensor::Rgb, H, W),
        architecture: json!({"conv": [{"out": 2, "kernel": 3}], "fc": [1]}),
        params,
        normalisation: json!(info.stats["rgb"]),
        output: json!({"name": "steering", "range": [-1.0, 1.0]}),
        provenance: json!({"dataset_hash": info.content_hash, "seed": 1}),
        frozen: vec![],
    };
    write_model(
        &dir.join("model.safetensors"),
        &meta,
        &tensors,
        StoreDtype::F32,
    )?;

    // Tables.
    write_fusion(
        &dir.join("fusion.parquet"),
        &FusionTable {
            model_ids: vec!["a".into(), "b".into(), "c".into()],
            method: "median".into(),
            rows: (0..4)
                .map(|i| FusionRow {
                    scene_id: format!("s7-e0-f{i:05}"),
                    predictions: vec![Some(0.1), Some(0.2 * i as f32), None],
                    fused: Some(0.15),
                    spread: Some(0.1),
                    n_models: 2,
                })
                .collect(),
            extra: json!(null),
        },
    )?;
    write_eval(
        &dir.join("eval.parquet"),
        &[EvalRow {
            model_id: "private_rgb_sample".into(),
            sensor: "rgb".into(),
            role: fil_formats::Role::Private,
            style: "town".into(),
            seed: 7,
            weather: "clear".into(),
            lap: 0,
            challenge_kind: "turn".into(),
            challenge_id: 0,
            passed: true,
            failure_reason: None,
            distance_m: 31.5,
            training_world: false,
            obstacle_kind: None,
            train_rows: None,
        }],
        json!(null),
    )?;
    write_train_log(
        &dir.join("train_log.parquet"),
        &[TrainLogRow {
            epoch: 0,
            step: 10,
            samples_seen: 320,
            train_loss: 0.5,
            val_loss: 0.6,
            val_mae: 0.3,
            val_mae_obstacle: 0.4,
            val_mae_turn: 0.35,
            val_mae_straight: 0.2,
            wall_s: 1.0,
        }],
        json!(null),
    )?;
    let traffic = |activity: &str, up, down| TrafficRow {
        run: 1,
        side: "robot".into(),
        activity: activity.into(),
        exchange: "file:///srv/fleet".into(),
        robot: Some("r1".into()),
        sensor: Some("rgb".into()),
        generation: (activity == "guide").then_some(1),
        round: Some(1),
        upload_seq: (activity == "upload").then_some(1),
        requests: 3,
        bytes_up: up,
        bytes_down: down,
    };
    write_traffic(
        &dir.join("traffic.parquet"),
        &[traffic("upload", 5000, 0), traffic("guide", 0, 7000)],
        json!(null),
    )?;

    // What the interop check must find.
    let check_row = 7u32;
    let expected = json!({
        "episode": {
            "file": "episode.mcap",
            "channels": {
                "/vehicle/state": {"schema": "fil.VehicleState", "count": STEPS},
                "/vehicle/control": {"schema": "fil.ControlCommand", "count": STEPS},
                "/tf": {"schema": "foxglove.FrameTransform", "count": STEPS},
                "/camera/rgb": {"schema": "foxglove.RawImage", "count": STEPS},
                "/camera/depth": {"schema": "foxglove.RawImage", "count": STEPS},
            },
            "metadata_name": "fil.episode",
            "metadata_keys": ["challenges", "recording", "schema_version", "world"],
            "schema_version": "1",
            "world_seed": 7,
            "rgb_first_frame": {"width": W, "height": H, "encoding": "rgb8",
                                 "data": image(Sensor::Rgb, 0)},
        },
        "dataset": {
            "file": "frames.parquet",
            "rows": FRAMES,
            "content_hash": info.content_hash,
            "schema_version": 1,
            "check_row": check_row,
            "check_scene_id": format!("s7-e0-f{check_row:05}"),
            "images": {
                "rgb": {"shape": [H, W, 3], "dtype": "uint8", "values": image(Sensor::Rgb, check_row)},
                "semantic": {"shape": [H, W, 1], "dtype": "uint8",
                              "values": image(Sensor::Semantic, check_row)},
                "depth": {"shape": [H, W, 1], "dtype": "float32",
                           "values": image(Sensor::Depth, check_row).chunks_exact(4)
                               .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect::<Vec<_>>()},
            },
        },
        "model": {
            "file": "model.safetensors",
            "tensors": tensors.iter().map(|t| (t.name.clone(), json!(t.shape))).collect::<BTreeMap<_, _>>(),
            "model_id": meta.model_id,
            "format_version": MODEL_FORMAT_VERSION,
            "fc.weight": tensors[2].data,
        },
        "tables": {
            "fusion.parquet": {"kind": "fusion", "rows": 4},
            "eval.parquet": {"kind": "eval", "rows": 1},
            "train_log.parquet": {"kind": "train-log", "rows": 1},
            "traffic.parquet": {"kind": "traffic", "rows": 2},
        },
    });
    let text =
        serde_json::to_string_pretty(&expected).map_err(|e| fil_formats::FormatError::Invalid {
            path: dir.join("expected.json"),
            detail: e.to_string(),
        })?;
    fil_formats::write_bytes_atomic(&dir.join("expected.json"), text.as_bytes())
}

fn main() -> ExitCode {
    let Some(dir) = std::env::args_os().nth(1).map(PathBuf::from) else {
        eprintln!("usage: write_samples DIR");
        return ExitCode::from(2);
    };
    if let Err(e) = std::fs::create_dir_all(&dir) {
        eprintln!("{}: {e}", dir.display());
        return ExitCode::FAILURE;
    }
    match write_all(&dir) {
        Ok(()) => {
            println!("wrote samples to {}", dir.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
