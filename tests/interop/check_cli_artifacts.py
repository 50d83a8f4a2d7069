#!/usr/bin/env python3
"""Read artifacts written by the `fil` binary with the standard tools and compare them to `fil inspect --json`.

Unlike check_artifacts.py (fixed samples from `write_samples` with a hand-written expected.json), this checks
whatever the CLI produced, using the CLI's own description of each file as the expectation:

    python3 tests/interop/check_cli_artifacts.py --fil target/debug/fil \
        --episode cloud.mcap --dataset scenes.parquet --model private.safetensors [--model upload_f16.safetensors] \
        [--table fused.parquet] [--table results.parquet] [--table private.log.parquet]

Tools (pip install mcap pyarrow safetensors duckdb numpy):
  - mcap (CRC validation on): summary, channels and schemas, message counts per topic against `inspect`,
    the fil.episode metadata record against `inspect`, every foxglove.RawImage decoded from base64 with
    width/height/step/encoding consistent with the recorded camera;
  - pyarrow and duckdb: the frame dataset's kv metadata (equal to `inspect`'s and to each other), ZSTD
    columns, row count, every image column decoded to H x W x C by both tools (identical), and per-channel
    mean/std recomputed from the decoded pixels against the dataset's own stats;
  - safetensors: tensor names, shapes and dtypes against the single canonical `fil` metadata key and
    against `inspect` (parameter and tensor counts);
  - pyarrow and duckdb: small tables (fusion, eval, train-log, predictions): fil.table kv metadata and row counts.

Exits 0 when everything matches, 1 with a message naming the file and the mismatch otherwise.
"""

import argparse
import base64
import hashlib
import json
import struct
import subprocess
import sys
from pathlib import Path

from common import Mismatch, expect, keys_sorted, run_checks


def inspect(fil: str, path: Path) -> dict:
    out = subprocess.run([fil, "inspect", "--json", str(path)], capture_output=True, text=True)
    if out.returncode != 0:
        raise Mismatch(f"{path}: fil inspect failed: {out.stderr.strip()}")
    return json.loads(out.stdout)


# Bytes per pixel and channels of the foxglove.RawImage encodings the recorder writes.
RAW_ENCODINGS = {"rgb8": (3, 1), "32FC1": (1, 4), "mono8": (1, 1)}


def check_episode(fil: str, path: Path):
    from mcap.reader import make_reader

    # First the standard reader alone, CRCs on: it must accept the file before fil's view is consulted.
    with open(path, "rb") as f:
        try:
            for _ in make_reader(f, validate_crcs=True).iter_messages():
                pass
        except Exception as e:
            raise Mismatch(f"{path}: mcap reader refuses the file: {type(e).__name__}: {e}") from e
    desc = inspect(fil, path)
    expect(desc["kind"] == "episode", path, f"inspect kind {desc['kind']}")
    md_want = desc["metadata"]
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        expect(summary is not None, path, "no summary section")
        expect(summary.statistics is not None, path, "no statistics record")
        for ci in summary.chunk_indexes:
            expect(ci.compression == "zstd", path, f"chunk compression {ci.compression!r}, want zstd")
        topics = {}
        for ch in summary.channels.values():
            schema = summary.schemas.get(ch.schema_id)
            expect(schema is not None, path, f"channel {ch.topic} has no schema")
            expect(schema.encoding == "jsonschema", path, f"{ch.topic}: schema encoding {schema.encoding}")
            expect(ch.message_encoding == "json", path, f"{ch.topic}: message encoding {ch.message_encoding}")
            json.loads(schema.data)
            topics[ch.topic] = schema.name

        camera = md_want["recording"]["camera"]
        cameras = md_want["recording"]["cameras"] or []
        for sensor in cameras:
            topic = f"/camera/{sensor}"
            expect(topics.get(topic) == "foxglove.RawImage", path, f"{topic}: schema {topics.get(topic)}")

        counts = {}
        images = 0
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if schema.name != "foxglove.RawImage":
                continue
            msg = json.loads(message.data)
            enc = msg["encoding"]
            expect(enc in RAW_ENCODINGS, path, f"{channel.topic}: unknown encoding {enc}")
            chans, bpp = RAW_ENCODINGS[enc]
            expect(msg["width"] == camera["width"] and msg["height"] == camera["height"], path,
                   f"{channel.topic}: {msg['height']}x{msg['width']}, recording says "
                   f"{camera['height']}x{camera['width']}")
            expect(msg["step"] == msg["width"] * chans * bpp, path, f"{channel.topic}: step {msg['step']}")
            data = base64.b64decode(msg["data"], validate=True)
            expect(len(data) == msg["step"] * msg["height"], path, f"{channel.topic}: {len(data)} bytes")
            images += 1

        total = sum(counts.values())
        expect(total == desc["counts"]["messages"], path,
               f"{total} messages, inspect says {desc['counts']['messages']}")
        expect(total == summary.statistics.message_count, path, "message count differs from statistics")
        for topic, n in counts.items():
            want = desc["counts"].get(f"messages:{topic}")
            expect(want == n, path, f"{topic}: {n} messages, inspect says {want}")
        for sensor in cameras:
            expect(counts.get(f"/camera/{sensor}", 0) == desc["counts"]["states"], path,
                   f"/camera/{sensor}: one frame per state expected")

        metas = [m for m in reader.iter_metadata() if m.name == "fil.episode"]
        expect(len(metas) == 1, path, f"{len(metas)} fil.episode metadata records")
        md = metas[0].metadata
        for key in ("world", "recording", "challenges"):
            expect(json.loads(md[key]) == md_want[key], path, f"metadata {key} differs from inspect")
        expect(summary.statistics.message_start_time == md_want["start_ns"], path, "start_ns differs")
        expect(summary.statistics.message_end_time == md_want["end_ns"], path, "end_ns differs")
    return f"{path.name}: {total} messages on {len(topics)} channels, {images} images decoded, CRCs valid"


NP_DTYPES = {"u8": "u1", "f32": "f4"}


def decode_image(np, raw: bytes, spec: dict):
    dt = np.dtype(NP_DTYPES[spec["dtype"]]).newbyteorder("<")
    return np.frombuffer(raw, dtype=dt).reshape(spec["height"], spec["width"], spec["channels"])


def check_dataset(fil: str, path: Path):
    import duckdb
    import numpy as np
    import pyarrow.parquet as pq

    desc = inspect(fil, path)
    expect(desc["kind"] == "dataset", path, f"inspect kind {desc['kind']}")
    want = desc["metadata"]

    pf = pq.ParquetFile(path)
    kv = pf.metadata.metadata or {}
    expect(b"fil.dataset" in kv, path, "pyarrow: no fil.dataset key/value metadata")
    expect(keys_sorted(kv[b"fil.dataset"]), path, "fil.dataset is not canonical JSON (sorted keys)")
    info = json.loads(kv[b"fil.dataset"])
    expect(info == want, path, "pyarrow: fil.dataset differs from inspect's metadata")
    expect(pf.metadata.num_rows == info["rows"] == desc["counts"]["rows"], path,
           f"rows: file {pf.metadata.num_rows}, metadata {info['rows']}, inspect {desc['counts']['rows']}")
    expect(pf.metadata.num_row_groups == desc["counts"]["row_groups"], path, "row groups differ from inspect")
    for rg in range(pf.metadata.num_row_groups):
        g = pf.metadata.row_group(rg)
        for c in range(g.num_columns):
            expect(g.column(c).compression == "ZSTD", path, f"column {c} compression {g.column(c).compression}")
    table = pf.read()
    expect(("action.steering" in table.column_names) == info["labelled"], path,
           f"labelled={info['labelled']} but columns are {table.column_names}")

    con = duckdb.connect()
    p = str(path)
    (n,) = con.execute("SELECT count(*) FROM read_parquet(?)", [p]).fetchone()
    expect(n == info["rows"], path, f"duckdb: {n} rows")
    kv_rows = con.execute(
        "SELECT decode(value) FROM parquet_kv_metadata(?) WHERE decode(key) = 'fil.dataset'", [p]
    ).fetchall()
    expect(len(kv_rows) == 1, path, "duckdb: parquet_kv_metadata has no fil.dataset")
    expect(json.loads(kv_rows[0][0]) == info, path, "duckdb: fil.dataset differs from pyarrow's")

    expect(len(info["images"]) > 0, path, "no image columns declared")
    for spec in info["images"]:
        col = f"observation.images.{spec['sensor']}"
        expect(col in table.column_names, path, f"declared image column {col} missing")
        by_arrow = np.stack([decode_image(np, b, spec) for b in table.column(col).to_pylist()])
        rows = con.execute(f'SELECT "{col}" FROM read_parquet(?) ORDER BY scene_id', [p]).fetchall()
        by_duck = np.stack([decode_image(np, bytes(r[0]), spec) for r in rows])
        order = np.argsort(np.array(table.column("scene_id").to_pylist()), kind="stable")
        expect(by_arrow.shape == (n, spec["height"], spec["width"], spec["channels"]), path,
               f"{col}: decoded shape {by_arrow.shape}")
        expect(np.array_equal(by_arrow[order], by_duck), path, f"{col}: pyarrow and duckdb decode differently")
        expect(np.isfinite(by_arrow).all(), path, f"{col}: non-finite pixels")
        px = by_arrow.reshape(-1, spec["channels"]).astype(np.float64)
        stats = info["stats"][spec["sensor"]]
        for c in range(spec["channels"]):
            m, s = px[:, c].mean(), px[:, c].std()
            expect(abs(m - stats["mean"][c]) <= 1e-6 * max(1.0, abs(m)), path,
                   f"{col}: channel {c} mean {m}, dataset stats say {stats['mean'][c]}")
            expect(abs(s - stats["std"][c]) <= 1e-6 * max(1.0, abs(s)), path,
                   f"{col}: channel {c} std {s}, dataset stats say {stats['std'][c]}")
    if info["labelled"]:
        (lo, hi) = con.execute(
            'SELECT min("action.steering"), max("action.steering") FROM read_parquet(?)', [p]).fetchone()
        expect(-1.0 <= lo <= hi <= 1.0, path, f"steering outside [-1, 1]: {lo}..{hi}")
    sensors = ",".join(s["sensor"] for s in info["images"])
    return f"{path.name}: {n} rows, {sensors} decoded to HxWxC by pyarrow and duckdb, stats recomputed"


def check_model(fil: str, path: Path):
    import numpy as np
    from safetensors import safe_open

    desc = inspect(fil, path)
    expect(desc["kind"] == "model", path, f"inspect kind {desc['kind']}")
    with safe_open(str(path), framework="numpy") as f:
        md = f.metadata()
        expect(md is not None and list(md.keys()) == ["fil"], path,
               f"metadata keys {None if md is None else list(md)}")
        expect(keys_sorted(md["fil"]), path, "fil metadata is not canonical JSON (sorted keys)")
        meta = json.loads(md["fil"])
        # inspect adds the content hash of the parameters; everything else is the file's metadata.
        described = dict(desc["metadata"])
        mh = described.pop("model_hash", "")
        expect(meta == described, path, "fil metadata differs from inspect's")
        names = sorted(f.keys())
        expect(names == sorted(meta["params"]), path, f"tensor names {names} differ from params")
        expect(len(names) == desc["counts"]["tensors"], path, "tensor count differs from inspect")
        total = 0
        dtypes = set()
        for name in names:
            t = f.get_tensor(name)
            expect(list(t.shape) == meta["params"][name], path, f"{name} shape {list(t.shape)}")
            expect(t.dtype in (np.float32, np.float16), path, f"{name} dtype {t.dtype}")
            expect(np.isfinite(t).all(), path, f"{name} has non-finite values")
            dtypes.add(str(t.dtype))
            total += t.size
        expect(len(dtypes) == 1, path, f"mixed dtypes {dtypes}")
        # The documented model hash: tensors in name order, name (u64 LE length + UTF-8), rank and dims
        # (u64 LE), then the values as f32 LE (an f16 file hashes its values widened to f32).
        h = hashlib.sha256()
        for name in names:
            t = f.get_tensor(name)
            h.update(struct.pack("<Q", len(name.encode())) + name.encode())
            h.update(struct.pack("<Q", t.ndim) + b"".join(struct.pack("<Q", d) for d in t.shape))
            h.update(t.astype("<f4").tobytes())
        expect(h.hexdigest() == mh, path, f"model_hash: recomputed {h.hexdigest()}, inspect says {mh}")
        expect(total == desc["counts"]["parameters"], path, f"{total} parameters, inspect says "
               f"{desc['counts']['parameters']}")
        expect(all(n in names for n in meta["frozen"]), path, "frozen names a tensor the file lacks")
        expect(len(meta["frozen"]) == desc["counts"]["frozen"], path, "frozen count differs from inspect")
        arch = meta["architecture"]
        expect(meta["params"]["conv0.weight"][1] == arch["in_channels"], path, "conv0 in_channels")
    return f"{path.name}: {len(names)} {dtypes.pop()} tensors, {total} parameters, one canonical 'fil' key"


def check_table(fil: str, path: Path):
    import duckdb
    import pyarrow.parquet as pq

    desc = inspect(fil, path)
    kv = pq.ParquetFile(path).metadata.metadata or {}
    expect(b"fil.table" in kv, path, "pyarrow: no fil.table metadata")
    t = json.loads(kv[b"fil.table"])
    expect(t == desc["metadata"], path, "fil.table differs from inspect's metadata")
    expect(t["kind"] == desc["kind"], path, f"fil.table kind {t['kind']}, inspect kind {desc['kind']}")
    con = duckdb.connect()
    (n,) = con.execute("SELECT count(*) FROM read_parquet(?)", [str(path)]).fetchone()
    expect(n == desc["counts"]["rows"], path, f"duckdb: {n} rows, inspect says {desc['counts']['rows']}")
    kv_rows = con.execute(
        "SELECT decode(value) FROM parquet_kv_metadata(?) WHERE decode(key) = 'fil.table'", [str(path)]
    ).fetchall()
    expect(len(kv_rows) == 1 and json.loads(kv_rows[0][0]) == t, path, "duckdb: fil.table differs")
    if t["kind"] == "fusion":
        cols = pq.ParquetFile(path).schema_arrow.names
        want = [f"pred.{m}" for m in t["model_ids"]]
        expect([c for c in cols if c.startswith("pred.")] == want, path, f"prediction columns {cols}, want {want}")
        (bad,) = con.execute(
            "SELECT count(*) FROM read_parquet(?) WHERE label < -1 OR label > 1", [str(path)]).fetchone()
        expect(bad == 0, path, f"{bad} fused labels outside [-1, 1]")
    if t["kind"] == "predictions":
        cols = pq.ParquetFile(path).schema_arrow.names
        want = ["scene_id", "episode_index", "frame_index", "timestamp_ns", "steering", "expert_steering"]
        expect(cols == want, path, f"columns {cols}, want {want}")
        (bad,) = con.execute(
            "SELECT count(*) FROM read_parquet(?) WHERE steering < -1 OR steering > 1 OR steering IS NULL",
            [str(path)]).fetchone()
        expect(bad == 0, path, f"{bad} predictions outside [-1, 1]")
    return f"{path.name}: {t['kind']}, {n} rows"


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fil", required=True, help="the fil binary")
    ap.add_argument("--episode", action="append", default=[], type=Path)
    ap.add_argument("--dataset", action="append", default=[], type=Path)
    ap.add_argument("--model", action="append", default=[], type=Path)
    ap.add_argument("--table", action="append", default=[], type=Path)
    args = ap.parse_args(argv[1:])
    jobs = ([(check_episode, p) for p in args.episode] + [(check_dataset, p) for p in args.dataset]
            + [(check_model, p) for p in args.model] + [(check_table, p) for p in args.table])
    if not jobs:
        ap.error("nothing to check")
    return run_checks([(path, lambda c=check, p=path: c(args.fil, p)) for check, path in jobs])


if __name__ == "__main__":
    sys.exit(main(sys.argv))
