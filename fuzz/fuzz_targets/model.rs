//! safetensors models: `read_model_integrity` (header, the one metadata key, shapes against the
//! architecture, finite values, stored hashes) and `inspect`.
#![no_main]

use fil_formats::{inspect, read_model_integrity};
use libfuzzer_sys::fuzz_target;

mod common;

fuzz_target!(|data: &[u8]| {
    let path = common::scratch(data, "safetensors");
    let _ = read_model_integrity(&path);
    let _ = inspect(&path);
});
