//! End-to-end tests of `fil render`'s frame selection: `--every-kind` keeps every N-th frame of the
//! challenge kinds it names and every `--every`-th frame of the others, and refuses what it cannot
//! read before writing anything.

mod common;

use common::{fil, inspect, ok, record, scratch};
use fil_formats::read_episode;

#[test]
fn every_kind_thins_the_kinds_it_names_and_keeps_the_rest() {
    let d = scratch("render-every-kind");
    record(&d, "town", "1", "30", "r.mcap");
    let states = read_episode(&d.join("r.mcap"))
        .expect("reading r.mcap")
        .states;
    let kind = |c: &Option<String>| -> String {
        c.as_deref()
            .map_or("none", |c| c.split(':').next().unwrap_or(c))
            .to_string()
    };
    let stride = |k: &str| match k {
        "straight" => 4,
        "turn" => 3,
        _ => 1,
    };
    let want = states
        .iter()
        .filter(|s| s.frame_index % stride(&kind(&s.challenge)) == 0)
        .count();
    assert!(
        states.iter().any(|s| kind(&s.challenge) == "obstacle"),
        "the drive passes an obstacle"
    );
    assert!(want < states.len() * 3 / 4, "{want} of {}", states.len());
    ok(
        &d,
        &[
            "render",
            "r.mcap",
            "--size",
            "32x64",
            "--every-kind",
            "straight=4,turn=3",
            "-o",
            "thin.parquet",
        ],
    );
    let info = inspect(&d, "thin.parquet");
    assert_eq!(info["counts"]["rows"], want, "{info}");
    assert_eq!(
        info["metadata"]["provenance"]["every_kind"], "straight=4,turn=3",
        "{info}"
    );
    // Unknown kinds and zero strides: one clear error, no dataset.
    for bad in ["bend=2", "turn=0", "turn"] {
        let out = fil(
            &d,
            &["render", "r.mcap", "--every-kind", bad, "-o", "bad.parquet"],
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("--every-kind"),
            "{bad}: {err}"
        );
        assert!(!d.join("bad.parquet").exists());
    }
}
