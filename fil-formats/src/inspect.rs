//! One entry point that recognises any FIL artifact and summarises it (what `fil inspect` prints).

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde_json::{json, Value};

use crate::episode::{read_episode, EPISODE_SCHEMA_VERSION};
use crate::error::{FormatError, Result};
use crate::frames::{FrameReader, DATASET_METADATA_KEY};
use crate::model::{model_hash, read_model_integrity};
use crate::pq;
use crate::predictions::{read_predictions, PREDICTIONS_KIND};
use crate::tables::{
    parse_table_json, read_eval, read_fusion, read_traffic, read_train_log, EVAL_KIND, FUSION_KIND,
    TABLE_METADATA_KEY, TRAFFIC_KIND, TRAIN_LOG_KIND,
};

/// Summary of one artifact.
#[derive(Clone, Debug, Serialize)]
pub struct Inspection {
    /// `"episode"`, `"dataset"`, `"model"`, `"fusion"`, `"eval"`, `"train-log"` or `"traffic"`.
    pub kind: String,
    /// The file inspected.
    pub path: PathBuf,
    /// Schema/format version found in the file.
    pub schema_version: u32,
    /// Counts: messages per channel (`messages:/topic`), rows, row groups, tensors, parameters...
    pub counts: BTreeMap<String, u64>,
    /// Key metadata and provenance.
    pub metadata: Value,
}

enum Sniffed {
    Mcap,
    Parquet,
    Safetensors,
}

fn sniff(path: &Path) -> Result<Sniffed> {
    let mut f = std::fs::File::open(path).map_err(|e| FormatError::io(path, e))?;
    let mut head = Vec::with_capacity(9);
    f.by_ref()
        .take(9)
        .read_to_end(&mut head)
        .map_err(|e| FormatError::io(path, e))?;
    if head.starts_with(mcap::MAGIC) {
        return Ok(Sniffed::Mcap);
    }
    if head.starts_with(b"PAR1") {
        return Ok(Sniffed::Parquet);
    }
    if head.len() == 9 && head[8] == b'{' {
        return Ok(Sniffed::Safetensors);
    }
    Err(FormatError::invalid(
        path,
        "not a FIL artifact (neither MCAP, Parquet nor safetensors)",
    ))
}

/// Recognises the artifact at `path` by its magic bytes, reads it with the matching validating
/// reader and summarises it.
pub fn inspect(path: &Path) -> Result<Inspection> {
    let mut counts = BTreeMap::new();
    let (kind, schema_version, metadata) = match sniff(path)? {
        Sniffed::Mcap => {
            let ep = read_episode(path)?;
            let mut total = 0;
            for (topic, n) in &ep.channel_counts {
                counts.insert(format!("messages:{topic}"), *n);
                total += n;
            }
            counts.insert("messages".into(), total);
            counts.insert("states".into(), ep.states.len() as u64);
            let (t0, t1) = match (ep.states.first(), ep.states.last()) {
                (Some(a), Some(b)) => (a.t_ns, b.t_ns),
                _ => (0, 0),
            };
            let md = json!({
                "world": ep.header.world,
                "recording": ep.header.recording,
                "challenges": ep.header.challenges,
                "start_ns": t0,
                "end_ns": t1,
            });
            ("episode", EPISODE_SCHEMA_VERSION, md)
        }
        Sniffed::Parquet => {
            let (file, meta) = pq::open(path)?;
            if pq::kv_value(&meta, DATASET_METADATA_KEY).is_some() {
                let r = FrameReader::from_opened(path, file, meta)?;
                let info = r.info();
                counts.insert("rows".into(), info.rows);
                counts.insert("row_groups".into(), r.num_row_groups() as u64);
                counts.insert("episodes".into(), u64::from(info.episodes));
                let md = serde_json::to_value(info).map_err(|e| FormatError::invalid(path, e))?;
                ("dataset", info.schema_version, md)
            } else if let Some(json) = pq::kv_value(&meta, TABLE_METADATA_KEY) {
                let obj = parse_table_json(path, json)?;
                let kind = obj.get("kind").and_then(Value::as_str).unwrap_or("");
                let rows = match kind {
                    FUSION_KIND => read_fusion(path)?.rows.len(),
                    EVAL_KIND => read_eval(path)?.0.len(),
                    TRAIN_LOG_KIND => read_train_log(path)?.0.len(),
                    TRAFFIC_KIND => read_traffic(path)?.0.len(),
                    PREDICTIONS_KIND => read_predictions(path)?.0.len(),
                    other => {
                        return Err(FormatError::bad_metadata(
                            path,
                            format!("unknown table kind {other:?}"),
                        ))
                    }
                };
                counts.insert("rows".into(), rows as u64);
                let kind = match kind {
                    FUSION_KIND => "fusion",
                    EVAL_KIND => "eval",
                    TRAFFIC_KIND => "traffic",
                    PREDICTIONS_KIND => "predictions",
                    _ => "train-log",
                };
                (
                    kind,
                    crate::tables::TABLE_SCHEMA_VERSION,
                    Value::Object(obj),
                )
            } else {
                return Err(FormatError::NoMetadata {
                    path: path.to_path_buf(),
                });
            }
        }
        Sniffed::Safetensors => {
            let (meta, tensors, integrity) = read_model_integrity(path)?;
            counts.insert("tensors".into(), tensors.len() as u64);
            counts.insert("parameters".into(), meta.num_parameters());
            counts.insert("frozen".into(), meta.frozen.len() as u64);
            let mut md = serde_json::to_value(&meta).map_err(|e| FormatError::invalid(path, e))?;
            if let Value::Object(m) = &mut md {
                m.insert("model_hash".into(), Value::from(model_hash(&tensors)));
                // The file's own JSON, integrity key included (checked by the read).
                if let Some(i) = integrity {
                    m.insert(
                        crate::model::INTEGRITY_KEY.into(),
                        serde_json::to_value(i).map_err(|e| FormatError::invalid(path, e))?,
                    );
                }
            }
            ("model", meta.format_version, md)
        }
    };
    Ok(Inspection {
        kind: kind.to_string(),
        path: path.to_path_buf(),
        schema_version,
        counts,
        metadata: crate::json::canonicalize(&metadata),
    })
}

impl Inspection {
    /// Human-readable multi-line summary.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        s.push_str(&format!("path:           {}\n", self.path.display()));
        s.push_str(&format!("kind:           {}\n", self.kind));
        s.push_str(&format!("schema version: {}\n", self.schema_version));
        s.push_str("counts:\n");
        for (k, v) in &self.counts {
            s.push_str(&format!("  {k}: {v}\n"));
        }
        s.push_str("metadata:\n");
        if let Value::Object(m) = &self.metadata {
            for (k, v) in m {
                let text = match v {
                    Value::String(t) => t.clone(),
                    other => serde_json::to_string_pretty(other).unwrap_or_default(),
                };
                let mut lines = text.lines();
                s.push_str(&format!("  {k}: {}\n", lines.next().unwrap_or("")));
                for line in lines {
                    s.push_str(&format!("    {line}\n"));
                }
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{self, TestDir};

    #[test]
    fn inspects_every_kind() {
        let dir = TestDir::new("inspect");
        let d = dir.path();

        let ep = d.join("run.mcap");
        let mut w = crate::episode::EpisodeWriter::create(&ep, &testutil::header()).unwrap();
        for i in 0..3 {
            w.write_state(&testutil::state(i)).unwrap();
        }
        w.finish().unwrap();
        let i = inspect(&ep).unwrap();
        assert_eq!(i.kind, "episode");
        assert_eq!(i.counts["messages:/vehicle/state"], 3);
        assert_eq!(i.counts["messages:/tf"], 3);
        assert_eq!(i.metadata["world"]["seed"], 7);
        assert!(i.to_text().contains("messages:/vehicle/state: 3"));

        let ds = d.join("frames.parquet");
        let specs = vec![crate::frames::ImageSpec::new(crate::Sensor::Rgb, 2, 2)];
        let mut w =
            crate::frames::FrameWriter::create(&ds, specs.clone(), true, json!({"by": "t"}))
                .unwrap();
        for k in 0..4 {
            w.push(&testutil::frame(k, &specs, true)).unwrap();
        }
        w.finish().unwrap();
        let i = inspect(&ds).unwrap();
        assert_eq!((i.kind.as_str(), i.counts["rows"]), ("dataset", 4));
        assert_eq!(i.metadata["provenance"]["by"], "t");

        let m = d.join("m.safetensors");
        let (meta, tensors) = testutil::model();
        crate::model::write_model(&m, &meta, &tensors, crate::model::StoreDtype::F32).unwrap();
        let i = inspect(&m).unwrap();
        assert_eq!(i.kind, "model");
        assert_eq!((i.counts["tensors"], i.counts["parameters"]), (3, 12));
        assert_eq!(i.metadata["model_hash"], model_hash(&tensors));
        assert!(i.to_text().contains("parameters: 12"));

        let t = d.join("log.parquet");
        crate::tables::write_train_log(&t, &[], Value::Null).unwrap();
        assert_eq!(inspect(&t).unwrap().kind, "train-log");
        let t = d.join("eval.parquet");
        crate::tables::write_eval(&t, &[], Value::Null).unwrap();
        assert_eq!(inspect(&t).unwrap().kind, "eval");
        let t = d.join("traffic.parquet");
        crate::tables::write_traffic(&t, &[], Value::Null).unwrap();
        assert_eq!(inspect(&t).unwrap().kind, "traffic");

        let g = d.join("junk.bin");
        std::fs::write(&g, b"junk").unwrap();
        let e = inspect(&g).unwrap_err();
        assert!(e.to_string().contains("junk.bin"));
        assert!(inspect(&d.join("missing")).is_err());
    }
}
