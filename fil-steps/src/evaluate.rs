//! Closed-loop evaluation: many drives of trained policies in lockstep with batched inference
//! ([`drive_all`]), the worlds a model was trained on ([`training_worlds`]), and the per-model ×
//! weather summary as text ([`summary_table`]).

use crate::driver::PolicyDriver;
use crate::error::{Context, Result};
use crate::sensors::frame_bytes;
use crate::stats::Summary;
use fil_sim::{DriveConfig, DriveReport, DriveState, ExpertTimes, World};
use fil_train::Policy;
use rayon::prelude::*;
use std::collections::BTreeSet;

/// One closed-loop drive of an evaluation.
pub struct Drive<'w> {
    /// Index of the policy that steers.
    pub policy: usize,
    /// The world driven.
    pub world: &'w World,
    /// The expert's times through that world's challenges ([`fil_sim::measure_expert_times`]).
    pub expert: &'w ExpertTimes,
    /// Seed, laps, weather, camera (the policy's input size) and sensor (its own).
    pub cfg: DriveConfig,
    /// What the drive is, for error messages.
    pub what: String,
}

/// Drives every drive with its policy and returns the reports in the order of `drives`.
///
/// Up to `cars` drives (0: all) run in lockstep: at each control tick every car's frame is
/// rendered, in parallel on the current rayon pool, then each policy predicts the steering of all
/// of its cars as one batch. Batch inference gives every row the bits of one-frame inference, and a
/// drive's frames depend only on its own settings, so each report is the one
/// [`fil_sim::drive`] gives with a [`PolicyDriver`]. `cars == 1` runs exactly that, one drive after
/// the other. `done` is called once per finished drive.
pub fn drive_all(
    policies: &[&Policy],
    drives: &[Drive],
    cars: usize,
    done: impl Fn() + Sync,
) -> Result<Vec<DriveReport>> {
    if let Some(d) = drives.iter().find(|d| d.policy >= policies.len()) {
        crate::bail!("{}: no policy {}", d.what, d.policy);
    }
    if cars == 1 {
        return drives
            .iter()
            .map(|d| {
                let mut driver = PolicyDriver::new(policies[d.policy]);
                let r = fil_sim::drive(d.world, d.expert, &mut driver, &d.cfg)
                    .with_context(|| d.what.clone())?;
                done();
                Ok(r)
            })
            .collect();
    }
    let cars = if cars == 0 { drives.len() } else { cars };
    let mut reports: Vec<Option<DriveReport>> = drives.iter().map(|_| None).collect();
    // (index into `drives`, its state, the steering chosen at its last tick), in the order the
    // drives started.
    let mut active: Vec<(usize, DriveState, Option<f32>)> = Vec::new();
    let mut next = 0;
    loop {
        while active.len() < cars && next < drives.len() {
            let d = &drives[next];
            let car = DriveState::new(d.world, d.expert, &d.cfg).with_context(|| d.what.clone())?;
            active.push((next, car, None));
            next += 1;
        }
        if active.is_empty() {
            break;
        }
        // With a car per thread or more, each frame is rendered on one thread; with fewer, the
        // columns of each frame are spread over the threads as well.
        let parallel = active.len() < rayon::current_num_threads();
        // One parallel region a tick: every car steers as chosen at its last tick up to this
        // one, then renders what it sees (nothing once its drive is over).
        let frames: Vec<Option<Vec<u8>>> = active
            .par_iter_mut()
            .map(|(i, car, steer)| {
                if let Some(s) = steer.take() {
                    car.act(s);
                }
                let d = &drives[*i];
                let sensor = policies[d.policy].sensor();
                car.set_parallel_render(parallel);
                match car.observe() {
                    None => Ok(None),
                    Some((frame, _)) => frame_bytes(&frame, sensor)
                        .map(Some)
                        .with_context(|| format!("{}: no {sensor} image rendered", d.what)),
                }
            })
            .collect::<Result<_>>()?;
        let mut seen = Vec::with_capacity(frames.len());
        for ((i, car, _), frame) in std::mem::take(&mut active).into_iter().zip(frames) {
            match frame {
                Some(f) => {
                    active.push((i, car, None));
                    seen.push(f);
                }
                None => {
                    reports[i] = Some(car.finish());
                    done();
                }
            }
        }
        for (p, policy) in policies.iter().enumerate() {
            let rows: Vec<usize> = (0..active.len())
                .filter(|&k| drives[active[k].0].policy == p)
                .collect();
            if rows.is_empty() {
                continue;
            }
            let raws: Vec<&[u8]> = rows.iter().map(|&k| seen[k].as_slice()).collect();
            let out = policy
                .predict_raw(&raws)
                .with_context(|| drives[active[rows[0]].0].what.clone())?;
            for (&k, v) in rows.iter().zip(out) {
                active[k].2 = Some(v);
            }
        }
    }
    reports
        .into_iter()
        .zip(drives)
        .map(|(r, d)| r.with_context(|| format!("{}: not driven", d.what)))
        .collect()
}

/// The worlds a model was trained on, `(style, world seed)`, from its provenance's `worlds` (written
/// by `fil train-local`, `train-guide` and `transfer`); empty for models that predate the field.
pub fn training_worlds(meta: &fil_formats::ModelMeta) -> Result<BTreeSet<(String, u64)>> {
    let Some(worlds) = meta.provenance.get("worlds") else {
        return Ok(BTreeSet::new());
    };
    let list = worlds
        .as_array()
        .with_context(|| format!("provenance `worlds` is not a list: {worlds}"))?;
    list.iter()
        .map(|w| match w.as_array().map(Vec::as_slice) {
            Some([style, seed]) => match (style.as_str(), seed.as_u64()) {
                (Some(style), Some(seed)) => Ok((style.to_string(), seed)),
                _ => crate::bail!("provenance world {w} is not [style, seed]"),
            },
            _ => crate::bail!("provenance world {w} is not [style, seed]"),
        })
        .collect()
}

/// The per-model × weather summary as aligned text.
pub fn summary_table(s: &[Summary]) -> String {
    let mut out = format!(
        "{:<22} {:<11} {:<8} {:>13} {:>13} {:>13} {:>13} {:>8} {:>8}\n",
        "model",
        "role",
        "weather",
        "hit obstacle",
        "miss turns",
        "straight",
        "error rate",
        "int/km",
        "autonomy"
    );
    for r in s {
        let short = |x: &crate::stats::Rate| format!("{:.1}% ({}/{})", 100.0 * x.p, x.k, x.n);
        out.push_str(&format!(
            "{:<22} {:<11} {:<8} {:>13} {:>13} {:>13} {:>13} {:>8.2} {:>7.1}%\n",
            r.model_id,
            r.role,
            r.weather,
            short(&r.hit_obstacle),
            short(&r.miss_turns),
            short(&r.mistakes_in_straight),
            short(&r.error_rate),
            r.interventions_per_km,
            r.autonomy_pct
        ));
    }
    out
}
