//! Unit tests: the graph's structure for every sensor and family, byte-identical exports, and
//! bad inputs refused naming the file.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use fil_formats::{Role, Sensor};
use fil_train::{Normaliser, Policy, PolicySpec};
use prost::Message;

use super::*;

// The issue asks for opset 17 or newer.
const _: () = assert!(OPSET >= 17);
use crate::proto::onnx::{tensor_shape_proto::dimension::Value as DimValue, type_proto};

fn save_policy(dir: &Path, family: &str, sensor: Sensor, seed: u64) -> PathBuf {
    let spec = PolicySpec::for_family(family, sensor, 32, 64).expect("spec");
    let mut norm = Normaliser::standard(sensor);
    if sensor == Sensor::Rgb {
        norm.mean = vec![100.0, 110.0, 120.0];
        norm.std = vec![50.0, 55.0, 60.0];
    }
    let policy = Policy::new(spec, norm, seed).expect("policy");
    let path = dir.join(format!("{family}_{sensor}.safetensors"));
    let meta = policy.meta(
        &format!("test_{family}_{sensor}"),
        Role::Private,
        serde_json::json!({"seed": seed}),
    );
    policy.save(&path, meta).expect("save");
    path
}

fn read(path: &Path) -> ModelProto {
    let bytes = std::fs::read(path).expect("reading the onnx file");
    ModelProto::decode(bytes.as_slice()).expect("decoding the onnx file")
}

fn dims(v: &crate::proto::onnx::ValueInfoProto) -> (i32, Vec<String>) {
    let Some(type_proto::Value::TensorType(t)) = v.r#type.as_ref().and_then(|t| t.value.clone())
    else {
        panic!("not a tensor type: {v:?}");
    };
    let shape = t
        .shape
        .expect("a shape")
        .dim
        .into_iter()
        .map(|d| match d.value {
            Some(DimValue::DimValue(n)) => n.to_string(),
            Some(DimValue::DimParam(s)) => s,
            None => "?".into(),
        })
        .collect();
    (t.elem_type.expect("elem type"), shape)
}

#[test]
fn the_graph_is_the_encoding_then_the_chain_for_every_sensor_and_family() {
    let dir = tempfile::tempdir().expect("tempdir");
    for family in ["pilotnet", "vgg"] {
        for sensor in Sensor::ALL {
            let src = save_policy(dir.path(), family, sensor, 7);
            let out = dir.path().join(format!("{family}_{sensor}.onnx"));
            let summary = export(&src, &out).expect("export");
            let (policy, meta) = Policy::load(&src).expect("load");
            let spec = policy.spec();
            let m = read(&out);
            assert_eq!(m.ir_version, Some(IR_VERSION));
            assert_eq!(m.opset_import.len(), 1);
            assert_eq!(m.opset_import[0].version, Some(OPSET));
            let g = m.graph.as_ref().expect("a graph");
            assert_eq!(summary.nodes, g.node.len());
            assert_eq!(summary.sensor, sensor);
            assert_eq!(summary.bytes, std::fs::metadata(&out).unwrap().len());

            // The input: the raw image as the dataset stores it, batch first.
            assert_eq!(g.input.len(), 1);
            assert_eq!(g.input[0].name.as_deref(), Some(INPUT_NAME));
            let (elem, shape) = dims(&g.input[0]);
            let (expect_elem, expect_shape) = match sensor {
                Sensor::Rgb => (DataType::Uint8, vec!["N", "32", "64", "3"]),
                Sensor::Depth => (DataType::Float, vec!["N", "32", "64"]),
                Sensor::Semantic => (DataType::Uint8, vec!["N", "32", "64"]),
            };
            assert_eq!(elem, expect_elem as i32, "{sensor}");
            assert_eq!(shape, expect_shape, "{sensor}");
            assert_eq!(g.output.len(), 1);
            assert_eq!(g.output[0].name.as_deref(), Some(OUTPUT_NAME));
            assert_eq!(
                dims(&g.output[0]),
                (DataType::Float as i32, vec!["N".into(), "1".into()])
            );

            // The ops: crop, the sensor's encoding, then Conv+Elu per layer, Flatten, Gemm+Elu
            // per hidden fc layer, Gemm+Tanh.
            let ops: Vec<&str> = g
                .node
                .iter()
                .map(|n| n.op_type.as_deref().unwrap())
                .collect();
            let encoding: Vec<&str> = match sensor {
                Sensor::Rgb => vec!["Slice", "Cast", "Sub", "Mul", "Transpose"],
                Sensor::Depth => vec![
                    "Slice",
                    "GreaterOrEqual",
                    "Less",
                    "And",
                    "Where",
                    "Mul",
                    "Add",
                    "Mul",
                    "Tanh",
                    "Where",
                    "Unsqueeze",
                ],
                Sensor::Semantic => vec!["Slice", "Unsqueeze", "Cast", "Equal", "Cast"],
            };
            let mut expect = encoding.clone();
            for _ in &spec.conv {
                expect.extend(["Conv", "Elu"]);
            }
            expect.push("Flatten");
            for _ in 1..spec.fc.len() {
                expect.extend(["Gemm", "Elu"]);
            }
            expect.extend(["Gemm", "Tanh"]);
            assert_eq!(ops, expect, "{family} {sensor}");
            assert_eq!(g.node.last().unwrap().output, vec![OUTPUT_NAME.to_string()]);

            // Every node reads only the input, initializers and earlier nodes' outputs, and
            // every name is defined once.
            let mut defined: BTreeSet<String> = BTreeSet::from([INPUT_NAME.to_string()]);
            for t in &g.initializer {
                assert!(
                    defined.insert(t.name.clone().unwrap()),
                    "{:?} twice",
                    t.name
                );
            }
            for n in &g.node {
                for i in &n.input {
                    assert!(defined.contains(i), "{:?} reads undefined {i}", n.name);
                }
                for o in &n.output {
                    assert!(defined.insert(o.clone()), "{o} defined twice");
                }
            }

            // Every parameter is an initializer of its declared shape and its exact values.
            let tensors = policy.tensors().unwrap();
            for t in &tensors {
                let init = g
                    .initializer
                    .iter()
                    .find(|i| i.name.as_deref() == Some(t.name.as_str()))
                    .unwrap_or_else(|| panic!("no initializer {}", t.name));
                let shape: Vec<usize> = init.dims.iter().map(|&d| d as usize).collect();
                assert_eq!(shape, t.shape, "{}", t.name);
                let raw = init.raw_data.as_ref().unwrap();
                let values: Vec<f32> = raw
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect();
                assert_eq!(values, t.data, "{}", t.name);
            }
            let params: u64 = tensors.iter().map(|t| t.data.len() as u64).sum();
            assert_eq!(summary.parameters, params);

            // The metadata names the source model and documents the input.
            let props: Vec<(&str, &str)> = m
                .metadata_props
                .iter()
                .map(|p| (p.key.as_deref().unwrap(), p.value.as_deref().unwrap()))
                .collect();
            let get = |k: &str| {
                props
                    .iter()
                    .find(|(key, _)| *key == k)
                    .map(|(_, v)| *v)
                    .unwrap_or_else(|| panic!("no metadata {k}"))
            };
            assert_eq!(get("model_id"), meta.model_id);
            assert_eq!(get("sensor"), sensor.name());
            assert_eq!(get("model_hash"), fil_formats::model_hash(&tensors));
            assert_eq!(get("model_sha256"), fil_formats::file_sha256(&src).unwrap());
            assert_eq!(get("fil_version"), FIL_VERSION);
            assert_eq!(get("input_name"), INPUT_NAME);
            assert_eq!(get("input_shape"), format!("[{}]", expect_shape.join(", ")));
            assert!(get("input_encoding").contains(&policy.normaliser().encoding));
            let arch: serde_json::Value = serde_json::from_str(get("architecture")).unwrap();
            assert_eq!(PolicySpec::from_json(&arch).unwrap(), *spec);
            let keys: BTreeSet<&str> = props.iter().map(|(k, _)| *k).collect();
            assert_eq!(keys.len(), props.len(), "a metadata key twice");
        }
    }
}

#[test]
fn the_same_model_gives_the_same_bytes() {
    let dir = tempfile::tempdir().expect("tempdir");
    for sensor in Sensor::ALL {
        let src = save_policy(dir.path(), "pilotnet", sensor, 3);
        let (a, b) = (dir.path().join("a.onnx"), dir.path().join("b.onnx"));
        let sa = export(&src, &a).expect("export a");
        let sb = export(&src, &b).expect("export b");
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        assert_eq!(sa.sha256, sb.sha256);
        // Over an existing file too, leaving no temporary behind.
        export(&src, &a).expect("export over a");
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        let mut names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".onnx") || n.contains(".tmp-"))
            .collect();
        names.sort();
        assert_eq!(names, ["a.onnx", "b.onnx"]);
    }
    // A different policy, different bytes.
    let other = save_policy(dir.path(), "vgg", Sensor::Rgb, 4);
    let c = dir.path().join("c.onnx");
    export(&other, &c).expect("export c");
    assert_ne!(
        std::fs::read(&c).unwrap(),
        std::fs::read(dir.path().join("a.onnx")).unwrap()
    );
}

#[test]
fn a_bad_model_is_refused_naming_the_file_and_nothing_is_written() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("out.onnx");
    let garbage = dir.path().join("garbage.safetensors");
    std::fs::write(&garbage, b"not a safetensors file at all").unwrap();
    let missing = dir.path().join("missing.safetensors");
    let good = save_policy(dir.path(), "pilotnet", Sensor::Depth, 1);
    let mut truncated = std::fs::read(&good).unwrap();
    truncated.truncate(truncated.len() / 2);
    let cut = dir.path().join("cut.safetensors");
    std::fs::write(&cut, truncated).unwrap();
    for bad in [&garbage, &missing, &cut] {
        let err = export(bad, &out).expect_err("a bad model exported");
        assert!(matches!(err, OnnxError::Model { .. }), "{err:?}");
        let text = err.to_string();
        assert!(text.contains(&bad.display().to_string()), "{text}");
        assert!(!out.exists(), "{} left an output", bad.display());
    }
    // An output whose folder does not exist: named, and the model is never read.
    let nowhere = dir.path().join("no-such-folder").join("m.onnx");
    let err = export(&good, &nowhere).expect_err("wrote into a missing folder");
    assert!(matches!(err, OnnxError::Write { .. }), "{err:?}");
    assert!(err.to_string().contains("no-such-folder"), "{err}");
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .filter(|n| n.to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}
