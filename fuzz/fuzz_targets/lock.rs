//! Lock files: what `fil run` reads back of its last runs (`Lock::load`: JSON, its version, the
//! stages' hashes): `fil_pipeline::lock::Lock::load`.
#![no_main]

use libfuzzer_sys::fuzz_target;

mod common;
use fil_pipeline::lock;

fuzz_target!(|data: &[u8]| {
    let path = common::scratch(data, "lock");
    let _ = lock::Lock::load(&path);
});
