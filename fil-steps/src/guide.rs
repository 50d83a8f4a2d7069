//! Guides on this side of the exchange: saving a generation's guide into a folder
//! ([`save_guide`], used by `fil robot`) and resolving what `--guide` names — a path, or an
//! exchange reference whose guide is downloaded and its traffic booked ([`resolve_guide`], used by
//! `fil transfer`).

use std::path::{Path, PathBuf};

use crate::error::{Context, Result};
use crate::progress;
use crate::traffic::{Entry, Ledger};
use fil_exchange::{Exchange, GenerationManifest};

/// Largest guide a robot downloads, in bytes.
const MAX_GUIDE_BYTES: u64 = 256 << 20;

/// Saves a generation's guide as `dir/guide_<sensor>_g<N>.safetensors` (downloaded, sha256
/// checked, written atomically; a file already there with the right sha256 is kept) and logs it.
pub(crate) fn save_guide(ex: &Exchange, g: &GenerationManifest, dir: &Path) -> Result<PathBuf> {
    let sensor = &g.sensor;
    let path = dir.join(format!("guide_{sensor}_g{}.safetensors", g.generation));
    if fil_formats::file_sha256(&path).ok().as_deref() != Some(g.guide.sha256.as_str()) {
        let bytes = ex.guide(g, MAX_GUIDE_BYTES).with_context(|| {
            format!(
                "downloading generation {} of the {sensor} guide",
                g.generation
            )
        })?;
        fil_formats::write_bytes_atomic(&path, &bytes)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    progress::log(format!(
        "guide {sensor}/{} (sha256 {}, {} uploads fused) -> {}",
        g.generation,
        &g.guide.sha256[..16],
        g.uploads.len(),
        path.display()
    ));
    Ok(path)
}

/// The guide file `--guide` names: the path itself, or for an exchange reference the generation's
/// guide, downloaded into the folder of `output`, its traffic appended to `traffic.parquet` there
/// (side `robot`, activity `guide`, the robot being `--model-id` when given).
pub(crate) fn resolve_guide(guide: &Path, output: &Path, robot: Option<&str>) -> Result<PathBuf> {
    let text = guide.to_string_lossy();
    let Some(r) = fil_exchange::GuideRef::parse(&text) else {
        return Ok(guide.to_path_buf());
    };
    let r = r.with_context(|| format!("--guide {text}"))?;
    let (ex, g) = r
        .manifest()
        .with_context(|| format!("--guide {text}: reading the generation"))?;
    let dir = match output.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let path = save_guide(&ex, &g, &dir).with_context(|| format!("--guide {text}"))?;
    let mut ledger = Ledger::open_from(&dir, "robot", Default::default())?;
    ledger.book(
        &ex,
        Entry {
            robot: robot.map(str::to_string),
            sensor: Some(g.sensor.clone()),
            generation: Some(g.generation),
            ..Entry::of("guide")
        },
    );
    ledger.write()?;
    Ok(path)
}
