#!/usr/bin/env python3
"""Read every FIL artifact in DIR with the standard tools and compare to DIR/expected.json.

Produce the artifacts with:
    cargo run -p fil-formats --example write_samples -- DIR
then run:
    python3 tests/interop/check_artifacts.py DIR

Tools (pip install mcap pyarrow safetensors duckdb numpy):
  - mcap (CRC validation on): channels, schemas, message counts, the fil.episode metadata record,
    one foxglove.RawImage decoded from base64;
  - pyarrow and duckdb: the frame dataset (kv metadata, row count, one image per sensor decoded to
    H x W x C and compared value by value), and the small tables;
  - safetensors: tensor names, shapes, values and the single "fil" metadata key.

Exits 0 when everything matches, 1 with a message naming the file and the mismatch otherwise.
"""

import base64
import json
import sys
from pathlib import Path

from common import Mismatch, expect, keys_sorted, run_checks


def check_episode(d: Path, exp: dict):
    from mcap.reader import make_reader

    path = d / exp["file"]
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        expect(summary is not None, path, "no summary section")
        expect(len(summary.chunk_indexes) > 0, path, "no chunk indexes")
        for ci in summary.chunk_indexes:
            expect(ci.compression == "zstd", path, f"chunk compression {ci.compression!r}, want zstd")
        topics = {}
        for ch in summary.channels.values():
            schema = summary.schemas.get(ch.schema_id)
            expect(schema is not None, path, f"channel {ch.topic} has no schema")
            expect(schema.encoding == "jsonschema", path, f"{ch.topic}: schema encoding {schema.encoding}")
            expect(ch.message_encoding == "json", path, f"{ch.topic}: message encoding {ch.message_encoding}")
            json.loads(schema.data)  # schema text must be JSON
            expect(b"$ref" not in schema.data, path, f"{schema.name} uses $ref")
            topics[ch.topic] = schema.name
        counts = {}
        first_rgb = None
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            msg = json.loads(message.data)
            expect(message.log_time == message.publish_time, path, "log_time != publish_time")
            if channel.topic == "/vehicle/state":
                expect(msg["t_ns"] == message.log_time, path, "state t_ns != log_time")
            if channel.topic == "/camera/rgb" and first_rgb is None:
                first_rgb = msg
        for topic, want in exp["channels"].items():
            expect(topic in topics, path, f"missing channel {topic}")
            expect(topics[topic] == want["schema"], path, f"{topic}: schema {topics[topic]}, want {want['schema']}")
            expect(counts.get(topic, 0) == want["count"], path,
                   f"{topic}: {counts.get(topic, 0)} messages, want {want['count']}")

        metas = [m for m in reader.iter_metadata() if m.name == exp["metadata_name"]]
        expect(len(metas) == 1, path, f"{len(metas)} metadata records named {exp['metadata_name']}")
        md = metas[0].metadata
        expect(sorted(md.keys()) == exp["metadata_keys"], path, f"metadata keys {sorted(md.keys())}")
        expect(md["schema_version"] == exp["schema_version"], path, f"schema_version {md['schema_version']}")
        world = json.loads(md["world"])
        expect(world["seed"] == exp["world_seed"], path, f"world seed {world['seed']}")

        want = exp["rgb_first_frame"]
        expect(first_rgb is not None, path, "no /camera/rgb message")
        for k in ("width", "height", "encoding"):
            expect(first_rgb[k] == want[k], path, f"RawImage {k} {first_rgb[k]}, want {want[k]}")
        expect(first_rgb["step"] == want["width"] * 3, path, "RawImage step")
        data = base64.b64decode(first_rgb["data"], validate=True)
        expect(list(data) == want["data"], path, "RawImage pixel bytes differ")
    return f"{path.name}: {sum(counts.values())} messages on {len(topics)} channels, CRCs valid"


def decode_image(np, raw: bytes, spec: dict):
    h, w, c = spec["shape"]
    return np.frombuffer(raw, dtype=np.dtype(spec["dtype"]).newbyteorder("<")).reshape(h, w, c)


def check_dataset(d: Path, exp: dict):
    import duckdb
    import numpy as np
    import pyarrow.parquet as pq

    path = d / exp["file"]
    # pyarrow
    pf = pq.ParquetFile(path)
    kv = pf.metadata.metadata or {}
    expect(b"fil.dataset" in kv, path, "pyarrow: no fil.dataset key/value metadata")
    info = json.loads(kv[b"fil.dataset"])
    expect(keys_sorted(kv[b"fil.dataset"]), path, "fil.dataset is not canonical JSON (sorted keys)")
    expect(info["schema_version"] == exp["schema_version"], path, f"schema_version {info['schema_version']}")
    expect(info["rows"] == exp["rows"] == pf.metadata.num_rows, path,
           f"rows: metadata {info['rows']}, file {pf.metadata.num_rows}, want {exp['rows']}")
    expect(info["content_hash"] == exp["content_hash"], path, "content_hash differs")
    for rg in range(pf.metadata.num_row_groups):
        g = pf.metadata.row_group(rg)
        expect(g.num_rows <= 256, path, f"row group {rg} has {g.num_rows} rows")
        for c in range(g.num_columns):
            expect(g.column(c).compression == "ZSTD", path, f"column {c} compression {g.column(c).compression}")
    table = pf.read()
    row = exp["check_row"]
    expect(table.column("scene_id")[row].as_py() == exp["check_scene_id"], path, "pyarrow: scene_id differs")
    for sensor, spec in exp["images"].items():
        col = f"observation.images.{sensor}"
        declared = next(s for s in info["images"] if s["sensor"] == sensor)
        expect([declared["height"], declared["width"], declared["channels"]] == spec["shape"], path,
               f"{col}: declared shape differs from expectation")
        img = decode_image(np, table.column(col)[row].as_py(), spec)
        want = np.array(spec["values"], dtype=spec["dtype"]).reshape(spec["shape"])
        expect(img.shape == tuple(spec["shape"]), path, f"pyarrow: {col} shape {img.shape}")
        expect(np.array_equal(img, want), path, f"pyarrow: {col} row {row} values differ")

    # duckdb
    con = duckdb.connect()
    p = str(path)
    (n,) = con.execute("SELECT count(*) FROM read_parquet(?)", [p]).fetchone()
    expect(n == exp["rows"], path, f"duckdb: {n} rows")
    kv_rows = con.execute(
        "SELECT decode(key), decode(value) FROM parquet_kv_metadata(?) WHERE decode(key) = 'fil.dataset'", [p]
    ).fetchall()
    expect(len(kv_rows) == 1, path, "duckdb: parquet_kv_metadata has no fil.dataset")
    expect(json.loads(kv_rows[0][1]) == info, path, "duckdb: fil.dataset differs from pyarrow's")
    for sensor, spec in exp["images"].items():
        col = f"observation.images.{sensor}"
        raw, scene = con.execute(
            f'SELECT "{col}", scene_id FROM read_parquet(?) WHERE frame_index = ?', [p, row]
        ).fetchone()
        expect(scene == exp["check_scene_id"], path, "duckdb: scene_id differs")
        img = decode_image(np, bytes(raw), spec)
        want = np.array(spec["values"], dtype=spec["dtype"]).reshape(spec["shape"])
        expect(np.array_equal(img, want), path, f"duckdb: {col} row {row} values differ")
    (lo, hi) = con.execute('SELECT min("action.steering"), max("action.steering") FROM read_parquet(?)', [p]).fetchone()
    expect(-1.0 <= lo <= hi <= 1.0, path, f"steering outside [-1, 1]: {lo}..{hi}")
    return f"{path.name}: {n} rows, images decoded by pyarrow and duckdb, kv metadata visible to both"


def check_model(d: Path, exp: dict):
    import numpy as np
    from safetensors import safe_open

    path = d / exp["file"]
    with safe_open(str(path), framework="numpy") as f:
        md = f.metadata()
        expect(md is not None and list(md.keys()) == ["fil"], path, f"metadata keys {None if md is None else list(md)}")
        meta = json.loads(md["fil"])
        expect(keys_sorted(md["fil"]), path, "fil metadata is not canonical JSON (sorted keys)")
        expect(meta["format_version"] == exp["format_version"], path, f"format_version {meta['format_version']}")
        expect(meta["model_id"] == exp["model_id"], path, f"model_id {meta['model_id']}")
        names = sorted(f.keys())
        expect(names == sorted(exp["tensors"]), path, f"tensor names {names}")
        for name in names:
            t = f.get_tensor(name)
            expect(list(t.shape) == exp["tensors"][name], path, f"{name} shape {list(t.shape)}")
            expect(list(t.shape) == meta["params"][name], path, f"{name} contradicts params")
            expect(t.dtype == np.float32, path, f"{name} dtype {t.dtype}")
        fc = f.get_tensor("fc.weight").reshape(-1)
        expect(np.array_equal(fc, np.array(exp["fc.weight"], dtype=np.float32)), path, "fc.weight values differ")
    return f"{path.name}: {len(names)} tensors, one canonical 'fil' metadata key"


def check_tables(d: Path, exp: dict):
    import duckdb
    import pyarrow.parquet as pq

    out = []
    for name, want in exp.items():
        path = d / name
        kv = pq.ParquetFile(path).metadata.metadata or {}
        expect(b"fil.table" in kv, path, "no fil.table metadata")
        t = json.loads(kv[b"fil.table"])
        expect(t["kind"] == want["kind"] and t["schema_version"] == 1, path, f"fil.table {t}")
        (n,) = duckdb.connect().execute("SELECT count(*) FROM read_parquet(?)", [str(path)]).fetchone()
        expect(n == want["rows"], path, f"{n} rows, want {want['rows']}")
        out.append(f"{name}: {want['kind']}, {n} rows")
    return "; ".join(out)


def main(argv):
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    d = Path(argv[1])
    try:
        exp = json.loads((d / "expected.json").read_text())
    except (OSError, ValueError) as e:
        print(f"FAIL: {d / 'expected.json'}: {e}", file=sys.stderr)
        return 1
    checks = ((check_episode, "episode"), (check_dataset, "dataset"), (check_model, "model"), (check_tables, "tables"))
    return run_checks([(key, lambda c=check, k=key: c(d, exp[k])) for check, key in checks])


if __name__ == "__main__":
    sys.exit(main(sys.argv))
