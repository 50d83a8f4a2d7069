//! The graph's input: the raw image exactly as a frame dataset stores it, and the nodes that turn
//! it into what the network's first convolution reads — fil-train's `preprocess` (crop, then the
//! sensor's encoding) written as ONNX operators, constant for constant as fil computes them in f32.
//!
//! | sensor | input `image` | nodes |
//! |---|---|---|
//! | rgb | uint8 `[N, H, W, 3]`, interleaved R, G, B | crop (`Slice`), `Cast` to f32, `Sub` mean, `Mul` 1/std per channel, `Transpose` to `[N, 3, h, w]` |
//! | depth | float32 `[N, H, W]`, metres, +inf (or any non-finite or negative value) = no return | crop; `depth-height`: valid = `0 <= d < far*(1-1e-6)`, `tanh((mount + d*up_row) * 2)` per row's `up_row = (cy - (row + 0.5)) / f`, else -1; legacy `depth-inverse`: valid = `0 <= d < inf`, `2m / (m + d) - 1`, else -1; `Unsqueeze` to `[N, 1, h, w]` |
//! | semantic | uint8 `[N, H, W]`, CARLA tag ids | crop, `Unsqueeze`, `Cast` to int32, `Equal` against the class ids `0..29` (one-hot, `[N, 29, h, w]`; larger ids give all zeros), `Cast` to f32 |
//!
//! fil feeds semantic policies class indices and gathers conv0's weights by them
//! (`PolicySpec::feeds_class_indices`); the graph builds the one-hot tensor instead, on which the
//! same convolution computes the same function.

use fil_formats::Sensor;
use fil_train::{DepthOptics, Normaliser, PolicySpec, SEMANTIC_CLASSES};

use crate::builder::{Attr, Dim, Graph};
use crate::proto::onnx::tensor_proto::DataType;

/// The graph input's name.
pub const INPUT_NAME: &str = "image";

/// The `to` of a `Cast` to f32 and to int32.
const FLOAT: i64 = DataType::Float as i64;
const INT32: i64 = DataType::Int32 as i64;

/// What the graph's input is: name, element type, shape and encoding, as the metadata states it.
#[derive(Clone, Debug, PartialEq)]
pub struct InputSpec {
    /// [`INPUT_NAME`].
    pub name: &'static str,
    /// ONNX element type.
    pub elem: DataType,
    /// ONNX element type's name (`uint8`, `float32`).
    pub dtype: &'static str,
    /// `[N, H, W, 3]` or `[N, H, W]`, `N` symbolic.
    pub dims: Vec<Dim>,
    /// The encoding of the values, in words.
    pub encoding: String,
}

impl InputSpec {
    /// The input of a policy for `spec`'s sensor and image size.
    pub fn for_spec(spec: &PolicySpec) -> Self {
        let (h, w) = (
            Dim::Fixed(i64::from(spec.input_height)),
            Dim::Fixed(i64::from(spec.input_width)),
        );
        let n = Dim::Named("N");
        let (elem, dtype, dims, encoding) = match spec.sensor {
            Sensor::Rgb => (
                DataType::Uint8,
                "uint8",
                vec![n, h, w, Dim::Fixed(3)],
                "RGB, 8 bits per channel, interleaved (the dataset's `rgb8` bytes)",
            ),
            Sensor::Depth => (
                DataType::Float,
                "float32",
                vec![n, h, w],
                "planar depth in metres (the dataset's `32FC1` bytes); +inf, NaN or a negative \
value = no return",
            ),
            Sensor::Semantic => (
                DataType::Uint8,
                "uint8",
                vec![n, h, w],
                "semantic class ids, CARLA tags 0..28 (the dataset's `mono8` bytes); larger ids \
are no class",
            ),
        };
        InputSpec {
            name: INPUT_NAME,
            elem,
            dtype,
            dims,
            encoding: encoding.to_string(),
        }
    }

    /// The shape as text: `[N, 66, 200, 3]`.
    pub fn shape_text(&self) -> String {
        let dims: Vec<String> = self
            .dims
            .iter()
            .map(|d| match d {
                Dim::Fixed(n) => n.to_string(),
                Dim::Named(s) => s.to_string(),
            })
            .collect();
        format!("[{}]", dims.join(", "))
    }
}

/// Adds the crop and encoding of [`INPUT_NAME`] to `g`; returns the name of the `[N, C, h, w]`
/// f32 tensor the first convolution reads, or what the exporter cannot encode.
pub fn encode(g: &mut Graph, spec: &PolicySpec, norm: &Normaliser) -> Result<String, String> {
    let c = &spec.crop;
    let (top, left) = (i64::from(c.top), i64::from(c.left));
    let (bottom, right) = (top + i64::from(c.height), left + i64::from(c.width));
    let starts = g.int64s("crop.starts", &[2], &[top, left]);
    let ends = g.int64s("crop.ends", &[2], &[bottom, right]);
    let axes = g.int64s("crop.axes", &[2], &[1, 2]);
    let crop = g.node("Slice", "crop", &[INPUT_NAME, &starts, &ends, &axes], &[]);
    match spec.sensor {
        Sensor::Rgb => {
            if norm.mean.len() != 3 || norm.std.len() != 3 {
                return Err("rgb normalisation without three means and deviations".into());
            }
            // fil: (v - mean_c) * (1 / std_c), in f32.
            let inv: Vec<f32> = norm.std.iter().map(|s| 1.0 / s).collect();
            let x = g.node("Cast", "rgb.float", &[&crop], &[("to", Attr::Int(FLOAT))]);
            let mean = g.floats("rgb.mean", &[3], &norm.mean);
            let inv = g.floats("rgb.inv_std", &[3], &inv);
            let x = g.node("Sub", "rgb.centred", &[&x, &mean], &[]);
            let x = g.node("Mul", "rgb.standardised", &[&x, &inv], &[]);
            Ok(g.node(
                "Transpose",
                "rgb.planar",
                &[&x],
                &[("perm", Attr::Ints(vec![0, 3, 1, 2]))],
            ))
        }
        Sensor::Depth => {
            let x = match (norm.encoding.as_str(), norm.optics) {
                ("depth-height", Some(o)) => depth_height(g, &crop, spec, o),
                ("depth-inverse", _) => depth_inverse(g, &crop, norm.depth_scale_m),
                (other, _) => {
                    return Err(format!("depth encoding `{other}` without its parameters"))
                }
            };
            let axis = g.int64s("depth.channel_axis", &[1], &[1]);
            Ok(g.node("Unsqueeze", "depth.planar", &[&x, &axis], &[]))
        }
        Sensor::Semantic => {
            let axis = g.int64s("semantic.channel_axis", &[1], &[1]);
            let x = g.node("Unsqueeze", "semantic.ids", &[&crop, &axis], &[]);
            let x = g.node(
                "Cast",
                "semantic.ids_int",
                &[&x],
                &[("to", Attr::Int(INT32))],
            );
            let classes: Vec<i32> = (0..SEMANTIC_CLASSES as i32).collect();
            let classes = g.int32s("semantic.classes", &[1, SEMANTIC_CLASSES, 1, 1], &classes);
            let x = g.node("Equal", "semantic.onehot_bool", &[&x, &classes], &[]);
            Ok(g.node(
                "Cast",
                "semantic.onehot",
                &[&x],
                &[("to", Attr::Int(FLOAT))],
            ))
        }
    }
}

/// `depth-height` over the cropped `[N, h, w]` depth `d`, as `Normaliser::encode_window`
/// computes it: valid where `0 <= d < far * (1 - 1e-6)`, `tanh((mount + d * up_row) * (1 / 0.5))`
/// there, -1 elsewhere.
fn depth_height(g: &mut Graph, d: &str, spec: &PolicySpec, o: DepthOptics) -> String {
    let (w, image_h) = (spec.input_width as usize, spec.input_height as usize);
    // The same f32 expressions as fil-train's encoder.
    let f = w as f32 / 2.0 / (o.hfov_deg.to_radians() / 2.0).tan();
    let cy = o.horizon * image_h as f32;
    let top = spec.crop.top as usize;
    let up: Vec<f32> = (0..spec.crop.height as usize)
        .map(|y| (cy - ((top + y) as f32 + 0.5)) / f)
        .collect();
    let far = o.far_m * (1.0 - 1e-6);
    let inv = 1.0 / fil_train::preprocess::DEPTH_HEIGHT_SCALE_M;
    let zero = g.floats("depth.zero", &[], &[0.0]);
    let far = g.floats("depth.far", &[], &[far]);
    let ge = g.node("GreaterOrEqual", "depth.nonnegative", &[d, &zero], &[]);
    let lt = g.node("Less", "depth.before_far", &[d, &far], &[]);
    let ok = g.node("And", "depth.valid", &[&ge, &lt], &[]);
    let d0 = g.node("Where", "depth.valid_depth", &[&ok, d, &zero], &[]);
    let up = g.floats("depth.up", &[up.len(), 1], &up);
    let mount = g.floats("depth.mount", &[], &[o.mount_height_m]);
    let inv = g.floats("depth.inv_scale", &[], &[inv]);
    let x = g.node("Mul", "depth.rise", &[&d0, &up], &[]);
    let x = g.node("Add", "depth.height", &[&mount, &x], &[]);
    let x = g.node("Mul", "depth.scaled", &[&x, &inv], &[]);
    let x = g.node("Tanh", "depth.squashed", &[&x], &[]);
    let none = g.floats("depth.no_return", &[], &[-1.0]);
    g.node("Where", "depth.encoded", &[&ok, &x, &none], &[])
}

/// Legacy `depth-inverse`: valid where `0 <= d < inf`, `2m / (m + d) - 1` there, -1 elsewhere.
fn depth_inverse(g: &mut Graph, d: &str, m: f32) -> String {
    let zero = g.floats("depth.zero", &[], &[0.0]);
    let inf = g.floats("depth.inf", &[], &[f32::INFINITY]);
    let ge = g.node("GreaterOrEqual", "depth.nonnegative", &[d, &zero], &[]);
    let lt = g.node("Less", "depth.finite", &[d, &inf], &[]);
    let ok = g.node("And", "depth.valid", &[&ge, &lt], &[]);
    let d0 = g.node("Where", "depth.valid_depth", &[&ok, d, &zero], &[]);
    let m_ = g.floats("depth.scale", &[], &[m]);
    let two_m = g.floats("depth.two_scale", &[], &[2.0 * m]);
    let one = g.floats("depth.one", &[], &[1.0]);
    let x = g.node("Add", "depth.shifted", &[&m_, &d0], &[]);
    let x = g.node("Div", "depth.ratio", &[&two_m, &x], &[]);
    let x = g.node("Sub", "depth.inverse", &[&x, &one], &[]);
    let none = g.floats("depth.no_return", &[], &[-1.0]);
    g.node("Where", "depth.encoded", &[&ok, &x, &none], &[])
}
