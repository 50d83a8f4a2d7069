//! Parquet tables: evaluation outcomes, fused labels, training logs, traffic and predictions, each reader on
//! the same input, and `inspect`.
#![no_main]

use fil_formats::{
    inspect, read_eval, read_fusion, read_predictions, read_traffic, read_train_log,
};
use libfuzzer_sys::fuzz_target;

mod common;

fuzz_target!(|data: &[u8]| {
    let path = common::scratch(data, "parquet");
    let _ = read_eval(&path);
    let _ = read_fusion(&path);
    let _ = read_train_log(&path);
    let _ = read_traffic(&path);
    let _ = read_predictions(&path);
    let _ = inspect(&path);
});
