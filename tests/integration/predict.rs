//! `fil predict`: every frame's steering as a table, on the shared flow's models and datasets.
//! The same predictions whatever the batch size or thread count (byte-identical tables), the
//! frames' identity and labels kept beside them, and bad inputs refused with nothing written.

use std::path::Path;

use crate::common::flow::flow;
use crate::common::{inspect_kind, ok, read, refuses, scratch};
use fil_formats::{read_predictions, FrameReader, Sensor};

fn s(p: &Path) -> String {
    p.display().to_string()
}

#[test]
fn predicts_every_frame_whatever_the_batch_and_threads() {
    let d = flow();
    let dir = scratch("predict-batches");
    let model = s(&d.join("models/private_rgb.safetensors"));
    let data = d.join("robots/rgb.parquet");
    let out = ok(
        &dir,
        &[
            "predict",
            "--model",
            &model,
            "--data",
            &s(&data),
            "-o",
            "a.parquet",
        ],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    ok(
        &dir,
        &[
            "predict",
            "--model",
            &model,
            "--data",
            &s(&data),
            "--batch",
            "7",
            "--threads",
            "1",
            "-o",
            "b.parquet",
        ],
    );
    assert_eq!(
        read(&dir.join("a.parquet")),
        read(&dir.join("b.parquet")),
        "the table depends on --batch or --threads"
    );

    let (rows, extra) = read_predictions(&dir.join("a.parquet")).unwrap();
    let reader = FrameReader::open(&data).unwrap();
    let frames = reader.read_meta().unwrap();
    assert_eq!(rows.len(), frames.len());
    assert!(rows.len() > 100, "{} frames", rows.len());
    for (r, (m, l)) in rows.iter().zip(&frames) {
        assert_eq!(
            (&r.scene_id, r.episode_index, r.frame_index, r.timestamp_ns),
            (&m.scene_id, m.episode_index, m.frame_index, m.timestamp_ns)
        );
        assert_eq!(r.expert_steering, l.as_ref().map(|l| l.steering));
        assert!((-1.0..=1.0).contains(&r.steering));
    }
    // Not a constant: the model reads the frames.
    let first = rows[0].steering;
    assert!(rows.iter().any(|r| r.steering != first));
    assert_eq!(extra["model_id"], "local_rgb");
    assert_eq!(extra["sensor"], "rgb");
    assert_eq!(
        extra["dataset_content_hash"],
        reader.info().content_hash.as_str()
    );
    // The MAE printed is the table's.
    let n = rows.len() as f64;
    let mae: f64 = rows
        .iter()
        .map(|r| f64::from((r.steering - r.expert_steering.unwrap()).abs()))
        .sum::<f64>()
        / n;
    assert!(
        stdout.contains(&format!("MAE {mae:.4}")),
        "stdout {stdout:?}, MAE {mae:.4}"
    );
    let info = inspect_kind(&dir, "a.parquet", "predictions");
    assert_eq!(info["counts"]["rows"], rows.len());
}

#[test]
fn predicts_unlabelled_frames_of_every_sensor() {
    let d = flow();
    let dir = scratch("predict-sensors");
    let data = d.join("cloud/scenes.parquet");
    let n = FrameReader::open(&data).unwrap().info().rows as usize;
    for sensor in Sensor::ALL {
        let model = s(&d.join(format!("models/private_{sensor}.safetensors")));
        let out = format!("{sensor}.parquet");
        ok(
            &dir,
            &[
                "predict",
                "--model",
                &model,
                "--data",
                &s(&data),
                "-o",
                &out,
            ],
        );
        let (rows, _) = read_predictions(&dir.join(&out)).unwrap();
        assert_eq!(rows.len(), n, "{sensor}");
        assert!(rows.iter().all(|r| r.expert_steering.is_none()), "{sensor}");
    }
}

#[test]
fn refuses_a_dataset_without_the_models_sensor_and_writes_nothing() {
    let d = flow();
    let dir = scratch("predict-refuses");
    let depth = s(&d.join("models/private_depth.safetensors"));
    let rgb_data = s(&d.join("robots/rgb.parquet"));
    refuses(
        &dir,
        &[
            "predict",
            "--model",
            &depth,
            "--data",
            &rgb_data,
            "-o",
            "p.parquet",
        ],
        &["depth"],
    );
    refuses(
        &dir,
        &[
            "predict",
            "--model",
            &rgb_data,
            "--data",
            &rgb_data,
            "-o",
            "p.parquet",
        ],
        &["rgb.parquet"],
    );
    refuses(
        &dir,
        &[
            "predict",
            "--model",
            &depth,
            "--data",
            "missing.parquet",
            "-o",
            "p.parquet",
        ],
        &["missing.parquet"],
    );
}
