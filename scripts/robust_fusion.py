#!/usr/bin/env python3
"""Robust fusion: how far one corrupted upload moves each fusion rule's pseudo-labels.

Runs `fil fuse-label` on a cloud dataset with its withheld truth, clean and then with each upload
corrupted in turn (`--corrupt MODEL_ID:constant|flip|noise`), and prints a Markdown table of the
median's and the mean's MAE against the truth, each as a multiple of the same rule's clean MAE.

usage: scripts/robust_fusion.py FIL RUN_DIR   (RUN_DIR holds cloud/scenes.parquet, cloud/truth.parquet
       and uploads/upload_{rgb,semantic,depth}.safetensors, e.g. runs/quickstart or runs/paper)
"""
import json
import os
import subprocess
import sys
import tempfile

KINDS = ["constant", "flip", "noise"]
RULES = ["median", "mean"]


def fuse(fil, run, models, corrupt, out_dir):
    out = os.path.join(out_dir, "fused.parquet")
    cmd = [fil, "fuse-label", "--data", f"{run}/cloud/scenes.parquet", "--models", *models,
           "--truth", f"{run}/cloud/truth.parquet", "--seed", "0", "-o", out]
    for c in corrupt:
        cmd += ["--corrupt", c]
    subprocess.run(cmd, check=True, capture_output=True)
    with open(os.path.join(out_dir, "fused.quality.json")) as f:
        q = json.load(f)
    return {s["source"]: s["mae"] for s in q["sources"]}, q["scenes_scored"]


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    fil, run = sys.argv[1], sys.argv[2]
    sensors = ["rgb", "semantic", "depth"]
    models = [f"{run}/uploads/upload_{s}.safetensors" for s in sensors]
    with tempfile.TemporaryDirectory() as tmp:
        clean, scenes = fuse(fil, run, models, [], tmp)
        ids = [k for k in clean if k.startswith("local_")]
        print(f"{scenes} scenes of {run}; MAE of the pseudo-labels against the withheld truth "
              f"(× the rule's clean MAE)\n")
        print("| corrupted upload | median | mean |")
        print("|---|---|---|")
        print(f"| none | {clean['median']:.4f} (1.00×) | {clean['mean']:.4f} (1.00×) |")
        worst = {r: 1.0 for r in RULES}
        for mid in ids:
            for kind in KINDS:
                got, _ = fuse(fil, run, models, [f"{mid}:{kind}"], tmp)
                cells = []
                for r in RULES:
                    ratio = got[r] / clean[r]
                    worst[r] = max(worst[r], ratio)
                    cells.append(f"{got[r]:.4f} ({ratio:.2f}×)")
                print(f"| {mid} {kind} | {cells[0]} | {cells[1]} |")
        print(f"\nworst: median {worst['median']:.2f}× clean, mean {worst['mean']:.2f}× clean")


if __name__ == "__main__":
    main()
