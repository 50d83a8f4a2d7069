//! The network: fil's plain chain (see `fil_train::spec`) as ONNX operators. Each conv layer is a
//! `Conv` (square kernel, stride and zero padding on both axes, bias) and an `Elu` (alpha 1);
//! `Flatten` keeps the C, H, W order fil flattens in; each fc layer is a `Gemm` with the PyTorch
//! `Linear` weight `[out, in]` (`transB = 1`), then `Elu`, and `Tanh` after the last.

use std::collections::BTreeMap;

use fil_formats::NamedTensor;
use fil_train::PolicySpec;

use crate::builder::{Attr, Graph};

/// The graph output's name: steering in [-1, 1], `[N, 1]` float32.
pub const OUTPUT_NAME: &str = "steering";

/// Adds the layers of `spec` with the parameters `tensors` (by name) after `x`, the encoded
/// `[N, C, h, w]` input; the last node writes [`OUTPUT_NAME`]. Returns what is missing, if a
/// parameter is.
pub fn layers(
    g: &mut Graph,
    x: String,
    spec: &PolicySpec,
    tensors: &[NamedTensor],
) -> Result<(), String> {
    let by_name: BTreeMap<&str, &NamedTensor> =
        tensors.iter().map(|t| (t.name.as_str(), t)).collect();
    let param = |g: &mut Graph, name: String| -> Result<String, String> {
        let t = by_name
            .get(name.as_str())
            .ok_or_else(|| format!("the model has no tensor `{name}`"))?;
        Ok(g.floats(&name, &t.shape, &t.data))
    };
    let mut x = x;
    for (i, l) in spec.conv.iter().enumerate() {
        let w = param(g, format!("conv{i}.weight"))?;
        let b = param(g, format!("conv{i}.bias"))?;
        let (k, s, p) = (l.kernel as i64, l.stride as i64, l.padding as i64);
        let conv = g.node(
            "Conv",
            &format!("conv{i}"),
            &[&x, &w, &b],
            &[
                ("kernel_shape", Attr::Ints(vec![k, k])),
                ("pads", Attr::Ints(vec![p, p, p, p])),
                ("strides", Attr::Ints(vec![s, s])),
            ],
        );
        x = g.node(
            "Elu",
            &format!("conv{i}.elu"),
            &[&conv],
            &[("alpha", Attr::Float(1.0))],
        );
    }
    x = g.node("Flatten", "features", &[&x], &[("axis", Attr::Int(1))]);
    let last = spec.fc.len() - 1;
    for i in 0..=last {
        let w = param(g, format!("fc{i}.weight"))?;
        let b = param(g, format!("fc{i}.bias"))?;
        let fc = g.node(
            "Gemm",
            &format!("fc{i}"),
            &[&x, &w, &b],
            &[("transB", Attr::Int(1))],
        );
        x = if i == last {
            g.node("Tanh", OUTPUT_NAME, &[&fc], &[])
        } else {
            g.node(
                "Elu",
                &format!("fc{i}.elu"),
                &[&fc],
                &[("alpha", Attr::Float(1.0))],
            )
        };
    }
    Ok(())
}
