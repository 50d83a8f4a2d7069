//! [`OnnxError`]: why an export failed, naming the file.
//!
//! Each message holds its whole chain, the file named once (the lower crates' errors name the file
//! themselves, and the message leaves their repeat of it out), and reports no `source`, so a
//! printer of error chains prints each part once, as `fil_steps`' contexts do.

use std::path::{Path, PathBuf};

/// Why [`crate::export`] failed. Every variant names the file involved.
#[derive(Debug, thiserror::Error)]
pub enum OnnxError {
    /// The input is not a fil policy that loads (unreadable, damaged, not a policy).
    #[error("{}", named(path, "not a policy that can be exported", &**error))]
    Model {
        /// The model file.
        path: PathBuf,
        /// What fil-train's loader said (boxed: it is large).
        error: Box<fil_train::TrainError>,
    },
    /// The policy loads but uses something the exporter has no ONNX operators for.
    #[error("{}: cannot export to ONNX: {detail}", path.display())]
    Unsupported {
        /// The model file.
        path: PathBuf,
        /// What is not supported.
        detail: String,
    },
    /// The output cannot be written (its folder, the temporary file, the rename).
    #[error("{}", named(path, "writing the ONNX model", &**error))]
    Write {
        /// The output file.
        path: PathBuf,
        /// fil-formats' atomic writer's error (boxed: it is large).
        error: Box<fil_formats::FormatError>,
    },
}

/// `PATH: WHAT: ERROR: CAUSE...`: `error`'s message and each cause it does not already say,
/// without the `PATH: ` that `error`'s own message may begin with.
fn named(path: &Path, what: &str, error: &dyn std::error::Error) -> String {
    let p = path.display().to_string();
    let mut text = error.to_string();
    let mut cause = error.source();
    while let Some(c) = cause {
        let t = c.to_string();
        if !text.contains(&t) {
            text = format!("{text}: {t}");
        }
        cause = c.source();
    }
    let rest = text
        .strip_prefix(&p)
        .and_then(|r| r.strip_prefix(": "))
        .unwrap_or(&text);
    format!("{p}: {what}: {rest}")
}
