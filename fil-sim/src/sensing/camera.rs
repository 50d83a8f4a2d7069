//! Camera configuration and sensor frames (the camera is placed at a [`crate::world::Pose`]).

use crate::error::SimError;
use serde::{Deserialize, Serialize};

/// Depth far plane (m). Depth is planar (distance along the camera's forward axis), clipped to
/// this value; the sky, anything farther and every lost return read exactly `DEPTH_FAR_M`.
pub const DEPTH_FAR_M: f32 = 100.0;

/// The central forward camera. Pixels are square; the vertical field of view follows from the
/// horizontal one and the aspect ratio. The camera has no pitch or roll: the horizon sits at
/// `horizon` (fraction of the image height from the top) through a shifted principal point.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraConfig {
    /// Image height in pixels (>= 32).
    pub height: u32,
    /// Image width in pixels (>= 64).
    pub width: u32,
    /// Horizontal field of view (degrees).
    pub hfov_deg: f32,
    /// Camera height above the ground (m).
    pub mount_height: f32,
    /// Camera position ahead of the car's centre (m).
    pub mount_forward: f32,
    /// Horizon row as a fraction of the image height from the top.
    pub horizon: f32,
    /// Depth far plane (m), [`DEPTH_FAR_M`].
    pub far_m: f32,
}

impl CameraConfig {
    /// A camera of `height` x `width` pixels with the default optics.
    pub fn new(height: u32, width: u32) -> Result<Self, SimError> {
        if height < 32 || width < 64 || height > 4096 || width > 4096 {
            return Err(SimError::CameraSize { height, width });
        }
        Ok(CameraConfig {
            height,
            width,
            hfov_deg: 100.0,
            mount_height: 1.5,
            mount_forward: 0.8,
            horizon: 0.4,
            far_m: DEPTH_FAR_M,
        })
    }

    /// Number of pixels.
    pub fn pixels(&self) -> usize {
        self.height as usize * self.width as usize
    }

    /// Focal length in pixels.
    pub(crate) fn focal(&self) -> f32 {
        self.width as f32 / 2.0 / (self.hfov_deg.to_radians() / 2.0).tan()
    }
}

impl Default for CameraConfig {
    /// PilotNet's 66 x 200.
    fn default() -> Self {
        CameraConfig {
            height: 66,
            width: 200,
            hfov_deg: 100.0,
            mount_height: 1.5,
            mount_forward: 0.8,
            horizon: 0.4,
            far_m: DEPTH_FAR_M,
        }
    }
}

/// The images of one moment; only the requested modalities are filled.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SensorFrame {
    /// RGB8, row-major, H x W x 3.
    pub rgb: Option<Vec<u8>>,
    /// Planar depth in metres, row-major H x W, in (0, [`DEPTH_FAR_M`]]; the far plane means no return.
    pub depth: Option<Vec<f32>>,
    /// CARLA semantic tags, row-major H x W.
    pub semantic: Option<Vec<u8>>,
}

impl SensorFrame {
    /// The depth image as stored in datasets and fed to the networks: each value's 4 little-endian
    /// bytes, row-major (`None` when depth was not rendered). Here, in an optimised crate, because
    /// the thin crates that call it are built without optimisation and every evaluated depth frame
    /// goes through it.
    pub fn depth_le_bytes(&self) -> Option<Vec<u8>> {
        self.depth.as_ref().map(|d| {
            let mut out = Vec::with_capacity(d.len() * 4);
            for v in d {
                out.extend_from_slice(&v.to_le_bytes());
            }
            out
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_bytes_are_little_endian_row_major() {
        let f = SensorFrame {
            rgb: None,
            depth: Some(vec![1.0, -2.5, DEPTH_FAR_M]),
            semantic: None,
        };
        let b = f.depth_le_bytes().unwrap();
        assert_eq!(b.len(), 12);
        let back: Vec<f32> = b
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        assert_eq!(back, vec![1.0, -2.5, DEPTH_FAR_M]);
        assert!(SensorFrame { depth: None, ..f }.depth_le_bytes().is_none());
    }

    #[test]
    fn sizes_are_checked() {
        assert!(CameraConfig::new(32, 64).is_ok());
        assert!(CameraConfig::new(31, 64).is_err());
        assert!(CameraConfig::new(32, 63).is_err());
        assert_eq!(CameraConfig::new(66, 200).unwrap(), CameraConfig::default());
    }
}
