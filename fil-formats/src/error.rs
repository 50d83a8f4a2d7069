//! The error type shared by every reader and writer in this crate.

use std::path::PathBuf;

/// Everything that can go wrong reading or writing a FIL artifact.
///
/// Every variant carries the path of the file concerned, so a message alone says which file is bad
/// and why.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    /// The operating system refused a read, write, rename or similar.
    #[error("{}: I/O error", path.display())]
    Io {
        /// File concerned.
        path: PathBuf,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The file does not start with the MCAP magic bytes.
    #[error("{}: not an MCAP file (bad magic bytes)", path.display())]
    NotMcap {
        /// File concerned.
        path: PathBuf,
    },
    /// The file is truncated, fails a CRC check or cannot be decoded.
    #[error("{}: corrupt file: {detail}", path.display())]
    Corrupt {
        /// File concerned.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// A required channel (MCAP topic) is absent.
    #[error("{}: missing required channel {channel}", path.display())]
    MissingChannel {
        /// File concerned.
        path: PathBuf,
        /// Topic that was expected.
        channel: String,
    },
    /// The file declares a schema/format version this build does not read.
    #[error("{}: unsupported schema version {found} (expected {expected})", path.display())]
    SchemaVersion {
        /// File concerned.
        path: PathBuf,
        /// Version found in the file.
        found: u32,
        /// Version this build reads.
        expected: u32,
    },
    /// A required Parquet column is absent.
    #[error("{}: missing required column {column}", path.display())]
    MissingColumn {
        /// File concerned.
        path: PathBuf,
        /// Column name.
        column: String,
    },
    /// A Parquet column has an unexpected type.
    #[error("{}: column {column} has type {found}, expected {expected}", path.display())]
    WrongType {
        /// File concerned.
        path: PathBuf,
        /// Column name.
        column: String,
        /// Type required.
        expected: String,
        /// Type found.
        found: String,
    },
    /// An image cell's byte length does not match the declared shape.
    #[error(
        "{}: row {row}, column {column}: image has {found} bytes, declared shape needs {expected}",
        path.display()
    )]
    ImageShape {
        /// File concerned.
        path: PathBuf,
        /// Row index (0-based, whole file).
        row: u64,
        /// Column name.
        column: String,
        /// Bytes required by the declared shape.
        expected: usize,
        /// Bytes found.
        found: usize,
    },
    /// The file lacks the FIL metadata entry it must carry.
    #[error("{}: no FIL metadata found", path.display())]
    NoMetadata {
        /// File concerned.
        path: PathBuf,
    },
    /// The FIL metadata entry is present but malformed.
    #[error("{}: invalid FIL metadata: {detail}", path.display())]
    BadMetadata {
        /// File concerned.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// A stored tensor's shape contradicts the declared parameters.
    #[error("{}: tensor {tensor} has shape {found:?}, expected {expected:?}", path.display())]
    TensorShape {
        /// File concerned.
        path: PathBuf,
        /// Tensor name.
        tensor: String,
        /// Shape declared in the metadata (empty when the tensor is not declared).
        expected: Vec<usize>,
        /// Shape found (empty when the tensor is missing).
        found: Vec<usize>,
    },
    /// A stored value breaks a rule its writer enforces (NaN or infinite, out of range, a size
    /// beyond the limits).
    #[error("{}: {location}: {detail}", path.display())]
    BadValue {
        /// File concerned.
        path: PathBuf,
        /// Where in the file: `row 12, column action.steering`, `tensor fc0.weight`, ...
        location: String,
        /// The rule that was broken, with the offending value.
        detail: String,
    },
    /// A hash stored in the file disagrees with the contents it covers.
    #[error(
        "{}: stored {what} {stored} but the contents hash to {computed}: the file is corrupt or was modified",
        path.display()
    )]
    HashMismatch {
        /// File concerned.
        path: PathBuf,
        /// Which hash (`model_hash`, `metadata_hash`, `content_hash`).
        what: String,
        /// Value stored in the file.
        stored: String,
        /// Value recomputed from the contents.
        computed: String,
    },
    /// Any other invalid input (for writers: bad values passed in; for readers: bad contents).
    #[error("{}: {detail}", path.display())]
    Invalid {
        /// File concerned.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
}

/// Result alias used throughout this crate.
pub type Result<T> = std::result::Result<T, FormatError>;

impl FormatError {
    /// The file the error is about.
    pub fn path(&self) -> &std::path::Path {
        match self {
            FormatError::Io { path, .. }
            | FormatError::NotMcap { path }
            | FormatError::Corrupt { path, .. }
            | FormatError::MissingChannel { path, .. }
            | FormatError::SchemaVersion { path, .. }
            | FormatError::MissingColumn { path, .. }
            | FormatError::WrongType { path, .. }
            | FormatError::ImageShape { path, .. }
            | FormatError::NoMetadata { path }
            | FormatError::BadMetadata { path, .. }
            | FormatError::TensorShape { path, .. }
            | FormatError::BadValue { path, .. }
            | FormatError::HashMismatch { path, .. }
            | FormatError::Invalid { path, .. } => path,
        }
    }

    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        FormatError::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn corrupt(path: &std::path::Path, detail: impl std::fmt::Display) -> Self {
        FormatError::Corrupt {
            path: path.to_path_buf(),
            detail: detail.to_string(),
        }
    }

    pub(crate) fn invalid(path: &std::path::Path, detail: impl std::fmt::Display) -> Self {
        FormatError::Invalid {
            path: path.to_path_buf(),
            detail: detail.to_string(),
        }
    }

    pub(crate) fn bad_value(
        path: &std::path::Path,
        location: impl std::fmt::Display,
        detail: impl std::fmt::Display,
    ) -> Self {
        FormatError::BadValue {
            path: path.to_path_buf(),
            location: location.to_string(),
            detail: detail.to_string(),
        }
    }

    pub(crate) fn hash_mismatch(
        path: &std::path::Path,
        what: &str,
        stored: &str,
        computed: &str,
    ) -> Self {
        FormatError::HashMismatch {
            path: path.to_path_buf(),
            what: what.to_string(),
            stored: stored.to_string(),
            computed: computed.to_string(),
        }
    }

    pub(crate) fn bad_metadata(path: &std::path::Path, detail: impl std::fmt::Display) -> Self {
        FormatError::BadMetadata {
            path: path.to_path_buf(),
            detail: detail.to_string(),
        }
    }
}

/// An error and its sources as one line: `message: source: source...` (a source whose message
/// the line already ends with is not said twice).
pub fn chain(e: &(dyn std::error::Error + 'static)) -> String {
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

/// Defines, where it is invoked, the `Context` extension trait of a library's error type `$err`,
/// the way callers of `anyhow` are used to: `.context(..)` and `.with_context(|| ..)` on any
/// `Result` whose error converts into `$err` wrap it in `$err::Context { context, inner }`, and on
/// an `Option` turn a `None` into `$err::msg(context)`. `$err` needs that variant and that
/// constructor; the steps' `StepError` and the runner's `PipelineError` have both.
#[macro_export]
macro_rules! error_context {
    ($err:ident) => {
        /// Context for errors on the way up: `.context("reading x")`, `.with_context(|| ...)`.
        pub trait Context<T> {
            /// Wraps the error (or a `None`) in `context`.
            fn context<C: ::std::fmt::Display>(self, context: C) -> ::std::result::Result<T, $err>;
            /// Wraps the error (or a `None`) in the context `f` makes, made only on failure.
            fn with_context<C: ::std::fmt::Display, F: FnOnce() -> C>(
                self,
                f: F,
            ) -> ::std::result::Result<T, $err>;
        }

        impl<T, E: Into<$err>> Context<T> for ::std::result::Result<T, E> {
            fn context<C: ::std::fmt::Display>(self, context: C) -> ::std::result::Result<T, $err> {
                self.map_err(|e| $err::Context {
                    context: context.to_string(),
                    inner: Box::new(e.into()),
                })
            }

            fn with_context<C: ::std::fmt::Display, F: FnOnce() -> C>(
                self,
                f: F,
            ) -> ::std::result::Result<T, $err> {
                self.map_err(|e| $err::Context {
                    context: f().to_string(),
                    inner: Box::new(e.into()),
                })
            }
        }

        impl<T> Context<T> for Option<T> {
            fn context<C: ::std::fmt::Display>(self, context: C) -> ::std::result::Result<T, $err> {
                self.ok_or_else(|| $err::msg(context))
            }

            fn with_context<C: ::std::fmt::Display, F: FnOnce() -> C>(
                self,
                f: F,
            ) -> ::std::result::Result<T, $err> {
                self.ok_or_else(|| $err::msg(f()))
            }
        }
    };
}
