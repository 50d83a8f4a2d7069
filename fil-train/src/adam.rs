//! Adam with the L2 term folded into the gradient, as one pass per parameter tensor.
//!
//! The update is candle's `AdamW` (with weight decay 0), element for element in f32:
//! `m = b1 m + (1 - b1) g`, `v = b2 v + (1 - b2) g^2`,
//! `theta -= lr * (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps)`, with `g` the data gradient plus
//! `l2 * theta` (the gradient of `l2/2 * ||theta||^2`). candle's version runs about a dozen
//! tensor operations per parameter, each allocating a full-size tensor; this one reads the
//! parameter and its gradient in place, keeps the moments in plain vectors and writes the
//! parameter once.

use std::collections::BTreeMap;

use candle_core::{Tensor, Var};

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
        total += d
            .as_slice()
            .iter()
            .map(|&x| (x as f64) * (x as f64))
            .sum::<f64>();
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

    /// One update from `grads` (by parameter name), each gradient plus `l2 * theta`. Parameters
    /// without a gradient in `grads` are left as they are (their moments too).
    pub fn step(&mut self, grads: &BTreeMap<String, Vec<f32>>, l2: f64) -> Result<(), TrainError> {
        self.steps += 1;
        let c = self.cfg;
        let lr = c.lr as f32;
        let (b1, b2, eps) = (c.beta1 as f32, c.beta2 as f32, c.eps as f32);
        let scale_m = (1.0 / (1.0 - c.beta1.powi(self.steps))) as f32;
        let scale_v = (1.0 / (1.0 - c.beta2.powi(self.steps))) as f32;
        let l2 = l2 as f32;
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
            // The read view ends with this block, before `set` takes the write lock.
            let next = {
                let theta = TensorData::of(slot.var.as_tensor())?;
                let mut next = Vec::with_capacity(g.len());
                for (((&t, &g), m), v) in theta
                    .as_slice()
                    .iter()
                    .zip(g)
                    .zip(&mut slot.m)
                    .zip(&mut slot.v)
                {
                    let g = if l2 != 0.0 { g + l2 * t } else { g };
                    *m = *m * b1 + g * (1.0 - b1);
                    *v = *v * b2 + g * g * (1.0 - b2);
                    let step = (*m * scale_m) / ((*v * scale_v).sqrt() + eps);
                    next.push(t - step * lr);
                }
                next
            };
            let shape = slot.var.shape().clone();
            slot.var
                .set(&Tensor::from_vec(next, shape, slot.var.device())?)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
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
