//! Parquet frame datasets: open (schema and metadata checks), verify the stored hash, read every
//! row group with every sensor, and the metadata-only read.
#![no_main]

use fil_formats::{FrameReader, Sensor};
use libfuzzer_sys::fuzz_target;

mod common;

fuzz_target!(|data: &[u8]| {
    let path = common::scratch(data, "parquet");
    let Ok(r) = FrameReader::open(&path) else {
        return;
    };
    let _ = r.verify();
    let _ = r.read_meta();
    let sensors = [Sensor::Rgb, Sensor::Depth, Sensor::Semantic];
    for g in 0..r.num_row_groups() {
        let _ = r.read_row_group(g, &sensors);
    }
});
