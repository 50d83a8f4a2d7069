//! Adam with the L2 term folded into the gradient, as one pass per parameter tensor.
//!
//! The update is candle's `AdamW` (with weight decay 0), element for element in f32:
//! `m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2`,
//! `theta -= lr * (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps)`, with `g` the data gradient plus
//! `l2 * theta` (the gradient of `l2/2 * ||theta||^2`). candle's version runs about a dozen
//! tensor operations per parameter, each allocating a full-size tensor; this one is one
//! vectorised pass (`fil_kernels::simd::adam_update`) over the parameter in its variable's
//! storage, with the moments in plain vectors, split over the threads for large parameters.

use std::collections::BTreeMap;

use std::cell::RefCell;

use candle_core::{CpuStorage, InplaceOp1, Layout, Var};
use fil_kernels::simd::{self, AdamStep};
use fil_kernels::team;

use crate::error::TrainError;
use crate::view::TensorData;

/// Adam's constants (PyTorch's and candle's defaults but the learning rate).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Added to the root of the second moment.
    pub eps: f64,
}

impl AdamConfig {
    /// The defaults (`0.9`, `0.999`, `1e-8`) with learning rate `lr`.
    pub fn with_lr(lr: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// One parameter and its moments.
struct Slot {
    name: String,
    var: Var,
    m: Vec<f32>,
    v: Vec<f32>,
}

/// Adam over a fixed set of parameters.
pub struct Adam {
    slots: Vec<Slot>,
    cfg: AdamConfig,
    steps: i32,
}

/// `sum(theta^2)` over the parameters, in f64.
pub fn sum_of_squares(vars: &[Var]) -> Result<f64, TrainError> {
    let mut total = 0.0;
    for v in vars {
        let d = TensorData::of(v.as_tensor())?;
        total += simd::sum_squares(d.as_slice());
    }
    Ok(total)
}

impl Adam {
    /// Adam over the named parameters `vars` (zero moments).
    pub fn new(vars: Vec<(String, Var)>, cfg: AdamConfig) -> Self {
        let slots = vars
            .into_iter()
            .map(|(name, var)| {
                let n = var.elem_count();
                Slot {
                    name,
                    var,
                    m: vec![0.0; n],
                    v: vec![0.0; n],
                }
            })
            .collect();
        Self {
            slots,
            cfg,
            steps: 0,
        }
    }

    /// Changes the learning rate of the next steps (a schedule); the moments are kept.
    pub fn set_lr(&mut self, lr: f64) {
        self.cfg.lr = lr;
    }

    /// One update from `grads` (by parameter name), each gradient plus `l2 * theta`. Parameters
    /// without a gradient in `grads` are left as they are (their moments too).
    ///
    /// Each parameter is updated in place in its variable's storage, large ones split over the
    /// threads (element-wise, so the result does not depend on the split).
    pub fn step(&mut self, grads: &BTreeMap<String, Vec<f32>>, l2: f64) -> Result<(), TrainError> {
        self.steps += 1;
        let c = self.cfg;
        let consts = AdamStep {
            lr: c.lr as f32,
            beta1: c.beta1 as f32,
            beta2: c.beta2 as f32,
            eps: c.eps as f32,
            scale_m: (1.0 / (1.0 - c.beta1.powi(self.steps))) as f32,
            scale_v: (1.0 / (1.0 - c.beta2.powi(self.steps))) as f32,
            l2: l2 as f32,
        };
        for slot in &mut self.slots {
            let Some(g) = grads.get(&slot.name) else {
                continue;
            };
            if g.len() != slot.m.len() {
                return Err(TrainError::Config(format!(
                    "gradient of {} has {} values for {} parameters",
                    slot.name,
                    g.len(),
                    slot.m.len()
                )));
            }
            let op = Update {
                g,
                moments: RefCell::new((&mut slot.m, &mut slot.v)),
                consts,
            };
            slot.var.as_tensor().inplace_op1(&op)?;
        }
        Ok(())
    }
}

/// Fewest elements of a parameter whose update is split over the threads.
const MIN_PARALLEL: usize = 32 * 1024;

/// One parameter's Adam update, run by candle on the variable's own storage.
struct Update<'a> {
    g: &'a [f32],
    moments: RefCell<(&'a mut Vec<f32>, &'a mut Vec<f32>)>,
    consts: AdamStep,
}

impl InplaceOp1 for Update<'_> {
    fn name(&self) -> &'static str {
        "fil-adam"
    }

    fn cpu_fwd(&self, storage: &mut CpuStorage, layout: &Layout) -> candle_core::Result<()> {
        let (CpuStorage::F32(data), Some((a, b))) = (storage, layout.contiguous_offsets()) else {
            candle_core::bail!("fil-adam: expected a contiguous f32 parameter")
        };
        let theta = &mut data[a..b];
        let mut moments = self.moments.borrow_mut();
        let (m, v) = &mut *moments;
        if theta.len() != self.g.len() || m.len() != theta.len() || v.len() != theta.len() {
            candle_core::bail!("fil-adam: parameter, gradient and moments differ in size")
        }
        let c = self.consts;
        let threads = rayon::current_num_threads().max(1);
        if theta.len() < MIN_PARALLEL || threads == 1 {
            simd::adam_update(theta, self.g, m, v, c);
        } else {
            // One contiguous part per thread, on the team (as the network's shards).
            let len = theta.len().div_ceil(threads);
            let parts: Vec<_> = theta
                .chunks_mut(len)
                .zip(self.g.chunks(len))
                .zip(m.chunks_mut(len))
                .zip(v.chunks_mut(len))
                .collect();
            team::map_parts(parts, |(((t, g), m), v)| simd::adam_update(t, g, m, v, c));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};
    use candle_nn::{AdamW, Optimizer, ParamsAdamW};

    #[test]
    fn matches_candles_adamw_with_an_explicit_l2_term() {
        let dev = Device::Cpu;
        let init: Vec<f32> = (0..37).map(|i| ((i * 7) % 11) as f32 / 5.0 - 1.0).collect();
        let target: Vec<f32> = (0..37).map(|i| ((i * 3) % 5) as f32 / 2.0 - 1.0).collect();
        let target = Tensor::from_vec(target, 37, &dev).unwrap();
        let a = Var::from_vec(init.clone(), 37, &dev).unwrap();
        let b = Var::from_vec(init, 37, &dev).unwrap();
        let l2 = 0.05;
        let mut ours = Adam::new(vec![("a".into(), a.clone())], AdamConfig::with_lr(0.01));
        let mut theirs = AdamW::new(
            vec![b.clone()],
            ParamsAdamW {
                lr: 0.01,
                beta1: 0.9,
                beta2: 0.999,
                eps: 1e-8,
                weight_decay: 0.0,
            },
        )
        .unwrap();
        for _ in 0..20 {
            let loss = (a.as_tensor() - &target)
                .unwrap()
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap();
            let g = loss.backward().unwrap();
            let g = g.get(a.as_tensor()).unwrap().to_vec1::<f32>().unwrap();
            ours.step(&BTreeMap::from([("a".to_string(), g)]), l2)
                .unwrap();
            let loss = (b.as_tensor() - &target)
                .unwrap()
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap();
            let reg = (b.as_tensor().sqr().unwrap().sum_all().unwrap() * (l2 / 2.0)).unwrap();
            theirs
                .step(&(loss + reg).unwrap().backward().unwrap())
                .unwrap();
        }
        let (a, b) = (a.to_vec1::<f32>().unwrap(), b.to_vec1::<f32>().unwrap());
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-5, "{x} vs {y}");
        }
        assert!(
            (sum_of_squares(&[Var::from_vec(vec![1.0f32, -2.0], 2, &dev).unwrap()]).unwrap() - 5.0)
                .abs()
                < 1e-12
        );
    }

    #[test]
    fn parameters_without_a_gradient_stay() {
        let dev = Device::Cpu;
        let a = Var::from_vec(vec![1.0f32, 2.0], 2, &dev).unwrap();
        let b = Var::from_vec(vec![3.0f32], 1, &dev).unwrap();
        let named = vec![("a".to_string(), a.clone()), ("b".to_string(), b.clone())];
        let mut opt = Adam::new(named, AdamConfig::with_lr(0.1));
        opt.step(&BTreeMap::from([("a".to_string(), vec![1.0, 1.0])]), 0.0)
            .unwrap();
        assert!(opt
            .step(&BTreeMap::from([("a".to_string(), vec![1.0])]), 0.0)
            .is_err());
        assert_eq!(b.to_vec1::<f32>().unwrap(), vec![3.0]);
        assert_ne!(a.to_vec1::<f32>().unwrap(), vec![1.0, 2.0]);
    }
}
