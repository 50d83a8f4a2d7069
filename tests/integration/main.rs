//! Every end-to-end test of `fil`, one test binary (ripgrep's layout): a module per feature, each
//! driving the real binary (`CARGO_BIN_EXE_fil`), over the shared helpers of `common/`. One binary
//! links once, builds the shared fixtures (`common::flow`, the fleet's data) once per run, and lets
//! libtest overlap the long tests; run one feature with `cargo test -p fil-cli --test integration
//! FEATURE::` (e.g. `ray::`, `fleet::`). `tidy.rs` checks that every `tests/integration/*.rs` file is a `mod`
//! here and named in ARCHITECTURE.md.

mod common;

mod bad_input;
mod bench;
mod cli_vocabulary;
mod dagger;
mod determinism;
mod evaluate;
mod exchange;
mod faults;
mod fleet;
mod flow;
mod fusion;
mod fuzz_regressions;
mod integrity;
mod interop;
mod onnx;
mod pipeline;
mod predict;
mod ray;
mod readme;
mod render;
mod report;
mod ros2;
mod tidy;
mod transfer;
