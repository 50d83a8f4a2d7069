//! Image messages to a dataset's image bytes, at the dataset's size (the layouts of `fil_sensor`:
//! rgb `H x W x 3` u8; depth `H x W` f32 LE metres, `+inf` for no return; semantic `H x W` u8 ids).
//!
//! | role | `sensor_msgs/msg/Image` encodings | `CompressedImage` |
//! |---|---|---|
//! | camera | `rgb8`, `bgr8`, `rgba8`, `bgra8` (alpha dropped), `mono8` (gray copied to R, G, B) | JPEG (any colour space zune-jpeg reads, to RGB), PNG 8-bit gray/RGB/RGBA |
//! | depth (REP 118) | `16UC1` millimetres, 0 = no reading; `32FC1` metres, NaN = no reading, `+inf` = no return, `-inf` = too close (stored as 0 m) | PNG 16-bit gray in millimetres |
//! | semantic | `mono8`/`8UC1`, `16UC1`/`mono16` class ids through the `--classes` map | PNG 8- or 16-bit gray ids |
//!
//! No reading of any kind becomes `+inf`. Multi-byte pixels follow `is_bigendian`. The compressed
//! format is told by the data's magic bytes (the `format` string varies between writers); JPEG is
//! refused for depth and labels (lossy), and image_transport's `compressedDepth` format is refused.
//! JPEGs are decoded at full size, then area-resized (zune-jpeg 0.5's reduced-IDCT output, measured
//! on 640x480, was no faster than its full decode).

use std::io::Cursor;

use zune_jpeg::zune_core::bytestream::ZCursor;
use zune_jpeg::zune_core::colorspace::ColorSpace;
use zune_jpeg::zune_core::options::DecoderOptions;
use zune_jpeg::JpegDecoder;

use crate::classes::ClassMap;
use crate::msgs::{self, CompressedImage, Image, MsgType};
use crate::resize;

/// What an image topic is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Role {
    /// The colour camera (`--image-topic`).
    Camera,
    /// The depth camera (`--depth-topic`).
    Depth,
    /// The label image (`--semantic-topic`).
    Semantic,
}

impl Role {
    /// The option that names the topic.
    pub fn flag(self) -> &'static str {
        match self {
            Role::Camera => "--image-topic",
            Role::Depth => "--depth-topic",
            Role::Semantic => "--semantic-topic",
        }
    }

    fn raw_encodings(self) -> &'static str {
        match self {
            Role::Camera => "rgb8, bgr8, rgba8, bgra8, mono8",
            Role::Depth => "16UC1 (mm), 32FC1 (m)",
            Role::Semantic => "mono8, 8UC1, 16UC1, mono16",
        }
    }

    fn compressed_formats(self) -> &'static str {
        match self {
            Role::Camera => "jpeg, png (8-bit gray, rgb, rgba)",
            Role::Depth => "png (16-bit gray, mm)",
            Role::Semantic => "png (8- or 16-bit gray ids)",
        }
    }
}

/// Why an image was refused.
#[derive(Debug, PartialEq)]
pub enum Problem {
    /// Damaged or inconsistent (CDR, sizes, the compressed file).
    Bad(String),
    /// An encoding or format this importer does not read: what, and what it reads.
    Unsupported(String, String),
}

/// The output: its size, role and class map.
#[derive(Clone, Copy)]
pub struct Target<'a> {
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// What for.
    pub role: Role,
    /// Label ids to fil ids.
    pub classes: &'a ClassMap,
}

/// A converted image: the dataset's bytes and, for labels, how many pixels fell to the map's
/// default.
pub struct Converted {
    /// The image bytes in the sensor's layout.
    pub bytes: Vec<u8>,
    /// Label pixels whose id the class map does not list.
    pub unmapped: u64,
}

/// Largest image side read from a message (larger ones are refused before any allocation).
const MAX_SIDE: u32 = 16384;

fn bad(s: impl Into<String>) -> Problem {
    Problem::Bad(s.into())
}

/// Bytes per pixel of a raw encoding for `role`; `None` if unsupported.
fn raw_bpp(role: Role, encoding: &str) -> Option<usize> {
    match (role, encoding) {
        (Role::Camera, "rgb8" | "bgr8") => Some(3),
        (Role::Camera, "rgba8" | "bgra8") => Some(4),
        (Role::Camera, "mono8") => Some(1),
        (Role::Depth, "16UC1") => Some(2),
        (Role::Depth, "32FC1") => Some(4),
        (Role::Semantic, "mono8" | "8UC1") => Some(1),
        (Role::Semantic, "16UC1" | "mono16") => Some(2),
        _ => None,
    }
}

/// Checks a raw image's header against its data; the bytes per pixel.
fn check_raw(role: Role, img: &Image<'_>) -> Result<usize, Problem> {
    let bpp = raw_bpp(role, &img.encoding).ok_or_else(|| {
        Problem::Unsupported(
            format!("sensor_msgs/msg/Image encoding `{}`", img.encoding),
            role.raw_encodings().into(),
        )
    })?;
    if img.width == 0 || img.height == 0 || img.width > MAX_SIDE || img.height > MAX_SIDE {
        return Err(bad(format!(
            "image size {}x{} (HxW) is empty or beyond {MAX_SIDE} per side",
            img.height, img.width
        )));
    }
    let row = img.width as usize * bpp;
    if (img.step as usize) < row {
        return Err(bad(format!(
            "step {} is less than width {} x {bpp} bytes",
            img.step, img.width
        )));
    }
    let need = img.step as usize * (img.height as usize - 1) + row;
    if img.data.len() < need {
        return Err(bad(format!(
            "{}x{} {} image with step {} needs {need} bytes of data, has {}",
            img.height,
            img.width,
            img.encoding,
            img.step,
            img.data.len()
        )));
    }
    Ok(bpp)
}

/// The compressed file kinds told by magic bytes.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Compressed {
    Jpeg,
    Png,
}

fn compressed_kind(role: Role, m: &CompressedImage<'_>) -> Result<Compressed, Problem> {
    let unsupported = |what: String| Problem::Unsupported(what, role.compressed_formats().into());
    if m.format.contains("compressedDepth") {
        return Err(unsupported(format!(
            "CompressedImage format `{}` (image_transport compressedDepth)",
            m.format
        )));
    }
    let kind = if m.data.starts_with(&[0xff, 0xd8, 0xff]) {
        Compressed::Jpeg
    } else if m.data.starts_with(b"\x89PNG\r\n\x1a\n") {
        Compressed::Png
    } else {
        let head: Vec<String> = m.data.iter().take(4).map(|b| format!("{b:02x}")).collect();
        return Err(unsupported(format!(
            "CompressedImage format `{}` (data starts {}: neither JPEG nor PNG)",
            m.format,
            head.join(" ")
        )));
    };
    if kind == Compressed::Jpeg && role != Role::Camera {
        return Err(unsupported(format!(
            "JPEG for a {} image (lossy; format `{}`)",
            if role == Role::Depth {
                "depth"
            } else {
                "label"
            },
            m.format
        )));
    }
    Ok(kind)
}

fn png_reader(data: &[u8]) -> Result<png::Reader<Cursor<&[u8]>>, Problem> {
    let mut dec = png::Decoder::new_with_limits(Cursor::new(data), png::Limits { bytes: 1 << 30 });
    dec.set_transformations(png::Transformations::EXPAND);
    dec.read_info().map_err(|e| bad(format!("PNG: {e}")))
}

/// The PNG's output kind checked against the role: (channels, 16-bit).
fn png_layout(
    role: Role,
    reader: &png::Reader<Cursor<&[u8]>>,
) -> Result<(usize, bool, usize, usize), Problem> {
    let (ct, depth) = reader.output_color_type();
    let info = reader.info();
    let (w, h) = (info.width, info.height);
    if w == 0 || h == 0 || w > MAX_SIDE || h > MAX_SIDE {
        return Err(bad(format!(
            "PNG size {h}x{w} (HxW) is empty or beyond {MAX_SIDE} per side"
        )));
    }
    let sixteen = depth == png::BitDepth::Sixteen;
    let channels = ct.samples();
    let ok = match role {
        Role::Camera => !sixteen && matches!(channels, 1..=4),
        Role::Depth => sixteen && channels == 1,
        Role::Semantic => channels == 1,
    };
    if !ok {
        return Err(Problem::Unsupported(
            format!("PNG {ct:?} {}-bit", if sixteen { 16 } else { 8 }),
            role.compressed_formats().into(),
        ));
    }
    Ok((channels, sixteen, h as usize, w as usize))
}

/// Checks an image message for `role` without decoding its pixels: the CDR, the encoding, the
/// sizes, the compressed file's header. What the import reads before it writes anything.
pub fn check(ty: MsgType, payload: &[u8], role: Role) -> Result<(), Problem> {
    match ty {
        MsgType::Image => {
            let img: Image<'_> = msgs::decode(payload).map_err(Problem::Bad)?;
            check_raw(role, &img).map(|_| ())
        }
        MsgType::CompressedImage => {
            let m: CompressedImage<'_> = msgs::decode(payload).map_err(Problem::Bad)?;
            match compressed_kind(role, &m)? {
                Compressed::Jpeg => {
                    let mut d = JpegDecoder::new(ZCursor::new(m.data));
                    d.decode_headers()
                        .map_err(|e| bad(format!("JPEG: {e:?}")))?;
                    Ok(())
                }
                Compressed::Png => png_layout(role, &png_reader(m.data)?).map(|_| ()),
            }
        }
        _ => Err(bad(format!("{} is not an image type", ty.name()))),
    }
}

/// Decodes and resizes one image message to `t`.
pub fn convert(ty: MsgType, payload: &[u8], t: Target<'_>) -> Result<Converted, Problem> {
    match ty {
        MsgType::Image => {
            let img: Image<'_> = msgs::decode(payload).map_err(Problem::Bad)?;
            let bpp = check_raw(t.role, &img)?;
            convert_raw(&img, bpp, t)
        }
        MsgType::CompressedImage => {
            let m: CompressedImage<'_> = msgs::decode(payload).map_err(Problem::Bad)?;
            match compressed_kind(t.role, &m)? {
                Compressed::Jpeg => convert_jpeg(m.data, t),
                Compressed::Png => convert_png(m.data, t),
            }
        }
        _ => Err(bad(format!("{} is not an image type", ty.name()))),
    }
}

/// The packed rows of a raw image (`step` padding dropped), borrowed when already packed.
fn packed<'a>(img: &Image<'a>, bpp: usize) -> std::borrow::Cow<'a, [u8]> {
    let (h, row, step) = (
        img.height as usize,
        img.width as usize * bpp,
        img.step as usize,
    );
    if step == row {
        return std::borrow::Cow::Borrowed(&img.data[..h * row]);
    }
    let mut out = Vec::with_capacity(h * row);
    for y in 0..h {
        out.extend_from_slice(&img.data[y * step..y * step + row]);
    }
    std::borrow::Cow::Owned(out)
}

fn u16_at(b: &[u8], big: bool) -> u16 {
    if big {
        u16::from_be_bytes([b[0], b[1]])
    } else {
        u16::from_le_bytes([b[0], b[1]])
    }
}

fn convert_raw(img: &Image<'_>, bpp: usize, t: Target<'_>) -> Result<Converted, Problem> {
    let (h, w) = (img.height as usize, img.width as usize);
    let data = packed(img, bpp);
    let big = img.is_bigendian != 0;
    Ok(match t.role {
        Role::Camera => {
            let rgb = match img.encoding.as_str() {
                "rgb8" => resize::area_u8::<3>(&data, h, w, t.height, t.width),
                "mono8" => gray_to_rgb(&resize::area_u8::<1>(&data, h, w, t.height, t.width)),
                enc => {
                    // Reorder to RGB (alpha dropped), then resize.
                    let (r, b) = if enc.starts_with("bgr") {
                        (2, 0)
                    } else {
                        (0, 2)
                    };
                    let mut rgb = Vec::with_capacity(h * w * 3);
                    for px in data.chunks_exact(bpp) {
                        rgb.extend_from_slice(&[px[r], px[1], px[b]]);
                    }
                    resize::area_u8::<3>(&rgb, h, w, t.height, t.width)
                }
            };
            Converted {
                bytes: rgb,
                unmapped: 0,
            }
        }
        Role::Depth => {
            let metres: Vec<f32> = if img.encoding == "16UC1" {
                data.chunks_exact(2)
                    .map(|b| millimetres(u16_at(b, big)))
                    .collect()
            } else {
                data.chunks_exact(4)
                    .map(|b| {
                        let a = [b[0], b[1], b[2], b[3]];
                        metres(if big {
                            f32::from_be_bytes(a)
                        } else {
                            f32::from_le_bytes(a)
                        })
                    })
                    .collect()
            };
            depth_bytes(&metres, h, w, t)
        }
        Role::Semantic => {
            let ids: Vec<u16> = if bpp == 1 {
                data.iter().map(|&v| u16::from(v)).collect()
            } else {
                data.chunks_exact(2).map(|b| u16_at(b, big)).collect()
            };
            label_bytes(&ids, h, w, t)
        }
    })
}

/// REP 118 16UC1: millimetres, 0 = no reading.
fn millimetres(mm: u16) -> f32 {
    if mm == 0 {
        f32::INFINITY
    } else {
        f32::from(mm) / 1000.0
    }
}

/// REP 118 32FC1: metres; NaN = no reading and `+inf` = no return (both `+inf`), `-inf` = too
/// close (0 m); negative readings are no reading.
fn metres(m: f32) -> f32 {
    if m == f32::NEG_INFINITY {
        0.0
    } else if m.is_nan() || m < 0.0 {
        f32::INFINITY
    } else {
        m
    }
}

fn gray_to_rgb(g: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(g.len() * 3);
    for &v in g {
        out.extend_from_slice(&[v, v, v]);
    }
    out
}

fn depth_bytes(metres: &[f32], h: usize, w: usize, t: Target<'_>) -> Converted {
    let out = resize::area_depth(metres, h, w, t.height, t.width);
    let mut bytes = Vec::with_capacity(out.len() * 4);
    for v in out {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    Converted { bytes, unmapped: 0 }
}

fn label_bytes(ids: &[u16], h: usize, w: usize, t: Target<'_>) -> Converted {
    let small = resize::nearest(ids, h, w, t.height, t.width);
    let mut unmapped = 0u64;
    let bytes = small
        .iter()
        .map(|&id| {
            let (v, listed) = t.classes.map(id);
            unmapped += u64::from(!listed);
            v
        })
        .collect();
    Converted { bytes, unmapped }
}

fn convert_jpeg(data: &[u8], t: Target<'_>) -> Result<Converted, Problem> {
    let options = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut d = JpegDecoder::new_with_options(ZCursor::new(data), options);
    d.decode_headers()
        .map_err(|e| bad(format!("JPEG: {e:?}")))?;
    let (w, h) = d
        .dimensions()
        .ok_or_else(|| bad("JPEG: no dimensions in its header"))?;
    if w == 0 || h == 0 || w > MAX_SIDE as usize || h > MAX_SIDE as usize {
        return Err(bad(format!(
            "JPEG size {h}x{w} (HxW) is empty or beyond {MAX_SIDE} per side"
        )));
    }
    let pixels = d.decode().map_err(|e| bad(format!("JPEG: {e:?}")))?;
    let (sh, sw) = (h, w);
    if pixels.len() != sh * sw * 3 {
        return Err(bad(format!(
            "JPEG decoded to {} bytes, {sh}x{sw} RGB needs {}",
            pixels.len(),
            sh * sw * 3
        )));
    }
    Ok(Converted {
        bytes: resize::area_u8::<3>(&pixels, sh, sw, t.height, t.width),
        unmapped: 0,
    })
}

fn convert_png(data: &[u8], t: Target<'_>) -> Result<Converted, Problem> {
    let mut reader = png_reader(data)?;
    let (channels, sixteen, h, w) = png_layout(t.role, &reader)?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| bad("PNG: image too large"))?;
    let mut buf = vec![0u8; size];
    let frame = reader
        .next_frame(&mut buf)
        .map_err(|e| bad(format!("PNG: {e}")))?;
    let bps = if sixteen { 2 } else { 1 };
    let row = w * channels * bps;
    let stride = frame.line_size;
    if stride < row || buf.len() < stride * (h - 1) + row {
        return Err(bad("PNG: decoded rows shorter than its header says"));
    }
    let mut px = Vec::with_capacity(h * row);
    for y in 0..h {
        px.extend_from_slice(&buf[y * stride..y * stride + row]);
    }
    Ok(match t.role {
        Role::Camera => {
            let bytes = match channels {
                1 => gray_to_rgb(&resize::area_u8::<1>(&px, h, w, t.height, t.width)),
                3 => resize::area_u8::<3>(&px, h, w, t.height, t.width),
                _ => {
                    // gray+alpha or RGBA: drop alpha.
                    let mut rgb = Vec::with_capacity(h * w * 3);
                    for p in px.chunks_exact(channels) {
                        if channels == 2 {
                            rgb.extend_from_slice(&[p[0], p[0], p[0]]);
                        } else {
                            rgb.extend_from_slice(&p[..3]);
                        }
                    }
                    resize::area_u8::<3>(&rgb, h, w, t.height, t.width)
                }
            };
            Converted { bytes, unmapped: 0 }
        }
        Role::Depth => {
            let metres: Vec<f32> = px
                .chunks_exact(2)
                .map(|b| millimetres(u16_at(b, true)))
                .collect();
            depth_bytes(&metres, h, w, t)
        }
        Role::Semantic => {
            let ids: Vec<u16> = if sixteen {
                px.chunks_exact(2).map(|b| u16_at(b, true)).collect()
            } else {
                px.iter().map(|&v| u16::from(v)).collect()
            };
            label_bytes(&ids, h, w, t)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::Header;
    use crate::synthetic::cdr as encode;

    fn raw(enc: &str, h: u32, w: u32, step: u32, data: &[u8], big: bool) -> Vec<u8> {
        encode(
            &Image {
                header: Header::default(),
                height: h,
                width: w,
                encoding: enc.into(),
                is_bigendian: u8::from(big),
                step,
                data,
            },
            false,
        )
    }

    fn target(role: Role, classes: &ClassMap, h: usize, w: usize) -> Target<'_> {
        Target {
            height: h,
            width: w,
            role,
            classes,
        }
    }

    fn depth_of(bytes: &[u8]) -> Vec<f32> {
        bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    }

    #[test]
    fn colour_encodings_all_become_rgb() {
        let c = ClassMap::default();
        let t = target(Role::Camera, &c, 1, 2);
        let rgb = [10u8, 20, 30, 40, 50, 60];
        let bgr = [30u8, 20, 10, 60, 50, 40];
        let rgba = [10u8, 20, 30, 255, 40, 50, 60, 255];
        let bgra = [30u8, 20, 10, 0, 60, 50, 40, 0];
        for (enc, data, step) in [
            ("rgb8", &rgb[..], 6),
            ("bgr8", &bgr[..], 6),
            ("rgba8", &rgba[..], 8),
            ("bgra8", &bgra[..], 8),
        ] {
            let out = convert(MsgType::Image, &raw(enc, 1, 2, step, data, false), t).unwrap();
            assert_eq!(out.bytes, rgb, "{enc}");
        }
        // mono8 with row padding: gray in every channel.
        let mono = [7u8, 9, 0, 0, 11, 13, 0, 0];
        let t2 = target(Role::Camera, &c, 2, 2);
        let out = convert(MsgType::Image, &raw("mono8", 2, 2, 4, &mono, false), t2).unwrap();
        assert_eq!(out.bytes, vec![7, 7, 7, 9, 9, 9, 11, 11, 11, 13, 13, 13]);
    }

    #[test]
    fn depth_follows_rep_118_in_both_byte_orders() {
        let c = ClassMap::default();
        let t = target(Role::Depth, &c, 1, 3);
        let mm: [u16; 3] = [1500, 0, 65535];
        for big in [false, true] {
            let data: Vec<u8> = mm
                .iter()
                .flat_map(|v| {
                    if big {
                        v.to_be_bytes()
                    } else {
                        v.to_le_bytes()
                    }
                })
                .collect();
            let out = convert(MsgType::Image, &raw("16UC1", 1, 3, 6, &data, big), t).unwrap();
            assert_eq!(depth_of(&out.bytes), vec![1.5, f32::INFINITY, 65.535]);
        }
        let m = [2.5f32, f32::NAN, f32::INFINITY, f32::NEG_INFINITY];
        let t4 = target(Role::Depth, &c, 1, 4);
        for big in [false, true] {
            let data: Vec<u8> = m
                .iter()
                .flat_map(|v| {
                    if big {
                        v.to_be_bytes()
                    } else {
                        v.to_le_bytes()
                    }
                })
                .collect();
            let out = convert(MsgType::Image, &raw("32FC1", 1, 4, 16, &data, big), t4).unwrap();
            assert_eq!(
                depth_of(&out.bytes),
                vec![2.5, f32::INFINITY, f32::INFINITY, 0.0]
            );
        }
    }

    #[test]
    fn labels_map_through_the_class_file_and_count_the_rest() {
        let c = ClassMap::parse(r#"{"7": 1, "300": 14}"#).unwrap();
        let t = target(Role::Semantic, &c, 1, 3);
        let ids: [u16; 3] = [7, 300, 5];
        let data: Vec<u8> = ids.iter().flat_map(|v| v.to_le_bytes()).collect();
        let out = convert(MsgType::Image, &raw("16UC1", 1, 3, 6, &data, false), t).unwrap();
        assert_eq!(out.bytes, vec![1, 14, 0]);
        assert_eq!(out.unmapped, 1);
    }

    #[test]
    fn unsupported_and_inconsistent_images_are_named() {
        let c = ClassMap::default();
        let t = target(Role::Camera, &c, 1, 1);
        let msg = raw("yuv422", 1, 1, 2, &[0, 0], false);
        match convert(MsgType::Image, &msg, t) {
            Err(Problem::Unsupported(what, supported)) => {
                assert!(what.contains("yuv422"), "{what}");
                assert!(supported.contains("bgr8"), "{supported}");
            }
            other => panic!("{:?}", other.err()),
        }
        let short = raw("rgb8", 2, 2, 6, &[0; 11], false);
        assert!(
            matches!(check(MsgType::Image, &short, Role::Camera), Err(Problem::Bad(d)) if d.contains("needs 12 bytes"))
        );
        let depth_as_camera = raw("16UC1", 1, 1, 2, &[0, 0], false);
        assert!(matches!(
            check(MsgType::Image, &depth_as_camera, Role::Camera),
            Err(Problem::Unsupported(..))
        ));
        let not_image = encode(
            &CompressedImage {
                header: Header::default(),
                format: "tiff".into(),
                data: b"II*\0rest",
            },
            false,
        );
        assert!(matches!(
            check(MsgType::CompressedImage, &not_image, Role::Camera),
            Err(Problem::Unsupported(what, _)) if what.contains("neither JPEG nor PNG")
        ));
    }

    fn png_bytes(w: u32, h: u32, ct: png::ColorType, depth: png::BitDepth, data: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        {
            let mut e = png::Encoder::new(&mut out, w, h);
            e.set_color(ct);
            e.set_depth(depth);
            let mut wr = e.write_header().unwrap();
            wr.write_image_data(data).unwrap();
        }
        out
    }

    fn compressed(fmt: &str, data: &[u8]) -> Vec<u8> {
        encode(
            &CompressedImage {
                header: Header::default(),
                format: fmt.into(),
                data,
            },
            false,
        )
    }

    #[test]
    fn png_for_every_role() {
        let c = ClassMap::default();
        let rgb = png_bytes(
            2,
            1,
            png::ColorType::Rgb,
            png::BitDepth::Eight,
            &[1, 2, 3, 4, 5, 6],
        );
        let out = convert(
            MsgType::CompressedImage,
            &compressed("png", &rgb),
            target(Role::Camera, &c, 1, 2),
        )
        .unwrap();
        assert_eq!(out.bytes, vec![1, 2, 3, 4, 5, 6]);
        let mm = png_bytes(
            2,
            1,
            png::ColorType::Grayscale,
            png::BitDepth::Sixteen,
            &[0x03, 0xe8, 0, 0],
        );
        let out = convert(
            MsgType::CompressedImage,
            &compressed("16UC1; png", &mm),
            target(Role::Depth, &c, 1, 2),
        )
        .unwrap();
        assert_eq!(depth_of(&out.bytes), vec![1.0, f32::INFINITY]);
        let ids = png_bytes(
            2,
            1,
            png::ColorType::Grayscale,
            png::BitDepth::Eight,
            &[24, 40],
        );
        let out = convert(
            MsgType::CompressedImage,
            &compressed("mono8; png", &ids),
            target(Role::Semantic, &c, 1, 2),
        )
        .unwrap();
        assert_eq!((out.bytes, out.unmapped), (vec![24, 0], 1));
        // An 8-bit PNG is no depth image.
        assert!(matches!(
            check(
                MsgType::CompressedImage,
                &compressed("png", &rgb),
                Role::Depth
            ),
            Err(Problem::Unsupported(..))
        ));
        assert!(matches!(
            check(
                MsgType::CompressedImage,
                &compressed("16UC1; compressedDepth png", &mm),
                Role::Depth
            ),
            Err(Problem::Unsupported(what, _)) if what.contains("compressedDepth")
        ));
        // A PNG cut short is damage, not an unsupported format.
        let cut = compressed("png", &rgb[..rgb.len() - 20]);
        assert!(matches!(
            convert(
                MsgType::CompressedImage,
                &cut,
                target(Role::Camera, &c, 1, 2)
            ),
            Err(Problem::Bad(_))
        ));
    }
}
