//! safetensors, read by hand (u64 LE header length, JSON header, data), so the tests check model
//! files without trusting fil's own reader.

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::Value;

use super::read;

/// One tensor of a safetensors file: dtype, shape and its raw bytes.
pub struct RawTensor {
    pub dtype: String,
    pub shape: Vec<u64>,
    pub bytes: Vec<u8>,
}

/// The tensors (by name) and the `__metadata__` map of a safetensors file.
pub fn read_safetensors(path: &Path) -> (BTreeMap<String, RawTensor>, BTreeMap<String, String>) {
    let buf = read(path);
    assert!(buf.len() >= 8, "{}: shorter than a header", path.display());
    let n = u64::from_le_bytes(buf[..8].try_into().expect("8 bytes")) as usize;
    assert!(
        8 + n <= buf.len(),
        "{}: header length {n} past the end",
        path.display()
    );
    let header: serde_json::Map<String, Value> = serde_json::from_slice(&buf[8..8 + n])
        .unwrap_or_else(|e| panic!("{}: bad header JSON: {e}", path.display()));
    let data = &buf[8 + n..];
    let mut tensors = BTreeMap::new();
    let mut meta = BTreeMap::new();
    for (name, v) in header {
        if name == "__metadata__" {
            for (k, s) in v.as_object().expect("metadata object") {
                meta.insert(k.clone(), s.as_str().expect("metadata string").to_owned());
            }
            continue;
        }
        let off: Vec<usize> = v["data_offsets"]
            .as_array()
            .expect("data_offsets")
            .iter()
            .map(|x| x.as_u64().expect("offset") as usize)
            .collect();
        assert!(
            off[0] <= off[1] && off[1] <= data.len(),
            "{name}: offsets {off:?}"
        );
        let shape: Vec<u64> = v["shape"]
            .as_array()
            .expect("shape")
            .iter()
            .map(|x| x.as_u64().expect("dim"))
            .collect();
        let dtype = v["dtype"].as_str().expect("dtype").to_owned();
        let width = match dtype.as_str() {
            "F32" => 4,
            "F16" => 2,
            other => panic!("{name}: unexpected dtype {other}"),
        };
        let count: u64 = shape.iter().product();
        assert_eq!(
            (off[1] - off[0]) as u64,
            count * width,
            "{name}: byte range vs shape"
        );
        let bytes = data[off[0]..off[1]].to_vec();
        tensors.insert(
            name,
            RawTensor {
                dtype,
                shape,
                bytes,
            },
        );
    }
    (tensors, meta)
}

/// f32 (LE bytes) to f32.
pub fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
        .collect()
}

/// IEEE 754 half (LE bytes) to f32.
pub fn f16s(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(2)
        .map(|c| {
            let h = u16::from_le_bytes([c[0], c[1]]) as u32;
            let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
            let e = ((h >> 10) & 0x1f) as i32;
            let m = (h & 0x3ff) as f32;
            match e {
                0 => sign * m * 2f32.powi(-24),
                31 => {
                    if m == 0.0 {
                        sign * f32::INFINITY
                    } else {
                        f32::NAN
                    }
                }
                _ => sign * (1.0 + m / 1024.0) * 2f32.powi(e - 15),
            }
        })
        .collect()
}
