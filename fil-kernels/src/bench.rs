//! A self-contained PilotNet-shaped benchmark: training (forward, MSE, backward, AdamW) and
//! inference (batch and batch-1) on random data, with these kernels or with candle's stock conv2d.
//!
//! The network: conv 5x5/2 -> 24, 36, 48; conv 3x3/1 -> 64, 64; flatten; FC 100, 50, 10, 1; ELU
//! after every layer but the last. Padding is 0 when the input is large enough for that (at least
//! 61 x 61); smaller inputs use padding 2 on the 5x5 and 1 on the 3x3 layers
//! (see [`pilotnet_paddings`]). `scripts/bench_torch.py` builds the same network.

use crate::conv::conv2d_elu;
use crate::error::KernelError;
use crate::geometry::ConvGeometry;
use crate::kernel::{conv2d_backward, conv2d_forward, Activation, Needs};
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use std::time::{Duration, Instant};

/// Throughputs measured by [`bench_pilotnet`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BenchResult {
    /// Training samples per second (forward, loss, backward, AdamW step).
    pub train_samples_per_s: f64,
    /// Inference samples per second at the benchmark's batch size.
    pub infer_samples_per_s: f64,
    /// Inference frames per second, one frame at a time.
    pub infer1_frames_per_s: f64,
}

/// Which convolution the benchmark network uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConvImpl {
    /// [`crate::conv2d_elu`].
    Fil,
    /// candle's `Tensor::conv2d`, then bias and `elu` as separate ops.
    CandleStock,
}

/// Conv layers: (out channels, kernel, stride).
pub const PILOTNET_CONVS: [(usize, usize, usize); 5] =
    [(24, 5, 2), (36, 5, 2), (48, 5, 2), (64, 3, 1), (64, 3, 1)];
/// Dense layer widths after the flattened conv features.
pub const PILOTNET_FCS: [usize; 4] = [100, 50, 10, 1];

/// Paddings `(5x5 layers, 3x3 layers)`: `(0, 0)` when the unpadded network fits the input
/// (height and width at least 61), otherwise `(2, 1)`.
pub fn pilotnet_paddings(height: usize, width: usize) -> (usize, usize) {
    if height.min(width) >= 61 {
        (0, 0)
    } else {
        (2, 1)
    }
}

/// Geometries of the five conv layers for an input `[batch, channels, height, width]`.
pub fn pilotnet_geometries(
    batch: usize,
    channels: usize,
    height: usize,
    width: usize,
) -> Result<Vec<ConvGeometry>, KernelError> {
    let (p5, p3) = pilotnet_paddings(height, width);
    let mut shape = [batch, channels, height, width];
    let mut out = Vec::new();
    for &(o, k, s) in &PILOTNET_CONVS {
        let p = if k == 5 { p5 } else { p3 };
        let g = ConvGeometry::new(&shape, &[o, shape[1], k, k], s, p)
            .map_err(|e| KernelError::Bench(format!("input {height}x{width}: {e}")))?;
        shape = [batch, o, g.oh, g.ow];
        out.push(g);
    }
    Ok(out)
}

/// Largest `|a - b|` over `max(1e-3, max |b|)`: how far `a` is from the reference `b`, relative
/// to `b`'s scale (the tests' measure for kernels that sum in another order).
pub fn max_rel_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "compared slices differ in length");
    let scale = b.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
    a.iter()
        .zip(b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

/// Seeded class indices in `-1..=classes` (one per value; `-1` and `classes` stand for all-zero
/// pixels), the input of [`crate::gather`] (tests).
pub fn class_indices(len: usize, classes: usize, seed: u64) -> Vec<f32> {
    noise(len, seed)
        .iter()
        .map(|v| ((v.abs() * 997.0) as usize % (classes + 2)) as f32 - 1.0)
        .collect()
}

/// The one-hot tensor `[n, classes, hw]` of `[n, hw]` class indices (an index outside
/// `0..classes` gives an all-zero pixel): what [`crate::gather`] computes on without building it.
pub fn one_hot(indices: &[f32], classes: usize, hw: usize) -> Vec<f32> {
    let mut x = vec![0.0; indices.len() * classes];
    for (p, &t) in indices.iter().enumerate() {
        if t >= 0.0 && (t as usize) < classes {
            x[((p / hw) * classes + t as usize) * hw + p % hw] = 1.0;
        }
    }
    x
}

/// Deterministic values in [-1, 1) from a seed (xorshift), for weights and data (benchmarks and
/// tests).
pub fn noise(len: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..len)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 23) as f32 - 1.0
        })
        .collect()
}

/// The benchmark network's parameters.
struct PilotNet {
    /// (weight, bias, stride, padding)
    convs: Vec<(Var, Var, usize, usize)>,
    /// (weight [out, in], bias [out])
    fcs: Vec<(Var, Var)>,
}

impl PilotNet {
    fn new(channels: usize, height: usize, width: usize) -> candle_core::Result<Self> {
        let geoms = pilotnet_geometries(1, channels, height, width)?;
        let dev = Device::Cpu;
        let mut seed = 1;
        let mut param = |shape: &[usize], fan_in: usize| -> candle_core::Result<Var> {
            seed += 1;
            let bound = 1.0 / (fan_in as f32).sqrt();
            let v: Vec<f32> = noise(shape.iter().product(), seed)
                .into_iter()
                .map(|v| v * bound)
                .collect();
            Var::from_vec(v, shape, &dev)
        };
        let mut convs = Vec::new();
        for g in &geoms {
            let w = param(&[g.o, g.c, g.k, g.k], g.ckk())?;
            let b = param(&[g.o], g.ckk())?;
            convs.push((w, b, g.stride, g.padding));
        }
        let last = geoms
            .last()
            .ok_or_else(|| KernelError::Bench("no layers".into()))?;
        let mut fan_in = last.o * last.oh * last.ow;
        let mut fcs = Vec::new();
        for &out in &PILOTNET_FCS {
            fcs.push((param(&[out, fan_in], fan_in)?, param(&[out], fan_in)?));
            fan_in = out;
        }
        Ok(Self { convs, fcs })
    }

    fn vars(&self) -> Vec<Var> {
        let c = self
            .convs
            .iter()
            .flat_map(|(w, b, _, _)| [w.clone(), b.clone()]);
        c.chain(self.fcs.iter().flat_map(|(w, b)| [w.clone(), b.clone()]))
            .collect()
    }

    /// Forward pass; `track` false runs on detached parameters (no graph, inference).
    fn forward(&self, x: &Tensor, imp: ConvImpl, track: bool) -> candle_core::Result<Tensor> {
        let t = |v: &Var| {
            if track {
                v.as_tensor().clone()
            } else {
                v.as_tensor().detach()
            }
        };
        let mut h = x.clone();
        for (w, b, s, p) in &self.convs {
            let (w, b) = (t(w), t(b));
            h = match imp {
                ConvImpl::Fil => conv2d_elu(&h, &w, Some(&b), *s, *p)?,
                ConvImpl::CandleStock => h
                    .conv2d(&w, *p, *s, 1, 1)?
                    .broadcast_add(&b.reshape((1, b.dims()[0], 1, 1))?)?
                    .elu(1.0)?,
            };
        }
        let mut h = h.flatten_from(1)?;
        let last = self.fcs.len() - 1;
        for (i, (w, b)) in self.fcs.iter().enumerate() {
            h = h.matmul(&t(w).t()?)?.broadcast_add(&t(b))?;
            if i < last {
                h = h.elu(1.0)?;
            }
        }
        Ok(h)
    }
}

/// Runs `step` until `seconds` have passed (at least twice, after one warm-up call) and returns
/// calls per second.
fn rate(
    seconds: f64,
    mut step: impl FnMut() -> candle_core::Result<()>,
) -> candle_core::Result<f64> {
    step()?;
    let budget = Duration::from_secs_f64(seconds.max(0.0));
    let start = Instant::now();
    let mut calls = 0u64;
    while calls < 2 || start.elapsed() < budget {
        step()?;
        calls += 1;
    }
    Ok(calls as f64 / start.elapsed().as_secs_f64())
}

fn random_input(
    batch: usize,
    height: usize,
    width: usize,
    seed: u64,
) -> candle_core::Result<Tensor> {
    Tensor::from_vec(
        noise(batch * 3 * height * width, seed),
        (batch, 3, height, width),
        &Device::Cpu,
    )
}

/// Training samples per second of the PilotNet-shaped network on a 3-channel `height x width`
/// input: forward, MSE loss, backward and an AdamW step per batch, for about `seconds`.
pub fn bench_train(
    height: usize,
    width: usize,
    batch: usize,
    seconds: f64,
    imp: ConvImpl,
) -> candle_core::Result<f64> {
    let net = PilotNet::new(3, height, width)?;
    let mut opt = AdamW::new(
        net.vars(),
        ParamsAdamW {
            lr: 1e-4,
            ..Default::default()
        },
    )?;
    let x = random_input(batch, height, width, 11)?;
    let y = Tensor::from_vec(noise(batch, 12), (batch, 1), &Device::Cpu)?;
    let steps = rate(seconds, || {
        let loss = (net.forward(&x, imp, true)? - &y)?.sqr()?.mean_all()?;
        opt.backward_step(&loss)
    })?;
    Ok(steps * batch as f64)
}

/// Inference samples per second at batch size `batch` (1 gives the one-frame-at-a-time rate).
pub fn bench_infer(
    height: usize,
    width: usize,
    batch: usize,
    seconds: f64,
    imp: ConvImpl,
) -> candle_core::Result<f64> {
    let net = PilotNet::new(3, height, width)?;
    let x = random_input(batch, height, width, 13)?;
    let calls = rate(seconds, || {
        let out = net.forward(&x, imp, false)?;
        out.to_dtype(DType::F32).map(|_| ())
    })?;
    Ok(calls * batch as f64)
}

/// All three figures for the fast kernels; `seconds` is spent on each.
pub fn bench_pilotnet(
    height: usize,
    width: usize,
    batch: usize,
    seconds: f64,
) -> candle_core::Result<BenchResult> {
    bench_pilotnet_with(height, width, batch, seconds, ConvImpl::Fil)
}

/// All three figures for the chosen convolution; `seconds` is spent on each.
pub fn bench_pilotnet_with(
    height: usize,
    width: usize,
    batch: usize,
    seconds: f64,
    imp: ConvImpl,
) -> candle_core::Result<BenchResult> {
    Ok(BenchResult {
        train_samples_per_s: bench_train(height, width, batch, seconds, imp)?,
        infer_samples_per_s: bench_infer(height, width, batch, seconds, imp)?,
        infer1_frames_per_s: bench_infer(height, width, 1, seconds, imp)?,
    })
}

/// Time spent in one conv layer's kernels (fused bias + ELU), averaged over the profiled calls.
#[derive(Debug, Clone, PartialEq)]
pub struct LayerProfile {
    /// The layer's geometry.
    pub geometry: ConvGeometry,
    /// Median milliseconds per forward call.
    pub forward_ms: f64,
    /// Median milliseconds per backward call (weight, bias and, except for the first layer, input gradient).
    pub backward_ms: f64,
    /// Forward GFLOP/s (2 flops per multiply-add).
    pub forward_gflops: f64,
}

/// Median milliseconds of `iters` timed calls of `f` (the median shrugs off a busy machine's
/// slow calls).
fn median_ms(iters: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..iters)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

/// Profiles each conv layer's forward and backward kernels at the benchmark's shapes: the median
/// of `iters` calls each.
pub fn profile_conv_layers(
    height: usize,
    width: usize,
    batch: usize,
    iters: usize,
) -> Result<Vec<LayerProfile>, KernelError> {
    let iters = iters.max(1);
    let geoms = pilotnet_geometries(batch, 3, height, width)?;
    let mut out = Vec::new();
    for (i, g) in geoms.iter().enumerate() {
        let x = noise(g.n * g.c * g.hw(), 20 + i as u64);
        let w: Vec<f32> = noise(g.o * g.ckk(), 30 + i as u64)
            .into_iter()
            .map(|v| v * 0.1)
            .collect();
        let b = noise(g.o, 40 + i as u64);
        let y = conv2d_forward(g, &x, &w, Some(&b), Activation::Elu);
        let forward_ms = median_ms(iters, || {
            std::hint::black_box(conv2d_forward(g, &x, &w, Some(&b), Activation::Elu));
        });
        let needs = Needs {
            input: i > 0,
            weight: true,
            bias: true,
        };
        let backward_ms = median_ms(iters, || {
            std::hint::black_box(conv2d_backward(g, &x, &w, &y, &y, Activation::Elu, needs));
        });
        let forward_gflops = 2.0 * g.macs() as f64 / (forward_ms * 1e6);
        out.push(LayerProfile {
            geometry: *g,
            forward_ms,
            backward_ms,
            forward_gflops,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geometries_for_both_benchmark_sizes() {
        let g = pilotnet_geometries(32, 3, 66, 200).unwrap();
        assert_eq!((g[4].oh, g[4].ow), (1, 18));
        let g = pilotnet_geometries(32, 3, 32, 64).unwrap();
        assert_eq!((g[4].o, g[4].oh, g[4].ow), (64, 4, 8));
    }

    #[test]
    fn fil_and_stock_networks_agree() {
        let net = PilotNet::new(3, 64, 72).unwrap();
        let x = random_input(2, 64, 72, 5).unwrap();
        let a = net.forward(&x, ConvImpl::Fil, false).unwrap();
        let b = net.forward(&x, ConvImpl::CandleStock, false).unwrap();
        let d = (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(d < 1e-4, "{d}");
    }

    #[test]
    fn a_short_benchmark_reports_positive_rates() {
        let r = bench_pilotnet(32, 40, 4, 0.0).unwrap();
        assert!(
            r.train_samples_per_s > 0.0
                && r.infer_samples_per_s > 0.0
                && r.infer1_frames_per_s > 0.0
        );
    }
}
