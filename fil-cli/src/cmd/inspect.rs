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
    /// Also read every row of a frame dataset and check its stored content hash and every value
    /// (what training does before it starts). Episode logs (their CRCs), tables and models are
    /// read whole, and models' hashes checked, in any case.
    #[arg(long)]
    pub verify: bool,
}

/// Runs `fil inspect`.
pub fn run(a: &InspectArgs) -> Result<()> {
    for p in &a.paths {
        let ins = fil_formats::inspect(p).with_context(|| format!("inspecting {}", p.display()))?;
        let verified = if a.verify && ins.kind == "dataset" {
            fil_formats::FrameReader::open(p)
                .and_then(|r| r.verify())
                .with_context(|| format!("verifying {}", p.display()))?;
            Some("content hash and every row checked")
        } else if a.verify {
            Some("read whole")
        } else {
            None
        };
        if a.json {
            let mut v = serde_json::to_value(&ins)?;
            if let (Some(what), Some(obj)) = (verified, v.as_object_mut()) {
                obj.insert("verified".into(), what.into());
            }
            crate::out::line(&serde_json::to_string(&v)?)?;
        } else {
            crate::out::line(&ins.to_text())?;
            if let Some(what) = verified {
                crate::out::line(&format!("verified: {what}"))?;
            }
        }
    }
    Ok(())
}
