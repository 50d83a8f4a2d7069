//! Every on-disk artifact of the FIL toolkit, with typed, validating readers and atomic,
//! deterministic writers.
//!
//! - [`episode`]: episode logs (MCAP; Foxglove-compatible JSON channels).
//! - [`frames`]: frame datasets (Parquet; one row per moment, one image column per sensor).
//! - [`model`]: policy models (safetensors with one canonical-JSON metadata key).
//! - [`tables`]: fusion labels, evaluation results, training logs and exchange traffic (Parquet).
//! - [`inspect()`]: sniff any artifact and summarise it.
//!
//! Every reader fails with a [`FormatError`] naming the file and the problem, and refuses the
//! values its writer refuses (NaN, out-of-range labels, sizes beyond the limits); stored hashes are
//! checked where reading covers what they hash (models and tables on every read; datasets in
//! [`FrameReader::verify`]). Every writer goes through [`atomic`] so a failed write leaves no file
//! behind, and outputs that belong together commit as one ([`OutputSet`]).

pub mod atomic;
pub mod episode;
pub mod error;
pub mod foxglove;
pub mod frames;
pub mod hash;
pub mod inspect;
pub mod json;
pub mod model;
mod pages;
mod pq;
pub mod predictions;
pub mod sensor;
pub mod tables;

#[cfg(test)]
pub(crate) mod testutil;

pub use atomic::{check_writable, write_atomic, write_bytes_atomic, OutputSet};
pub use episode::{
    read_camera_frames, read_episode, CameraFrame, ControlCommand, Episode, EpisodeHeader,
    EpisodeWriter, VehicleState, EPISODE_SCHEMA_VERSION,
};
pub use error::{FormatError, Result};
pub use frames::{
    ChannelStats, DatasetInfo, Frame, FrameLabels, FrameMeta, FrameReader, FrameWriter, ImageSpec,
    DATASET_SCHEMA_VERSION,
};
pub use hash::{file_sha256, sha256_hex};
pub use inspect::{inspect, Inspection};
pub use model::{
    model_hash, read_model, read_model_integrity, write_model, Integrity, ModelMeta, NamedTensor,
    Role, StoreDtype, MODEL_FORMAT_VERSION,
};
pub use predictions::{read_predictions, write_predictions, PredictionRow};
pub use sensor::{ChallengeKind, Sensor};
pub use tables::{
    read_eval, read_fusion, read_traffic, read_train_log, write_eval, write_fusion, write_traffic,
    write_train_log, EvalRow, FusionRow, FusionTable, TrafficRow, TrainLogRow,
};
