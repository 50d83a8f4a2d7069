#!/usr/bin/env python3
"""Robust fusion: how far one corrupted upload moves each fusion rule's pseudo-labels.

Runs `fil fuse-label` on a cloud dataset with its withheld truth, clean and then with each upload
corrupted in turn (`--corrupt MODEL_ID:constant|flip|noise`), and prints a Markdown table of the
median's and the mean's MAE against the truth, each as a multiple of the same rule's clean MAE.

It also checks the median's guarantee scene by scene: with one of three uploads adversarial, the median
lies between the two honest predictions, so its error is at most the worse honest upload's error on
that scene, whatever the adversary sends. The column "within honest" counts the scenes where that
holds (it must be all of them), and "worse honest" is the MAE of that bound.

usage: python3 scripts/robust_fusion.py FIL RUN_DIR [TRAIN_SEED]
       FIL: the fil binary (target/debug/fil); RUN_DIR holds cloud/scenes.parquet, cloud/truth.parquet and
       uploads/upload_{rgb,semantic,depth}_s<TRAIN_SEED>.safetensors, e.g. runs/quickstart (after
       `fil run pipelines/quickstart.toml`) or runs/paper; TRAIN_SEED, default 0, picks one training seed's uploads.

packages: pyarrow (pip install pyarrow). When fil fails, the script prints the command and fil's own
error and exits with fil's status.
"""
import json
import os
import subprocess
import sys
import tempfile

KINDS = ["constant", "flip", "noise"]
RULES = ["median", "mean"]


def parquet():
    """pyarrow.parquet, or an exit naming the package to install."""
    try:
        import pyarrow.parquet as pq
    except ImportError:
        sys.exit("robust_fusion.py needs pyarrow: pip install pyarrow")
    return pq


def run_fil(cmd):
    """Runs fil; when it fails, prints the command and fil's own stderr and exits with its status."""
    try:
        subprocess.run(cmd, check=True, capture_output=True, text=True)
    except FileNotFoundError:
        sys.exit(f"robust_fusion.py: no fil binary at {cmd[0]} (cargo build -p fil-cli)")
    except subprocess.CalledProcessError as e:
        sys.stderr.write(f"robust_fusion.py: `{' '.join(cmd)}` failed (exit {e.returncode}):\n{e.stderr}")
        sys.exit(e.returncode or 1)


def fuse(fil, run, models, corrupt, out_dir):
    out = os.path.join(out_dir, "fused.parquet")
    cmd = [fil, "fuse-label", "--data", f"{run}/cloud/scenes.parquet", "--models", *models,
           "--truth", f"{run}/cloud/truth.parquet", "--seed", "0", "-o", out]
    for c in corrupt:
        cmd += ["--corrupt", c]
    run_fil(cmd)
    with open(os.path.join(out_dir, "fused.quality.json")) as f:
        q = json.load(f)
    return {s["source"]: s["mae"] for s in q["sources"]}, q["scenes_scored"], parquet().read_table(out).to_pylist()


def honest_bound(rows, truth, corrupted):
    """(scenes where the median's error is at most the worse honest upload's, scenes, MAE of that bound)."""
    within, n, bound = 0, 0, 0.0
    for r in rows:
        y = truth.get(r["scene_id"])
        honest = [v for k, v in r.items() if k.startswith("pred.") and k != f"pred.{corrupted}"]
        if y is None or r["label"] is None or len(honest) != 2 or None in honest:
            continue
        worst = max(abs(h - y) for h in honest)
        within += abs(r["label"] - y) <= worst + 1e-6
        n += 1
        bound += worst
    return within, n, bound / max(n, 1)


def main():
    if any(a in ("-h", "--help") for a in sys.argv[1:]):
        print(__doc__)
        return
    if len(sys.argv) not in (3, 4):
        sys.exit(__doc__)
    fil, run = sys.argv[1], sys.argv[2]
    ts = sys.argv[3] if len(sys.argv) == 4 else "0"
    sensors = ["rgb", "semantic", "depth"]
    models = [f"{run}/uploads/upload_{s}_s{ts}.safetensors" for s in sensors]
    with tempfile.TemporaryDirectory() as tmp:
        # fil first: it names a missing or bad input better than a Python traceback would.
        clean, scenes, _ = fuse(fil, run, models, [], tmp)
        truth = {r["scene_id"]: r["action.steering"]
                 for r in parquet().read_table(f"{run}/cloud/truth.parquet",
                                               columns=["scene_id", "action.steering"]).to_pylist()}
        ids = [k for k in clean if k.startswith("local_")]
        print(f"{scenes} scenes of {run}; MAE of the pseudo-labels against the withheld truth "
              f"(× the rule's clean MAE)\n")
        print("| corrupted upload | median | mean | median within honest | worse honest |")
        print("|---|---|---|---|---|")
        print(f"| none | {clean['median']:.4f} (1.00×) | {clean['mean']:.4f} (1.00×) | – | – |")
        worst = {r: 1.0 for r in RULES}
        held = True
        for mid in ids:
            for kind in KINDS:
                got, _, rows = fuse(fil, run, models, [f"{mid}:{kind}"], tmp)
                cells = []
                for r in RULES:
                    ratio = got[r] / clean[r]
                    worst[r] = max(worst[r], ratio)
                    cells.append(f"{got[r]:.4f} ({ratio:.2f}×)")
                within, n, bound = honest_bound(rows, truth, mid)
                held &= within == n
                print(f"| {mid} {kind} | {cells[0]} | {cells[1]} | {within}/{n} | {bound:.4f} |")
        print(f"\nworst: median {worst['median']:.2f}× clean, mean {worst['mean']:.2f}× clean; "
              f"median within the honest uploads on every scene: {'yes' if held else 'NO'}")
        if not held:
            sys.exit(1)


if __name__ == "__main__":
    main()
