//! ONNX export of fil steering policies (`fil export-onnx`): one graph that takes the raw image as
//! a frame dataset stores it and returns the policy's steering, so onnxruntime (or any ONNX
//! runtime) reproduces fil's own predictions.
//!
//! - [`proto`]: ONNX's protobuf messages (prost types generated once from the official
//!   `onnx.proto` by `scripts/gen_onnx_proto.sh`, checked in).
//! - [`builder`]: a deterministic graph builder over those messages.
//! - [`input`]: the input (`image`: rgb uint8 `[N, H, W, 3]`, depth float32 `[N, H, W]` metres,
//!   semantic uint8 `[N, H, W]` class ids) and the crop and encoding, inside the graph.
//! - [`network`]: conv layers (`Conv` + `Elu`), `Flatten` (C, H, W), fc layers (`Gemm` + `Elu`,
//!   `Tanh` last); the output `steering`, float32 `[N, 1]`.
//! - [`error`]: [`OnnxError`], naming the file.
//!
//! The model is opset [`OPSET`] (IR version [`IR_VERSION`]); its `metadata_props` state the input
//! (name, dtype, shape, encoding), the output, the source model's id, role, sensor, `model_hash`
//! and file sha256, its architecture and normalisation (canonical JSON) and the fil version
//! ([`metadata`]). The same model file gives the same bytes ([`export`] writes atomically).

pub mod builder;
pub mod error;
pub mod input;
pub mod network;
pub mod proto;

use std::path::{Path, PathBuf};

use fil_formats::{ModelMeta, Sensor};
use fil_train::Policy;
use prost::Message;

pub use error::OnnxError;
pub use input::{InputSpec, INPUT_NAME};
pub use network::OUTPUT_NAME;

use crate::builder::{value_info, Dim, Graph};
use crate::proto::onnx::{
    tensor_proto::DataType, ModelProto, OperatorSetIdProto, StringStringEntryProto,
};

/// The ONNX opset of the default domain the graph uses.
pub const OPSET: i64 = 17;
/// The ONNX IR version of opset 17 (ONNX 1.12).
pub const IR_VERSION: i64 = 8;
/// The fil version that writes the graph (`fil_version` in the metadata).
pub const FIL_VERSION: &str = env!("CARGO_PKG_VERSION");

/// What [`export`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct Summary {
    /// The source model.
    pub input: PathBuf,
    /// The ONNX file.
    pub output: PathBuf,
    /// The source model's id.
    pub model_id: String,
    /// Its sensor.
    pub sensor: Sensor,
    /// The graph's input.
    pub input_spec: InputSpec,
    /// Nodes in the graph.
    pub nodes: usize,
    /// Scalar parameters (the policy's, not the encoding's constants).
    pub parameters: u64,
    /// Bytes of the ONNX file.
    pub bytes: u64,
    /// SHA-256 (hex) of the ONNX file.
    pub sha256: String,
}

/// Writes the ONNX graph of the policy in `input` (a fil `.safetensors` model) to `output`,
/// atomically (temporary file, then rename) and deterministically. Nothing is written when the
/// model does not load or cannot be exported.
pub fn export(input: &Path, output: &Path) -> Result<Summary, OnnxError> {
    let write_err = |source| OnnxError::Write {
        path: output.to_path_buf(),
        error: Box::new(source),
    };
    fil_formats::check_writable(output).map_err(write_err)?;
    let model_err = |source: fil_train::TrainError| OnnxError::Model {
        path: input.to_path_buf(),
        error: Box::new(source),
    };
    let (policy, meta) = Policy::load(input).map_err(model_err)?;
    let sha = fil_formats::file_sha256(input).map_err(|e| model_err(e.into()))?;
    let model = build(&policy, &meta, &sha).map_err(|detail| OnnxError::Unsupported {
        path: input.to_path_buf(),
        detail,
    })?;
    let bytes = model.encode_to_vec();
    fil_formats::write_bytes_atomic(output, &bytes).map_err(write_err)?;
    Ok(Summary {
        input: input.to_path_buf(),
        output: output.to_path_buf(),
        model_id: meta.model_id.clone(),
        sensor: meta.sensor,
        input_spec: InputSpec::for_spec(policy.spec()),
        nodes: model.graph.as_ref().map_or(0, |g| g.node.len()),
        parameters: meta.num_parameters(),
        bytes: bytes.len() as u64,
        sha256: fil_formats::sha256_hex(&bytes),
    })
}

/// The ONNX model of `policy` (loaded from a file whose metadata is `meta` and whose sha256 is
/// `model_sha256`), or what cannot be exported.
pub fn build(policy: &Policy, meta: &ModelMeta, model_sha256: &str) -> Result<ModelProto, String> {
    let spec = policy.spec();
    let tensors = policy.tensors().map_err(|e| e.to_string())?;
    let mut g = Graph::new();
    let x = input::encode(&mut g, spec, policy.normaliser())?;
    network::layers(&mut g, x, spec, &tensors)?;
    let inp = InputSpec::for_spec(spec);
    let input_doc = format!(
        "{} {}: {}. The crop and encoding are inside the graph.",
        inp.dtype,
        inp.shape_text(),
        inp.encoding
    );
    let graph = g.finish(
        &meta.model_id,
        &format!(
            "fil {} policy `{}` ({}, {} family)",
            meta.role, meta.model_id, meta.sensor, spec.family
        ),
        value_info(inp.name, inp.elem, &inp.dims, &input_doc),
        value_info(
            OUTPUT_NAME,
            DataType::Float,
            &[Dim::Named("N"), Dim::Fixed(1)],
            "steering in [-1, 1] (tanh), which maps to +-0.69 rad at the front wheels",
        ),
    );
    let model_hash = fil_formats::model_hash(&tensors);
    let props = metadata(policy, meta, &inp, &model_hash, model_sha256)?;
    Ok(ModelProto {
        ir_version: Some(IR_VERSION),
        opset_import: vec![OperatorSetIdProto {
            domain: Some(String::new()),
            version: Some(OPSET),
        }],
        producer_name: Some("fil".to_string()),
        producer_version: Some(FIL_VERSION.to_string()),
        domain: Some("org.fil".to_string()),
        model_version: Some(1),
        doc_string: Some(format!(
            "Steering policy `{}` exported by fil {FIL_VERSION}: input `{}` {} {} ({}), output \
`{OUTPUT_NAME}` float32 [N, 1]. See metadata_props.",
            meta.model_id,
            inp.name,
            inp.dtype,
            inp.shape_text(),
            inp.encoding
        )),
        graph: Some(graph),
        metadata_props: props,
        ..ModelProto::default()
    })
}

/// The `metadata_props` of the graph of `policy`, in this order: `model_id`, `role`, `sensor`,
/// `model_hash` (fil's hash of the weights, as the source file stores it), `model_sha256` (of the
/// source file), `fil_version`, `input_name`, `input_dtype`, `input_shape`, `input_encoding`,
/// `input_layout`, `output_name`, `output`, `encoding` (fil's encoding name), `architecture` and
/// `normalisation` (canonical JSON, as the source file stores them).
pub fn metadata(
    policy: &Policy,
    meta: &ModelMeta,
    inp: &InputSpec,
    model_hash: &str,
    model_sha256: &str,
) -> Result<Vec<StringStringEntryProto>, String> {
    let spec = policy.spec();
    let norm = policy.normaliser();
    let canon = |v: &serde_json::Value| {
        fil_formats::json::to_canonical_string(v).map_err(|e| e.to_string())
    };
    let c = &spec.crop;
    let layout = match spec.sensor {
        Sensor::Rgb => "NHWC",
        Sensor::Depth | Sensor::Semantic => "NHW",
    };
    let encoding = format!(
        "{}; inside the graph: crop rows {}..{} and columns {}..{} of the {}x{} image, then fil's \
`{}` encoding",
        inp.encoding,
        c.top,
        c.top + c.height,
        c.left,
        c.left + c.width,
        spec.input_height,
        spec.input_width,
        norm.encoding
    );
    let pairs: Vec<(&str, String)> = vec![
        ("model_id", meta.model_id.clone()),
        ("role", meta.role.to_string()),
        ("sensor", meta.sensor.name().to_string()),
        ("model_hash", model_hash.to_string()),
        ("model_sha256", model_sha256.to_string()),
        ("fil_version", FIL_VERSION.to_string()),
        ("input_name", inp.name.to_string()),
        ("input_dtype", inp.dtype.to_string()),
        ("input_shape", inp.shape_text()),
        ("input_encoding", encoding),
        ("input_layout", layout.to_string()),
        ("output_name", OUTPUT_NAME.to_string()),
        (
            "output",
            "float32 [N, 1]: steering in [-1, 1] (tanh)".to_string(),
        ),
        ("encoding", norm.encoding.clone()),
        ("architecture", canon(&spec.to_json())?),
        ("normalisation", canon(&norm.to_json())?),
    ];
    Ok(pairs
        .into_iter()
        .map(|(k, v)| StringStringEntryProto {
            key: Some(k.to_string()),
            value: Some(v),
        })
        .collect())
}

#[cfg(test)]
mod tests;
