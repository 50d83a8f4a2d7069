//! Bad input: truncated, foreign and mismatched artifacts (many taken from the shared flow,
//! `common::flow`) make `fil` fail with a non-zero exit and a message naming the file, without a panic,
//! leaving nothing behind.
//!
//! Every command runs the real binary (`CARGO_BIN_EXE_fil`) in a scratch folder with relative paths, the
//! way a user runs it, at the smallest sizes that exercise every stage (32x64 images, short drives, one
//! epoch).

use crate::common::flow::flow;
use crate::common::{mkdir, ok, read, refuses, scratch, SIZE};

#[test]
fn bad_input_fails_cleanly_naming_the_file() {
    let d = flow();
    let bad = scratch("e2e-bad");
    let inputs = mkdir(&bad, "inputs");
    let cloud = read(&d.join("cloud/scenes.mcap"));
    std::fs::write(inputs.join("truncated.mcap"), &cloud[..cloud.len() / 2]).expect("write");
    // Deterministic junk (no magic of any format).
    let junk: Vec<u8> = (0u32..4096)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    std::fs::write(inputs.join("random.bin"), &junk).expect("write");
    std::fs::write(inputs.join("notes.mcap"), b"not an episode log\n").expect("write");
    let p = |rel: &str| d.join(rel).to_string_lossy().into_owned();
    let inp = |rel: &str| inputs.join(rel).to_string_lossy().into_owned();

    // Labels for other scenes, and a dataset at another image size.
    ok(
        &inputs,
        &[
            "record",
            "--style",
            "downtown",
            "--seed",
            "31",
            "--duration",
            "6",
            "-o",
            "other.mcap",
        ],
    );
    ok(
        &inputs,
        &[
            "render",
            "other.mcap",
            "--sensors",
            "rgb,depth",
            "--size",
            SIZE,
            "--unlabeled",
            "-o",
            "other.parquet",
        ],
    );
    ok(
        &inputs,
        &[
            "fuse-label",
            "--data",
            "other.parquet",
            "--models",
            &p("uploads/upload_rgb.safetensors"),
            &p("uploads/upload_depth.safetensors"),
            "-o",
            "other_fused.parquet",
        ],
    );
    ok(
        &inputs,
        &[
            "render",
            &p("new/drive.mcap"),
            "--sensors",
            "rgb",
            "--size",
            "40x80",
            "-o",
            "rgb40.parquet",
        ],
    );

    let case = |name: &str| mkdir(&bad, name);
    refuses(
        &case("inspect-truncated"),
        &["inspect", &inp("truncated.mcap")],
        &["truncated.mcap"],
    );
    refuses(
        &case("inspect-truncated-json"),
        &["inspect", "--json", &inp("truncated.mcap")],
        &["truncated.mcap"],
    );
    refuses(
        &case("inspect-random"),
        &["inspect", &inp("random.bin")],
        &["random.bin"],
    );
    refuses(
        &case("render-unknown-weather-in-mix"),
        &[
            "render",
            &inp("other.mcap"),
            "--weather",
            "clear,hail",
            "-o",
            "out.parquet",
        ],
        &["hail"],
    );
    refuses(
        &case("record-bad-perturbation"),
        &[
            "record",
            "--duration",
            "5",
            "--noise-peak",
            "0.5,2",
            "-o",
            "out.mcap",
        ],
        &["--noise-peak", "peak"],
    );
    refuses(
        &case("train-unknown-balance"),
        &[
            "train-local",
            "--data",
            &p("robots/rgb.parquet"),
            "--sensor",
            "rgb",
            "--balance",
            "everything",
            "-o",
            "m.safetensors",
        ],
        &["everything"],
    );
    refuses(
        &case("render-non-mcap"),
        &["render", &inp("notes.mcap"), "-o", "out.parquet"],
        &["notes.mcap"],
    );
    refuses(
        &case("render-truncated"),
        &[
            "render",
            &inp("truncated.mcap"),
            "--size",
            SIZE,
            "-o",
            "out.parquet",
        ],
        &["truncated.mcap"],
    );
    refuses(
        &case("train-unlabeled"),
        &[
            "train-local",
            "--data",
            &p("cloud/scenes.parquet"),
            "--sensor",
            "rgb",
            "--epochs",
            "1",
            "-o",
            "out.safetensors",
        ],
        &["scenes.parquet"],
    );
    refuses(
        &case("train-missing-sensor"),
        &[
            "train-local",
            "--data",
            &p("robots/rgb.parquet"),
            "--sensor",
            "depth",
            "--epochs",
            "1",
            "-o",
            "out.safetensors",
        ],
        &["rgb.parquet"],
    );
    // The labels match none of the scenes. (The message names the dataset; naming the labels file too
    // would be better, so either is accepted.)
    refuses(
        &case("guide-foreign-labels"),
        &[
            "train-guide",
            "--data",
            &p("cloud/scenes.parquet"),
            "--labels",
            &inp("other_fused.parquet"),
            "--sensor",
            "rgb",
            "--epochs",
            "1",
            "-o",
            "out.safetensors",
        ],
        &["other_fused.parquet", "scenes.parquet"],
    );
    refuses(
        &case("fuse-duplicate-id"),
        &[
            "fuse-label",
            "--data",
            &p("cloud/scenes.parquet"),
            "--models",
            &p("uploads/upload_rgb.safetensors"),
            &p("models/private_rgb.safetensors"),
            "-o",
            "out.parquet",
        ],
        &["upload_rgb.safetensors", "private_rgb.safetensors"],
    );
    refuses(
        &case("fuse-sensor-absent"),
        &[
            "fuse-label",
            "--data",
            &p("robots/depth.parquet"),
            "--models",
            &p("uploads/upload_rgb.safetensors"),
            "-o",
            "out.parquet",
        ],
        &["upload_rgb.safetensors", "depth.parquet"],
    );
    refuses(
        &case("transfer-other-size"),
        &[
            "transfer",
            "--guide",
            &p("models/guide_rgb.safetensors"),
            "--data",
            &inp("rgb40.parquet"),
            "--epochs",
            "1",
            "-o",
            "out.safetensors",
        ],
        &["guide_rgb.safetensors", "rgb40.parquet"],
    );
    refuses(
        &case("transfer-other-sensor"),
        &[
            "transfer",
            "--guide",
            &p("models/guide_rgb.safetensors"),
            "--data",
            &p("robots/depth.parquet"),
            "--epochs",
            "1",
            "-o",
            "out.safetensors",
        ],
        &["depth.parquet"],
    );
    refuses(
        &case("evaluate-not-a-model"),
        &[
            "evaluate",
            "--model",
            &p("cloud/scenes.parquet"),
            "--laps",
            "1",
            "-o",
            "out.parquet",
        ],
        &["scenes.parquet"],
    );
}

/// `--max-memory`: a shuffle buffer whose raw images would not fit is refused before training,
/// naming the limit and the buffer size that would fit; a limit it fits trains.
#[test]
fn a_shuffle_buffer_over_max_memory_is_refused_before_training() {
    let d = flow();
    let dir = scratch("e2e-max-memory");
    let data = d
        .join("robots/semantic.parquet")
        .to_string_lossy()
        .into_owned();
    let train = |extra: &[&'static str]| -> Vec<String> {
        let mut a: Vec<String> = ["train-local", "--data", &data, "--sensor", "semantic"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        a.extend(
            ["--epochs", "1", "-o", "m.safetensors"]
                .iter()
                .chain(extra)
                .map(|s| s.to_string()),
        );
        a
    };
    // 150 semantic frames of 2,048 bytes: whatever the buffer, training holds at most the 300 KiB
    // of the dataset. Below that, no buffer fits (the loader's queue alone holds more than the
    // dataset), and the refusal says so instead of advising a buffer.
    let args = train(&["--max-memory", "200K"]);
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let stderr = crate::common::refuses_all(
        &dir,
        &refs,
        &[
            "--max-memory",
            "150 frames in the dataset",
            "even a shuffle buffer of 1",
        ],
    );
    assert!(stderr.contains("4096"), "names the buffer size:\n{stderr}");
    assert!(
        !stderr.contains("--shuffle-buffer 0"),
        "advises what is refused:\n{stderr}"
    );
    for bad in ["0", "lots", "2X"] {
        let args = train(&["--max-memory", bad]);
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        crate::common::refuses_all(&dir, &refs, &["--max-memory"]);
    }
    // The default 4,096-frame buffer fits in 4 MiB: it never holds more than the dataset's rows.
    let args = train(&["--max-memory", "4M"]);
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    ok(&dir, &refs);
    assert!(dir.join("m.safetensors").exists());
}

/// A reader of stdout that goes away (`fil inspect ... | head -1`) ends `fil` quietly with status
/// 0, as it ends ripgrep: no panic, no "failed printing to stdout" or other message, no signal
/// (SIGPIPE stays ignored, so that a closed socket is an error the exchange retries).
#[test]
fn a_closed_stdout_ends_fil_quietly() {
    use std::io::{BufRead, BufReader};
    use std::os::unix::process::ExitStatusExt;
    use std::process::{Command, Stdio};
    let d = flow();
    let model = d.join("models/private_rgb.safetensors");
    for json in [false, true] {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_fil"));
        cmd.arg("inspect");
        if json {
            cmd.arg("--json");
        }
        // Far more text than a pipe buffers.
        for _ in 0..400 {
            cmd.arg(&model);
        }
        let mut child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn fil");
        let mut first = String::new();
        BufReader::new(child.stdout.take().expect("stdout"))
            .read_line(&mut first)
            .expect("read a line");
        // The reader is dropped here: the pipe's read end closes.
        let out = child.wait_with_output().expect("wait");
        let want = if json { "{" } else { "path:" };
        assert!(first.starts_with(want), "{first}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.signal(), None, "{:?}: {stderr}", out.status);
        assert_eq!(out.status.code(), Some(0), "{:?}: {stderr}", out.status);
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(
            stderr.trim().is_empty(),
            "a message on a closed stdout: {stderr}"
        );
    }
}

/// The `error:` line of a failed command: each segment (between `": "`) said once, and no panic.
fn error_line_says_each_cause_once(stderr: &str) -> String {
    assert!(!stderr.contains("panicked"), "{stderr}");
    let line = stderr
        .lines()
        .find(|l| l.starts_with("error: "))
        .unwrap_or_else(|| panic!("no error line:\n{stderr}"))
        .to_string();
    let mut seen = std::collections::BTreeMap::new();
    for seg in line.split(": ").map(str::trim).filter(|s| s.len() > 3) {
        *seen.entry(seg).or_insert(0) += 1;
    }
    let repeated: Vec<_> = seen.iter().filter(|(_, n)| **n > 1).collect();
    assert!(repeated.is_empty(), "repeated {repeated:?} in:\n{line}");
    line
}

/// A corrupted Parquet file (a dataset, a table) given to `fil inspect`: the error names the
/// file once and says each cause once.
#[test]
fn a_corrupted_parquet_file_is_named_once() {
    let d = flow();
    let bad = scratch("e2e-bad-parquet-named-once");
    for (from, name) in [
        ("cloud/scenes.parquet", "scenes-cut.parquet"),
        ("cloud/fused.parquet", "fused-cut.parquet"),
    ] {
        let bytes = read(&d.join(from));
        std::fs::write(bad.join(name), &bytes[..bytes.len() / 2]).expect("write");
        let out = crate::common::fil(&bad, &["inspect", name]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(
            out.status.code(),
            Some(1),
            "{name}: {:?}: {stderr}",
            out.status
        );
        let line = error_line_says_each_cause_once(&stderr);
        assert_eq!(
            line.matches(name).count(),
            1,
            "{name} not named once: {line}"
        );
    }
}
