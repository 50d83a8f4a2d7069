//! `Ros2Error`: everything that can go wrong importing a bag, each naming the file concerned (and,
//! for damaged bytes, the byte offset and the message).

use std::path::PathBuf;

/// Why an import was refused. Nothing is written when any of these is returned.
#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    /// The operating system refused a read.
    #[error("{}: {source}", path.display())]
    Io {
        /// File concerned.
        path: PathBuf,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not an MCAP file (bad magic), e.g. a rosbag2 sqlite3 bag.
    #[error("{}: not an MCAP file ({detail})", path.display())]
    NotMcap {
        /// File concerned.
        path: PathBuf,
        /// What it looks like instead.
        detail: String,
    },
    /// The MCAP records are truncated, fail a CRC check or cannot be parsed.
    #[error("{}: corrupt or truncated MCAP at byte offset {offset}: {detail}", path.display())]
    Corrupt {
        /// File concerned.
        path: PathBuf,
        /// How far the file had been read when the damage showed (bytes from its start).
        offset: u64,
        /// What is wrong.
        detail: String,
    },
    /// One message's payload (CDR, or the image inside it) cannot be decoded.
    #[error(
        "{}: message {index} of topic {topic} (log time {log_time_ns} ns, in the record read up to byte offset {offset}): {detail}",
        path.display()
    )]
    BadMessage {
        /// File concerned.
        path: PathBuf,
        /// Topic of the message.
        topic: String,
        /// Index of the message within its topic in this bag (0-based).
        index: u64,
        /// The message's MCAP log time.
        log_time_ns: u64,
        /// How far the file had been read when the message was decoded.
        offset: u64,
        /// What is wrong.
        detail: String,
    },
    /// A topic the import needs is not in the bag (or has no messages).
    #[error("{}: {detail}; the bag's topics: {available}", path.display())]
    MissingTopic {
        /// The bag (file or folder).
        path: PathBuf,
        /// Which topic is missing, and for what.
        detail: String,
        /// Every topic of the bag with its type and message count.
        available: String,
    },
    /// A message encoding, schema encoding, type, image encoding or storage this importer does not
    /// read.
    #[error("{}: {what} is not supported; supported: {supported}", path.display())]
    Unsupported {
        /// File or bag concerned.
        path: PathBuf,
        /// What was found, with where (topic, message).
        what: String,
        /// What is supported instead.
        supported: String,
    },
    /// A bag folder whose metadata.yaml is unreadable or names files that are not there.
    #[error("{}: not a usable rosbag2 bag folder: {detail}", path.display())]
    BadBag {
        /// The folder or its metadata.yaml.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// The `--classes` mapping file is unreadable or invalid.
    #[error("{}: bad class mapping: {detail}", path.display())]
    Classes {
        /// The mapping file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// The options contradict each other or are out of range.
    #[error("{0}")]
    Options(String),
    /// Every camera image was dropped: no dataset to write.
    #[error("no frame left to write: {0}")]
    NoFrames(String),
    /// Writing the dataset failed.
    #[error(transparent)]
    Format(#[from] fil_formats::FormatError),
}

impl Ros2Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Ros2Error::Io {
            path: path.into(),
            source,
        }
    }
}

/// Result with [`Ros2Error`].
pub type Result<T> = std::result::Result<T, Ros2Error>;
