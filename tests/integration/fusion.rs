//! Knowledge fusion beside the median (issue 29): `fil fuse-label --method` with the rules that
//! weigh each teacher (domain-median, abstain, crh, calibrated, stacked, oracle), on the shared flow's
//! uploads (each exported with `--data`, so it carries the statistics of its training domain) and
//! its countryside cloud scenes, which no robot drove.

use std::collections::BTreeMap;
use std::path::Path;

use crate::common::flow::flow;
use crate::common::{ok, read, refuses_all, scratch};
use serde_json::Value;

/// The three uploads that carry domain statistics (the f16 semantic one was exported without
/// `--data`).
const UPLOADS: [&str; 3] = [
    "uploads/upload_rgb.safetensors",
    "uploads/upload_semantic.safetensors",
    "uploads/upload_depth.safetensors",
];

/// `fil fuse-label` on the flow's cloud scenes and UPLOADS by `method`, with the withheld truth,
/// into `out` (a scratch folder): the labels and the quality JSON.
fn fuse(out: &Path, method: &str, seed: &str) -> (fil_formats::FusionTable, Value) {
    fuse_with(out, method, seed, &[])
}

/// [`fuse`] with `extra` arguments.
fn fuse_with(
    out: &Path,
    method: &str,
    seed: &str,
    extra: &[&str],
) -> (fil_formats::FusionTable, Value) {
    let d = flow();
    let path = |p: &str| d.join(p).display().to_string();
    let (data, truth) = (path("cloud/scenes.parquet"), path("cloud/truth.parquet"));
    let uploads: Vec<String> = UPLOADS.iter().map(|u| path(u)).collect();
    let output = out.join("fused.parquet").display().to_string();
    let mut args = vec!["fuse-label", "--data", &data, "--models"];
    args.extend(uploads.iter().map(String::as_str));
    args.extend([
        "--method", method, "--truth", &truth, "--seed", seed, "-o", &output,
    ]);
    args.extend(extra);
    ok(out, &args);
    let table = fil_formats::read_fusion(&out.join("fused.parquet")).expect("reading the labels");
    let q: Value =
        serde_json::from_slice(&read(&out.join("fused.quality.json"))).expect("quality JSON");
    (table, q)
}

/// The withheld truth by scene id.
fn truth() -> BTreeMap<String, f32> {
    let t = fil_formats::FrameReader::open(&flow().join("cloud/truth.parquet")).expect("truth");
    t.read_meta()
        .expect("reading the truth")
        .into_iter()
        .filter_map(|(m, l)| Some((m.scene_id, l?.steering)))
        .collect()
}

/// The quality JSON's row of `source`.
fn source<'a>(q: &'a Value, source: &str) -> &'a Value {
    q["sources"]
        .as_array()
        .into_iter()
        .flatten()
        .find(|r| r["source"] == source)
        .unwrap_or_else(|| panic!("no row {source} in {q}"))
}

#[test]
fn every_method_labels_within_range_and_reports_per_style() {
    let truth = truth();
    for method in [
        "domain-median",
        "abstain:1,0.3",
        "crh:10",
        "calibrated:20",
        "stacked:20",
        "oracle",
    ] {
        let out = scratch(&format!("fusion-{}", method.replace([':', ','], "_")));
        let (table, q) = fuse(&out, method, "0");
        assert_eq!(table.method, method, "{method}");
        assert_eq!(q["method"], method, "{method}");
        assert_eq!(table.rows.len(), truth.len().max(table.rows.len()));
        let mut labelled = 0;
        for row in &table.rows {
            if let Some(f) = row.fused {
                assert!((-1.0..=1.0).contains(&f) && f.is_finite(), "{method}: {f}");
                labelled += 1;
                if !["oracle", "calibrated:20", "stacked:20"].contains(&method) {
                    // Every rule but the truth's picks among the teachers' outputs or between them.
                    let p: Vec<f32> = row.predictions.iter().flatten().copied().collect();
                    let (lo, hi) = p
                        .iter()
                        .fold((1f32, -1f32), |(l, h), &v| (l.min(v), h.max(v)));
                    assert!(
                        f >= lo - 1e-6 && f <= hi + 1e-6,
                        "{method}: {f} outside {p:?}"
                    );
                }
            }
        }
        assert!(labelled > 0, "{method} labelled nothing");
        let left = q["scenes_left_out"].as_u64().expect("scenes_left_out");
        assert_eq!(labelled + left as usize, table.rows.len(), "{method}");
        // Per style: the weights each teacher received sum to one, and each source's MAE.
        let w = q["teacher_weight_by_style"]["countryside"]
            .as_array()
            .unwrap_or_else(|| panic!("{method}: no countryside weights in {q}"));
        assert_eq!(w.len(), 3, "{method}");
        let sum: f64 = w.iter().filter_map(Value::as_f64).sum();
        assert!((sum - 1.0).abs() < 1e-6, "{method}: weights sum to {sum}");
        let row = source(&q, method);
        assert!(
            row["mae_by_style"]["countryside"].as_f64().is_some(),
            "{method}: {row}"
        );
        if method == "oracle" {
            assert_eq!(row["mae"].as_f64(), Some(0.0), "{row}");
            for r in &table.rows {
                assert_eq!(r.fused, truth.get(&r.scene_id).copied(), "{}", r.scene_id);
            }
        }
        if method == "calibrated:20" || method == "stacked:20" {
            // 20 labelled scenes, scored on the others only.
            assert_eq!(table.extra["labelled_scenes_used"], 20, "{}", table.extra);
            assert_eq!(
                row["scenes"].as_u64(),
                Some(table.rows.len() as u64 - 20),
                "{row}"
            );
        }
    }
}

#[test]
fn the_same_seed_gives_the_same_labels() {
    for method in ["domain-median", "calibrated:20", "stacked:20"] {
        let (a, b) = (scratch("fusion-seed-a"), scratch("fusion-seed-b"));
        fuse(&a, method, "3");
        fuse(&b, method, "3");
        assert_eq!(
            read(&a.join("fused.parquet")),
            read(&b.join("fused.parquet")),
            "{method}"
        );
        let c = scratch("fusion-seed-c");
        fuse(&c, method, "4");
        let (ta, tc) = (
            fil_formats::read_fusion(&a.join("fused.parquet")).expect("a"),
            fil_formats::read_fusion(&c.join("fused.parquet")).expect("c"),
        );
        if method == "domain-median" {
            // No randomness in it: the seed changes nothing.
            assert_eq!(ta.rows, tc.rows);
        }
    }
}

#[test]
fn image_clusters_stand_in_for_the_styles() {
    // The flow's cloud is one style (countryside): with `--clusters style` the per-cluster rules
    // have one cluster; with `image:3` the k-means of the scenes' class shares splits it.
    let (a, b) = (scratch("fusion-image-a"), scratch("fusion-image-b"));
    let extra = ["--clusters", "image:3"];
    let (table, q) = fuse_with(&a, "stacked:20", "5", &extra);
    fuse_with(&b, "stacked:20", "5", &extra);
    assert_eq!(
        read(&a.join("fused.parquet")),
        read(&b.join("fused.parquet")),
        "same seed, same clusters, same labels"
    );
    assert_eq!(q["clusters"], "image:3", "{q}");
    assert_eq!(table.extra["clusters"], "image:3", "{}", table.extra);
    let by = q["scenes_by_cluster_and_style"]
        .as_object()
        .unwrap_or_else(|| panic!("no scenes_by_cluster_and_style in {q}"));
    assert!(
        (2..=3).contains(&by.len()),
        "the scenes fall into 2 or 3 clusters: {by:?}"
    );
    let total: u64 = by
        .values()
        .flat_map(|s| s.as_object().into_iter().flatten())
        .filter_map(|(_, n)| n.as_u64())
        .sum();
    assert_eq!(
        total as usize,
        table.rows.len(),
        "every scene in one cluster"
    );
    // `fil report` shows where the clusters fell.
    ok(&a, &["report", "fused.quality.json", "-o", "rep"]);
    let md = String::from_utf8(read(&a.join("rep/report.md"))).expect("UTF-8");
    for line in [
        "The clusters of `--clusters image:3`",
        "| Cluster | countryside | largest style |",
        "| c0 |",
        "Purity over every scene: 100.0 %.",
    ] {
        assert!(md.contains(line), "no `{line}` in:\n{md}");
    }
    for row in &table.rows {
        let f = row.fused.expect("stacked labels every scene");
        assert!((-1.0..=1.0).contains(&f), "{f}");
    }
    // The clusters change what the per-cluster rules learn: crh's weights differ from one
    // cluster's (styles) to several.
    let (c, d) = (scratch("fusion-image-c"), scratch("fusion-image-d"));
    let (by_style, _) = fuse_with(&c, "crh:10", "5", &["--clusters", "style"]);
    let (by_image, _) = fuse_with(&d, "crh:10", "5", &["--clusters", "image:3:rgb+depth"]);
    assert_ne!(by_style.rows, by_image.rows, "crh per image cluster");
    assert_eq!(by_image.extra["clusters"], "image:3:rgb+depth");
    // drive:K: the scenes of one drive share its cluster.
    let e = scratch("fusion-image-e");
    let (_, q) = fuse_with(&e, "stacked:20", "5", &["--clusters", "drive:2"]);
    let flow = flow();
    let scenes = fil_formats::FrameReader::open(&flow.join("cloud/scenes.parquet"))
        .expect("scenes")
        .read_meta()
        .expect("reading the scenes");
    let mut drives: BTreeMap<u32, u64> = BTreeMap::new();
    for (m, _) in &scenes {
        *drives.entry(m.episode_index).or_default() += 1;
    }
    // Each cluster holds whole drives: its count is a sum of drive sizes.
    let sums: Vec<u64> = (1u32..1 << drives.len())
        .map(|mask| {
            drives
                .values()
                .enumerate()
                .filter(|(i, _)| mask & (1 << i) != 0)
                .map(|(_, n)| n)
                .sum()
        })
        .collect();
    let by = q["scenes_by_cluster_and_style"]
        .as_object()
        .unwrap_or_else(|| panic!("{q}"));
    assert!(
        !by.is_empty() && by.len() <= drives.len().min(2),
        "{} drives: {by:?}",
        drives.len()
    );
    for (c, styles) in by {
        let n: u64 = styles
            .as_object()
            .into_iter()
            .flatten()
            .filter_map(|(_, n)| n.as_u64())
            .sum();
        assert!(
            sums.contains(&n),
            "cluster {c} holds {n} scenes, no sum of drives {drives:?}"
        );
    }
    let path = |p: &str| flow.join(p).display().to_string();
    let (data, up) = (path("cloud/scenes.parquet"), path(UPLOADS[0]));
    let out = scratch("fusion-image-bad");
    let o = out.join("f.parquet").display().to_string();
    for (clusters, says) in [
        ("image:0", "K must be in 1..="),
        ("image:2:lidar", "unknown sensor"),
        ("pixels", "expected `style`"),
    ] {
        refuses_all(
            &out,
            &[
                "fuse-label",
                "--data",
                &data,
                "--models",
                &up,
                "--method",
                "crh:10",
                "--clusters",
                clusters,
                "-o",
                &o,
            ],
            &[says],
        );
    }
}

#[test]
fn domain_rules_refuse_uploads_without_domain_statistics() {
    let d = flow();
    let out = scratch("fusion-no-domain");
    let path = |p: &str| d.join(p).display().to_string();
    let (data, truth, f16) = (
        path("cloud/scenes.parquet"),
        path("cloud/truth.parquet"),
        path("uploads/upload_semantic_f16.safetensors"),
    );
    let (rgb, o) = (
        path(UPLOADS[0]),
        out.join("f.parquet").display().to_string(),
    );
    for method in ["domain-median", "abstain"] {
        refuses_all(
            &out,
            &[
                "fuse-label",
                "--data",
                &data,
                "--models",
                &rgb,
                &f16,
                "--method",
                method,
                "-o",
                &o,
            ],
            &[
                "upload_semantic_f16.safetensors",
                "export-weights",
                "--data",
            ],
        );
    }
    for method in ["calibrated:10", "stacked:10", "oracle"] {
        refuses_all(
            &out,
            &[
                "fuse-label",
                "--data",
                &data,
                "--models",
                &rgb,
                "--method",
                method,
                "-o",
                &o,
            ],
            &["--truth"],
        );
    }
    refuses_all(
        &out,
        &[
            "fuse-label",
            "--data",
            &data,
            "--models",
            &rgb,
            "--method",
            "crh:0",
            "--truth",
            &truth,
            "-o",
            &o,
        ],
        &["crh"],
    );
}

/// The upload's domain statistics are small (a few KB of a model's metadata) and describe its
/// own training frames: its frames score about 1, and no frame of its training set more than
/// the 99th percentile by much.
#[test]
fn uploads_carry_compact_domain_statistics() {
    let d = flow();
    let (meta, _) = fil_formats::read_model(&d.join(UPLOADS[0])).expect("the rgb upload");
    let dom = &meta.provenance["domain"];
    let text = serde_json::to_string(dom).expect("json");
    assert!(
        text.len() < 64 * 1024,
        "{} bytes of domain statistics",
        text.len()
    );
    assert_eq!(dom["layer"], 0, "{dom}");
    let q = dom["quantiles"].as_array().expect("quantiles");
    let q: Vec<f64> = q.iter().filter_map(Value::as_f64).collect();
    assert_eq!(q.len(), 3);
    assert!(q[0] <= q[1] && q[1] <= q[2], "{q:?}");
    assert!(
        q[0] > 0.2 && q[0] < 5.0,
        "median score {} of its own frames",
        q[0]
    );
}
