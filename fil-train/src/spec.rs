//! Policy architectures: the network family, its layers and the crop that sizes it to the input.
//!
//! A [`PolicySpec`] is stored verbatim (as JSON) in every model file's `architecture` metadata, so
//! any model can be rebuilt from its own file. The network is a plain chain:
//!
//! ```text
//! raw image (H x W, sensor layout) --encode--> C x H x W f32 --centre crop--> C x h x w
//!   --> conv0 .. convN (each: conv2d(stride, padding) + bias, then ELU)       <- feature layers
//!   --> flatten (C, h, w order, like torch.flatten(x, 1))
//!   --> fc0 .. fcM (x W^T + b, ELU between layers, tanh after the last)     <- decision layers
//!   --> steering in [-1, 1]
//! ```
//!
//! The spec builders pick the largest centred crop for which every layer divides exactly
//! (`(in + 2*pad - k) % stride == 0`), and [`PolicySpec::validate`] rejects layers that do not. The
//! convolutions themselves no longer need it: the crop was introduced for candle 0.11's `conv2d`
//! backward, which fails on such shapes, but training and inference run fil-kernels' passes, which
//! handle every size. What the crop still gives: no pixel of it is dropped by a stride (a stride that
//! does not divide skips the last rows and columns, on the bottom and right only), so every layer's
//! sampling grid is mirror-symmetric and a horizontally flipped input (the training flips) reaches
//! the output through exactly the mirrored pixels. And every model file stores its crop and the
//! shapes that follow from it, so the builders keep choosing it: models stay the same bytes.

use std::collections::BTreeMap;

use fil_formats::Sensor;
use serde::{Deserialize, Serialize};

use crate::error::TrainError;
/// The crop type lives with the encoder that applies it ([`crate::preprocess`]); re-exported here,
/// where [`PolicySpec::crop`] names it.
pub use crate::preprocess::Crop;
use crate::preprocess::Normaliser;

/// Hidden-layer activation used by every built-in family.
pub const ACTIVATION_ELU: &str = "elu";
/// The output squashing: steering = tanh(last FC), so it always lies in [-1, 1].
pub const OUTPUT_TANH: &str = "tanh";

/// One convolution layer (square kernel, same stride and zero padding on both axes).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ConvLayer {
    /// Number of output feature maps.
    pub out_channels: usize,
    /// Kernel side length.
    pub kernel: usize,
    /// Stride on both axes.
    pub stride: usize,
    /// Zero padding on every side.
    pub padding: usize,
}

impl ConvLayer {
    fn new(out_channels: usize, kernel: usize, stride: usize, padding: usize) -> Self {
        Self {
            out_channels,
            kernel,
            stride,
            padding,
        }
    }

    /// Output size along one axis, or `None` when the layer does not fit the input exactly
    /// (too small, or a stride that would drop trailing pixels).
    pub fn out_size(&self, input: u32) -> Option<u32> {
        let padded = input as usize + 2 * self.padding;
        if padded < self.kernel || !(padded - self.kernel).is_multiple_of(self.stride) {
            return None;
        }
        Some(((padded - self.kernel) / self.stride + 1) as u32)
    }
}

/// A complete description of a steering network, enough to rebuild it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicySpec {
    /// Family name: `"pilotnet"` or `"vgg"`.
    pub family: String,
    /// The sensor whose images the network eats.
    pub sensor: Sensor,
    /// Raw image height (the dataset's image height).
    pub input_height: u32,
    /// Raw image width.
    pub input_width: u32,
    /// Channels after encoding (rgb 3, depth 1, semantic one-hot [`crate::preprocess::SEMANTIC_CLASSES`]).
    pub in_channels: u32,
    /// Input encoding name, see [`crate::preprocess`].
    pub encoding: String,
    /// Centre crop applied after encoding.
    pub crop: Crop,
    /// Feature layers, in order.
    pub conv: Vec<ConvLayer>,
    /// Decision layers' output widths, in order; the last is 1 (steering).
    pub fc: Vec<usize>,
    /// Hidden activation (`"elu"`).
    pub activation: String,
    /// Output activation (`"tanh"`).
    pub output: String,
}

impl PolicySpec {
    /// PilotNet-style network (Bojarski et al.): conv 5x5/2 -> 24, 36, 48; conv 3x3/1 -> 64, 64;
    /// FC 100, 50, 10, 1; ELU. Unpadded ("valid") convolutions as in the original when the input is
    /// large enough (at least 61 x 61 after cropping); otherwise every layer uses padding k/2 so that
    /// small images (e.g. 32 x 64 in tests) still fit. 66x200 input is cropped to 61x197.
    pub fn pilotnet(sensor: Sensor, height: u32, width: u32) -> Result<Self, TrainError> {
        let layers = |p5: usize, p3: usize| {
            vec![
                ConvLayer::new(24, 5, 2, p5),
                ConvLayer::new(36, 5, 2, p5),
                ConvLayer::new(48, 5, 2, p5),
                ConvLayer::new(64, 3, 1, p3),
                ConvLayer::new(64, 3, 1, p3),
            ]
        };
        Self::build(
            "pilotnet",
            sensor,
            height,
            width,
            &[layers(0, 0), layers(2, 1)],
            vec![100, 50, 10, 1],
        )
    }

    /// VGG-style network (the paper's controller was VGG-like): 3x3 convolutions with padding 1,
    /// pairs of stride 1 then stride 2: 32, 32/2, 64, 64/2, 128, 128/2; FC 100, 50, 10, 1; ELU.
    pub fn vgg(sensor: Sensor, height: u32, width: u32) -> Result<Self, TrainError> {
        let layers = vec![
            ConvLayer::new(32, 3, 1, 1),
            ConvLayer::new(32, 3, 2, 1),
            ConvLayer::new(64, 3, 1, 1),
            ConvLayer::new(64, 3, 2, 1),
            ConvLayer::new(128, 3, 1, 1),
            ConvLayer::new(128, 3, 2, 1),
        ];
        Self::build(
            "vgg",
            sensor,
            height,
            width,
            &[layers],
            vec![100, 50, 10, 1],
        )
    }

    /// Builds a spec for `family` (`"pilotnet"` or `"vgg"`).
    pub fn for_family(
        family: &str,
        sensor: Sensor,
        height: u32,
        width: u32,
    ) -> Result<Self, TrainError> {
        match family {
            "pilotnet" => Self::pilotnet(sensor, height, width),
            "vgg" => Self::vgg(sensor, height, width),
            other => Err(TrainError::Spec(format!(
                "unknown network family `{other}` (expected pilotnet | vgg)"
            ))),
        }
    }

    fn build(
        family: &str,
        sensor: Sensor,
        height: u32,
        width: u32,
        candidates: &[Vec<ConvLayer>],
        fc: Vec<usize>,
    ) -> Result<Self, TrainError> {
        for conv in candidates {
            let (Some(h), Some(w)) = (largest_fit(conv, height), largest_fit(conv, width)) else {
                continue;
            };
            let spec = Self {
                family: family.to_string(),
                sensor,
                input_height: height,
                input_width: width,
                in_channels: Normaliser::channels_for(sensor) as u32,
                encoding: Normaliser::encoding_for(sensor).to_string(),
                crop: Crop {
                    top: (height - h) / 2,
                    left: (width - w) / 2,
                    height: h,
                    width: w,
                },
                conv: conv.clone(),
                fc: fc.clone(),
                activation: ACTIVATION_ELU.to_string(),
                output: OUTPUT_TANH.to_string(),
            };
            spec.validate()?;
            return Ok(spec);
        }
        Err(TrainError::Spec(format!(
            "{family}: input {height}x{width} is too small for the network"
        )))
    }

    /// Checks internal consistency: crop inside the image, every layer dividing exactly, one output.
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |m: String| {
            Err(TrainError::Spec(format!(
                "{} ({}): {m}",
                self.family, self.sensor
            )))
        };
        if self.in_channels as usize != Normaliser::channels_for(self.sensor)
            || !Normaliser::encodings_accepted(self.sensor).contains(&self.encoding.as_str())
        {
            return bad(format!(
                "encoding {} with {} channels does not match sensor {} (expects {} with {})",
                self.encoding,
                self.in_channels,
                self.sensor,
                Normaliser::encoding_for(self.sensor),
                Normaliser::channels_for(self.sensor)
            ));
        }
        let c = &self.crop;
        if c.height == 0
            || c.width == 0
            || c.top + c.height > self.input_height
            || c.left + c.width > self.input_width
        {
            return bad(format!(
                "crop {c:?} outside the {}x{} input",
                self.input_height, self.input_width
            ));
        }
        if self.conv.is_empty() || self.fc.is_empty() {
            return bad("needs at least one conv and one fc layer".into());
        }
        if self
            .conv
            .iter()
            .any(|l| l.kernel == 0 || l.stride == 0 || l.out_channels == 0)
            || self.fc.contains(&0)
        {
            return bad("zero-sized layer".into());
        }
        if self.fc.last() != Some(&1) {
            return bad("the last fc layer must have one output (steering)".into());
        }
        if self.activation != ACTIVATION_ELU || self.output != OUTPUT_TANH {
            return bad(format!(
                "unsupported activation {} / output {}",
                self.activation, self.output
            ));
        }
        if self.feature_map_sizes().is_none() {
            return bad(format!(
                "conv layers do not divide the {}x{} crop exactly",
                c.height, c.width
            ));
        }
        Ok(())
    }

    /// Shape `[C, h, w]` of one network input: the encoded channels over the crop.
    pub fn input_shape(&self) -> [usize; 3] {
        [
            self.in_channels as usize,
            self.crop.height as usize,
            self.crop.width as usize,
        ]
    }

    /// Floats of one encoded, cropped network input: `C * crop.height * crop.width`.
    pub fn input_len(&self) -> usize {
        self.input_shape().iter().product()
    }

    /// Whether the network is fed class indices instead of its one-hot encoding: semantic
    /// input, whose first convolution gathers weights by class (`fil_kernels::gather`) and never
    /// builds the one-hot tensor. The network computes the same function either way.
    pub fn feeds_class_indices(&self) -> bool {
        self.sensor == Sensor::Semantic
    }

    /// Floats of one network feed, what the encoder writes and the passes read: the encoded
    /// input ([`PolicySpec::input_len`]), or for [`PolicySpec::feeds_class_indices`] one class
    /// index per crop pixel (`crop.height * crop.width`).
    pub fn feed_len(&self) -> usize {
        if self.feeds_class_indices() {
            self.crop.height as usize * self.crop.width as usize
        } else {
            self.input_len()
        }
    }

    /// Spatial size (h, w) after each conv layer, or `None` if some layer does not fit exactly.
    pub fn feature_map_sizes(&self) -> Option<Vec<(u32, u32)>> {
        let (mut h, mut w) = (self.crop.height, self.crop.width);
        let mut out = Vec::with_capacity(self.conv.len());
        for l in &self.conv {
            h = l.out_size(h)?;
            w = l.out_size(w)?;
            out.push((h, w));
        }
        Some(out)
    }

    /// Width of the flattened feature vector fed to `fc0`.
    pub fn flat_features(&self) -> usize {
        let (h, w) = self
            .feature_map_sizes()
            .and_then(|s| s.last().copied())
            .unwrap_or((0, 0));
        self.conv.last().map_or(0, |l| l.out_channels) * h as usize * w as usize
    }

    /// Multiply-adds of one forward pass per layer, in forward order (the conv layers, then the
    /// FC layers); empty where some conv layer does not fit. A first conv fed class indices
    /// ([`PolicySpec::feeds_class_indices`]) picks one weight per tap instead of multiplying by
    /// the one-hot input, and counts as one input channel.
    pub fn layer_macs(&self) -> Vec<u64> {
        let Some(sizes) = self.feature_map_sizes() else {
            return Vec::new();
        };
        let mut cin = if self.feeds_class_indices() {
            1
        } else {
            u64::from(self.in_channels)
        };
        let mut out = Vec::with_capacity(self.conv.len() + self.fc.len());
        for (l, &(h, w)) in self.conv.iter().zip(&sizes) {
            let taps = (l.kernel * l.kernel) as u64;
            out.push(u64::from(h) * u64::from(w) * l.out_channels as u64 * cin * taps);
            cin = l.out_channels as u64;
        }
        let mut fin = self.flat_features() as u64;
        for &fout in &self.fc {
            out.push(fin * fout as u64);
            fin = fout as u64;
        }
        out
    }

    /// Floating-point operations of one forward pass: 2 per multiply-add of
    /// [`PolicySpec::layer_macs`] (biases and activations not counted).
    pub fn forward_flops(&self) -> f64 {
        2.0 * self.layer_macs().iter().sum::<u64>() as f64
    }

    /// Floating-point operations of one training sample: the forward pass, every layer's weight
    /// gradient (as many as its forward) and every input gradient but the network input's, which
    /// the passes skip: 3 x forward - the first layer's forward.
    pub fn train_flops(&self) -> f64 {
        let first = self.layer_macs().first().map_or(0.0, |&m| 2.0 * m as f64);
        3.0 * self.forward_flops() - first
    }

    /// Layer names in forward order: `conv0`, `conv1`, .., `fc0`, `fc1`, ..
    pub fn layer_names(&self) -> Vec<String> {
        (0..self.conv.len())
            .map(|i| format!("conv{i}"))
            .chain((0..self.fc.len()).map(|i| format!("fc{i}")))
            .collect()
    }

    /// Every parameter name with its shape. Conv weights are `[out, in, k, k]`, FC weights
    /// `[out, in]` (PyTorch `nn.Conv2d` / `nn.Linear` layouts), biases `[out]`.
    pub fn param_shapes(&self) -> BTreeMap<String, Vec<usize>> {
        let mut shapes = BTreeMap::new();
        let mut cin = self.in_channels as usize;
        for (i, l) in self.conv.iter().enumerate() {
            shapes.insert(
                format!("conv{i}.weight"),
                vec![l.out_channels, cin, l.kernel, l.kernel],
            );
            shapes.insert(format!("conv{i}.bias"), vec![l.out_channels]);
            cin = l.out_channels;
        }
        let mut fin = self.flat_features();
        for (i, &out) in self.fc.iter().enumerate() {
            shapes.insert(format!("fc{i}.weight"), vec![out, fin]);
            shapes.insert(format!("fc{i}.bias"), vec![out]);
            fin = out;
        }
        shapes
    }

    /// Parameter names of the feature (conv) layers, sorted.
    pub fn feature_params(&self) -> Vec<String> {
        self.param_shapes()
            .into_keys()
            .filter(|n| n.starts_with("conv"))
            .collect()
    }

    /// Parameter names of the decision (FC) layers, sorted.
    pub fn decision_params(&self) -> Vec<String> {
        self.param_shapes()
            .into_keys()
            .filter(|n| n.starts_with("fc"))
            .collect()
    }

    /// Canonical JSON (what goes into a model's `architecture` metadata).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
    }

    /// Parses and validates a spec from model metadata.
    pub fn from_json(v: &serde_json::Value) -> Result<Self, TrainError> {
        let spec: Self =
            serde_json::from_value(v.clone()).map_err(|e| TrainError::Spec(e.to_string()))?;
        spec.validate()?;
        Ok(spec)
    }
}

/// The largest size <= `size` that every layer divides exactly.
fn largest_fit(conv: &[ConvLayer], size: u32) -> Option<u32> {
    (1..=size)
        .rev()
        .find(|&s| conv.iter().try_fold(s, |acc, l| l.out_size(acc)).is_some())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_flops_of_pilotnet_at_66x200_are_its_multiply_adds() {
        // The 61x197 crop: 29x97, 13x47, 5x22, 3x20, 1x18 feature maps.
        let convs: u64 = 29 * 97 * 24 * 3 * 25
            + 13 * 47 * 36 * 24 * 25
            + 5 * 22 * 48 * 36 * 25
            + 3 * 20 * 64 * 48 * 9
            + 18 * 64 * 64 * 9;
        let fcs: u64 = 1152 * 100 + 100 * 50 + 50 * 10 + 10;
        let rgb = PolicySpec::pilotnet(Sensor::Rgb, 66, 200).unwrap();
        assert_eq!(rgb.layer_macs().iter().sum::<u64>(), convs + fcs);
        assert_eq!(rgb.forward_flops(), 2.0 * (convs + fcs) as f64);
        let first = 2.0 * (29 * 97 * 24 * 3 * 25) as f64;
        assert_eq!(rgb.train_flops(), 3.0 * rgb.forward_flops() - first);
        // Class indices: the first conv counts one input channel, whatever the classes.
        let sem = PolicySpec::pilotnet(Sensor::Semantic, 66, 200).unwrap();
        assert!(sem.in_channels > 1);
        assert_eq!(sem.layer_macs()[0], 29 * 97 * 24 * 25);
        assert_eq!(sem.layer_macs()[1..], rgb.layer_macs()[1..]);
    }

    #[test]
    fn pilotnet_66x200_crops_to_61x197_valid_convs() {
        let s = PolicySpec::pilotnet(Sensor::Rgb, 66, 200).unwrap();
        assert_eq!((s.crop.height, s.crop.width), (61, 197));
        assert_eq!((s.crop.top, s.crop.left), (2, 1));
        assert!(s.conv.iter().all(|l| l.padding == 0));
        assert_eq!(s.feature_map_sizes().unwrap().last(), Some(&(1, 18)));
        assert_eq!(s.param_shapes()["fc0.weight"], vec![100, 64 * 18]);
        assert_eq!(s.param_shapes()["conv0.weight"], vec![24, 3, 5, 5]);
    }

    #[test]
    fn every_layer_divides_exactly() {
        for (h, w) in [(32, 64), (66, 200), (61, 197), (48, 48), (120, 160), (9, 9)] {
            for sensor in Sensor::ALL {
                for family in ["pilotnet", "vgg"] {
                    let s = PolicySpec::for_family(family, sensor, h, w).unwrap();
                    let (mut ch, mut cw) = (s.crop.height as usize, s.crop.width as usize);
                    for l in &s.conv {
                        assert_eq!(
                            (ch + 2 * l.padding - l.kernel) % l.stride,
                            0,
                            "{family} {h}x{w}"
                        );
                        assert_eq!(
                            (cw + 2 * l.padding - l.kernel) % l.stride,
                            0,
                            "{family} {h}x{w}"
                        );
                        ch = (ch + 2 * l.padding - l.kernel) / l.stride + 1;
                        cw = (cw + 2 * l.padding - l.kernel) / l.stride + 1;
                    }
                    assert!(s.flat_features() > 0);
                }
            }
        }
    }

    #[test]
    fn small_inputs_use_padded_pilotnet() {
        let s = PolicySpec::pilotnet(Sensor::Depth, 32, 64).unwrap();
        assert!(s.conv.iter().all(|l| l.padding == l.kernel / 2));
        assert_eq!(s.in_channels, 1);
        assert!(PolicySpec::pilotnet(Sensor::Rgb, 0, 10).is_err());
    }

    #[test]
    fn feature_and_decision_params_split() {
        let s = PolicySpec::vgg(Sensor::Semantic, 32, 64).unwrap();
        let all: Vec<String> = s.param_shapes().into_keys().collect();
        assert_eq!(s.feature_params().len(), 12);
        assert_eq!(s.decision_params().len(), 8);
        assert_eq!(
            s.feature_params().len() + s.decision_params().len(),
            all.len()
        );
        assert_eq!(s.layer_names().len(), 10);
    }

    #[test]
    fn json_roundtrip_and_validation() {
        let s = PolicySpec::pilotnet(Sensor::Rgb, 66, 200).unwrap();
        assert_eq!(PolicySpec::from_json(&s.to_json()).unwrap(), s);
        let mut bad = s.clone();
        bad.crop.width = 198;
        assert!(matches!(
            PolicySpec::from_json(&bad.to_json()),
            Err(TrainError::Spec(_))
        ));
        assert!(PolicySpec::from_json(&serde_json::json!({"family": "pilotnet"})).is_err());
    }
}
