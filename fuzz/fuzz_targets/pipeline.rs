//! Pipeline files: `fil run`'s parser (TOML, params and their precedence, `${...}` interpolation,
//! matrix expansion and its limits, path checks): `fil_pipeline::spec::parse`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;
use fil_pipeline::spec;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let sets = ["seed=1".to_string()];
    let _ = spec::parse(Path::new("fuzz/pipeline.toml"), &text, &sets, None, Path::new("fil"));
});
