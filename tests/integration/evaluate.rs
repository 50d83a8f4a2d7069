//! Tests of `fil evaluate` through the real binary: which drives are on a model's training worlds.
//!
//! Every command runs `CARGO_BIN_EXE_fil` in a scratch folder with relative paths; sizes are the
//! smallest that exercise the code (32x64 images, a 30 s recording, one epoch).

use std::path::{Path, PathBuf};

use crate::common::{ok, read, record, scratch};
use std::sync::OnceLock;

/// A folder with `town.parquet` (30 s of town seed 1, RGB and semantic 32x64, labelled),
/// `rgb.safetensors` and `semantic.safetensors` (one epoch of train-local on it each), built once
/// per test process.
fn trained() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = scratch("evaluate-trained");
        record(&d, "town", "1", "30", "town.mcap");
        ok(
            &d,
            &[
                "render",
                "town.mcap",
                "--sensors",
                "rgb,semantic",
                "--size",
                "32x64",
                "-o",
                "town.parquet",
            ],
        );
        ok(
            &d,
            &[
                "train-local",
                "--data",
                "town.parquet",
                "--sensor",
                "rgb",
                "--epochs",
                "1",
                "--batch-size",
                "16",
                "-o",
                "rgb.safetensors",
            ],
        );
        ok(
            &d,
            &[
                "train-local",
                "--data",
                "town.parquet",
                "--sensor",
                "semantic",
                "--epochs",
                "1",
                "--batch-size",
                "16",
                "--seed",
                "3",
                "-o",
                "semantic.safetensors",
            ],
        );
        d.keep()
    })
}

#[test]
fn training_world_marks_the_drives_on_the_models_training_worlds() {
    let d = trained();
    let (meta, _) = fil_formats::read_model(&d.join("rgb.safetensors")).expect("model");
    assert_eq!(
        meta.provenance["worlds"],
        serde_json::json!([["town", 1]]),
        "{}",
        meta.provenance
    );
    ok(
        d,
        &[
            "evaluate",
            "--model",
            "rgb.safetensors",
            "--style",
            "town",
            "--seed",
            "1,2",
            "-o",
            "tw.parquet",
        ],
    );
    let (rows, _) = fil_formats::read_eval(&d.join("tw.parquet")).expect("results");
    for seed in [1, 2] {
        assert!(
            rows.iter().any(|r| r.seed == seed),
            "no rows for seed {seed}"
        );
    }
    for r in &rows {
        assert_eq!(r.training_world, r.seed == 1, "{r:?}");
    }
    // Seeds one after another (as a pipeline splices an array param) are the same drives.
    ok(
        d,
        &[
            "evaluate",
            "--model",
            "rgb.safetensors",
            "--style",
            "town",
            "--seed",
            "1",
            "2",
            "-o",
            "tw2.parquet",
        ],
    );
    assert_eq!(read(&d.join("tw2.parquet")), read(&d.join("tw.parquet")));
    // Another style with the same seed is not a training world.
    ok(
        d,
        &[
            "evaluate",
            "--model",
            "rgb.safetensors",
            "--style",
            "suburb",
            "--seed",
            "1",
            "-o",
            "suburb.parquet",
        ],
    );
    let (rows, _) = fil_formats::read_eval(&d.join("suburb.parquet")).expect("results");
    assert!(!rows.is_empty() && rows.iter().all(|r| !r.training_world));
}

/// Raw images of `sensor` at `h`x`w`, pseudo-random but fixed (xorshift), in the dataset layout.
fn raw_images(sensor: fil_formats::Sensor, h: u32, w: u32, count: usize) -> Vec<Vec<u8>> {
    let len = h as usize * w as usize * sensor.bytes_per_pixel();
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    (0..count)
        .map(|_| match sensor {
            fil_formats::Sensor::Depth => (0..len / 4)
                .flat_map(|_| (1.0f32 + (next() % 9000) as f32 / 100.0).to_le_bytes())
                .collect(),
            fil_formats::Sensor::Semantic => (0..len)
                .map(|_| [1u8, 2, 7, 8, 10, 14][(next() % 6) as usize])
                .collect(),
            fil_formats::Sensor::Rgb => (0..len).map(|_| (next() >> 56) as u8).collect(),
        })
        .collect()
}

#[test]
fn batch_inference_gives_each_row_the_one_frame_result_bitwise() {
    use fil_formats::Sensor;
    use fil_train::{Normaliser, Policy, PolicySpec};
    for (sensor, h, w) in [
        (Sensor::Rgb, 66, 200),
        (Sensor::Depth, 66, 200),
        (Sensor::Semantic, 66, 200),
        (Sensor::Rgb, 32, 64),
    ] {
        let spec = PolicySpec::pilotnet(sensor, h, w).expect("spec");
        let policy = Policy::new(spec, Normaliser::standard(sensor), 7).expect("policy");
        let raws = raw_images(sensor, h, w, 37);
        let one: Vec<u32> = raws
            .iter()
            .map(|r| policy.predict_one(r).expect("predict_one").to_bits())
            .collect();
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            for n in [1, 2, 3, 4, 5, 7, 8, 9, 12, 16, 17, 31, 37] {
                let batch: Vec<&[u8]> = raws[..n].iter().map(Vec::as_slice).collect();
                let got: Vec<u32> = pool
                    .install(|| policy.predict_raw(&batch))
                    .expect("predict_raw")
                    .into_iter()
                    .map(f32::to_bits)
                    .collect();
                assert_eq!(
                    got,
                    one[..n],
                    "{sensor} {h}x{w}, batch {n}, {threads} threads"
                );
            }
        }
    }
}

#[test]
fn lockstep_batches_give_the_bits_of_one_car_at_a_time() {
    let d = trained();
    let run = |out: &str, extra: &[&str]| -> Vec<u8> {
        let mut args = vec![
            "evaluate",
            "--model",
            "rgb.safetensors",
            "semantic.safetensors",
            "--style",
            "town",
            "--seed",
            "1,4",
            "--weather",
            "clear,snow",
            "-o",
            out,
        ];
        args.extend(extra);
        ok(d, &args);
        std::fs::read(d.join(out)).unwrap_or_else(|e| panic!("reading {out}: {e}"))
    };
    // One car at a time, one-frame inference: the reference.
    let one = run("one.parquet", &["--cars", "1", "--threads", "1"]);
    // All eight drives in lockstep (two batches of four a tick), on two and on three threads;
    // five and two at a time (batches change size and mix models as drives end and start).
    for (out, extra) in [
        ("all2.parquet", &["--threads", "2"][..]),
        ("all3.parquet", &["--threads", "3"][..]),
        ("five.parquet", &["--cars", "5", "--threads", "2"][..]),
        ("two1.parquet", &["--cars", "2", "--threads", "1"][..]),
    ] {
        assert!(
            run(out, extra) == one,
            "{out} differs from one car at a time"
        );
    }
    let (rows, extra) = fil_formats::read_eval(&d.join("one.parquet")).expect("results");
    assert_eq!(
        extra["totals"].as_array().map(Vec::len),
        Some(4),
        "two models x two weathers: {extra}"
    );
    // The models drove (and the comparison could tell them apart): some challenges fail, and
    // the two models' outcomes differ.
    let outcomes = |m: &str| -> Vec<bool> {
        rows.iter()
            .filter(|r| r.model_id == m)
            .map(|r| r.passed)
            .collect()
    };
    assert!(!outcomes("rgb").is_empty());
    assert_ne!(outcomes("rgb"), outcomes("semantic"));
}

#[test]
fn bench_eval_reports_batched_and_one_car_figures() {
    let d = scratch("evaluate-bench");
    let out = ok(
        &d,
        &[
            "bench",
            "eval",
            "--size",
            "32x64",
            "--cars",
            "2",
            "--threads",
            "2",
            "--repeat",
            "1",
            "--json",
        ],
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value =
        serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("bad JSON ({e}):\n{text}"));
    for k in [
        "sim_seconds_per_wall_s",
        "sim_seconds_per_wall_s_each_sensor",
        "eval_sim_s_per_wall_s",
    ] {
        assert!(v[k].as_f64().is_some_and(|x| x > 0.0), "{k}: {v}");
    }
    assert_eq!(v["cars"].as_f64(), Some(2.0), "{v}");
    // The ceilings: rendering alone, inference at the machine's FMA peak, the two in turn.
    let render = v["render_only_sim_seconds_per_wall_s"]
        .as_f64()
        .unwrap_or(0.0);
    assert!(render > 0.0, "{v}");
    if let Some(infer) = v["inference_at_fma_peak_sim_seconds_per_wall_s"].as_f64() {
        let ceiling = v["ceiling_sim_seconds_per_wall_s"].as_f64().unwrap_or(0.0);
        let want = 1.0 / (1.0 / render + 1.0 / infer);
        assert!((ceiling - want).abs() <= 1e-9 * want, "{v}");
        assert!(ceiling < render.min(infer), "{v}");
        assert!(
            v["fma_peak_gflop_per_s"].as_f64().is_some_and(|p| p > 0.0),
            "{v}"
        );
    }
}

#[test]
fn offline_errors_are_given_per_challenge_kind() {
    let d = trained();
    let out = ok(
        d,
        &[
            "evaluate",
            "--model",
            "rgb.safetensors",
            "--style",
            "town",
            "--seed",
            "2",
            "--data",
            "town.parquet",
            "-o",
            "offline.parquet",
        ],
    );
    let (_, extra) = fil_formats::read_eval(&d.join("offline.parquet")).expect("results");
    let v = &extra["offline"]["rgb"];
    // The same errors from the library: the model's predictions on the frames, grouped by the
    // kind of their `challenge` label.
    let (policy, _) = fil_train::Policy::load(&d.join("rgb.safetensors")).expect("model");
    let reader = fil_formats::FrameReader::open(&d.join("town.parquet")).expect("data");
    let preds = fil_train::predict_dataset(&policy, &reader, 64).expect("predict");
    let meta = reader.read_meta().expect("meta");
    assert_eq!(preds.len(), meta.len());
    let mut total = 0;
    for kind in ["obstacle", "turn", "straight"] {
        let errs: Vec<f64> = preds
            .iter()
            .zip(&meta)
            .filter_map(|((id, p), (m, l))| {
                assert_eq!(id, &m.scene_id);
                let l = l.as_ref().expect("labelled");
                let k = l.challenge.as_deref().and_then(|c| c.split(':').next());
                (k == Some(kind)).then(|| f64::from(p - l.steering).abs())
            })
            .collect();
        assert!(!errs.is_empty(), "no {kind} frames in 30 s of town 1");
        let e = &v["by_kind"][kind];
        assert_eq!(e["frames"].as_u64(), Some(errs.len() as u64), "{kind}: {v}");
        let mae = errs.iter().sum::<f64>() / errs.len() as f64;
        let got = e["mae"].as_f64().expect("mae");
        assert!((got - mae).abs() < 1e-12, "{kind}: {got} vs {mae}");
        total += errs.len();
    }
    assert!(total <= meta.len());
    let line = String::from_utf8_lossy(&out.stdout);
    let line = line
        .lines()
        .find(|l| l.starts_with("offline rgb:"))
        .unwrap_or_else(|| panic!("no offline line in:\n{line}"));
    for kind in ["obstacle MAE", "turn MAE", "straight MAE"] {
        assert!(line.contains(kind), "{line}");
    }
}
