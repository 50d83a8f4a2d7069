//! The runner's error: a check of the pipeline file, the lock or a stage's bookkeeping that failed
//! (naming the file, stage or param and what is wrong), or what went wrong in a library below,
//! with the context (which file, which stage) each caller adds on the way up.
//!
//! [`Context`] adds that context to any `Result` whose error converts into a [`PipelineError`]
//! and to an `Option`; [`bail!`](crate::bail) returns a check's failure. A
//! [`PipelineError::Context`] displays the whole chain (`context: cause: cause...`) and reports no
//! source of its own, so a front end that prints an error with its sources prints each message once.

use std::fmt::Display;

/// The result of the runner's functions.
pub type Result<T, E = PipelineError> = std::result::Result<T, E>;

/// An error of the pipeline runner.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// A file could not be read, hashed or written atomically.
    #[error(transparent)]
    Format(#[from] fil_formats::FormatError),
    /// A file, folder or child process could not be used.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// The lock, a task or a result is not valid JSON (or could not be written as JSON).
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// The pipeline file or its params file is not valid TOML.
    #[error(transparent)]
    Toml(#[from] toml::de::Error),
    /// A whole number is out of its type's range.
    #[error(transparent)]
    Range(#[from] std::num::TryFromIntError),
    /// The store's URL does not parse.
    #[cfg(feature = "remote")]
    #[error(transparent)]
    Url(#[from] url::ParseError),
    /// The store's exchange refused or failed a request.
    #[cfg(feature = "remote")]
    #[error(transparent)]
    Exchange(#[from] fil_exchange::ExchangeError),
    /// The object store failed a request.
    #[cfg(feature = "remote")]
    #[error(transparent)]
    Store(#[from] object_store::Error),
    /// The Ray dashboard could not be reached.
    #[cfg(feature = "ray")]
    #[error(transparent)]
    Http(#[from] reqwest::Error),
    /// A check failed: the message says what is wrong.
    #[error("{0}")]
    Invalid(String),
    /// `inner`, in the context `context`.
    #[error("{context}: {}", chain(inner.as_ref()))]
    Context {
        /// What was being done.
        context: String,
        /// What went wrong doing it.
        inner: Box<PipelineError>,
    },
}

impl PipelineError {
    /// A check failed with `message`.
    pub fn msg(message: impl Display) -> PipelineError {
        PipelineError::Invalid(message.to_string())
    }
}

/// An error and its sources as one line: `message: source: source...`.
fn chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut out = e.to_string();
    let mut next = e.source();
    while let Some(s) = next {
        let m = s.to_string();
        if !out.ends_with(&m) {
            out.push_str(": ");
            out.push_str(&m);
        }
        next = s.source();
    }
    out
}

/// Context for errors on the way up: `.context("reading x")`, `.with_context(|| ...)`.
pub trait Context<T> {
    /// Wraps the error (or a `None`) in `context`.
    fn context<C: Display>(self, context: C) -> Result<T>;
    /// Wraps the error (or a `None`) in the context `f` makes, made only on failure.
    fn with_context<C: Display, F: FnOnce() -> C>(self, f: F) -> Result<T>;
}

impl<T, E: Into<PipelineError>> Context<T> for std::result::Result<T, E> {
    fn context<C: Display>(self, context: C) -> Result<T> {
        self.map_err(|e| PipelineError::Context {
            context: context.to_string(),
            inner: Box::new(e.into()),
        })
    }

    fn with_context<C: Display, F: FnOnce() -> C>(self, f: F) -> Result<T> {
        self.map_err(|e| PipelineError::Context {
            context: f().to_string(),
            inner: Box::new(e.into()),
        })
    }
}

impl<T> Context<T> for Option<T> {
    fn context<C: Display>(self, context: C) -> Result<T> {
        self.ok_or_else(|| PipelineError::msg(context))
    }

    fn with_context<C: Display, F: FnOnce() -> C>(self, f: F) -> Result<T> {
        self.ok_or_else(|| PipelineError::msg(f()))
    }
}

/// Returns a [`PipelineError::Invalid`] with a formatted message from the enclosing function.
#[macro_export]
macro_rules! bail {
    ($($arg:tt)*) => {
        return ::std::result::Result::Err($crate::PipelineError::msg(format!($($arg)*)).into())
    };
}

/// A [`PipelineError::Invalid`] with a formatted message.
#[macro_export]
macro_rules! err {
    ($($arg:tt)*) => {
        $crate::PipelineError::msg(format!($($arg)*))
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn context_chains_display_once() {
        let e: Result<()> = Err(std::io::Error::other("disk full")).context("writing a.lock");
        let e = e.context("stage train").unwrap_err();
        assert_eq!(e.to_string(), "stage train: writing a.lock: disk full");
        assert!(std::error::Error::source(&e).is_none());
        let none: Option<u8> = None;
        assert_eq!(
            none.context("no stage").unwrap_err().to_string(),
            "no stage"
        );
    }
}
