//! Lock files: what `fil run` reads back of its last runs (`Lock::load`: JSON, its version, the
//! stages' hashes), compiled from fil-cli's own source.
#![no_main]

use libfuzzer_sys::fuzz_target;

mod common;

#[allow(dead_code)]
#[path = "../../fil-cli/src/pipeline/lock.rs"]
mod lock;

fuzz_target!(|data: &[u8]| {
    let path = common::scratch(data, "lock");
    let _ = lock::Lock::load(&path);
});
