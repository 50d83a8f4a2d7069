//! Progress output of a pipeline run: one plain line per stage event on stderr, plus a spinner per
//! running stage (showing its latest stderr line) when stderr is a terminal.

use std::io::{IsTerminal, Write};
use std::time::Duration;

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};

/// Where stage events and forwarded stdout go. Shared by the worker threads.
#[derive(Debug)]
pub struct Reporter {
    multi: Option<MultiProgress>,
    /// Event lines kept for inspection (tests) instead of printed.
    captured: Option<std::sync::Mutex<Vec<String>>>,
}

impl Reporter {
    /// Bars when stderr is a terminal, plain lines otherwise.
    pub fn auto() -> Reporter {
        if std::io::stderr().is_terminal() {
            Reporter {
                multi: Some(MultiProgress::new()),
                captured: None,
            }
        } else {
            Reporter::plain()
        }
    }

    /// Plain lines only.
    pub fn plain() -> Reporter {
        Reporter {
            multi: None,
            captured: None,
        }
    }

    /// Keeps event lines in memory (see [`Reporter::lines`]) instead of printing them.
    #[cfg(test)]
    pub fn capturing() -> Reporter {
        Reporter {
            multi: None,
            captured: Some(std::sync::Mutex::new(Vec::new())),
        }
    }

    /// The event lines kept by a [`Reporter::capturing`] reporter.
    #[cfg(test)]
    pub fn lines(&self) -> Vec<String> {
        self.captured
            .as_ref()
            .and_then(|c| c.lock().ok().map(|l| l.clone()))
            .unwrap_or_default()
    }

    /// Prints one event line to stderr (above the bars when there are bars).
    pub fn line(&self, msg: &str) {
        if let Some(lines) = &self.captured {
            if let Ok(mut lines) = lines.lock() {
                lines.push(msg.to_string());
                return;
            }
        }
        match &self.multi {
            Some(m) => {
                if m.println(msg).is_err() {
                    eprintln!("{msg}");
                }
            }
            None => eprintln!("{msg}"),
        }
    }

    /// Forwards bytes a stage wrote to its stdout to ours, without tearing the bars.
    pub fn stdout(&self, bytes: &[u8]) {
        let write = || {
            // A closed stdout (e.g. `| head`) must not fail the stage, nor stop the runner.
            let mut out = std::io::stdout().lock();
            let _ = out.write_all(bytes).and_then(|()| out.flush());
        };
        match &self.multi {
            Some(m) => m.suspend(write),
            None => write(),
        }
    }

    /// A spinner for a running stage; hidden without a terminal.
    pub fn spinner(&self, name: &str) -> ProgressBar {
        let Some(m) = &self.multi else {
            return ProgressBar::hidden();
        };
        let style = ProgressStyle::with_template("{spinner} {elapsed:>4} {prefix} {wide_msg}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner());
        let bar = m.add(ProgressBar::new_spinner());
        bar.set_style(style);
        bar.set_prefix(name.to_string());
        bar.enable_steady_tick(Duration::from_millis(200));
        bar
    }
}
