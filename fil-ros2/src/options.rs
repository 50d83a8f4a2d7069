//! What an import is asked to do ([`ImportOptions`], with its [`Clock`] and [`CameraModel`]) and
//! what it did ([`ImportSummary`], per bag [`BagSummary`]): the types `fil import` maps its
//! arguments to and prints, apart from the two passes of [`crate::import`].

use std::collections::BTreeMap;
use std::path::PathBuf;

use fil_formats::{ImageSpec, Sensor};
use serde::Serialize;

use crate::command::{self, SkewStats};
use crate::error::{Result, Ros2Error};
use crate::image::Role;

/// Which time an image or command is placed at.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Clock {
    /// The MCAP log time (when the recorder received it): every message has one.
    #[default]
    Log,
    /// The message's `header.stamp` where its type has a header and the stamp is set, else its
    /// log time.
    Header,
}

/// The camera model stored in the dataset's provenance (`camera`), which `train-local` reads for
/// depth's `depth-height` encoding. The defaults are fil-sim's central camera.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CameraModel {
    /// Horizontal field of view (degrees).
    pub hfov_deg: f64,
    /// Horizon row as a fraction of the image height from the top.
    pub horizon: f64,
    /// Camera height above the road (m).
    pub mount_height: f64,
    /// Depth readings at or beyond this (m) count as no return.
    pub far_m: f64,
}

impl Default for CameraModel {
    fn default() -> Self {
        CameraModel {
            hfov_deg: 100.0,
            horizon: 0.4,
            mount_height: 1.5,
            far_m: 100.0,
        }
    }
}

/// What to import and how.
#[derive(Clone, Debug)]
pub struct ImportOptions {
    /// Bags: MCAP files or rosbag2 folders; each is one episode.
    pub bags: Vec<PathBuf>,
    /// The frame dataset to write (.parquet).
    pub output: PathBuf,
    /// Colour camera topic (`Image` or `CompressedImage`).
    pub image_topic: Option<String>,
    /// Depth topic.
    pub depth_topic: Option<String>,
    /// Label image topic.
    pub semantic_topic: Option<String>,
    /// Drive command topic; `None`: the bag's one Ackermann/Twist topic.
    pub command_topic: Option<String>,
    /// Label id map file (`None`: ids 0..=28 kept, others 0).
    pub classes: Option<PathBuf>,
    /// Write no labels (no command topic needed).
    pub unlabeled: bool,
    /// Resample the primary stream to this rate (`None`: every image).
    pub fps: Option<f64>,
    /// Output rows.
    pub height: u32,
    /// Output columns.
    pub width: u32,
    /// Largest time between an image and what is paired with it (ns).
    pub max_skew_ns: u64,
    /// The wheel angle that is steering 1 (degrees).
    pub max_steer_deg: f64,
    /// Wheelbase for Twist commands (m).
    pub wheelbase_m: f64,
    /// Which time stamps are used.
    pub clock: Clock,
    /// The camera model for the provenance.
    pub camera: CameraModel,
    /// Recorded in the provenance; the import draws nothing at random.
    pub seed: u64,
}

/// fil-sim's steering range: steering 1 is 0.69 rad at the front wheels.
pub const FIL_MAX_STEER_DEG: f64 = 0.69 * 180.0 / std::f64::consts::PI;
/// fil-sim's wheelbase (m).
pub const FIL_WHEELBASE_M: f64 = 2.7;

impl ImportOptions {
    /// Defaults: 66x200, every image, 50 ms skew, fil-sim's steering range and wheelbase, log
    /// times, fil-sim's camera, seed 0; topics to be named.
    pub fn new(bags: Vec<PathBuf>, output: PathBuf) -> Self {
        ImportOptions {
            bags,
            output,
            image_topic: None,
            depth_topic: None,
            semantic_topic: None,
            command_topic: None,
            classes: None,
            unlabeled: false,
            fps: None,
            height: 66,
            width: 200,
            max_skew_ns: 50_000_000,
            max_steer_deg: FIL_MAX_STEER_DEG,
            wheelbase_m: FIL_WHEELBASE_M,
            clock: Clock::Log,
            camera: CameraModel::default(),
            seed: 0,
        }
    }

    /// The image topics by role, in role order (the first is the primary stream).
    pub(crate) fn roles(&self) -> Vec<(Role, &str)> {
        [
            (Role::Camera, &self.image_topic),
            (Role::Depth, &self.depth_topic),
            (Role::Semantic, &self.semantic_topic),
        ]
        .into_iter()
        .filter_map(|(r, t)| t.as_deref().map(|t| (r, t)))
        .collect()
    }

    pub(crate) fn check(&self) -> Result<()> {
        let opt = |s: String| Err(Ros2Error::Options(s));
        if self.bags.is_empty() {
            return opt("no bag given".into());
        }
        let roles = self.roles();
        if roles.is_empty() {
            return opt(
                "name at least one image topic: --image-topic, --depth-topic or --semantic-topic"
                    .into(),
            );
        }
        for (i, (r, t)) in roles.iter().enumerate() {
            if let Some((r2, _)) = roles[..i].iter().find(|(_, t2)| t2 == t) {
                return opt(format!("{} and {} both name {t}", r2.flag(), r.flag()));
            }
            if self.command_topic.as_deref() == Some(*t) {
                return opt(format!("{} and --command-topic both name {t}", r.flag()));
            }
        }
        if self.classes.is_some() && self.semantic_topic.is_none() {
            return opt("--classes maps label ids: it needs --semantic-topic".into());
        }
        if self.unlabeled && self.command_topic.is_some() {
            return opt("--unlabeled writes no labels: leave out --command-topic".into());
        }
        if let Some(f) = self.fps {
            if !(f.is_finite() && f > 0.0) {
                return opt(format!("--fps {f} is not a positive rate"));
            }
        }
        if !(self.max_steer_deg.is_finite()
            && self.max_steer_deg > 0.0
            && self.max_steer_deg < 90.0)
        {
            return opt(format!(
                "--max-steer-deg {} is not an angle in (0, 90)",
                self.max_steer_deg
            ));
        }
        if !(self.wheelbase_m.is_finite() && self.wheelbase_m > 0.0) {
            return opt(format!(
                "--wheelbase {} is not a length > 0",
                self.wheelbase_m
            ));
        }
        let c = &self.camera;
        if !(c.hfov_deg.is_finite() && c.hfov_deg > 0.0 && c.hfov_deg < 180.0) {
            return opt(format!("--hfov-deg {} is not in (0, 180)", c.hfov_deg));
        }
        if !(c.horizon.is_finite() && c.mount_height.is_finite() && c.mount_height > 0.0) {
            return opt("--horizon and --camera-height must be finite, the height > 0".into());
        }
        if !(c.far_m.is_finite() && c.far_m > 0.0) {
            return opt(format!("--depth-far {} is not a distance > 0", c.far_m));
        }
        ImageSpec::new(Sensor::Rgb, self.height, self.width)
            .check()
            .map_err(|d| Ros2Error::Options(format!("--size: {d}")))?;
        let out = std::fs::canonicalize(&self.output).ok();
        for b in &self.bags {
            if out.is_some() && std::fs::canonicalize(b).ok() == out {
                return opt(format!("-o {} is one of the bags", self.output.display()));
            }
        }
        Ok(())
    }
}

/// What one bag gave.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct BagSummary {
    /// The bag's name.
    pub name: String,
    /// Its episode index in the dataset.
    pub episode: u32,
    /// Its files with their sha256.
    pub files: Vec<(String, String)>,
    /// The topics read, by role (`camera`, `depth`, `semantic`, `command`).
    pub topics: BTreeMap<String, String>,
    /// The command topic's type.
    pub command_type: Option<String>,
    /// Messages of the primary image topic.
    pub images: u64,
    /// Of those, left out by `--fps`.
    pub resampled_out: u64,
    /// Dropped: no command within `--max-skew`.
    pub unpaired: u64,
    /// Dropped: paired with a Twist at standstill (no wheel angle).
    pub stopped: u64,
    /// Dropped: no image of another topic (depth, labels) within `--max-skew`.
    pub missing_secondary: u64,
    /// Frames written.
    pub frames: u64,
    /// Frames whose steering was clamped to [-1, 1].
    pub clamped: u64,
    /// Messages in big-endian CDR among those read.
    pub big_endian_messages: u64,
}

/// What an import did.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ImportSummary {
    /// Per bag, in input order.
    pub bags: Vec<BagSummary>,
    /// The primary image role.
    pub primary: String,
    /// The sensors written.
    pub sensors: Vec<String>,
    /// Frames written in all.
    pub frames: u64,
    /// Primary images in all.
    pub images: u64,
    /// Left out by `--fps`.
    pub resampled_out: u64,
    /// Dropped, no command within `--max-skew`.
    pub unpaired: u64,
    /// Dropped, Twist at standstill.
    pub stopped: u64,
    /// Dropped, no depth/label image within `--max-skew`.
    pub missing_secondary: u64,
    /// Steering clamped.
    pub clamped: u64,
    /// Label pixels whose id the class map does not list (set to its default).
    pub unmapped_label_pixels: u64,
    /// Skew between each written frame's image and its command.
    pub command_skew: Option<SkewStats>,
    /// The dataset's content hash.
    pub content_hash: String,
    /// The dataset written.
    pub output: PathBuf,
    /// Output size (rows, columns).
    pub size: (u32, u32),
}

impl ImportSummary {
    /// The summary as plain lines (for stderr).
    pub fn lines(&self) -> Vec<String> {
        let mut out = vec![format!(
            "imported {} frames ({}, {}x{}) from {} bag{} -> {}",
            self.frames,
            self.sensors.join(","),
            self.size.0,
            self.size.1,
            self.bags.len(),
            if self.bags.len() == 1 { "" } else { "s" },
            self.output.display()
        )];
        for b in &self.bags {
            out.push(format!(
                "bag {} (episode {}): {} {} images, {} frames written{}",
                b.name,
                b.episode,
                b.images,
                self.primary,
                b.frames,
                b.topics
                    .get("command")
                    .map(|t| format!(
                        ", commands from {t} ({})",
                        b.command_type.as_deref().unwrap_or("?")
                    ))
                    .unwrap_or_default()
            ));
        }
        out.push(format!(
            "dropped: {} by --fps, {} unpaired (no command within --max-skew), {} stopped (Twist below {} m/s: no wheel angle), {} without a depth/label image within --max-skew",
            self.resampled_out,
            self.unpaired,
            self.stopped,
            command::MIN_TWIST_SPEED,
            self.missing_secondary
        ));
        out.push(format!(
            "steering clamped to [-1, 1]: {} frames",
            self.clamped
        ));
        if let Some(s) = &self.command_skew {
            out.push(format!(
                "image-command skew: median {:.1} ms, p95 {:.1} ms, max {:.1} ms",
                s.median_ms, s.p95_ms, s.max_ms
            ));
        }
        if self.unmapped_label_pixels > 0 {
            out.push(format!(
                "label pixels with ids the class map does not list: {}",
                self.unmapped_label_pixels
            ));
        }
        out
    }
}
