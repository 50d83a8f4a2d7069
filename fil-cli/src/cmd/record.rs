//! `fil record`: drive the expert through a generated world and write an MCAP episode log; with
//! `--policy M --beta B`, on-policy data aggregation (DAgger).
//!
//! The recording is [`fil_steps::record`]'s; this command maps its arguments to a
//! [`RecordPlan`] (and a [`DaggerPolicy`]) and logs the summary.

use crate::args::{parse_sensors, parse_size};
use crate::progress;
use anyhow::{bail, Result};
use clap::Args;
use fil_sim::{Degradation, NoiseShape, Style, Weather};
use fil_steps::record::{record, summary_line, DaggerPolicy, Length, RecordPlan};
use std::path::PathBuf;

/// Arguments of `fil record`.
#[derive(Args, Debug)]
pub struct RecordArgs {
    /// World style (town, suburb, industrial, countryside, downtown, neighborhood).
    #[arg(long, default_value = "town")]
    pub style: Style,
    /// Seed of the world and of the expert's noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Seed of the world layout when it differs from `--seed` (same world, other drives).
    #[arg(long)]
    pub world_seed: Option<u64>,
    /// Simulated seconds to record.
    #[arg(long, conflicts_with = "laps")]
    pub duration: Option<f64>,
    /// Laps of the closed route to record.
    #[arg(long)]
    pub laps: Option<u32>,
    /// Share of the drive with injected steering perturbations (labels stay the expert's).
    #[arg(long, default_value_t = 0.2)]
    pub noise: f32,
    /// Length of each perturbation in seconds, MIN,MAX (drawn uniformly; CIL's collector: 2.5,4).
    #[arg(long, default_value = "2.5,4", value_parser = parse_range)]
    pub noise_duration: (f64, f64),
    /// Peak |steer| of each perturbation, MIN,MAX in steering units (CIL's collector reaches 0.5).
    #[arg(long, default_value = "0.3,0.5", value_parser = parse_range)]
    pub noise_peak: (f64, f64),
    /// Recorded frames per simulated second.
    #[arg(long, default_value_t = 10.0)]
    pub frame_hz: f64,
    /// Embed camera frames for these sensors (e.g. rgb,depth,semantic) so the log plays in Foxglove.
    #[arg(long)]
    pub camera: Option<String>,
    /// Weather of the embedded camera frames and of the policy's view (e.g. fog or fog:0.7).
    #[arg(long, default_value = "clear")]
    pub weather: Weather,
    /// Degradation of depth/semantic under weather: sensor-plausible or ground-truth.
    #[arg(long, default_value = "sensor-plausible")]
    pub degradation: Degradation,
    /// Size of the embedded camera frames, HxW.
    #[arg(long, default_value = "66x200")]
    pub size: String,
    /// On-policy data aggregation (DAgger): a trained policy (.safetensors) that drives the frames
    /// the expert does not; it sees its own sensor at its own input size. Needs --beta.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// With --policy: probability, in [0, 1], that the expert drives a frame (1 = the pure expert,
    /// 0 = the policy throughout). Labels are the expert's either way.
    #[arg(long, allow_negative_numbers = true)]
    pub beta: Option<f64>,
    /// Output episode log (.mcap).
    #[arg(short, long)]
    pub output: PathBuf,
}

/// Runs `fil record`.
pub fn run(a: &RecordArgs) -> Result<()> {
    let length = match (a.duration, a.laps) {
        (Some(s), _) => Length::Seconds(s),
        (None, Some(n)) => Length::Laps(n),
        (None, None) => bail!("give --duration SECONDS or --laps N"),
    };
    // The arguments are checked in this order (the first refusal is the one reported): the
    // drive's, the policy's, then the cameras'.
    let mut plan = RecordPlan {
        style: a.style,
        seed: a.seed,
        world_seed: a.world_seed,
        length,
        noise: a.noise,
        noise_shape: NoiseShape {
            duration_s: a.noise_duration,
            peak: a.noise_peak,
        },
        frame_hz: a.frame_hz,
        cameras: Vec::new(),
        size: (66, 200),
        weather: a.weather,
        degradation: a.degradation,
    };
    plan.check()?;
    let dagger = match (&a.policy, a.beta) {
        (None, None) => None,
        (None, Some(_)) => bail!("--beta needs --policy (the policy it mixes with the expert)"),
        (Some(_), None) => bail!("--policy needs --beta (the expert's share of frames, in [0, 1])"),
        (Some(p), Some(b)) => Some(DaggerPolicy::load(p, b)?),
    };
    if let Some(s) = &a.camera {
        plan.cameras = parse_sensors(s)?;
    }
    plan.size = parse_size(&a.size)?;
    let summary = record(&plan, dagger.as_ref(), &a.output)?;
    progress::log(summary_line(&plan, dagger.as_ref(), &summary, &a.output));
    Ok(())
}

/// Parses `MIN,MAX` (or one value for both).
fn parse_range(s: &str) -> Result<(f64, f64), String> {
    let parse = |t: &str| {
        t.trim()
            .parse::<f64>()
            .map_err(|_| format!("`{t}` is not a number (expected MIN,MAX)"))
    };
    match s.split_once(',') {
        Some((a, b)) => Ok((parse(a)?, parse(b)?)),
        None => {
            let v = parse(s)?;
            Ok((v, v))
        }
    }
}
