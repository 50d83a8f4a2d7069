//! Input encoding per sensor: raw image bytes (the `fil_formats::ImageSpec` layouts) to the
//! `C x H x W` f32 planes the network eats.
//!
//! The same functions run in training (on the loader thread), in batch inference and in one-frame
//! closed-loop inference, so a policy sees exactly the same numbers everywhere.
//!
//! | sensor | raw layout | channels | encoding (`encoding` name) |
//! |---|---|---|---|
//! | rgb | H x W x 3 u8, interleaved | 3 | `rgb-standardised`: `(v - mean_c) / std_c`, `v` in raw 0..255 units, `mean_c`/`std_c` from the dataset's per-channel stats |
//! | depth | H x W f32 LE metres | 1 | `depth-inverse`: `2 m / (m + d) - 1`, `m` = the dataset's mean finite depth; `d = 0` -> 1, `d = m` -> 0, far -> -1; non-finite or negative (no return) -> -1 |
//! | semantic | H x W u8 CARLA tag ids | [`SEMANTIC_CLASSES`] | `semantic-onehot29`: channel `k` is 1.0 where the tag is `k`, else 0.0 (CARLA tags 0..=28, road line 24 included); larger ids give all zeros |
//!
//! After encoding, the policy takes the centred crop its [`crate::PolicySpec`] names.

use fil_formats::{DatasetInfo, Sensor};
use serde::{Deserialize, Serialize};

use crate::error::TrainError;
use crate::spec::Crop;

/// Number of one-hot channels for semantic images (CARLA tags 0..=28, as in fil-sim's palette).
pub const SEMANTIC_CLASSES: usize = 29;

/// Fallback rgb statistics when a dataset carries none: maps 0..255 onto [-1, 1].
const RGB_DEFAULT: (f32, f32) = (127.5, 127.5);
/// Fallback depth scale (metres) when a dataset carries no depth statistics.
const DEPTH_DEFAULT_SCALE_M: f32 = 10.0;

/// Per-sensor normalisation parameters, stored in a model's `normalisation` metadata.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normaliser {
    /// Which sensor's raw layout this decodes.
    pub sensor: Sensor,
    /// Encoding name (see the module table).
    pub encoding: String,
    /// Per-channel mean in raw units (rgb only; empty otherwise).
    pub mean: Vec<f32>,
    /// Per-channel standard deviation in raw units (rgb only; empty otherwise).
    pub std: Vec<f32>,
    /// Depth scale `m` in metres (depth only; 0 otherwise).
    pub depth_scale_m: f32,
}

impl Normaliser {
    /// Channels the encoding produces for `sensor`.
    pub fn channels_for(sensor: Sensor) -> usize {
        match sensor {
            Sensor::Rgb => 3,
            Sensor::Depth => 1,
            Sensor::Semantic => SEMANTIC_CLASSES,
        }
    }

    /// Encoding name for `sensor`.
    pub fn encoding_for(sensor: Sensor) -> &'static str {
        match sensor {
            Sensor::Rgb => "rgb-standardised",
            Sensor::Depth => "depth-inverse",
            Sensor::Semantic => "semantic-onehot29",
        }
    }

    /// Normalisation from a dataset's stored statistics (`info.stats[sensor]`); statistics that are
    /// missing or degenerate (std ~ 0, non-finite) fall back to fixed defaults.
    pub fn from_dataset(info: &DatasetInfo, sensor: Sensor) -> Self {
        let stats = info.stats.get(sensor.name());
        let mut norm = Self::standard(sensor);
        match sensor {
            Sensor::Rgb => {
                if let Some(s) = stats.filter(|s| s.mean.len() == 3 && s.std.len() == 3) {
                    for c in 0..3 {
                        let (m, sd) = (s.mean[c] as f32, s.std[c] as f32);
                        if m.is_finite() && sd.is_finite() && sd > 1e-3 {
                            norm.mean[c] = m;
                            norm.std[c] = sd;
                        }
                    }
                }
            }
            Sensor::Depth => {
                if let Some(m) = stats.and_then(|s| s.mean.first()).map(|&m| m as f32) {
                    if m.is_finite() && m > 1e-3 {
                        norm.depth_scale_m = m;
                    }
                }
            }
            Sensor::Semantic => {}
        }
        norm
    }

    /// Dataset-independent defaults (used when no statistics exist, and by benchmarks).
    pub fn standard(sensor: Sensor) -> Self {
        let (mean, std, depth_scale_m) = match sensor {
            Sensor::Rgb => (vec![RGB_DEFAULT.0; 3], vec![RGB_DEFAULT.1; 3], 0.0),
            Sensor::Depth => (vec![], vec![], DEPTH_DEFAULT_SCALE_M),
            Sensor::Semantic => (vec![], vec![], 0.0),
        };
        Self {
            sensor,
            encoding: Self::encoding_for(sensor).to_string(),
            mean,
            std,
            depth_scale_m,
        }
    }

    /// Channels this normaliser produces.
    pub fn channels(&self) -> usize {
        Self::channels_for(self.sensor)
    }

    /// JSON for the model's `normalisation` metadata.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
    }

    /// Parses and validates normalisation metadata.
    pub fn from_json(v: &serde_json::Value) -> Result<Self, TrainError> {
        let n: Self =
            serde_json::from_value(v.clone()).map_err(|e| TrainError::Normaliser(e.to_string()))?;
        if n.encoding != Self::encoding_for(n.sensor) {
            return Err(TrainError::Normaliser(format!(
                "encoding `{}` is not the {} encoding",
                n.encoding, n.sensor
            )));
        }
        let ok = match n.sensor {
            Sensor::Rgb => {
                n.mean.len() == 3
                    && n.std.len() == 3
                    && n.std.iter().all(|s| s.is_finite() && *s > 0.0)
            }
            Sensor::Depth => n.depth_scale_m.is_finite() && n.depth_scale_m > 0.0,
            Sensor::Semantic => true,
        };
        if !ok {
            return Err(TrainError::Normaliser(format!(
                "bad parameters for {}: {v}",
                n.sensor
            )));
        }
        Ok(n)
    }

    /// Encodes a whole raw image into `out`, planar `C x (H*W)`; the pixel count is taken from
    /// `raw.len()`. `out` must hold `channels() * pixels` values.
    pub fn encode(&self, raw: &[u8], out: &mut [f32]) {
        let pixels = raw.len() / self.sensor.bytes_per_pixel();
        let full = Crop {
            top: 0,
            left: 0,
            height: 1,
            width: pixels as u32,
        };
        self.encode_window(raw, pixels as u32, &full, out);
    }

    /// Encodes the `crop` window of a raw image `width` pixels wide into `out`, planar
    /// `C x crop.height x crop.width`. The caller checks `raw` holds the full image.
    pub fn encode_window(&self, raw: &[u8], width: u32, crop: &Crop, out: &mut [f32]) {
        let (w, ch, cw) = (width as usize, crop.height as usize, crop.width as usize);
        let plane = ch * cw;
        let bpp = self.sensor.bytes_per_pixel();
        for y in 0..ch {
            let row = (crop.top as usize + y) * w + crop.left as usize;
            let src = &raw[row * bpp..(row + cw) * bpp];
            let dst = y * cw;
            match self.sensor {
                Sensor::Rgb => {
                    let inv = [1.0 / self.std[0], 1.0 / self.std[1], 1.0 / self.std[2]];
                    for (x, px) in src.chunks_exact(3).enumerate() {
                        for c in 0..3 {
                            out[c * plane + dst + x] = (px[c] as f32 - self.mean[c]) * inv[c];
                        }
                    }
                }
                Sensor::Depth => {
                    let m = self.depth_scale_m;
                    for (x, b) in src.chunks_exact(4).enumerate() {
                        let d = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                        out[dst + x] = if d.is_finite() && d >= 0.0 {
                            2.0 * m / (m + d) - 1.0
                        } else {
                            -1.0
                        };
                    }
                }
                Sensor::Semantic => {
                    for c in 0..SEMANTIC_CLASSES {
                        out[c * plane + dst..c * plane + dst + cw].fill(0.0);
                    }
                    for (x, &id) in src.iter().enumerate() {
                        if (id as usize) < SEMANTIC_CLASSES {
                            out[id as usize * plane + dst + x] = 1.0;
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rgb_is_standardised_per_channel_and_planar() {
        let mut n = Normaliser::standard(Sensor::Rgb);
        n.mean = vec![10.0, 20.0, 30.0];
        n.std = vec![2.0, 4.0, 5.0];
        let raw = [10, 24, 40, 12, 20, 25];
        let mut out = [0.0; 6];
        n.encode(&raw, &mut out);
        assert_eq!(out, [0.0, 1.0, 1.0, 0.0, 2.0, -1.0]);
    }

    #[test]
    fn depth_is_normalised_inverse() {
        let n = Normaliser::standard(Sensor::Depth);
        let raw: Vec<u8> = [0.0f32, 10.0, 30.0, f32::INFINITY, f32::NAN, -1.0]
            .iter()
            .flat_map(|d| d.to_le_bytes())
            .collect();
        let mut out = [9.0; 6];
        n.encode(&raw, &mut out);
        assert_eq!(out, [1.0, 0.0, -0.5, -1.0, -1.0, -1.0]);
    }

    #[test]
    fn semantic_is_one_hot() {
        let n = Normaliser::standard(Sensor::Semantic);
        let raw = [0u8, 7, 200];
        let mut out = vec![5.0; SEMANTIC_CLASSES * 3];
        n.encode(&raw, &mut out);
        assert_eq!(out.iter().sum::<f32>(), 2.0);
        assert_eq!(out[0], 1.0);
        assert_eq!(out[7 * 3 + 1], 1.0);
    }

    #[test]
    fn window_crops_rows_and_columns() {
        let n = Normaliser {
            mean: vec![0.0; 3],
            std: vec![1.0; 3],
            ..Normaliser::standard(Sensor::Rgb)
        };
        // 3 x 3 image, pixel value = 10*y + x in every channel.
        let raw: Vec<u8> = (0..9)
            .flat_map(|i| [(i / 3 * 10 + i % 3) as u8; 3])
            .collect();
        let crop = Crop {
            top: 1,
            left: 1,
            height: 2,
            width: 2,
        };
        let mut out = [0.0; 12];
        n.encode_window(&raw, 3, &crop, &mut out);
        assert_eq!(&out[..4], &[11.0, 12.0, 21.0, 22.0]);
        assert_eq!(&out[8..], &[11.0, 12.0, 21.0, 22.0]);
    }

    #[test]
    fn json_roundtrip_and_rejects() {
        for s in Sensor::ALL {
            let n = Normaliser::standard(s);
            assert_eq!(Normaliser::from_json(&n.to_json()).unwrap(), n);
        }
        let mut bad = Normaliser::standard(Sensor::Rgb).to_json();
        bad["std"] = serde_json::json!([1.0, 0.0, 1.0]);
        assert!(Normaliser::from_json(&bad).is_err());
        let mut wrong = Normaliser::standard(Sensor::Depth).to_json();
        wrong["encoding"] = serde_json::json!("rgb-standardised");
        assert!(Normaliser::from_json(&wrong).is_err());
    }
}
