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

pub use fil_formats::error::chain;

fil_formats::error_context!(PipelineError);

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
