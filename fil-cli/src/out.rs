//! Everything `fil` writes to stdout, in one place. A reader of stdout that goes away
//! (`fil inspect ... | head -1`) ends `fil` quietly with status 0, as it ends ripgrep: `fil`
//! leaves SIGPIPE ignored (Rust's default, so that a write to a socket a server has closed is an
//! error the exchange retries, not a silent death), and `println!` would panic on the broken pipe.

use std::io::{ErrorKind, Write};

use anyhow::{Context, Result};

/// Writes `bytes` to stdout and flushes; the error as it comes (for a caller that keeps going
/// without stdout, like the pipeline runner forwarding its stages' output).
pub fn write_bytes(bytes: &[u8]) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    out.write_all(bytes)?;
    out.flush()
}

/// Writes `text` to stdout as it is. A broken pipe ends the process quietly with status 0;
/// another failure (a full disk behind a redirection) is an error.
pub fn print(text: &str) -> Result<()> {
    match write_bytes(text.as_bytes()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == ErrorKind::BrokenPipe => std::process::exit(0),
        Err(e) => Err(e).context("writing to stdout"),
    }
}

/// Writes `line` and a newline to stdout, as [`print`].
pub fn line(line: &str) -> Result<()> {
    let mut text = String::with_capacity(line.len() + 1);
    text.push_str(line);
    text.push('\n');
    print(&text)
}

/// [`line`] where no error can be returned (the library's result lines): a failure other than a
/// broken pipe ends the process with a message and status 1.
pub fn line_or_exit(text: &str) {
    if let Err(e) = line(text) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
