//! `fil render`: re-render recorded moments into a Parquet frame dataset.
//!
//! The rendering and the rows are [`fil_steps::render`]'s; this command maps its arguments to a
//! [`RenderPlan`], stages the outputs (dataset, truth and contact sheet commit together), draws
//! the contact sheet and logs the summary.

use crate::args::{parse_sensors, parse_size};
use crate::{preview, progress};
use anyhow::{bail, Context, Result};
use clap::Args;
use fil_sim::{CameraConfig, Degradation};
use fil_steps::render::{render, EveryKind, RenderPlan, Target, WeatherMix};
use std::path::PathBuf;
use std::str::FromStr;

/// Arguments of `fil render`.
#[derive(Args, Debug)]
pub struct RenderArgs {
    /// Episode logs written by `fil record`.
    #[arg(required = true)]
    pub logs: Vec<PathBuf>,
    /// Sensors to render, comma-separated (rgb, depth, semantic).
    #[arg(long, default_value = "rgb")]
    pub sensors: String,
    /// Weather to render in (clear, rain, snow, fog, dust; optionally `:severity`), or a
    /// comma-separated mix (e.g. `clear,rain,snow,fog,dust`): each frame then gets one of them,
    /// drawn evenly from `--seed`, the episode and the frame.
    #[arg(long, default_value = "clear")]
    pub weather: String,
    /// Degradation of depth/semantic under weather: sensor-plausible or ground-truth.
    #[arg(long, default_value = "sensor-plausible")]
    pub degradation: Degradation,
    /// Image size HxW.
    #[arg(long, default_value = "66x200")]
    pub size: String,
    /// Keep every N-th recorded frame.
    #[arg(long, default_value_t = 1)]
    pub every: u32,
    /// Keep every N-th frame of these challenge kinds instead, `KIND=N[,KIND=N...]` (kinds:
    /// obstacle, turn, straight, none), e.g. `straight=4,turn=4` to thin the common frames of
    /// long drives and keep every frame of the rare obstacle windows.
    #[arg(long, value_parser = EveryKind::from_str, default_value = "")]
    pub every_kind: EveryKind,
    /// Leave the labels out (the cloud's data); see --truth-out to keep them apart.
    #[arg(long)]
    pub unlabeled: bool,
    /// Also write the withheld labels (no images) to this dataset, for scoring pseudo-labels.
    #[arg(long)]
    pub truth_out: Option<PathBuf>,
    /// Seed of the sensor degradation noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Write a PNG contact sheet of sample frames here.
    #[arg(long)]
    pub preview: Option<PathBuf>,
    /// Output frame dataset (.parquet).
    #[arg(short, long)]
    pub output: PathBuf,
}

/// Runs `fil render`.
pub fn run(a: &RenderArgs) -> Result<()> {
    let sensors = parse_sensors(&a.sensors)?;
    let (h, w) = parse_size(&a.size)?;
    if a.every == 0 {
        bail!("--every must be at least 1");
    }
    if a.truth_out.is_some() && !a.unlabeled {
        bail!("--truth-out only makes sense with --unlabeled");
    }
    let weathers: WeatherMix = a.weather.parse().context("--weather")?;
    let plan = RenderPlan {
        logs: a.logs.clone(),
        sensors,
        camera: CameraConfig::new(h, w).context("camera size")?,
        weathers,
        degradation: a.degradation,
        every: a.every,
        every_kind: a.every_kind.clone(),
        labelled: !a.unlabeled,
        seed: a.seed,
    };
    // The dataset, its truth and its preview commit together (all of them or none, also after a
    // kill): each is written whole to a staging file beside its destination first. Every path is
    // checked before any rendering, so a bad one costs nothing and leaves no dataset behind.
    for (flag, path) in [("--truth-out", &a.truth_out), ("--preview", &a.preview)] {
        if let Some(p) = path {
            fil_formats::check_writable(p).with_context(|| format!("{flag} {}", p.display()))?;
        }
    }
    let mut outputs = fil_formats::OutputSet::new();
    let staged_data = outputs
        .stage(&a.output)
        .with_context(|| format!("-o {}", a.output.display()))?;
    let staged_truth = match &a.truth_out {
        Some(p) => Some((
            outputs
                .stage(p)
                .with_context(|| format!("--truth-out {}", p.display()))?,
            p,
        )),
        None => None,
    };
    let staged_preview = match &a.preview {
        Some(p) => Some((
            outputs
                .stage(p)
                .with_context(|| format!("--preview {}", p.display()))?,
            p,
        )),
        None => None,
    };
    let mut samples = Vec::new();
    let rows = render(
        &plan,
        Target {
            path: &staged_data,
            name: &a.output,
        },
        staged_truth.as_ref().map(|(staged, p)| Target {
            path: staged,
            name: p,
        }),
        a.preview.is_some().then_some(&mut samples),
    )?;
    if let Some((staged, p)) = &staged_preview {
        let grid: Vec<Vec<preview::Tile>> = preview::pick_evenly(&samples, 8)
            .iter()
            .map(|imgs| {
                plan.sensors
                    .iter()
                    .map(|s| preview::Tile::of_sensor(*s, h, w, &imgs[s]))
                    .collect()
            })
            .collect();
        preview::write_sheet(staged, &grid).with_context(|| format!("writing {}", p.display()))?;
    }
    outputs.commit().with_context(|| {
        let mut names = vec![a.output.display().to_string()];
        names.extend(a.truth_out.iter().map(|p| p.display().to_string()));
        names.extend(a.preview.iter().map(|p| p.display().to_string()));
        format!("writing {}", names.join(" and "))
    })?;
    let names: Vec<&str> = plan.sensors.iter().map(|s| s.name()).collect();
    progress::log(format!(
        "rendered {rows} frames ({}) at {h}x{w} in {} -> {}",
        names.join(","),
        a.weather,
        a.output.display()
    ));
    Ok(())
}
