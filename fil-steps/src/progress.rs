//! Where the steps report: log lines, result lines and progress bars go to one process-wide
//! [`Observer`], which the front end installs once ([`set_observer`]). Without one, log lines go
//! to stderr, result lines to stdout, and no bar is drawn (a library caller's default).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;

/// A progress bar the front end draws.
pub trait Bar: Send {
    /// Moves the bar to `pos` of its length.
    fn set_position(&self, pos: u64);
    /// Sets the text beside the bar.
    fn set_message(&self, msg: String);
    /// Takes the bar off the screen.
    fn finish(&self);
}

/// The front end's sink for what the steps report.
pub trait Observer: Send + Sync {
    /// One log line (the `fil` CLI: stderr).
    fn log(&self, line: &str);
    /// One result line, the steps' data output (the `fil` CLI: stdout).
    fn print(&self, line: &str);
    /// A bar of `len` steps labelled `what`, or `None` where none is drawn (then the steps log a
    /// line per milestone instead).
    fn bar(&self, len: u64, what: &str) -> Option<Box<dyn Bar>>;
}

static OBSERVER: OnceLock<Box<dyn Observer>> = OnceLock::new();
static QUIET: AtomicBool = AtomicBool::new(false);

/// Silences (or restores) the steps' log and result lines, for a caller that runs many steps
/// and reports on them itself (a benchmark of 100 robots); bars are not affected.
pub fn set_quiet(quiet: bool) {
    QUIET.store(quiet, Ordering::SeqCst);
}

/// Installs the process's observer; false if one was installed before (that one stays).
pub fn set_observer(o: Box<dyn Observer>) -> bool {
    OBSERVER.set(o).is_ok()
}

/// Reports one log line.
pub fn log(msg: impl AsRef<str>) {
    if QUIET.load(Ordering::SeqCst) {
        return;
    }
    match OBSERVER.get() {
        Some(o) => o.log(msg.as_ref()),
        None => eprintln!("{}", msg.as_ref()),
    }
}

/// Reports one result line (text without a trailing newline is given one).
pub fn print(msg: impl AsRef<str>) {
    if QUIET.load(Ordering::SeqCst) {
        return;
    }
    let m = msg.as_ref();
    let m = m.strip_suffix('\n').unwrap_or(m);
    match OBSERVER.get() {
        Some(o) => o.print(m),
        // A library caller's default: a closed stdout is no failure of the step (and no panic,
        // as `println!` would).
        None => {
            use std::io::Write;
            let _ = writeln!(std::io::stdout().lock(), "{m}");
        }
    }
}

/// A progress bar of `len` steps labelled `what`, where the observer draws one.
pub fn bar(len: u64, what: &str) -> Option<Box<dyn Bar>> {
    OBSERVER.get().and_then(|o| o.bar(len, what))
}
