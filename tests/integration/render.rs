//! End-to-end tests of `fil render`'s frame selection: `--every-kind` keeps every N-th frame of the
//! challenge kinds it names and every `--every`-th frame of the others, and refuses what it cannot
//! read before writing anything; a frame's pixels do not depend on the frames rendered beside it
//! (frames render a chunk at a time, a frame per thread).

use crate::common::{fil, inspect, ok, record, scratch, SIZE};
use fil_formats::{read_episode, FrameReader, Sensor};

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

#[test]
fn a_frame_is_the_same_whatever_is_rendered_beside_it() {
    let d = scratch("render-chunks");
    // 20 s at 10 Hz: some 200 frames, several of the chunks that render in parallel.
    record(&d, "suburb", "4", "20", "r.mcap");
    let render = |every: &str, out: &str| {
        ok(
            &d,
            &[
                "render",
                "r.mcap",
                "r.mcap",
                "--sensors",
                "rgb,depth,semantic",
                "--size",
                SIZE,
                "--weather",
                "clear,rain,snow,fog,dust",
                "--every",
                every,
                "--seed",
                "11",
                "-o",
                out,
            ],
        );
        FrameReader::open(&d.join(out))
            .and_then(|r| r.read_all(&Sensor::ALL))
            .unwrap_or_else(|e| panic!("reading {out}: {e}"))
    };
    let all = render("1", "all.parquet");
    let some = render("7", "some.parquet");
    assert!(all.len() > 300, "{} frames", all.len());
    let picked: Vec<_> = all.iter().filter(|f| f.meta.frame_index % 7 == 0).collect();
    assert_eq!(picked.len(), some.len());
    // Every seventh frame again, at other places in other chunks: the same pixels, in order.
    for (a, b) in picked.iter().zip(&some) {
        assert_eq!(a.meta, b.meta);
        assert_eq!(a.images, b.images, "{}", a.meta.scene_id);
    }
    // The two passes over the same log differ (another episode: other noise and weather).
    let n = all.len() / 2;
    assert!(all[..n]
        .iter()
        .zip(&all[n..])
        .any(|(a, b)| a.images != b.images));
}
