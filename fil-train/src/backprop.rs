//! The policy's forward and backward passes written out by hand on `fil-kernels` slices, for
//! training steps and inference.
//!
//! The network is a chain (conv + ELU layers, flatten, dense + ELU layers, a tanh output), so its
//! backward pass needs no graph: each layer's output is kept from the forward pass and the
//! gradient walks back down the chain. This skips what candle's autograd adds on top of the
//! kernels (a zero tensor and an addition for every gradient it stores, one allocation per
//! element-wise operation), which cost about as much as the convolutions' own backward pass.
//! Gradients are computed only for trainable parameters, and none below the lowest trainable
//! layer. `Policy::forward` (candle autograd) is the reference the tests compare with.
//!
//! A batch with at least [`MIN_SHARD_IMAGES`] images per thread runs as one shard of images per
//! thread, each through the whole network on one thread (`fil_kernels::team`, the kernels
//! serial inside), and the shards' gradients are summed in shard order; smaller batches run as
//! one shard with each layer split over the threads.

use std::collections::{BTreeMap, BTreeSet};

use candle_core::Var;
use fil_kernels::dense::{linear_backward, linear_forward};
use fil_kernels::gather::{onehot_conv2d_backward, onehot_conv2d_forward};
use fil_kernels::kernel::{
    conv2d_backward_with, conv2d_forward_with, serially, Activation, ConvWeights, Needs, Path,
};
use fil_kernels::{simd, team, ConvGeometry};

use crate::error::TrainError;
use crate::spec::PolicySpec;
use crate::view::TensorData;

/// One layer's parameters, borrowed from the policy's variables.
struct Layer<'a> {
    weight: String,
    bias: String,
    w: TensorData<'a>,
    b: TensorData<'a>,
}

/// The network's parameters (read-locked while the `Net` lives) and shapes.
pub(crate) struct Net<'a> {
    spec: PolicySpec,
    convs: Vec<Layer<'a>>,
    fcs: Vec<Layer<'a>>,
}

/// Every layer's output from [`Net::forward`], per shard of the batch.
pub(crate) struct Activations {
    /// `(first image, the shard's activations)`, in batch order.
    shards: Vec<(usize, ShardActs)>,
    /// The network's output for the whole batch.
    out: Vec<f32>,
}

/// Every layer's output for one shard of the batch (`fc.last()` is the steering).
struct ShardActs {
    n: usize,
    geoms: Vec<ConvGeometry>,
    conv: Vec<Vec<f32>>,
    fc: Vec<Vec<f32>>,
}

impl Activations {
    /// The network's output, one steering value per input.
    pub fn output(&self) -> &[f32] {
        &self.out
    }

    /// The output of fully connected layer `layer` (after its activation) for the whole batch,
    /// `[n, width]` row-major in batch order; `None` past the last layer.
    pub fn fc_output(&self, layer: usize) -> Option<Vec<f32>> {
        let mut out = Vec::new();
        for (_, a) in &self.shards {
            out.extend_from_slice(a.fc.get(layer)?);
        }
        Some(out)
    }
}

/// Fewest images per shard: below this a batch runs as one shard, each layer split over the
/// threads instead.
const MIN_SHARD_IMAGES: usize = 4;

/// How many shards a batch of `n` runs as: one per rayon thread where each gets
/// [`MIN_SHARD_IMAGES`], else one. Shards run the whole network on their images in one thread,
/// so each layer's output stays in the cache of the core that made it and the threads meet
/// only once per pass, not once per layer.
pub(crate) fn shard_count(n: usize) -> usize {
    let threads = rayon::current_num_threads().max(1);
    if n >= MIN_SHARD_IMAGES * threads {
        threads
    } else {
        1
    }
}

/// Image range of shard `i` of `shards` in a batch of `n`.
pub(crate) fn shard_range(n: usize, shards: usize, i: usize) -> std::ops::Range<usize> {
    n * i / shards..n * (i + 1) / shards
}

impl<'a> Net<'a> {
    /// The current parameters of a policy with this spec, borrowed (no copy); each must have
    /// the size the spec gives it.
    pub fn load(spec: &PolicySpec, vars: &'a BTreeMap<String, Var>) -> Result<Self, TrainError> {
        let shapes = spec.param_shapes();
        let data = |name: &str| -> Result<TensorData<'a>, TrainError> {
            let v = vars
                .get(name)
                .ok_or_else(|| TrainError::Spec(format!("missing parameter {name}")))?;
            let d = TensorData::of(v.as_tensor())?;
            let want: usize = shapes.get(name).map_or(0, |s| s.iter().product());
            if d.as_slice().len() != want {
                return Err(TrainError::Spec(format!(
                    "{name} has {} values, the architecture {want}",
                    d.as_slice().len()
                )));
            }
            Ok(d)
        };
        let layer = |prefix: String| -> Result<Layer<'a>, TrainError> {
            let (weight, bias) = (format!("{prefix}.weight"), format!("{prefix}.bias"));
            Ok(Layer {
                w: data(&weight)?,
                b: data(&bias)?,
                weight,
                bias,
            })
        };
        Ok(Self {
            spec: spec.clone(),
            convs: (0..spec.conv.len())
                .map(|i| layer(format!("conv{i}")))
                .collect::<Result<_, _>>()?,
            fcs: (0..spec.fc.len())
                .map(|i| layer(format!("fc{i}")))
                .collect::<Result<_, _>>()?,
        })
    }

    /// Forward pass on `n` encoded, cropped inputs (`x` is `[n, C, h, w]`, or `[n, h, w]` class
    /// indices where [`PolicySpec::feeds_class_indices`]), in [`shard_count`] shards.
    pub fn forward(&self, x: &[f32], n: usize) -> Result<Activations, TrainError> {
        let per = self.spec.feed_len();
        if x.len() != n * per {
            return Err(TrainError::Spec(format!(
                "input of {} floats for {n} images of {per} floats",
                x.len()
            )));
        }
        let shards = shard_count(n);
        let weights = self.conv_weights();
        let acts: Vec<(usize, ShardActs)> = if shards == 1 {
            vec![(0, self.forward_shard(x, n, &weights)?)]
        } else {
            team::map(shards, |i| {
                let r = shard_range(n, shards, i);
                let xs = &x[r.start * per..r.end * per];
                serially(|| self.forward_shard(xs, r.len(), &weights)).map(|a| (r.start, a))
            })
            .into_iter()
            .collect::<Result<_, _>>()?
        };
        let out = acts
            .iter()
            .flat_map(|(_, a)| a.fc.last().map_or(&[][..], |v| v.as_slice()))
            .copied()
            .collect();
        Ok(Activations { shards: acts, out })
    }

    /// The conv layers' weights, for packing once per pass and sharing between the shards
    /// (their sizes were checked against the spec by [`Net::load`]).
    fn conv_weights(&self) -> Vec<ConvWeights<'_>> {
        let mut c = self.spec.in_channels as usize;
        let mut out = Vec::new();
        for (l, p) in self.spec.conv.iter().zip(&self.convs) {
            let ckk = c * l.kernel * l.kernel;
            out.push(ConvWeights::new(p.w.as_slice(), l.out_channels, ckk));
            c = l.out_channels;
        }
        out
    }

    /// [`Net::forward`] on one shard, with the kernels' own threading.
    fn forward_shard(
        &self,
        x: &[f32],
        n: usize,
        weights: &[ConvWeights<'_>],
    ) -> Result<ShardActs, TrainError> {
        let s = &self.spec;
        let [c0, h0, w0] = s.input_shape();
        let mut shape = [n, c0, h0, w0];
        let (mut geoms, mut conv) = (Vec::new(), Vec::<Vec<f32>>::new());
        for ((l, p), w) in s.conv.iter().zip(&self.convs).zip(weights) {
            let wshape = [l.out_channels, shape[1], l.kernel, l.kernel];
            let g = ConvGeometry::new(&shape, &wshape, l.stride, l.padding)
                .map_err(|e| TrainError::Spec(e.to_string()))?;
            conv.push(match conv.last() {
                None if s.feeds_class_indices() => onehot_conv2d_forward(
                    &g,
                    x,
                    p.w.as_slice(),
                    Some(p.b.as_slice()),
                    Activation::Elu,
                ),
                last => conv2d_forward_with(
                    &g,
                    last.map_or(x, |v| v.as_slice()),
                    w,
                    Some(p.b.as_slice()),
                    Activation::Elu,
                    Path::best(),
                ),
            });
            shape = [n, g.o, g.oh, g.ow];
            geoms.push(g);
        }
        let mut width = shape[1] * shape[2] * shape[3];
        let mut fc = Vec::<Vec<f32>>::new();
        for (i, (&out, p)) in s.fc.iter().zip(&self.fcs).enumerate() {
            let input = fc.last().or(conv.last()).map_or(x, |v| v.as_slice());
            let mut y = linear_forward(input, p.w.as_slice(), p.b.as_slice(), n, width, out);
            if i + 1 == s.fc.len() {
                y.iter_mut().for_each(|v| *v = v.tanh());
            } else {
                simd::bias_elu(&mut y, 0.0);
            }
            fc.push(y);
            width = out;
        }
        Ok(ShardActs { n, geoms, conv, fc })
    }

    /// Gradients of the parameters named in `trainable`, from the forward pass `a` on input `x`
    /// and the gradient `dout` of the objective with respect to the output.
    pub fn backward(
        &self,
        a: &Activations,
        x: &[f32],
        dout: &[f32],
        trainable: &BTreeSet<String>,
    ) -> BTreeMap<String, Vec<f32>> {
        let per = self.spec.feed_len();
        let weights = self.conv_weights();
        let shard = |&(i0, ref s): &(usize, ShardActs)| {
            let (xs, ds) = (&x[i0 * per..(i0 + s.n) * per], &dout[i0..i0 + s.n]);
            self.backward_shard(s, xs, ds, trainable, &weights)
        };
        if a.shards.len() == 1 {
            return shard(&a.shards[0]);
        }
        let parts = team::map(a.shards.len(), |i| serially(|| shard(&a.shards[i])));
        // Summed in shard order, so the result does not depend on scheduling.
        let mut parts = parts.into_iter();
        let mut grads = parts.next().unwrap_or_default();
        for part in parts {
            for (name, g) in part {
                if let Some(sum) = grads.get_mut(&name) {
                    simd::add_assign(sum, &g);
                }
            }
        }
        grads
    }

    /// [`Net::backward`] on one shard.
    fn backward_shard(
        &self,
        a: &ShardActs,
        x: &[f32],
        dout: &[f32],
        trainable: &BTreeSet<String>,
        weights: &[ConvWeights<'_>],
    ) -> BTreeMap<String, Vec<f32>> {
        let n = a.n;
        let mut grads = BTreeMap::new();
        // Layers in chain order (convs, then dense); below the lowest trainable one nothing is
        // needed, not even an input gradient.
        let trains = |l: &Layer<'_>| (trainable.contains(&l.weight), trainable.contains(&l.bias));
        let chain: Vec<&Layer<'_>> = self.convs.iter().chain(&self.fcs).collect();
        let Some(lowest) = chain.iter().position(|l| {
            let (w, b) = trains(l);
            w || b
        }) else {
            return grads;
        };
        let nc = self.convs.len();
        // Gradient with respect to the current layer's pre-activation (dense layers) or output
        // (conv layers, whose kernel applies the ELU derivative itself).
        let last = a.fc.len() - 1;
        let mut g: Vec<f32> = dout
            .iter()
            .zip(&a.fc[last])
            .map(|(&d, &y)| d * (1.0 - y * y))
            .collect();
        for i in (0..self.fcs.len()).rev() {
            let p = &self.fcs[i];
            let out = self.spec.fc[i];
            let input: &[f32] = if i > 0 {
                &a.fc[i - 1]
            } else {
                a.conv.last().map_or(x, |v| v.as_slice())
            };
            let width = input.len() / n.max(1);
            let (w, b) = trains(p);
            let gr = linear_backward(
                input,
                p.w.as_slice(),
                &g,
                (n, width, out),
                nc + i > lowest,
                w || b,
            );
            if let (true, Some(dw)) = (w, gr.weight) {
                grads.insert(p.weight.clone(), dw);
            }
            if let (true, Some(db)) = (b, gr.bias) {
                grads.insert(p.bias.clone(), db);
            }
            let Some(dx) = gr.input else {
                return grads;
            };
            g = if i > 0 {
                let mut dz = vec![0.0; dx.len()];
                simd::elu_grad(&dx, &a.fc[i - 1], &mut dz);
                dz
            } else {
                dx
            };
        }
        for i in (0..nc).rev() {
            let p = &self.convs[i];
            let (w, b) = trains(p);
            let input = if i > 0 { &a.conv[i - 1] } else { x };
            let needs = Needs {
                input: i > lowest,
                weight: w,
                bias: b,
            };
            if i == 0 && self.spec.feeds_class_indices() {
                let (dw, db) =
                    onehot_conv2d_backward(&a.geoms[0], x, &a.conv[0], &g, Activation::Elu, w, b);
                if let Some(dw) = dw {
                    grads.insert(p.weight.clone(), dw);
                }
                if let Some(db) = db {
                    grads.insert(p.bias.clone(), db);
                }
                break;
            }
            let gr = conv2d_backward_with(
                &a.geoms[i],
                input,
                &weights[i],
                &a.conv[i],
                &g,
                Activation::Elu,
                needs,
                Path::best(),
            );
            if let Some(dw) = gr.weight {
                grads.insert(p.weight.clone(), dw);
            }
            if let Some(db) = gr.bias {
                grads.insert(p.bias.clone(), db);
            }
            match gr.input {
                Some(dx) => g = dx,
                None => break,
            }
        }
        grads
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::Policy;
    use crate::preprocess::Normaliser;
    use candle_core::{Device, Tensor};
    use fil_formats::Sensor;
    use fil_kernels::bench::{class_indices, max_rel_diff as rel, noise, one_hot};

    /// The hand-written passes against candle autograd on the same policy, input and targets.
    fn compare(spec: PolicySpec, n: usize, trainable: impl Fn(&str) -> bool) {
        let policy = Policy::new(spec.clone(), Normaliser::standard(spec.sensor), 3).unwrap();
        let trainable: BTreeSet<String> = policy
            .vars()
            .keys()
            .filter(|k| trainable(k))
            .cloned()
            .collect();
        let [c, h, w] = spec.input_shape();
        let dims = [n, c, h, w];
        // The network's feed, and the dense input candle sees: for semantic input, random class
        // indices (-1 and c included: all-zero pixels) and their one-hot encoding.
        let (x, dense) = if spec.feeds_class_indices() {
            let idx = class_indices(n * h * w, c, 5);
            let hot = one_hot(&idx, c, h * w);
            (idx, hot)
        } else {
            let x = noise(dims.iter().product(), 5);
            (x.clone(), x)
        };
        let y = noise(n, 6);
        let xt = Tensor::from_vec(dense, &dims, &Device::Cpu).unwrap();
        let yt = Tensor::from_vec(y.clone(), n, &Device::Cpu).unwrap();
        let pred = policy.forward(&xt, &trainable).unwrap();
        let reference = pred.sub(&yt).unwrap().sqr().unwrap().mean_all().unwrap();
        let store = reference.backward().unwrap();

        let net = Net::load(policy.spec(), policy.vars()).unwrap();
        let acts = net.forward(&x, n).unwrap();
        assert!(rel(acts.output(), &pred.to_vec1::<f32>().unwrap()) < 1e-5);
        let dout: Vec<f32> = acts
            .output()
            .iter()
            .zip(&y)
            .map(|(p, t)| 2.0 * (p - t) / n as f32)
            .collect();
        let grads = net.backward(&acts, &x, &dout, &trainable);
        assert_eq!(
            grads.keys().cloned().collect::<BTreeSet<_>>(),
            trainable,
            "a gradient for exactly the trainable parameters"
        );
        for (name, g) in &grads {
            let want = store
                .get(policy.vars()[name].as_tensor())
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let e = rel(g, &want);
            assert!(e < 1e-4, "{name}: {e}");
        }
    }

    #[test]
    fn gradients_match_candle_autograd() {
        let all = |_: &str| true;
        compare(PolicySpec::pilotnet(Sensor::Rgb, 32, 64).unwrap(), 4, all);
        compare(
            PolicySpec::pilotnet(Sensor::Depth, 66, 200).unwrap(),
            2,
            all,
        );
        compare(PolicySpec::vgg(Sensor::Semantic, 24, 40).unwrap(), 3, all);
        compare(
            PolicySpec::pilotnet(Sensor::Semantic, 66, 200).unwrap(),
            2,
            all,
        );
    }

    #[test]
    fn sharded_batches_match_candle_autograd() {
        // Three threads and 13 images: three shards of 4, 4 and 5 images, run on the pool.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        pool.install(|| {
            assert_eq!(shard_count(13), 3);
            assert_eq!(shard_count(11), 1);
            let spec = PolicySpec::pilotnet(Sensor::Rgb, 32, 64).unwrap();
            compare(spec.clone(), 13, |_| true);
            compare(spec, 13, |k| k.starts_with("fc") || k == "conv4.bias");
        });
    }

    #[test]
    fn frozen_layers_get_no_gradient() {
        let spec = PolicySpec::pilotnet(Sensor::Rgb, 32, 64).unwrap();
        compare(spec.clone(), 3, |k| k.starts_with("fc"));
        compare(spec.clone(), 3, |k| {
            k.starts_with("fc2") || k.starts_with("fc3")
        });
        compare(spec.clone(), 3, |k| {
            k == "conv3.weight" || k.starts_with("fc0")
        });
        compare(spec, 2, |_| false);
    }

    #[test]
    fn a_wrong_input_size_is_an_error() {
        let spec = PolicySpec::pilotnet(Sensor::Rgb, 32, 64).unwrap();
        let policy = Policy::new(spec.clone(), Normaliser::standard(spec.sensor), 3).unwrap();
        let net = Net::load(policy.spec(), policy.vars()).unwrap();
        assert!(net.forward(&[0.0; 10], 1).is_err());
    }
}
