//! `fil inspect`: describe any FIL artifact (episode log, dataset, model, table).

use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;

/// Arguments of `fil inspect`.
#[derive(Args, Debug)]
pub struct InspectArgs {
    /// Artifacts to describe.
    #[arg(required = true)]
    pub paths: Vec<PathBuf>,
    /// Print JSON (one document per artifact, one per line) instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Runs `fil inspect`.
pub fn run(a: &InspectArgs) -> Result<()> {
    for p in &a.paths {
        let ins = fil_formats::inspect(p).with_context(|| format!("inspecting {}", p.display()))?;
        if a.json {
            println!("{}", serde_json::to_string(&ins)?);
        } else {
            println!("{}", ins.to_text());
        }
    }
    Ok(())
}
