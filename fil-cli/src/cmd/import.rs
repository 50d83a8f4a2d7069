//! `fil import`: datasets from outside the simulator. `fil import ros2` turns rosbag2 MCAP bags
//! into a frame dataset through [`fil_ros2::import`]; this module only parses the arguments and
//! prints the summary.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand, ValueEnum};

use crate::args::parse_size;
use crate::progress;

/// Arguments of `fil import`.
#[derive(Args, Debug)]
pub struct ImportArgs {
    /// Where the data comes from.
    #[command(subcommand)]
    pub source: ImportSource,
}

/// Subcommands of `fil import`.
#[derive(Subcommand, Debug)]
pub enum ImportSource {
    /// ROS 2 bags (rosbag2 MCAP files or bag folders) to a labelled frame dataset: each image
    /// paired with the nearest drive command (Ackermann or Twist).
    Ros2(Box<Ros2Args>),
}

/// Which time stamp places each message (`fil_ros2::Clock`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ClockArg {
    /// The MCAP log time (when the recorder received the message).
    Log,
    /// header.stamp where the message has one (else the log time).
    Header,
}

/// Arguments of `fil import ros2`.
#[derive(Args, Debug)]
pub struct Ros2Args {
    /// Bags: rosbag2 .mcap files, or bag folders (metadata.yaml + .mcap files); each bag is one
    /// episode.
    #[arg(required = true)]
    pub bags: Vec<PathBuf>,
    /// Colour camera topic (sensor_msgs/msg/Image rgb8, bgr8, rgba8, bgra8, mono8, or
    /// CompressedImage jpeg/png): the dataset's rgb column.
    #[arg(long)]
    pub image_topic: Option<String>,
    /// Depth topic (Image 16UC1 mm or 32FC1 m, REP 118; or 16-bit PNG): the depth column.
    #[arg(long)]
    pub depth_topic: Option<String>,
    /// Label image topic (mono8 or 16UC1 class ids): the semantic column.
    #[arg(long)]
    pub semantic_topic: Option<String>,
    /// Label id map: a JSON object {"robot id": fil id 0..=28, ..., "*": default}; without it ids
    /// 0..=28 are kept and others become 0 (unlabeled).
    #[arg(long)]
    pub classes: Option<PathBuf>,
    /// Drive command topic (ackermann_msgs AckermannDrive[Stamped] or geometry_msgs
    /// Twist[Stamped]); default: the bag's only such topic.
    #[arg(long)]
    pub command_topic: Option<String>,
    /// Write no labels (the cloud's unlabeled scenes): no command topic is read.
    #[arg(long)]
    pub unlabeled: bool,
    /// Resample the first image topic to this rate (frames per second); default: every image.
    #[arg(long)]
    pub fps: Option<f64>,
    /// Image size HxW, resized as `fil render` sizes (area for colour and depth, nearest for labels).
    #[arg(long, default_value = "66x200")]
    pub size: String,
    /// Largest time between an image and its command (and its depth/label image), ms; images
    /// with none are dropped and counted.
    #[arg(long, default_value_t = 50.0)]
    pub max_skew: f64,
    /// Front-wheel angle that is steering 1 (degrees); fil's default is 0.69 rad.
    #[arg(long, default_value_t = fil_ros2::FIL_MAX_STEER_DEG)]
    pub max_steer_deg: f64,
    /// Wheelbase (m) of the bicycle model that turns Twist commands into a wheel angle.
    #[arg(long, default_value_t = fil_ros2::FIL_WHEELBASE_M)]
    pub wheelbase: f64,
    /// Time stamps used for pairing.
    #[arg(long, value_enum, default_value_t = ClockArg::Log)]
    pub clock: ClockArg,
    /// Camera horizontal field of view (degrees), stored for depth's height encoding.
    #[arg(long, default_value_t = 100.0)]
    pub hfov_deg: f64,
    /// Camera height above the road (m), stored for depth's height encoding.
    #[arg(long, default_value_t = 1.5)]
    pub camera_height: f64,
    /// Horizon row as a fraction of the image height from the top, stored for depth.
    #[arg(long, default_value_t = 0.4)]
    pub horizon: f64,
    /// Depth at or beyond which a reading counts as no return (m), stored for depth.
    #[arg(long, default_value_t = 100.0)]
    pub depth_far: f64,
    /// Recorded in the dataset's provenance; the import itself draws nothing at random (the same
    /// bags and options give the same bytes).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output frame dataset (.parquet).
    #[arg(short, long)]
    pub output: PathBuf,
}

/// Runs `fil import`.
pub fn run(a: &ImportArgs) -> Result<()> {
    match &a.source {
        ImportSource::Ros2(r) => ros2(r),
    }
}

fn ros2(a: &Ros2Args) -> Result<()> {
    let (height, width) = parse_size(&a.size).context("--size")?;
    if !(a.max_skew.is_finite() && a.max_skew >= 0.0) {
        anyhow::bail!("--max-skew {} is not a duration >= 0 ms", a.max_skew);
    }
    let mut o = fil_ros2::ImportOptions::new(a.bags.clone(), a.output.clone());
    o.image_topic = a.image_topic.clone();
    o.depth_topic = a.depth_topic.clone();
    o.semantic_topic = a.semantic_topic.clone();
    o.command_topic = a.command_topic.clone();
    o.classes = a.classes.clone();
    o.unlabeled = a.unlabeled;
    o.fps = a.fps;
    o.height = height;
    o.width = width;
    o.max_skew_ns = (a.max_skew * 1e6).round() as u64;
    o.max_steer_deg = a.max_steer_deg;
    o.wheelbase_m = a.wheelbase;
    o.clock = match a.clock {
        ClockArg::Log => fil_ros2::Clock::Log,
        ClockArg::Header => fil_ros2::Clock::Header,
    };
    o.camera = fil_ros2::CameraModel {
        hfov_deg: a.hfov_deg,
        horizon: a.horizon,
        mount_height: a.camera_height,
        far_m: a.depth_far,
    };
    o.seed = a.seed;
    let summary =
        fil_ros2::import(&o).with_context(|| format!("importing into {}", a.output.display()))?;
    for line in summary.lines() {
        progress::log(line);
    }
    Ok(())
}
