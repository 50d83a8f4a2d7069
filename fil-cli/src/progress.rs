//! Progress reporting: an indicatif bar on a terminal, plain log lines (or silence) otherwise.
//! [`install`] makes the same the observer of the library's steps ([`fil_steps::progress`]).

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

/// The steps' observer: log lines to stderr, result lines to stdout, bars on a terminal.
struct Terminal;

/// An indicatif bar as a step's bar.
struct StepBar(ProgressBar);

impl fil_steps::progress::Bar for StepBar {
    fn set_position(&self, pos: u64) {
        self.0.set_position(pos);
    }
    fn set_message(&self, msg: String) {
        self.0.set_message(msg);
    }
    fn finish(&self) {
        self.0.finish_and_clear();
    }
}

impl fil_steps::progress::Observer for Terminal {
    fn log(&self, line: &str) {
        log(line);
    }
    fn print(&self, line: &str) {
        crate::out::line_or_exit(line);
    }
    fn bar(&self, len: u64, what: &str) -> Option<Box<dyn fil_steps::progress::Bar>> {
        is_tty().then(|| Box::new(StepBar(bar(len, what))) as Box<dyn fil_steps::progress::Bar>)
    }
}

/// Makes this module the observer of the library's steps (once, at start-up).
pub fn install() {
    fil_steps::progress::set_observer(Box::new(Terminal));
}
