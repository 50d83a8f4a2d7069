#!/usr/bin/env python3
"""Load a fil policy file into an equivalent PyTorch module and check it against fil's own outputs.

usage: python3 scripts/torch_policy.py --model M.safetensors --data frames.parquet --preds preds.parquet
                                       [--tolerance 1e-4]

    fil fuse-label --data frames.parquet --models M.safetensors --method mean -o preds.parquet
    python3 scripts/torch_policy.py --model M.safetensors --data frames.parquet --preds preds.parquet

packages, in one environment: torch, safetensors, pyarrow, numpy
    python3 -m venv .venv && .venv/bin/pip install torch safetensors pyarrow numpy

With one model, the fusion table's `pred.<model_id>` column is exactly fil's prediction for each scene.
The script rebuilds the network from the `fil` metadata key (architecture: conv list with kernel, stride,
padding, ELU after each conv; FC sizes with ELU between and tanh at the end; tensors in PyTorch
Conv2d/Linear layout; conv features flattened in C,H,W order), applies the documented preprocessing
(centred crop from the architecture, then rgb: (v - mean_c) / std_c; depth `depth-height`: the height above
the road plane h = mount + d * (cy - (row + 0.5)) / f with f = W / 2 / tan(hfov / 2) and cy = horizon * H of
the full image, encoded tanh(h / 0.5), no return (far plane, non-finite, negative) -1; legacy `depth-inverse`:
2m/(m+d) - 1, no return -1; semantic: one-hot over CARLA tags 0..28), runs it and prints the largest difference. Exit 1 when it exceeds
--tolerance. Never used by the build or the tests.
"""
import argparse
import json
import sys

np = pq = torch = safe_open = None


def need_packages():
    """Imports the packages, or exits naming the ones missing."""
    global np, pq, torch, safe_open
    missing = []
    try:
        import numpy as np
    except ImportError:
        missing.append("numpy")
    try:
        import pyarrow.parquet as pq
    except ImportError:
        missing.append("pyarrow")
    try:
        import torch
    except ImportError:
        missing.append("torch")
    try:
        from safetensors import safe_open
    except ImportError:
        missing.append("safetensors")
    if missing:
        sys.exit(f"torch_policy.py needs {', '.join(missing)}: pip install torch safetensors pyarrow numpy")


def build(arch, tensors):
    layers = []
    cin = arch["in_channels"]
    for i, c in enumerate(arch["conv"]):
        conv = torch.nn.Conv2d(cin, c["out_channels"], c["kernel"], stride=c["stride"], padding=c["padding"])
        conv.weight.data = tensors[f"conv{i}.weight"]
        conv.bias.data = tensors[f"conv{i}.bias"]
        layers += [conv, torch.nn.ELU()]
        cin = c["out_channels"]
    layers.append(torch.nn.Flatten())
    fcs = arch["fc"]
    for i, out in enumerate(fcs):
        w = tensors[f"fc{i}.weight"]
        lin = torch.nn.Linear(w.shape[1], out)
        lin.weight.data = w
        lin.bias.data = tensors[f"fc{i}.bias"]
        layers += [lin, torch.nn.Tanh() if i == len(fcs) - 1 else torch.nn.ELU()]
    return torch.nn.Sequential(*layers).eval()


def encode(raw, meta):
    arch, norm = meta["architecture"], meta["normalisation"]
    h, w, sensor = arch["input_height"], arch["input_width"], arch["sensor"]
    crop = arch["crop"]
    if sensor == "rgb":
        img = np.frombuffer(raw, np.uint8).reshape(h, w, 3).astype(np.float32)
    elif sensor == "depth":
        img = np.frombuffer(raw, "<f4").reshape(h, w, 1)
    else:
        img = np.frombuffer(raw, np.uint8).reshape(h, w, 1)
    img = img[crop["top"]:crop["top"] + crop["height"], crop["left"]:crop["left"] + crop["width"]]
    if sensor == "rgb":
        x = (img - np.array(norm["mean"], np.float32)) / np.array(norm["std"], np.float32)
        return x.transpose(2, 0, 1)
    if sensor == "depth" and norm["encoding"] == "depth-height":
        o = norm["optics"]
        d = img[..., 0]
        f = np.float32(w / 2.0 / np.tan(np.radians(np.float32(o["hfov_deg"])) / 2.0))
        cy = np.float32(o["horizon"]) * np.float32(h)
        rows = np.arange(crop["top"], crop["top"] + crop["height"], dtype=np.float32)
        up = ((cy - (rows + np.float32(0.5))) / f)[:, None]
        far = np.float32(o["far_m"]) * np.float32(1.0 - 1e-6)
        ok = np.isfinite(d) & (d >= 0) & (d < far)
        hgt = np.float32(o["mount_height_m"]) + np.where(ok, d, 0) * up
        x = np.where(ok, np.tanh(hgt * np.float32(1.0 / 0.5)), np.float32(-1.0))
        return x[None].astype(np.float32)
    if sensor == "depth":
        d = img[..., 0]
        m = np.float32(norm["depth_scale_m"])
        ok = np.isfinite(d) & (d >= 0)
        x = np.where(ok, np.float32(2.0) * m / (m + np.where(ok, d, 0)) - np.float32(1.0), np.float32(-1.0))
        return x[None].astype(np.float32)
    ids = img[..., 0].astype(np.int64)
    classes = arch["in_channels"]
    x = np.zeros((classes,) + ids.shape, np.float32)
    for k in range(classes):
        x[k][ids == k] = 1.0
    return x


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--preds", required=True, help="fil fuse-label output with this one model")
    ap.add_argument("--tolerance", type=float, default=1e-4)
    a = ap.parse_args()
    need_packages()
    torch.set_num_threads(2)
    with safe_open(a.model, "pt") as f:
        meta = json.loads(f.metadata()["fil"])
        tensors = {k: f.get_tensor(k).float() for k in f.keys()}
    net = build(meta["architecture"], tensors)
    sensor = meta["architecture"]["sensor"]
    data = pq.read_table(a.data, columns=["scene_id", f"observation.images.{sensor}"]).to_pydict()
    preds = pq.read_table(a.preds).to_pydict()
    col = f"pred.{meta['model_id']}"
    if col not in preds:
        sys.exit(f"{a.preds}: no column {col} (run fil fuse-label with this model)")
    fil_pred = dict(zip(preds["scene_id"], preds[col]))
    x = np.stack([encode(r, meta) for r in data[f"observation.images.{sensor}"]])
    with torch.no_grad():
        out = net(torch.from_numpy(x)).flatten().numpy()
    diffs = np.array([abs(float(o) - fil_pred[s]) for o, s in zip(out, data["scene_id"])])
    result = {"model": a.model, "sensor": sensor, "frames": len(diffs), "max_abs_diff": float(diffs.max()),
              "mean_abs_diff": float(diffs.mean()), "tolerance": a.tolerance}
    print(json.dumps(result))
    if not diffs.max() <= a.tolerance:
        sys.exit(1)


if __name__ == "__main__":
    main()
