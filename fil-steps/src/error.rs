//! The steps' error: what went wrong in a library crate below, or a check of the steps' own,
//! with the context (which file, which round, which upload) each caller adds on the way up.
//!
//! [`Context`] adds that context to any `Result` whose error converts into a [`StepError`] and to
//! an `Option`, the way callers of `anyhow` are used to; [`bail!`](crate::bail) returns a check's
//! failure. A [`StepError::Context`] displays the whole chain (`context: cause: cause...`) and
//! reports no source of its own, so a front end that prints an error with its sources (anyhow's
//! `{:#}`) prints each message once.

use std::fmt::Display;

/// The result of a step.
pub type Result<T, E = StepError> = std::result::Result<T, E>;

/// An error of a FIL step.
#[derive(Debug, thiserror::Error)]
pub enum StepError {
    /// A dataset, model or log could not be read or written.
    #[error(transparent)]
    Format(#[from] fil_formats::FormatError),
    /// Training or inference failed.
    #[error(transparent)]
    Train(#[from] fil_train::TrainError),
    /// The simulator failed.
    #[error(transparent)]
    Sim(#[from] fil_sim::SimError),
    /// The exchange refused or failed a request.
    #[error(transparent)]
    Exchange(#[from] fil_exchange::ExchangeError),
    /// A file or folder could not be used.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// JSON could not be written or read.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// A worker pool could not be started.
    #[error(transparent)]
    Threads(#[from] rayon::ThreadPoolBuildError),
    /// A number in an argument or a file did not parse.
    #[error(transparent)]
    Number(#[from] std::num::ParseFloatError),
    /// A whole number in an argument or a file did not parse.
    #[error(transparent)]
    Integer(#[from] std::num::ParseIntError),
    /// A whole number is out of its type's range.
    #[error(transparent)]
    Range(#[from] std::num::TryFromIntError),
    /// A step's own check failed: the message says what is wrong.
    #[error("{0}")]
    Invalid(String),
    /// `inner`, in the context `context`.
    #[error("{context}: {}", chain(inner.as_ref()))]
    Context {
        /// What was being done.
        context: String,
        /// What went wrong doing it.
        inner: Box<StepError>,
    },
}

impl StepError {
    /// A step's own check failed with `message`.
    pub fn msg(message: impl Display) -> StepError {
        StepError::Invalid(message.to_string())
    }
}

pub use fil_formats::error::chain;

fil_formats::error_context!(StepError);

/// Returns a [`StepError::Invalid`] with a formatted message from the enclosing function.
#[macro_export]
macro_rules! bail {
    ($($arg:tt)*) => {
        return ::std::result::Result::Err($crate::StepError::msg(format!($($arg)*)).into())
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn context_chains_display_once() {
        let e: Result<()> = Err(std::io::Error::other("disk full")).context("writing a.parquet");
        let e = e.context("round 2").unwrap_err();
        assert_eq!(e.to_string(), "round 2: writing a.parquet: disk full");
        assert!(std::error::Error::source(&e).is_none());
        let none: Option<u8> = None;
        assert_eq!(none.context("no rgb").unwrap_err().to_string(), "no rgb");
    }

    #[test]
    fn bail_formats() {
        fn f(x: u8) -> Result<()> {
            if x > 1 {
                bail!("x = {x} is too big");
            }
            Ok(())
        }
        assert!(f(0).is_ok());
        assert_eq!(f(2).unwrap_err().to_string(), "x = 2 is too big");
    }
}
