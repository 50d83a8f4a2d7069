//! ROS 2 bags to FIL frame datasets: `fil import ros2`.
//!
//! A rosbag2 MCAP bag (a `.mcap` file, or a bag folder with `metadata.yaml`) recorded on a real car
//! becomes a frame dataset with the schema, metadata and content hash of `fil render`'s, written by
//! `fil_formats::FrameWriter`, so `train-local`, `fuse-label`, `transfer` and `evaluate --data`
//! read it unchanged. Messages are CDR (little- or big-endian) with `ros2msg` or `ros2idl` schemas;
//! images are `sensor_msgs/msg/Image` or `CompressedImage`, labels come from Ackermann or Twist
//! commands.
//!
//! Modules: `bag` (bag files and folders, MCAP streaming with byte offsets), `msgs` (the message
//! structs and CDR decoding), `image` (image messages to the sensors' bytes), `resize` (area, depth
//! and nearest resampling), `command` (commands to steering and speed, pairing, `--fps`, skew
//! statistics), `classes` (the `--classes` label map), `import` (the two passes and the summary),
//! `error` (`Ros2Error`), `synthetic` (small bags written in Rust, for the unit tests and the
//! throughput example).
//!
//! Entry point: [`import`] with [`ImportOptions`], returning an [`ImportSummary`].

pub mod bag;
pub mod classes;
pub mod command;
pub mod error;
pub mod image;
pub mod import;
pub mod msgs;
pub mod options;
pub mod resize;
pub mod synthetic;

pub use error::{Result, Ros2Error};
pub use import::{
    import, BagSummary, CameraModel, Clock, ImportOptions, ImportSummary, FIL_MAX_STEER_DEG,
    FIL_WHEELBASE_M,
};
