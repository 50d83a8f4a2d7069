//! Throughput benchmark behind `fil bench train`: training steps, batch inference and batch-1
//! inference of a network on synthetic inputs (seeded random raw images), single process.

/// The machine's FMA peak in FLOP/s (re-exported from `fil_kernels::peak`), to set the rates
/// against.
pub use fil_kernels::peak::fma_peak_flops;
use std::collections::BTreeSet;
use std::time::Instant;

use fil_formats::Sensor;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::adam::{Adam, AdamConfig};
use crate::error::TrainError;
use crate::loader::{encode_batch, Payload, Sample};
use crate::policy::Policy;
use crate::preprocess::Normaliser;
use crate::spec::PolicySpec;
use crate::train::step;

/// One of the three measurements of [`bench`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Measure {
    /// Training steps: encoding the batch's raw images, forward, backward, Adam step, L2 term;
    /// all layers trainable.
    Train,
    /// Batch inference (`predict_raw`, preprocessing included).
    Infer,
    /// Batch-1 inference (`predict_one`, as in closed-loop driving).
    Infer1,
}

impl Measure {
    /// All three, in the order they run.
    pub const ALL: [Measure; 3] = [Measure::Train, Measure::Infer, Measure::Infer1];
}

/// Measured throughput; `None` for what was not measured.
#[derive(Clone, Debug, Serialize)]
pub struct TrainBench {
    /// Training samples per second (encoding the raw batch, forward, backward, Adam step, L2
    /// term; all layers trainable).
    pub train_samples_per_s: Option<f64>,
    /// Batch inference samples per second (`predict_raw`, preprocessing included).
    pub infer_samples_per_s: Option<f64>,
    /// Batch-1 inference frames per second (`predict_one`, as in closed-loop driving).
    pub infer1_frames_per_s: Option<f64>,
}

/// Runs each measurement of `which` for about `seconds / which.len()` (after one warm-up
/// iteration, and at least two timed iterations) in a rayon pool of `threads` threads (0 = all
/// cores).
pub fn bench(
    spec: &PolicySpec,
    batch: usize,
    threads: usize,
    seconds: f64,
    which: &[Measure],
) -> Result<TrainBench, TrainError> {
    if batch == 0 {
        return Err(TrainError::Config(
            "benchmark batch must be at least 1".into(),
        ));
    }
    let policy = Policy::new(spec.clone(), Normaliser::standard(spec.sensor), 0)?;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let raws: Vec<Vec<u8>> = (0..batch).map(|_| random_raw(spec, &mut rng)).collect();
    let refs: Vec<&[u8]> = raws.iter().map(Vec::as_slice).collect();
    let samples: Vec<Sample> = raws
        .iter()
        .map(|r| Sample {
            x: Payload::Raw(r.clone()),
            y: rng.random_range(-1.0..1.0),
            w: 1.0,
            kind: None,
        })
        .collect();
    let encoder = policy.encoder();
    let mut xs = Vec::new();
    let trainable: BTreeSet<String> = policy.vars().keys().cloned().collect();
    let vars: Vec<_> = policy.vars().values().cloned().collect();
    let named: Vec<_> = policy
        .vars()
        .iter()
        .map(|(n, v)| (n.clone(), v.clone()))
        .collect();
    let mut opt = [Adam::new(named, AdamConfig::with_lr(1e-3))];
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| TrainError::Thread(e.to_string()))?;
    let budget = (seconds / which.len().max(1) as f64).max(0.0);
    let wants = |m: Measure| which.contains(&m);
    pool.install(|| {
        let mut out = TrainBench {
            train_samples_per_s: None,
            infer_samples_per_s: None,
            infer1_frames_per_s: None,
        };
        if wants(Measure::Train) {
            out.train_samples_per_s = Some(per_second(budget, batch, || {
                encode_batch(&encoder, &samples, &[], &mut xs)?;
                step(&policy, &trainable, &vars, &mut opt, &xs, &samples, 1e-5).map(|_| ())
            })?);
        }
        if wants(Measure::Infer) {
            out.infer_samples_per_s = Some(per_second(budget, batch, || {
                policy.predict_raw(&refs).map(|_| ())
            })?);
        }
        if wants(Measure::Infer1) {
            out.infer1_frames_per_s = Some(per_second(budget, 1, || {
                policy.predict_one(refs[0]).map(|_| ())
            })?);
        }
        Ok(out)
    })
}

fn per_second(
    budget: f64,
    per_iter: usize,
    mut f: impl FnMut() -> Result<(), TrainError>,
) -> Result<f64, TrainError> {
    f()?;
    let start = Instant::now();
    let mut iters = 0u64;
    while iters < 2 || start.elapsed().as_secs_f64() < budget {
        f()?;
        iters += 1;
    }
    Ok((iters * per_iter as u64) as f64 / start.elapsed().as_secs_f64())
}

fn random_raw(spec: &PolicySpec, rng: &mut ChaCha8Rng) -> Vec<u8> {
    let pixels = spec.input_height as usize * spec.input_width as usize;
    match spec.sensor {
        Sensor::Rgb => (0..pixels * 3).map(|_| rng.random()).collect(),
        Sensor::Depth => (0..pixels)
            .flat_map(|_| rng.random_range(0.5f32..60.0).to_le_bytes())
            .collect(),
        Sensor::Semantic => (0..pixels)
            .map(|_| rng.random_range(0..crate::preprocess::SEMANTIC_CLASSES as u8))
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bench_reports_positive_rates() {
        let spec = PolicySpec::pilotnet(Sensor::Rgb, 32, 64).unwrap();
        let b = bench(&spec, 4, 1, 0.0, &Measure::ALL).unwrap();
        let rates = [
            b.train_samples_per_s,
            b.infer_samples_per_s,
            b.infer1_frames_per_s,
        ];
        assert!(rates.iter().all(|r| r.is_some_and(|r| r > 0.0)));
        let b = bench(&spec, 4, 1, 0.0, &[Measure::Infer]).unwrap();
        assert!(b.train_samples_per_s.is_none() && b.infer1_frames_per_s.is_none());
        assert!(b.infer_samples_per_s.is_some_and(|r| r > 0.0));
        assert!(bench(&spec, 0, 1, 0.0, &Measure::ALL).is_err());
    }
}
