//! Input encoding per sensor: raw image bytes (the `fil_formats::ImageSpec` layouts) to the
//! `C x H x W` f32 planes the network eats.
//!
//! The same functions run in training (on the loader thread), in batch inference and in one-frame
//! closed-loop inference, so a policy sees exactly the same numbers everywhere.
//!
//! | sensor | raw layout | channels | encoding (`encoding` name) |
//! |---|---|---|---|
//! | rgb | H x W x 3 u8, interleaved | 3 | `rgb-standardised`: `(v - mean_c) / std_c`, `v` in raw 0..255 units, `mean_c`/`std_c` from the dataset's per-channel stats |
//! | depth | H x W f32 LE metres (planar) | 1 | `depth-height` (new models): the pixel's height above the road plane, `h = mount + d * (cy - (row + 0.5)) / f` from the camera model ([`DepthOptics`]: focal `f = W / 2 / tan(hfov / 2)`, horizon row `cy = horizon * H`, mount height), encoded `tanh(h / 0.5 m)`: the road reads 0, a kerb about 0.29, obstacles and walls about 1; no return (the far plane, non-finite, negative) -> -1 |
//! | depth (legacy) | same | 1 | `depth-inverse` (models trained before `depth-height`, still loaded): `2 m / (m + d) - 1`, `m` = the dataset's mean finite depth; non-finite or negative -> -1 |
//! | semantic | H x W u8 CARLA tag ids | [`SEMANTIC_CLASSES`] | `semantic-onehot29`: channel `k` is 1.0 where the tag is `k`, else 0.0 (CARLA tags 0..=28, road line 24 included); larger ids give all zeros |
//!
//! After encoding, the policy takes the centred crop its [`crate::PolicySpec`] names.

use fil_formats::{DatasetInfo, Sensor};
use serde::{Deserialize, Serialize};

use crate::error::TrainError;

/// Number of one-hot channels for semantic images (CARLA tags 0..=28, as in fil-sim's palette).
pub const SEMANTIC_CLASSES: usize = 29;

/// Fallback rgb statistics when a dataset carries none: maps 0..255 onto [-1, 1].
const RGB_DEFAULT: (f32, f32) = (127.5, 127.5);
/// Fallback depth scale (metres) when a dataset carries no depth statistics.
const DEPTH_DEFAULT_SCALE_M: f32 = 10.0;
/// Height (m) that `depth-height` maps to tanh(1): the scale of kerbs and obstacles.
pub const DEPTH_HEIGHT_SCALE_M: f32 = 0.5;

/// The camera model `depth-height` needs to turn planar depth into height above the road plane.
/// The defaults are fil-sim's central camera (`CameraConfig::new`); a dataset rendered by
/// `fil render` carries its camera in its provenance (`camera`), which takes precedence.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DepthOptics {
    /// Horizontal field of view (degrees), in (0, 180).
    pub hfov_deg: f32,
    /// Horizon row as a fraction of the image height from the top (no pitch).
    pub horizon: f32,
    /// Camera height above the road (m), > 0.
    pub mount_height_m: f32,
    /// Depth far plane (m): readings at or beyond it are no return.
    pub far_m: f32,
}

impl Default for DepthOptics {
    fn default() -> Self {
        DepthOptics {
            hfov_deg: 100.0,
            horizon: 0.4,
            mount_height_m: 1.5,
            far_m: 100.0,
        }
    }
}

impl DepthOptics {
    fn valid(&self) -> bool {
        self.hfov_deg.is_finite()
            && self.hfov_deg > 0.0
            && self.hfov_deg < 180.0
            && self.horizon.is_finite()
            && self.mount_height_m.is_finite()
            && self.mount_height_m > 0.0
            && self.far_m.is_finite()
            && self.far_m > 0.0
    }

    /// From a dataset's provenance `camera` object (fil-sim's `CameraConfig` as JSON).
    fn from_provenance(v: &serde_json::Value) -> Option<Self> {
        let c = v.get("camera")?;
        let f = |k: &str| c.get(k).and_then(|x| x.as_f64()).map(|x| x as f32);
        let o = DepthOptics {
            hfov_deg: f("hfov_deg")?,
            horizon: f("horizon")?,
            mount_height_m: f("mount_height")?,
            far_m: f("far_m")?,
        };
        o.valid().then_some(o)
    }
}

/// The window of the raw image that the network sees, applied by [`Normaliser::encode_window`];
/// every [`crate::PolicySpec`] names its own (centred, see [`crate::spec`]).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Crop {
    /// First row kept.
    pub top: u32,
    /// First column kept.
    pub left: u32,
    /// Rows kept.
    pub height: u32,
    /// Columns kept.
    pub width: u32,
}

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
    /// Depth scale `m` in metres (`depth-inverse` only; 0 otherwise).
    pub depth_scale_m: f32,
    /// Camera model (`depth-height` only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub optics: Option<DepthOptics>,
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
            Sensor::Depth => "depth-height",
            Sensor::Semantic => "semantic-onehot29",
        }
    }

    /// Every encoding a model of `sensor` may carry: the current one first, then legacy ones that
    /// still load.
    pub fn encodings_accepted(sensor: Sensor) -> &'static [&'static str] {
        match sensor {
            Sensor::Rgb => &["rgb-standardised"],
            Sensor::Depth => &["depth-height", "depth-inverse"],
            Sensor::Semantic => &["semantic-onehot29"],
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
                if let Some(o) = DepthOptics::from_provenance(&info.provenance) {
                    norm.optics = Some(o);
                }
            }
            Sensor::Semantic => {}
        }
        norm
    }

    /// The legacy `depth-inverse` normaliser from a dataset's depth statistics (for comparisons
    /// with models trained before `depth-height`).
    pub fn depth_inverse_from_dataset(info: &DatasetInfo) -> Self {
        let mut norm = Self {
            encoding: "depth-inverse".to_string(),
            depth_scale_m: DEPTH_DEFAULT_SCALE_M,
            optics: None,
            ..Self::standard(Sensor::Depth)
        };
        if let Some(m) = info
            .stats
            .get(Sensor::Depth.name())
            .and_then(|s| s.mean.first())
            .map(|&m| m as f32)
        {
            if m.is_finite() && m > 1e-3 {
                norm.depth_scale_m = m;
            }
        }
        norm
    }

    /// Dataset-independent defaults (used when no statistics exist, and by benchmarks).
    pub fn standard(sensor: Sensor) -> Self {
        let (mean, std, optics) = match sensor {
            Sensor::Rgb => (vec![RGB_DEFAULT.0; 3], vec![RGB_DEFAULT.1; 3], None),
            Sensor::Depth => (vec![], vec![], Some(DepthOptics::default())),
            Sensor::Semantic => (vec![], vec![], None),
        };
        Self {
            sensor,
            encoding: Self::encoding_for(sensor).to_string(),
            mean,
            std,
            depth_scale_m: 0.0,
            optics,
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
        if !Self::encodings_accepted(n.sensor).contains(&n.encoding.as_str()) {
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
            Sensor::Depth if n.encoding == "depth-inverse" => {
                n.depth_scale_m.is_finite() && n.depth_scale_m > 0.0
            }
            Sensor::Depth => n.optics.is_some_and(|o| o.valid()),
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

    /// Encodes a whole raw image `width` pixels wide into `out`, planar `C x (H*W)`; the height
    /// is taken from `raw.len()`. `out` must hold `channels() * pixels` values.
    pub fn encode(&self, raw: &[u8], width: u32, out: &mut [f32]) {
        let pixels = raw.len() / self.sensor.bytes_per_pixel();
        let full = Crop {
            top: 0,
            left: 0,
            height: (pixels / width.max(1) as usize) as u32,
            width,
        };
        self.encode_window(raw, width, &full, out);
    }

    /// What the network is fed for the `crop` window ([`crate::PolicySpec::feed_len`] floats):
    /// [`Normaliser::encode_window`]'s encoding, except for semantic images, whose one-hot
    /// encoding is given by its class indices, one per pixel (`-1.0` for a tag outside the
    /// one-hot channels, an all-zero pixel), for the first convolution to gather by.
    pub fn feed_window(&self, raw: &[u8], width: u32, crop: &Crop, out: &mut [f32]) {
        if self.sensor != Sensor::Semantic {
            return self.encode_window(raw, width, crop, out);
        }
        let (w, cw) = (width as usize, crop.width as usize);
        for (y, dst) in out
            .chunks_exact_mut(cw)
            .take(crop.height as usize)
            .enumerate()
        {
            let row = (crop.top as usize + y) * w + crop.left as usize;
            for (d, &id) in dst.iter_mut().zip(&raw[row..row + cw]) {
                *d = if (id as usize) < SEMANTIC_CLASSES {
                    id as f32
                } else {
                    -1.0
                };
            }
        }
    }

    /// Encodes the `crop` window of a raw image `width` pixels wide into `out`, planar
    /// `C x crop.height x crop.width`. The caller checks `raw` holds the full image (its height is
    /// `raw.len() / (width * bytes per pixel)`).
    pub fn encode_window(&self, raw: &[u8], width: u32, crop: &Crop, out: &mut [f32]) {
        let (w, ch, cw) = (width as usize, crop.height as usize, crop.width as usize);
        let plane = ch * cw;
        let bpp = self.sensor.bytes_per_pixel();
        let image_h = raw.len() / (bpp * w.max(1));
        // depth-height: focal length and horizon row of the full image.
        let optics = self
            .optics
            .filter(|_| self.encoding == "depth-height")
            .map(|o| {
                let f = w as f32 / 2.0 / (o.hfov_deg.to_radians() / 2.0).tan();
                (o, f, o.horizon * image_h as f32)
            });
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
                Sensor::Depth if optics.is_some() => {
                    let Some((o, f, cy)) = optics else { continue };
                    let up = (cy - ((crop.top as usize + y) as f32 + 0.5)) / f;
                    let far = o.far_m * (1.0 - 1e-6);
                    let inv = 1.0 / DEPTH_HEIGHT_SCALE_M;
                    for (x, b) in src.chunks_exact(4).enumerate() {
                        let d = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                        out[dst + x] = if d.is_finite() && d >= 0.0 && d < far {
                            ((o.mount_height_m + d * up) * inv).tanh()
                        } else {
                            -1.0
                        };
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
        n.encode(&raw, 2, &mut out);
        assert_eq!(out, [0.0, 1.0, 1.0, 0.0, 2.0, -1.0]);
    }

    #[test]
    fn depth_is_normalised_inverse() {
        let n = Normaliser {
            encoding: "depth-inverse".into(),
            depth_scale_m: 10.0,
            optics: None,
            ..Normaliser::standard(Sensor::Depth)
        };
        let raw: Vec<u8> = [0.0f32, 10.0, 30.0, f32::INFINITY, f32::NAN, -1.0]
            .iter()
            .flat_map(|d| d.to_le_bytes())
            .collect();
        let mut out = [9.0; 6];
        n.encode(&raw, 6, &mut out);
        assert_eq!(out, [1.0, 0.0, -0.5, -1.0, -1.0, -1.0]);
        assert!(Normaliser::from_json(&n.to_json()).is_ok());
    }

    #[test]
    fn depth_height_reads_the_road_as_zero_and_raised_things_as_positive() {
        let n = Normaliser::standard(Sensor::Depth);
        assert_eq!(n.encoding, "depth-height");
        let o = DepthOptics::default();
        // A 10 x 20 image: focal 20 / 2 / tan(50 deg), horizon at row 4.
        let (h, w) = (10usize, 20usize);
        let f = w as f32 / 2.0 / (o.hfov_deg.to_radians() / 2.0).tan();
        let cy = o.horizon * h as f32;
        let mut depth = vec![o.far_m; h * w];
        for row in 5..h {
            let below = (row as f32 + 0.5 - cy) / f;
            let ground = o.mount_height_m / below;
            depth[row * w] = ground; // the road
            depth[row * w + 1] = (o.mount_height_m - 0.15) / below; // a kerb-high surface
            depth[row * w + 2] = 0.5 * ground; // something well above the road
            depth[row * w + 3] = f32::NAN;
        }
        let raw: Vec<u8> = depth.iter().flat_map(|d| d.to_le_bytes()).collect();
        let mut out = vec![9.0; h * w];
        n.encode(&raw, w as u32, &mut out);
        for row in 5..h {
            let px = &out[row * w..row * w + 5];
            assert!(px[0].abs() < 1e-4, "road row {row}: {}", px[0]);
            assert!((px[1] - (0.15f32 / DEPTH_HEIGHT_SCALE_M).tanh()).abs() < 1e-3);
            assert!(px[2] > 0.5, "raised row {row}: {}", px[2]);
            assert_eq!(px[3], -1.0);
            assert_eq!(px[4], -1.0, "the far plane is no return");
        }
        // Sky above the horizon: the far plane, no return.
        assert!(out[..4 * w].iter().all(|&v| v == -1.0));
    }

    #[test]
    fn semantic_is_one_hot() {
        let n = Normaliser::standard(Sensor::Semantic);
        let raw = [0u8, 7, 200];
        let mut out = vec![5.0; SEMANTIC_CLASSES * 3];
        n.encode(&raw, 3, &mut out);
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
