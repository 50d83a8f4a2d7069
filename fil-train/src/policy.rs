//! The steering policy: parameters, seeded initialisation, forward pass, inference, save and load.

use std::collections::BTreeMap;
#[cfg(test)]
use std::collections::BTreeSet;
use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use fil_formats::{FrameReader, ImageSpec, ModelMeta, NamedTensor, Role, Sensor, StoreDtype};
use fil_kernels::team;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::backprop::{shard_count, shard_range, Net};
use crate::error::TrainError;
#[cfg(test)]
use crate::layers;
use crate::preprocess::Normaliser;
use crate::spec::PolicySpec;

/// A steering network with its input normalisation.
///
/// Parameters are f32 candle `Var`s keyed by name (`conv0.weight`, .., `fc3.bias`); the layouts are
/// PyTorch's (`Conv2d` `[out, in, k, k]`, `Linear` `[out, in]`), so a torch module with the same
/// layers loads the file's tensors as they are.
pub struct Policy {
    spec: PolicySpec,
    norm: Normaliser,
    vars: BTreeMap<String, Var>,
    frozen: Vec<String>,
    device: Device,
}

impl std::fmt::Debug for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Policy")
            .field("spec", &self.spec)
            .field("norm", &self.norm)
            .finish_non_exhaustive()
    }
}

impl Policy {
    /// A freshly initialised policy. Weights and biases are drawn from a ChaCha8 stream seeded with
    /// `seed`, layer by layer in forward order (weight then bias), uniform in
    /// `[-1/sqrt(fan_in), 1/sqrt(fan_in)]` — PyTorch's default `Conv2d`/`Linear` initialisation
    /// (Kaiming-uniform with a = sqrt(5)).
    pub fn new(spec: PolicySpec, norm: Normaliser, seed: u64) -> Result<Self, TrainError> {
        spec.validate()?;
        check_norm(&spec, &norm)?;
        let device = Device::Cpu;
        let shapes = spec.param_shapes();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut vars = BTreeMap::new();
        for layer in spec.layer_names() {
            let wname = format!("{layer}.weight");
            let wshape = &shapes[&wname];
            let fan_in: usize = wshape[1..].iter().product();
            let bound = 1.0 / (fan_in as f32).sqrt();
            for (name, shape) in [
                (wname.clone(), wshape.clone()),
                (
                    format!("{layer}.bias"),
                    shapes[&format!("{layer}.bias")].clone(),
                ),
            ] {
                let n: usize = shape.iter().product();
                let data: Vec<f32> = (0..n).map(|_| rng.random_range(-bound..bound)).collect();
                vars.insert(name, Var::from_vec(data, shape, &device)?);
            }
        }
        Ok(Self {
            spec,
            norm,
            vars,
            frozen: Vec::new(),
            device,
        })
    }

    /// Rebuilds a policy from a model file: the architecture and normalisation come from its
    /// metadata, and the tensors must match the architecture's declared shapes.
    ///
    /// The file is read with [`fil_formats::read_model`], which refuses NaN and infinite values
    /// (naming the tensor) and a file whose stored `model_hash` or `metadata_hash` disagrees with
    /// its contents; the normalisation must be finite too.
    pub fn load(path: &Path) -> Result<(Self, ModelMeta), TrainError> {
        let (meta, tensors) = fil_formats::read_model(path)?;
        let not_policy = |detail: String| TrainError::NotAPolicy {
            path: path.to_path_buf(),
            detail,
        };
        let spec: PolicySpec = serde_json::from_value(meta.architecture.clone()).map_err(|e| {
            not_policy(format!(
                "architecture metadata is not a fil-train PolicySpec: {e}"
            ))
        })?;
        spec.validate().map_err(|e| not_policy(e.to_string()))?;
        let norm =
            Normaliser::from_json(&meta.normalisation).map_err(|e| not_policy(e.to_string()))?;
        if let Some(v) = norm.mean.iter().chain(&norm.std).find(|v| !v.is_finite()) {
            return Err(not_policy(format!(
                "normalisation holds the non-finite value {v}"
            )));
        }
        if spec.sensor != meta.sensor || norm.sensor != meta.sensor {
            return Err(not_policy(format!(
                "metadata sensor {} disagrees with architecture ({}) or normalisation ({})",
                meta.sensor, spec.sensor, norm.sensor
            )));
        }
        if (meta.input.height, meta.input.width) != (spec.input_height, spec.input_width)
            || meta.input.sensor != spec.sensor
        {
            return Err(not_policy(format!(
                "declared input {} {}x{} disagrees with the architecture's {} {}x{}",
                meta.input.sensor,
                meta.input.height,
                meta.input.width,
                spec.sensor,
                spec.input_height,
                spec.input_width
            )));
        }
        let shapes = spec.param_shapes();
        if shapes != meta.params {
            return Err(not_policy(
                "declared parameters do not match the architecture".into(),
            ));
        }
        let device = Device::Cpu;
        let mut vars = BTreeMap::new();
        for t in tensors {
            match shapes.get(&t.name) {
                Some(s) if *s == t.shape => {
                    vars.insert(t.name.clone(), Var::from_vec(t.data, t.shape, &device)?);
                }
                _ => {
                    return Err(not_policy(format!(
                        "tensor `{}` {:?} is not a parameter of the architecture",
                        t.name, t.shape
                    )))
                }
            }
        }
        if vars.len() != shapes.len() {
            return Err(not_policy(
                "tensors missing for some declared parameters".into(),
            ));
        }
        let frozen = meta.frozen.clone();
        Ok((
            Self {
                spec,
                norm,
                vars,
                frozen,
                device,
            },
            meta,
        ))
    }

    /// Writes the policy with `fil_formats::write_model` (atomic, f32, tensors sorted by name).
    /// `meta` supplies the identity fields (model id, role, provenance); this fills
    /// `format_version`, `sensor`, `input`, `architecture`, `params`, `normalisation` and `output`,
    /// and `frozen` with the names frozen in the last [`crate::train`] call (or the loaded file's).
    pub fn save(&self, path: &Path, mut meta: ModelMeta) -> Result<(), TrainError> {
        meta.format_version = fil_formats::MODEL_FORMAT_VERSION;
        meta.sensor = self.spec.sensor;
        meta.input = self.input_spec();
        meta.architecture = self.spec.to_json();
        meta.params = self.spec.param_shapes();
        meta.normalisation = self.norm.to_json();
        meta.output = output_json();
        meta.frozen = self.frozen.clone();
        let tensors = self.tensors()?;
        fil_formats::write_model(path, &meta, &tensors, StoreDtype::F32)?;
        Ok(())
    }

    /// A complete [`ModelMeta`] for this policy with the given identity; [`Policy::save`] accepts it
    /// as is (frozen names included).
    pub fn meta(&self, model_id: &str, role: Role, provenance: serde_json::Value) -> ModelMeta {
        ModelMeta {
            format_version: fil_formats::MODEL_FORMAT_VERSION,
            model_id: model_id.to_string(),
            role,
            sensor: self.spec.sensor,
            input: self.input_spec(),
            architecture: self.spec.to_json(),
            params: self.spec.param_shapes(),
            normalisation: self.norm.to_json(),
            output: output_json(),
            provenance,
            frozen: self.frozen.clone(),
        }
    }

    /// The architecture.
    pub fn spec(&self) -> &PolicySpec {
        &self.spec
    }

    /// The sensor this policy reads.
    pub fn sensor(&self) -> Sensor {
        self.spec.sensor
    }

    /// The input normalisation.
    pub fn normaliser(&self) -> &Normaliser {
        &self.norm
    }

    /// The raw image this policy eats (sensor, height, width).
    pub fn input_spec(&self) -> ImageSpec {
        ImageSpec::new(
            self.spec.sensor,
            self.spec.input_height,
            self.spec.input_width,
        )
    }

    /// Names frozen by the last training (or recorded in the loaded file).
    pub fn frozen(&self) -> &[String] {
        &self.frozen
    }

    pub(crate) fn set_frozen(&mut self, names: Vec<String>) {
        self.frozen = names;
    }

    /// Parameters by name.
    pub(crate) fn vars(&self) -> &BTreeMap<String, Var> {
        &self.vars
    }

    /// Floats per network feed: the encoded, cropped input, or one class index per crop pixel
    /// for semantic input ([`PolicySpec::feed_len`]).
    pub fn encoded_len(&self) -> usize {
        self.spec.feed_len()
    }

    /// Bytes per raw input image.
    pub fn raw_len(&self) -> usize {
        self.spec.input_height as usize
            * self.spec.input_width as usize
            * self.spec.sensor.bytes_per_pixel()
    }

    /// Encodes one raw image (normalise, then crop) into `out` (`encoded_len()` floats; class
    /// indices for semantic input, [`crate::Normaliser::feed_window`]). This is the single
    /// preprocessing path of training, batch inference and closed-loop inference.
    pub fn encode_into(&self, raw: &[u8], out: &mut [f32]) -> Result<(), TrainError> {
        encode_checked(&self.spec, &self.norm, raw, out)
    }

    /// A `Send` copy of the preprocessing (for loader threads).
    pub(crate) fn encoder(&self) -> Encoder {
        Encoder {
            spec: self.spec.clone(),
            norm: self.norm.clone(),
        }
    }

    /// Forward pass on encoded inputs `[N, C, h, w]` -> `[N]` steering, on candle tensors with
    /// autograd: the reference for [`crate::backprop`], which training and inference use. Parameters named in
    /// `trainable` are tracked for gradients; all others enter detached (no gradient is computed
    /// for them, nor for the layers below the lowest trainable one).
    #[cfg(test)]
    pub(crate) fn forward(
        &self,
        x: &Tensor,
        trainable: &BTreeSet<String>,
    ) -> candle_core::Result<Tensor> {
        let p = |name: String| -> candle_core::Result<Tensor> {
            let v = self
                .vars
                .get(&name)
                .ok_or_else(|| candle_core::Error::Msg(format!("missing parameter {name}")))?;
            Ok(if trainable.contains(&name) {
                v.as_tensor().clone()
            } else {
                v.as_detached_tensor()
            })
        };
        let mut h = x.clone();
        for (i, l) in self.spec.conv.iter().enumerate() {
            h = layers::conv2d_elu(
                &h,
                &p(format!("conv{i}.weight"))?,
                &p(format!("conv{i}.bias"))?,
                l.stride,
                l.padding,
            )?;
        }
        h = h.flatten_from(1)?;
        let last = self.spec.fc.len() - 1;
        for i in 0..=last {
            h = layers::linear(&h, &p(format!("fc{i}.weight"))?, &p(format!("fc{i}.bias"))?)?;
            h = if i == last {
                h.tanh()?
            } else {
                layers::elu(&h)?
            };
        }
        h.flatten_all()
    }

    /// Batch inference on raw sensor images (each in the `ImageSpec` byte layout, all of this
    /// policy's input size) -> steering in [-1, 1], one per image.
    pub fn predict_raw(&self, raw_images: &[&[u8]]) -> Result<Vec<f32>, TrainError> {
        if raw_images.is_empty() {
            return Ok(Vec::new());
        }
        let count = raw_images.len();
        self.predict_encoded(self.encode_batch(raw_images)?, count)
    }

    /// [`Policy::predict_raw`], and the output of fully connected layer `layer` for each image
    /// (`[n, width]` row-major): the features [`crate::domain`] describes a training set by.
    pub fn predict_with_features(
        &self,
        raw_images: &[&[u8]],
        layer: usize,
    ) -> Result<(Vec<f32>, Vec<f32>), TrainError> {
        if raw_images.is_empty() {
            return Ok((Vec::new(), Vec::new()));
        }
        let hidden = self.spec.fc.len().saturating_sub(1);
        if layer >= hidden {
            return Err(TrainError::Spec(format!(
                "feature layer fc{layer} is not a hidden layer (the net has fc0..fc{})",
                hidden.saturating_sub(1)
            )));
        }
        let count = raw_images.len();
        let buf = self.encode_batch(raw_images)?;
        let net = Net::load(&self.spec, &self.vars)?;
        let acts = net.forward(&buf, count)?;
        let feats = acts
            .fc_output(layer)
            .ok_or_else(|| TrainError::Spec(format!("no fc layer {layer}")))?;
        Ok((acts.output().to_vec(), feats))
    }

    /// Encodes a batch of raw images in the shards (and threads) the forward pass then runs.
    fn encode_batch(&self, raw_images: &[&[u8]]) -> Result<Vec<f32>, TrainError> {
        let (n, count) = (self.encoded_len(), raw_images.len());
        let mut buf = vec![0f32; n * count];
        // Encoded in the same shards (and threads) the forward pass then runs.
        let shards = shard_count(count);
        let mut parts = Vec::with_capacity(shards);
        let mut rest = buf.as_mut_slice();
        for i in 0..shards {
            let r = shard_range(count, shards, i);
            let (part, tail) = std::mem::take(&mut rest).split_at_mut(r.len() * n);
            parts.push((&raw_images[r], part));
            rest = tail;
        }
        team::map_parts(parts, |(raws, out)| {
            raws.iter()
                .zip(out.chunks_exact_mut(n))
                .try_for_each(|(raw, out)| self.encode_into(raw, out))
        })
        .into_iter()
        .collect::<Result<(), TrainError>>()?;
        Ok(buf)
    }

    /// Inference on already encoded inputs (`count * encoded_len()` floats).
    pub(crate) fn predict_encoded(
        &self,
        buf: Vec<f32>,
        count: usize,
    ) -> Result<Vec<f32>, TrainError> {
        let net = Net::load(&self.spec, &self.vars)?;
        Ok(net.forward(&buf, count)?.output().to_vec())
    }

    /// One frame, for closed-loop driving: the same preprocessing and forward pass as training.
    pub fn predict_one(&self, raw: &[u8]) -> Result<f32, TrainError> {
        Ok(self.predict_raw(&[raw])?[0])
    }

    /// All parameters as named f32 tensors, sorted by name.
    pub fn tensors(&self) -> Result<Vec<NamedTensor>, TrainError> {
        self.vars
            .iter()
            .map(|(name, v)| {
                Ok(NamedTensor {
                    name: name.clone(),
                    shape: v.dims().to_vec(),
                    data: v.as_tensor().flatten_all()?.to_vec1::<f32>()?,
                })
            })
            .collect()
    }

    /// Overwrites parameters from named tensors (e.g. the best epoch's snapshot).
    pub(crate) fn set_tensors(&self, tensors: &[NamedTensor]) -> Result<(), TrainError> {
        for t in tensors {
            if let Some(v) = self.vars.get(&t.name) {
                v.set(
                    &Tensor::from_slice(&t.data, t.shape.as_slice(), &self.device)?
                        .to_dtype(DType::F32)?,
                )?;
            }
        }
        Ok(())
    }
}

/// The `output` metadata every policy file carries.
pub fn output_json() -> serde_json::Value {
    serde_json::json!({"name": "steering", "activation": "tanh", "range": [-1.0, 1.0]})
}

fn check_norm(spec: &PolicySpec, norm: &Normaliser) -> Result<(), TrainError> {
    if norm.sensor != spec.sensor || norm.encoding != spec.encoding {
        return Err(TrainError::Normaliser(format!(
            "normaliser for {} ({}) does not fit a {} network ({})",
            norm.sensor, norm.encoding, spec.sensor, spec.encoding
        )));
    }
    Ok(())
}

/// Fails with [`TrainError::RawLength`] unless `raw` holds one full image of `spec`'s input size.
pub(crate) fn check_raw_len(spec: &PolicySpec, raw: &[u8]) -> Result<(), TrainError> {
    let bpp = spec.sensor.bytes_per_pixel();
    let expected = spec.input_height as usize * spec.input_width as usize * bpp;
    if raw.len() == expected {
        return Ok(());
    }
    Err(TrainError::RawLength {
        sensor: spec.sensor,
        expected,
        found: raw.len(),
        bpp,
        h: spec.input_height,
        w: spec.input_width,
    })
}

fn encode_checked(
    spec: &PolicySpec,
    norm: &Normaliser,
    raw: &[u8],
    out: &mut [f32],
) -> Result<(), TrainError> {
    check_raw_len(spec, raw)?;
    norm.feed_window(raw, spec.input_width, &spec.crop, out);
    Ok(())
}

/// The preprocessing of one policy, detached from its parameters so a loader thread can own it.
#[derive(Clone, Debug)]
pub(crate) struct Encoder {
    pub spec: PolicySpec,
    pub norm: Normaliser,
}

impl Encoder {
    pub fn encoded_len(&self) -> usize {
        self.spec.feed_len()
    }

    pub fn encode_into(&self, raw: &[u8], out: &mut [f32]) -> Result<(), TrainError> {
        encode_checked(&self.spec, &self.norm, raw, out)
    }
}

/// Checks that `reader`'s dataset holds images for `spec`'s sensor at `spec`'s input size.
pub fn check_dataset(spec: &PolicySpec, reader: &FrameReader) -> Result<(), TrainError> {
    let info = reader.info();
    let Some(img) = info.images.iter().find(|i| i.sensor == spec.sensor) else {
        return Err(TrainError::MissingSensor {
            path: reader.path().to_path_buf(),
            sensor: spec.sensor,
            available: info
                .images
                .iter()
                .map(|i| i.sensor.name().to_string())
                .collect(),
        });
    };
    if (img.height, img.width) != (spec.input_height, spec.input_width) {
        return Err(TrainError::InputShape {
            path: reader.path().to_path_buf(),
            sensor: spec.sensor,
            expected: (spec.input_height, spec.input_width),
            found: (img.height, img.width),
        });
    }
    Ok(())
}

/// Batch inference over a whole dataset, row group by row group: `(scene_id, steering)` in row order.
pub fn predict_dataset(
    policy: &Policy,
    reader: &FrameReader,
    batch: usize,
) -> Result<Vec<(String, f32)>, TrainError> {
    // Sized by the rows as they are read, not by the declared count.
    let mut out = Vec::with_capacity(reader.info().rows.min(1 << 16) as usize);
    for_each_batch(policy, reader, batch, |scenes, raws| {
        let preds = policy.predict_raw(raws)?;
        out.extend(scenes.iter().map(|s| s.to_string()).zip(preds));
        Ok(())
    })?;
    Ok(out)
}

/// One scene's output and features from [`predict_dataset_features`].
#[derive(Clone, Debug, PartialEq)]
pub struct SceneFeatures {
    /// The row's scene id.
    pub scene_id: String,
    /// The policy's steering.
    pub steering: f32,
    /// The output of the feature layer.
    pub features: Vec<f32>,
}

/// [`predict_dataset`] with the output of fully connected layer `layer` for each row, in row order.
pub fn predict_dataset_features(
    policy: &Policy,
    reader: &FrameReader,
    batch: usize,
    layer: usize,
) -> Result<Vec<SceneFeatures>, TrainError> {
    let mut out = Vec::with_capacity(reader.info().rows.min(1 << 16) as usize);
    for_each_batch(policy, reader, batch, |scenes, raws| {
        let (preds, feats) = policy.predict_with_features(raws, layer)?;
        let width = feats.len() / raws.len().max(1);
        for ((s, p), f) in scenes
            .iter()
            .zip(preds)
            .zip(feats.chunks_exact(width.max(1)))
        {
            out.push(SceneFeatures {
                scene_id: s.to_string(),
                steering: p,
                features: f.to_vec(),
            });
        }
        Ok(())
    })?;
    Ok(out)
}

/// Walks a dataset checked against `policy`, row group by row group, handing `visit` batches of at
/// most `batch` rows: their scene ids and their raw images of the policy's sensor.
fn for_each_batch(
    policy: &Policy,
    reader: &FrameReader,
    batch: usize,
    mut visit: impl FnMut(&[&str], &[&[u8]]) -> Result<(), TrainError>,
) -> Result<(), TrainError> {
    check_dataset(policy.spec(), reader)?;
    let batch = batch.max(1);
    let sensor = policy.sensor();
    for g in 0..reader.num_row_groups() {
        let frames = reader.read_row_group(g, &[sensor])?;
        for chunk in frames.chunks(batch) {
            let mut raws = Vec::with_capacity(chunk.len());
            for f in chunk {
                let raw = f
                    .images
                    .get(&sensor)
                    .ok_or_else(|| TrainError::MissingSensor {
                        path: reader.path().to_path_buf(),
                        sensor,
                        available: f.images.keys().map(|s| s.name().to_string()).collect(),
                    })?;
                raws.push(raw.as_slice());
            }
            let scenes: Vec<&str> = chunk.iter().map(|f| f.meta.scene_id.as_str()).collect();
            visit(&scenes, &raws)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{write, Synth};

    fn rgb_policy(seed: u64) -> Policy {
        let spec = PolicySpec::pilotnet(Sensor::Rgb, 32, 64).unwrap();
        Policy::new(spec, Normaliser::standard(Sensor::Rgb), seed).unwrap()
    }

    #[test]
    fn init_is_seeded_and_pytorch_bounded() {
        let (a, b, c) = (
            rgb_policy(1).tensors().unwrap(),
            rgb_policy(1).tensors().unwrap(),
            rgb_policy(2).tensors().unwrap(),
        );
        assert_eq!(a, b);
        assert_ne!(a, c);
        for t in &a {
            let fan_in: usize = if t.name.ends_with("weight") {
                t.shape[1..].iter().product()
            } else {
                0
            };
            if fan_in > 0 {
                let bound = 1.0 / (fan_in as f32).sqrt();
                assert!(t.data.iter().all(|v| v.abs() <= bound), "{}", t.name);
            }
        }
    }

    #[test]
    fn save_load_roundtrip_predicts_identically() {
        let dir = tempfile::tempdir().unwrap();
        let p = rgb_policy(3);
        let path = dir.path().join("m.safetensors");
        p.save(
            &path,
            p.meta("m1", Role::Private, serde_json::json!({"seed": 3})),
        )
        .unwrap();
        let (q, meta) = Policy::load(&path).unwrap();
        assert_eq!(meta.model_id, "m1");
        assert_eq!(q.spec(), p.spec());
        assert_eq!(q.tensors().unwrap(), p.tensors().unwrap());
        let raw: Vec<u8> = (0..32 * 64 * 3).map(|i| (i * 7 % 256) as u8).collect();
        let one = p.predict_one(&raw).unwrap();
        assert_eq!(one, q.predict_one(&raw).unwrap());
        assert!((-1.0..=1.0).contains(&one));
        // Batch and one-frame inference agree.
        let batch = p.predict_raw(&[&raw, &raw]).unwrap();
        assert!((batch[0] - one).abs() < 1e-6 && (batch[1] - one).abs() < 1e-6);
    }

    #[test]
    fn bad_raw_input_is_rejected() {
        let p = rgb_policy(0);
        assert!(matches!(
            p.predict_one(&[0u8; 10]),
            Err(TrainError::RawLength {
                expected: 6144,
                found: 10,
                ..
            })
        ));
    }

    #[test]
    fn model_without_our_architecture_is_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let p = rgb_policy(0);
        let path = dir.path().join("foreign.safetensors");
        let mut meta = p.meta("x", Role::Private, serde_json::Value::Null);
        meta.architecture = serde_json::json!({"family": "resnet"});
        fil_formats::write_model(&path, &meta, &p.tensors().unwrap(), StoreDtype::F32).unwrap();
        let err = Policy::load(&path).unwrap_err();
        assert!(matches!(err, TrainError::NotAPolicy { .. }), "{err}");
        assert!(err.to_string().contains("foreign.safetensors"));
    }

    #[test]
    fn load_refuses_non_finite_tensors_and_flipped_weights_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = rgb_policy(4);
        let path = dir.path().join("m.safetensors");
        p.save(&path, p.meta("m", Role::Private, serde_json::json!({})))
            .unwrap();
        let good = std::fs::read(&path).unwrap();
        let n = good.len();
        // The last four bytes are one stored parameter: NaN there is refused by name.
        let mut nan = good.clone();
        nan[n - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
        let bad = dir.path().join("nan.safetensors");
        std::fs::write(&bad, &nan).unwrap();
        let err = Policy::load(&bad).unwrap_err().to_string();
        assert!(
            err.contains("nan.safetensors") && err.contains("tensor ") && err.contains("NaN"),
            "{err}"
        );
        // A flipped bit in a weight keeps it finite, but the stored model_hash no longer matches.
        let mut flipped = good.clone();
        flipped[n - 2] ^= 0x01;
        let bad = dir.path().join("flipped.safetensors");
        std::fs::write(&bad, &flipped).unwrap();
        let err = Policy::load(&bad).unwrap_err().to_string();
        assert!(
            err.contains("flipped.safetensors") && err.contains("model_hash"),
            "{err}"
        );
    }

    #[test]
    fn load_refuses_non_finite_normalisation() {
        let dir = tempfile::tempdir().unwrap();
        let p = rgb_policy(5);
        let path = dir.path().join("norm.safetensors");
        let mut meta = p.meta("n", Role::Private, serde_json::json!({}));
        // 1e39 is a valid JSON number that overflows f32 to +inf.
        meta.normalisation["mean"] = serde_json::json!([1e39, 0.0, 0.0]);
        fil_formats::write_model(&path, &meta, &p.tensors().unwrap(), StoreDtype::F32).unwrap();
        let err = Policy::load(&path).unwrap_err();
        assert!(matches!(err, TrainError::NotAPolicy { .. }), "{err}");
        assert!(err.to_string().contains("non-finite"), "{err}");
    }

    #[test]
    fn dataset_checks_sensor_and_shape() {
        let dir = tempfile::tempdir().unwrap();
        let (path, _) = write(
            dir.path(),
            "d.parquet",
            &Synth {
                sensors: vec![Sensor::Depth],
                episodes: 1,
                frames_per_episode: 4,
                ..Synth::default()
            },
        );
        let reader = FrameReader::open(&path).unwrap();
        let err = predict_dataset(&rgb_policy(0), &reader, 4).unwrap_err();
        assert!(
            matches!(
                err,
                TrainError::MissingSensor {
                    sensor: Sensor::Rgb,
                    ..
                }
            ),
            "{err}"
        );
        let spec = PolicySpec::pilotnet(Sensor::Depth, 48, 64).unwrap();
        let depth = Policy::new(spec, Normaliser::standard(Sensor::Depth), 0).unwrap();
        let err = predict_dataset(&depth, &reader, 4).unwrap_err();
        assert!(
            matches!(
                err,
                TrainError::InputShape {
                    expected: (48, 64),
                    found: (32, 64),
                    ..
                }
            ),
            "{err}"
        );
        let spec = PolicySpec::pilotnet(Sensor::Depth, 32, 64).unwrap();
        let norm = Normaliser::from_dataset(reader.info(), Sensor::Depth);
        assert_eq!(norm.encoding, "depth-height");
        assert!(Normaliser::depth_inverse_from_dataset(reader.info()).depth_scale_m > 1.0);
        let depth = Policy::new(spec, norm, 0).unwrap();
        let preds = predict_dataset(&depth, &reader, 3).unwrap();
        assert_eq!(preds.len(), 4);
        assert_eq!(preds[0].0, "syn-e000-f00000");
    }

    #[test]
    fn new_rejects_normaliser_for_another_sensor() {
        let spec = PolicySpec::pilotnet(Sensor::Rgb, 32, 64).unwrap();
        assert!(matches!(
            Policy::new(spec, Normaliser::standard(Sensor::Depth), 0),
            Err(TrainError::Normaliser(_))
        ));
    }
}
