//! The whole FIL flow end to end, the way the paper runs it: three robots record, render, train and
//! upload; the cloud fuses labels and trains a guide; a new robot transfers from it; evaluation and a
//! report. The flow is built once per `cargo test` run (`common::flow`) and checked here artifact by
//! artifact.
//!
//! Every command runs the real binary (`CARGO_BIN_EXE_fil`) in a scratch folder with relative paths, the
//! way a user runs it, at the smallest sizes that exercise every stage (32x64 images, short drives, one
//! epoch).

use std::collections::{BTreeMap, BTreeSet};

use crate::common::flow::{flow, ROBOTS};
use crate::common::safetensors::{f16s, f32s, read_safetensors};
use crate::common::{inspect_kind, ok, read};
use serde_json::Value;

#[test]
fn flow_produces_every_artifact_of_the_paper() {
    let d = flow();

    // Episodes: the robots' logs carry no cameras, the cloud's carries all three at the asked size.
    for (sensor, style, seed) in ROBOTS {
        let ep = inspect_kind(d, &format!("robots/{sensor}.mcap"), "episode");
        assert_eq!(ep["metadata"]["world"]["style"], style, "{ep}");
        assert_eq!(ep["metadata"]["world"]["seed"].as_u64(), seed.parse().ok());
        assert_eq!(
            ep["counts"]["states"], 150,
            "15 s at 10 Hz: {}",
            ep["counts"]
        );
        assert!(
            ep["counts"].get("messages:/camera/rgb").is_none(),
            "{}",
            ep["counts"]
        );
    }
    let cloud = inspect_kind(d, "cloud/scenes.mcap", "episode");
    assert_eq!(cloud["counts"]["states"], 100, "{}", cloud["counts"]);
    for s in ["rgb", "depth", "semantic"] {
        assert_eq!(
            cloud["counts"][format!("messages:/camera/{s}")],
            100,
            "{}",
            cloud["counts"]
        );
    }
    assert_eq!(cloud["metadata"]["recording"]["camera"]["height"], 32);
    assert_eq!(cloud["metadata"]["recording"]["camera"]["width"], 64);

    // Datasets: private single-sensor labelled sets; the cloud's three-sensor set without labels, and
    // the withheld labels apart with the same rows.
    let sensors_of = |v: &Value| -> Vec<String> {
        v["metadata"]["images"]
            .as_array()
            .expect("images")
            .iter()
            .map(|i| {
                assert_eq!(
                    (i["height"].as_u64(), i["width"].as_u64()),
                    (Some(32), Some(64)),
                    "{i}"
                );
                i["sensor"].as_str().expect("sensor").to_owned()
            })
            .collect()
    };
    for (sensor, _, _) in ROBOTS {
        let ds = inspect_kind(d, &format!("robots/{sensor}.parquet"), "dataset");
        assert_eq!(sensors_of(&ds), [sensor]);
        assert_eq!(ds["metadata"]["labelled"], true);
        assert_eq!(ds["counts"]["rows"], 150);
    }
    let scenes = inspect_kind(d, "cloud/scenes.parquet", "dataset");
    assert_eq!(sensors_of(&scenes), ["rgb", "depth", "semantic"]);
    assert_eq!(scenes["metadata"]["labelled"], false);
    let truth = inspect_kind(d, "cloud/truth.parquet", "dataset");
    assert_eq!(truth["metadata"]["labelled"], true);
    assert!(
        sensors_of(&truth).is_empty(),
        "truth holds no images: {truth}"
    );
    assert_eq!(truth["counts"]["rows"], scenes["counts"]["rows"]);
    let n_scenes = scenes["counts"]["rows"].as_u64().expect("rows");
    assert_eq!(n_scenes, 100);

    // Private models and their training logs.
    for (sensor, _, _) in ROBOTS {
        let m = inspect_kind(d, &format!("models/private_{sensor}.safetensors"), "model");
        assert_eq!(m["metadata"]["role"], "private");
        assert_eq!(m["metadata"]["sensor"], sensor);
        assert_eq!(m["metadata"]["model_id"], format!("local_{sensor}"));
        assert_eq!(m["metadata"]["architecture"]["input_height"], 32);
        assert_eq!(m["metadata"]["architecture"]["input_width"], 64);
        let log = inspect_kind(
            d,
            &format!("models/private_{sensor}.log.parquet"),
            "train-log",
        );
        assert_eq!(log["metadata"]["role"], "private");
        assert!(log["counts"]["rows"].as_u64() >= Some(1), "{log}");
    }

    // Uploads: f32 is bit-exact, f16 halves the bytes and rounds each value.
    for (sensor, _, _) in ROBOTS {
        let (private, pmeta) =
            read_safetensors(&d.join(format!("models/private_{sensor}.safetensors")));
        let (upload, umeta) =
            read_safetensors(&d.join(format!("uploads/upload_{sensor}.safetensors")));
        assert_eq!(pmeta.keys().collect::<Vec<_>>(), ["fil"]);
        assert_eq!(umeta.keys().collect::<Vec<_>>(), ["fil"]);
        assert_eq!(
            private.keys().collect::<Vec<_>>(),
            upload.keys().collect::<Vec<_>>()
        );
        for (name, t) in &private {
            let u = &upload[name];
            assert_eq!(
                (t.dtype.as_str(), u.dtype.as_str()),
                ("F32", "F32"),
                "{name}"
            );
            assert_eq!(t.shape, u.shape, "{name}");
            assert!(
                t.bytes == u.bytes,
                "{sensor} upload: {name} is not bit-exact"
            );
        }
        inspect_kind(d, &format!("uploads/upload_{sensor}.safetensors"), "model");
    }
    let (full, _) = read_safetensors(&d.join("models/private_semantic.safetensors"));
    let (half, _) = read_safetensors(&d.join("uploads/upload_semantic_f16.safetensors"));
    assert_eq!(
        full.keys().collect::<Vec<_>>(),
        half.keys().collect::<Vec<_>>()
    );
    for (name, t) in &full {
        let h = &half[name];
        assert_eq!(h.dtype, "F16", "{name}");
        assert_eq!(h.shape, t.shape, "{name}");
        for (a, b) in f32s(&t.bytes).iter().zip(f16s(&h.bytes)) {
            // f16 keeps 11 significant bits; tiny values go subnormal (absolute error <= 2^-25).
            assert!(
                (a - b).abs() <= a.abs() * 1e-3 + 6e-8,
                "{name}: {a} stored as {b}"
            );
        }
    }
    let size = |p: &str| std::fs::metadata(d.join(p)).expect("size").len();
    assert!(
        size("uploads/upload_semantic_f16.safetensors") * 10
            < size("uploads/upload_semantic.safetensors") * 6,
        "f16 upload is not about half the size"
    );

    // Fusion: one prediction column per model, the label is their median, and the quality table scores
    // each source against the withheld truth.
    let fusion = inspect_kind(d, "cloud/fused.parquet", "fusion");
    assert_eq!(fusion["metadata"]["method"], "median");
    let ids = ["local_rgb", "local_semantic", "local_depth"];
    assert_eq!(fusion["metadata"]["model_ids"], serde_json::json!(ids));
    let table =
        fil_formats::read_fusion(&d.join("cloud/fused.parquet")).expect("reading fused.parquet");
    assert_eq!(table.model_ids, ids);
    assert_eq!(table.rows.len() as u64, n_scenes);
    let truth_rows = fil_formats::FrameReader::open(&d.join("cloud/truth.parquet"))
        .and_then(|r| r.read_meta())
        .expect("reading truth.parquet");
    let truth: BTreeMap<String, f64> = truth_rows
        .into_iter()
        .map(|(m, l)| (m.scene_id, l.expect("truth is labelled").steering as f64))
        .collect();
    let mut abs_err: BTreeMap<String, f64> = BTreeMap::new();
    for row in &table.rows {
        let mut p: Vec<f32> = row
            .predictions
            .iter()
            .map(|x| x.expect("every model predicts"))
            .collect();
        assert_eq!(row.n_models, 3);
        let t = *truth
            .get(&row.scene_id)
            .unwrap_or_else(|| panic!("{}: no truth", row.scene_id));
        for (id, v) in ids.iter().zip(&p) {
            *abs_err.entry(id.to_string()).or_default() += (*v as f64 - t).abs();
        }
        p.sort_by(f32::total_cmp);
        let fused = row.fused.expect("fused label");
        assert_eq!(
            fused, p[1],
            "{}: fused {fused} is not the median of {p:?}",
            row.scene_id
        );
        assert!((-1.0..=1.0).contains(&fused));
        *abs_err.entry("median".into()).or_default() += (fused as f64 - t).abs();
    }
    let quality: Value =
        serde_json::from_slice(&read(&d.join("cloud/fused.quality.json"))).expect("quality JSON");
    assert_eq!(
        quality["scenes_scored"].as_u64(),
        Some(n_scenes),
        "{quality}"
    );
    let sources = quality["sources"].as_array().expect("sources");
    for (source, kind) in ids
        .iter()
        .map(|i| (*i, "model"))
        .chain([("median", "fusion")])
    {
        let s = sources
            .iter()
            .find(|s| s["source"] == source)
            .unwrap_or_else(|| panic!("quality has no {source}: {quality}"));
        assert_eq!(s["kind"], kind);
        assert_eq!(s["scenes"].as_u64(), Some(n_scenes));
        let (mae, rmse) = (
            s["mae"].as_f64().expect("mae"),
            s["rmse"].as_f64().expect("rmse"),
        );
        assert!(mae.is_finite() && 0.0 <= mae && mae <= rmse + 1e-12, "{s}");
        let want = abs_err[source] / n_scenes as f64;
        assert!(
            (mae - want).abs() < 1e-5,
            "{source}: quality MAE {mae}, recomputed {want}"
        );
    }

    // The guide knows its teachers; transfer froze the conv layers; the baseline froze nothing.
    let guide = inspect_kind(d, "models/guide_rgb.safetensors", "model");
    assert_eq!(guide["metadata"]["role"], "guide");
    assert_eq!(guide["metadata"]["sensor"], "rgb");
    assert_eq!(
        guide["metadata"]["provenance"]["extra"]["teachers"],
        serde_json::json!(ids)
    );
    inspect_kind(d, "models/guide_rgb.log.parquet", "train-log");
    let tr = inspect_kind(d, "models/transferred_rgb.safetensors", "model");
    assert_eq!(tr["metadata"]["role"], "transferred");
    let frozen: Vec<&str> = tr["metadata"]["frozen"]
        .as_array()
        .expect("frozen")
        .iter()
        .filter_map(Value::as_str)
        .collect();
    assert!(
        !frozen.is_empty() && frozen.iter().all(|n| n.starts_with("conv")),
        "frozen {frozen:?}"
    );
    let st = inspect_kind(d, "models/standard_rgb.safetensors", "model");
    assert_eq!(st["metadata"]["role"], "standard");
    assert_eq!(st["metadata"]["frozen"], serde_json::json!([]));
    inspect_kind(d, "models/transferred_rgb.log.parquet", "train-log");
    inspect_kind(d, "models/standard_rgb.log.parquet", "train-log");

    // Evaluation: every model drove in every weather.
    let ev = inspect_kind(d, "results/table2.parquet", "eval");
    let (rows, _) =
        fil_formats::read_eval(&d.join("results/table2.parquet")).expect("reading table2.parquet");
    assert_eq!(ev["counts"]["rows"].as_u64(), Some(rows.len() as u64));
    let pairs: BTreeSet<(String, String)> = rows
        .iter()
        .map(|r| (r.model_id.clone(), r.weather.clone()))
        .collect();
    let want: BTreeSet<(String, String)> = ["standard_rgb", "transferred_rgb"]
        .iter()
        .flat_map(|m| ["clear", "fog"].map(|w| (m.to_string(), w.to_string())))
        .collect();
    assert_eq!(pairs, want);
    assert!(rows
        .iter()
        .all(|r| r.style == "neighborhood" && r.seed == 100));
    let kinds: BTreeSet<&str> = rows.iter().map(|r| r.challenge_kind.as_str()).collect();
    assert!(
        kinds.contains("turn") && kinds.contains("straight"),
        "challenge kinds {kinds:?}"
    );
    inspect_kind(d, "results/table1-town.parquet", "eval");

    // The report: both tables, the fusion quality, Fig. 11 for the transferred sensor.
    let md = String::from_utf8(read(&d.join("report/report.md"))).expect("report.md is UTF-8");
    for heading in ["## Table 1", "## Table 2", "Knowledge fusion"] {
        assert!(md.contains(heading), "report.md lacks {heading:?}:\n{md}");
    }
    assert!(
        md.contains("Transferred controller for RGB images")
            && md.contains("Cloud controller for RGB images")
    );
    let png = read(&d.join("report/fig11-rgb.png"));
    assert!(
        png.starts_with(b"\x89PNG\r\n\x1a\n"),
        "fig11-rgb.png is not a PNG"
    );

    // Several paths: one JSON line each, in order.
    let out = ok(
        d,
        &[
            "inspect",
            "--json",
            "cloud/scenes.mcap",
            "cloud/scenes.parquet",
            "models/guide_rgb.safetensors",
        ],
    );
    let kinds: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| {
            serde_json::from_str::<Value>(l).expect("JSON line")["kind"]
                .as_str()
                .unwrap_or("")
                .to_owned()
        })
        .collect();
    assert_eq!(kinds, ["episode", "dataset", "model"]);
}
