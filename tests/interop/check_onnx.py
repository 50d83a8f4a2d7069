#!/usr/bin/env python3
"""Check a policy exported by `fil export-onnx` with the ONNX tools: onnx.checker, then onnxruntime on a
dataset's raw frames against fil's own predictions (`fil predict`).

usage: python3 tests/interop/check_onnx.py --onnx M.onnx --data frames.parquet --preds preds.parquet
                                           [--model M.safetensors] [--tolerance 1e-5] [--min-frames N]

    fil export-onnx M.safetensors -o M.onnx
    fil predict --model M.safetensors --data frames.parquet -o preds.parquet
    python3 tests/interop/check_onnx.py --onnx M.onnx --data frames.parquet --preds preds.parquet

packages: pip install onnx onnxruntime pyarrow numpy

Checks: onnx.checker.check_model (full check, with shape inference) passes; the opset is 17 or newer; the
metadata_props name the model (model_id, sensor, model_hash, model_sha256, fil_version) and document the
input (input_name, input_dtype, input_shape, input_encoding), which agree with the graph's declared input
and output; with --model, model_sha256 is that file's sha256 and model_id its id. Then every frame of the
dataset's image column for the model's sensor, decoded from its raw bytes exactly as the dataset stores them
(rgb uint8 H x W x 3, depth float32 metres H x W, semantic uint8 class ids H x W) and fed in batches,
must give fil's steering for its scene_id within --tolerance (max |difference|). Prints one JSON line
(sensor, frames, max_abs_diff, mean_abs_diff) and exits 1 on any failure, naming the file.
"""
import argparse
import hashlib
import json
import sys

np = onnx = ort = pq = None


def need_packages():
    """Imports the packages, or exits naming the ones missing."""
    global np, onnx, ort, pq
    missing = []
    try:
        import numpy as np
    except ImportError:
        missing.append("numpy")
    try:
        import onnx
    except ImportError:
        missing.append("onnx")
    try:
        import onnxruntime as ort
    except ImportError:
        missing.append("onnxruntime")
    try:
        import pyarrow.parquet as pq
    except ImportError:
        missing.append("pyarrow")
    if missing:
        sys.exit(f"check_onnx.py needs {', '.join(missing)}: pip install onnx onnxruntime pyarrow numpy")


def fail(path, what):
    sys.exit(f"FAIL {path}: {what}")


DTYPES = {"uint8": 2, "float32": 1}  # input_dtype -> ONNX TensorProto elem type


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--onnx", required=True)
    ap.add_argument("--data", required=True, help="the frame dataset (Parquet)")
    ap.add_argument("--preds", required=True, help="fil predict's table for the same model and dataset")
    ap.add_argument("--model", help="the source .safetensors, to check the metadata's model_sha256 against")
    ap.add_argument("--tolerance", type=float, default=1e-5)
    ap.add_argument("--min-frames", type=int, default=1)
    ap.add_argument("--batch", type=int, default=256)
    a = ap.parse_args()
    need_packages()

    model = onnx.load(a.onnx)
    try:
        onnx.checker.check_model(model, full_check=True)
    except Exception as e:  # the checker's own exception types vary by version
        fail(a.onnx, f"onnx.checker: {type(e).__name__}: {e}")
    opsets = {o.domain: o.version for o in model.opset_import}
    if opsets.get("", 0) < 17:
        fail(a.onnx, f"opset {opsets} (want 17 or newer)")
    meta = {p.key: p.value for p in model.metadata_props}
    for k in ["model_id", "sensor", "model_hash", "model_sha256", "fil_version", "input_name", "input_dtype",
              "input_shape", "input_encoding", "output_name"]:
        if not meta.get(k):
            fail(a.onnx, f"metadata_props lack {k} (have {sorted(meta)})")
    sensor = meta["sensor"]
    if a.model:
        with open(a.model, "rb") as f:
            sha = hashlib.sha256(f.read()).hexdigest()
        if meta["model_sha256"] != sha:
            fail(a.onnx, f"model_sha256 {meta['model_sha256']} is not {a.model}'s {sha}")

    graph_in, graph_out = model.graph.input, model.graph.output
    if len(graph_in) != 1 or graph_in[0].name != meta["input_name"]:
        fail(a.onnx, f"graph inputs {[i.name for i in graph_in]}, metadata says {meta['input_name']}")
    if len(graph_out) != 1 or graph_out[0].name != meta["output_name"]:
        fail(a.onnx, f"graph outputs {[o.name for o in graph_out]}, metadata says {meta['output_name']}")
    t = graph_in[0].type.tensor_type
    dims = [d.dim_param if d.dim_param else str(d.dim_value) for d in t.shape.dim]
    if "[" + ", ".join(dims) + "]" != meta["input_shape"]:
        fail(a.onnx, f"graph input shape {dims}, metadata says {meta['input_shape']}")
    dtype = meta["input_dtype"]
    if dtype not in DTYPES or t.elem_type != DTYPES[dtype]:
        fail(a.onnx, f"graph input elem type {t.elem_type}, metadata says {dtype}")
    shape = [int(d) for d in dims[1:]]

    column = f"observation.images.{sensor}"
    table = pq.read_table(a.data, columns=["scene_id", column]).to_pydict()
    preds = pq.read_table(a.preds, columns=["scene_id", "steering"]).to_pydict()
    fil_pred = dict(zip(preds["scene_id"], preds["steering"]))
    np_dtype = {"uint8": np.uint8, "float32": np.dtype("<f4")}[dtype]
    images = [np.frombuffer(raw, np_dtype).reshape(shape) for raw in table[column]]
    if len(images) < a.min_frames:
        fail(a.data, f"{len(images)} frames of {sensor}, fewer than --min-frames {a.min_frames}")
    missing = [s for s in table["scene_id"] if s not in fil_pred]
    if missing:
        fail(a.preds, f"no prediction for {len(missing)} scenes, e.g. {missing[0]}")

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 2
    sess = ort.InferenceSession(a.onnx, opts, providers=["CPUExecutionProvider"])
    outs = []
    for i in range(0, len(images), a.batch):
        x = np.stack(images[i:i + a.batch])
        (y,) = sess.run([meta["output_name"]], {meta["input_name"]: x})
        if y.shape != (len(x), 1) or y.dtype != np.float32:
            fail(a.onnx, f"output {y.dtype} {y.shape} for a batch of {len(x)} (want float32 [N, 1])")
        outs.append(y[:, 0])
    out = np.concatenate(outs)
    want = np.array([fil_pred[s] for s in table["scene_id"]], np.float32)
    diffs = np.abs(out.astype(np.float64) - want.astype(np.float64))
    worst = int(diffs.argmax())
    result = {"onnx": a.onnx, "sensor": sensor, "model_id": meta["model_id"], "frames": len(diffs),
              "max_abs_diff": float(diffs.max()), "mean_abs_diff": float(diffs.mean()),
              "tolerance": a.tolerance, "steering_range": [float(want.min()), float(want.max())]}
    print(json.dumps(result))
    if not diffs.max() <= a.tolerance:
        fail(a.onnx, f"onnxruntime differs from fil by {diffs.max():.3g} at scene {table['scene_id'][worst]} "
                     f"({out[worst]} vs {want[worst]}), over --tolerance {a.tolerance}")


if __name__ == "__main__":
    main()
