//! The inputs the fuzzers crashed on (`fuzz/regressions/TARGET/`, found by `scripts/fuzz.sh`), fed to
//! the real binary through the commands that read them: each must be refused (or read) without a
//! panic or an abort.
//!
//! - episode: a chunk declaring exabytes of decompressed data; a record inside a chunk declaring
//!   more bytes than follow it (the mcap crate reserved both); a metadata index whose offset plus
//!   length overflowed (the mcap crate sliced with it).
//! - frames, tables: a column chunk at a negative offset (the parquet crate asserted on it).
//! - tables (`slow-unit-*`): a training log whose page header declares more bytes than its column
//!   chunk holds (the parquet crate allocated the declared 3.1 GB before refusing it, for seconds).
//! - tables (`timeout-*`): a page header holding a map of booleans that declares 2^62 entries
//!   (fil-formats' own page check skipped such entries without consuming a byte, so it looped for
//!   as long as the count said: `fil inspect` hung). The fuzzer's artifact was lost with its
//!   machine; this input rebuilds it from the `slow-unit` one, the same bytes at its first page.

use crate::common::{fil, fil_within, scratch, Scratch};
use std::path::PathBuf;
use std::time::Duration;

/// Every regression input of `target`, with the extension its readers expect.
fn inputs(target: &str) -> Vec<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../fuzz/regressions")
        .join(target);
    let mut out: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("reading {}: {e}", dir.display()))
        .map(|e| e.expect("entry").path())
        .collect();
    out.sort();
    assert!(!out.is_empty(), "no regression inputs in {}", dir.display());
    out
}

/// Runs `fil ARGS` (with `{}` replaced by `file`) in `dir`: it must not panic or abort.
fn no_panic(dir: &std::path::Path, args: &[&str], file: &str) {
    let args: Vec<String> = args.iter().map(|a| a.replace("{}", file)).collect();
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = fil(dir, &refs);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.code().is_some_and(|c| c != 101 && c != 134) && !stderr.contains("panicked"),
        "`fil {}` panicked or aborted ({}):\n{stderr}",
        args.join(" "),
        out.status
    );
}

fn check(target: &str, ext: &str, commands: &[&[&str]]) {
    let dir = scratch(&format!("fuzz-regressions-{target}"));
    for (i, src) in inputs(target).iter().enumerate() {
        let file = format!("input{i}.{ext}");
        std::fs::copy(src, dir.join(&file)).expect("copy");
        for cmd in commands {
            no_panic(&dir, cmd, &file);
        }
    }
}

#[test]
fn episode_crashes_are_refused_cleanly() {
    check(
        "episode",
        "mcap",
        &[
            &["inspect", "{}"],
            &[
                "render",
                "{}",
                "--sensors",
                "rgb",
                "--size",
                "32x64",
                "-o",
                "out.parquet",
            ],
            &[
                "evaluate",
                "--model",
                "{}",
                "--laps",
                "1",
                "-o",
                "out.parquet",
            ],
        ],
    );
}

#[test]
fn parquet_crashes_are_refused_cleanly() {
    for target in ["frames", "tables"] {
        check(
            target,
            "parquet",
            &[
                &["inspect", "{}"],
                &[
                    "train-local",
                    "--data",
                    "{}",
                    "--sensor",
                    "rgb",
                    "--epochs",
                    "1",
                    "-o",
                    "m.safetensors",
                ],
                &["report", "{}", "-o", "report"],
            ],
        );
    }
}

/// A scratch folder `scratch_name` holding the `tables` regression input whose name starts with
/// `prefix`, copied as `log.parquet` (the name the commands' errors must repeat).
fn tables_input_as_log(prefix: &str, scratch_name: &str) -> Scratch {
    let dir = scratch(scratch_name);
    let src = inputs("tables")
        .into_iter()
        .find(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with(prefix))
        })
        .unwrap_or_else(|| panic!("no tables regression input named {prefix}*"));
    std::fs::copy(&src, dir.join("log.parquet")).expect("copy");
    dir
}

/// Runs `fil inspect` and `fil report` on `dir/log.parquet`, each failing the test if it runs over
/// a minute, and checks both refuse it, naming the file and `page` (the page check's words).
fn inspect_and_report_refuse_naming(dir: &std::path::Path, page: &str) {
    for cmd in [
        &["inspect", "log.parquet"][..],
        &["report", "log.parquet", "-o", "report"][..],
    ] {
        let out = fil_within(dir, cmd, Duration::from_secs(60));
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{cmd:?} accepted it");
        assert!(
            stderr.contains("log.parquet") && stderr.contains(page),
            "{cmd:?}: {stderr}"
        );
    }
}

/// The slow input is refused by fil-formats' own page check, before the parquet crate sizes a
/// buffer from its header: the error names the page, and no reader gets as far as the crate's.
#[test]
fn a_page_larger_than_its_column_chunk_is_refused_before_reading() {
    let dir = tables_input_as_log("slow-unit", "fuzz-regressions-pages");
    inspect_and_report_refuse_naming(&dir, "page at offset");
}

/// The input that hung the page check is refused promptly (within the helper's minute), non-zero,
/// naming the file and the page.
#[test]
fn a_page_header_declaring_more_entries_than_bytes_is_refused_promptly() {
    let dir = tables_input_as_log("timeout", "fuzz-regressions-hang");
    inspect_and_report_refuse_naming(&dir, "page at offset 4");
}
