//! Progress reporting: an indicatif bar on a terminal, plain log lines (or silence) otherwise.

use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;

/// True when stderr is a terminal (bars are drawn only then).
pub fn is_tty() -> bool {
    std::io::stderr().is_terminal()
}

/// A progress bar of `len` steps labelled `what`; hidden when stderr is not a terminal.
pub fn bar(len: u64, what: &str) -> ProgressBar {
    if !is_tty() {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(len);
    let style =
        ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} {per_sec} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
    pb.set_style(style);
    pb.set_message(what.to_string());
    pb
}

/// Writes one log line to stderr.
pub fn log(msg: impl AsRef<str>) {
    eprintln!("{}", msg.as_ref());
}
