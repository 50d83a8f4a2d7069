//! `fil export-onnx`: a policy as an ONNX graph (`fil_onnx::export`) that takes the raw image as
//! the dataset stores it (crop and encoding inside the graph) and returns the steering.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

/// Arguments of `fil export-onnx`.
#[derive(Args, Debug)]
pub struct ExportOnnxArgs {
    /// The policy (.safetensors: a private, guide, transferred or standard model, or an upload).
    pub model: PathBuf,
    /// Seed (accepted for uniformity; export is deterministic without randomness).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output ONNX model (.onnx, opset 17): input `image`, the raw image as the dataset stores it
    /// (rgb uint8 [N, H, W, 3]; depth float32 [N, H, W] metres; semantic uint8 [N, H, W] class
    /// ids), output `steering` float32 [N, 1]; the metadata_props say the rest.
    #[arg(short, long)]
    pub output: PathBuf,
}

/// Runs `fil export-onnx`.
pub fn run(a: &ExportOnnxArgs) -> Result<()> {
    let s = fil_onnx::export(&a.model, &a.output)?;
    fil_steps::progress::print(format!(
        "{}: ONNX opset {} of {} ({}), input `{}` {} {}, output `{}` float32 [N, 1], {} nodes, \
{} parameters, {} bytes, sha256 {}",
        s.output.display(),
        fil_onnx::OPSET,
        s.model_id,
        s.sensor,
        s.input_spec.name,
        s.input_spec.dtype,
        s.input_spec.shape_text(),
        fil_onnx::OUTPUT_NAME,
        s.nodes,
        s.parameters,
        s.bytes,
        s.sha256
    ));
    Ok(())
}
