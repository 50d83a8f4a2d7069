//! `fil preview`: a PNG contact sheet of worlds × weathers, each row RGB | depth | semantic.

use crate::args::{parse_list, parse_size};
use crate::{preview, progress};
use anyhow::{Context, Result};
use clap::Args;
use fil_sim::{CameraConfig, Degradation, Style, Weather, WeatherKind, WorldSpec};
use std::path::PathBuf;

/// Arguments of `fil preview`.
#[derive(Args, Debug)]
pub struct PreviewArgs {
    /// World styles, comma-separated, or `all`.
    #[arg(long, default_value = "all")]
    pub styles: String,
    /// Weathers, comma-separated, or `all` (clear, rain, snow, fog, dust).
    #[arg(long, default_value = "all")]
    pub weathers: String,
    /// Degradation of depth/semantic under weather: sensor-plausible or ground-truth.
    #[arg(long, default_value = "sensor-plausible")]
    pub degradation: Degradation,
    /// Image size HxW.
    #[arg(long, default_value = "66x200")]
    pub size: String,
    /// World seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output PNG.
    #[arg(short, long)]
    pub output: PathBuf,
}

/// Runs `fil preview`.
pub fn run(a: &PreviewArgs) -> Result<()> {
    let styles: Vec<Style> = if a.styles == "all" {
        Style::ALL.to_vec()
    } else {
        parse_list(&a.styles, "style", |s| {
            s.parse::<Style>().map_err(|e| anyhow::anyhow!("{e}"))
        })?
    };
    let weathers: Vec<Weather> = if a.weathers == "all" {
        WeatherKind::ALL.map(Weather::new).to_vec()
    } else {
        parse_list(&a.weathers, "weather", |s| {
            s.parse::<Weather>().map_err(|e| anyhow::anyhow!("{e}"))
        })?
    };
    let (h, w) = parse_size(&a.size)?;
    let specs: Vec<WorldSpec> = styles.iter().map(|s| WorldSpec::new(*s, a.seed)).collect();
    let (width, height, rgb) =
        fil_sim::contact_sheet(&specs, &weathers, CameraConfig::new(h, w)?, a.degradation)
            .context("rendering the contact sheet")?;
    preview::write_png(&a.output, width, height, &rgb)?;
    progress::log(format!(
        "{} styles x {} weathers ({}x{}) -> {}",
        styles.len(),
        weathers.len(),
        h,
        w,
        a.output.display()
    ));
    Ok(())
}
