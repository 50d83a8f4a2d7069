#!/usr/bin/env python3
"""Side-by-side training/inference throughput: `fil bench train` against PyTorch CPU (scripts/bench_torch.py)
on the same PilotNet-style network, network input (fil's crop of --size), batch and thread count, interleaved
run by run on the same machine; prints the medians and the fil/torch ratios as JSON.

    python3 scripts/bench_vs_torch.py --fil target/debug/fil --python /path/to/venv/bin/python --size 66x200

packages: torch, in the Python given by --python (pip install torch; never a build or test dependency);
this script itself needs only the standard library. When fil or the torch side fails, it prints the command
and its own error and exits with its status.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys

KEYS = ["train_samples_per_s", "infer_samples_per_s", "infer1_frames_per_s"]


def run_json(cmd):
    """Runs cmd and parses its last stdout line; when it fails, prints the command and its stderr and exits."""
    try:
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    except FileNotFoundError:
        sys.exit(f"bench_vs_torch.py: cannot run {cmd[0]} (for fil: cargo build -p fil-cli, or --fil PATH)")
    except subprocess.CalledProcessError as e:
        sys.stderr.write(f"bench_vs_torch.py: `{' '.join(cmd)}` failed (exit {e.returncode}):\n{e.stderr}")
        sys.exit(e.returncode or 1)
    return json.loads(out.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fil", default="target/debug/fil")
    ap.add_argument("--python", default=sys.executable, help="a Python that can import torch")
    ap.add_argument("--size", default="66x200")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args()
    here = os.path.dirname(os.path.abspath(__file__))
    fil_runs, torch_runs = [], []
    for _ in range(a.runs):
        fil_runs.append(run_json([a.fil, "bench", "train", "--size", a.size, "--batch", str(a.batch),
                                  "--threads", str(a.threads), "--seconds", str(a.seconds), "--repeat", "1", "--json"]))
        # PyTorch gets the input fil's network sees: the raw size after fil's centre crop
        # (66x200 -> 61x197, 32x64 -> 25x57), so both run the same convolutions.
        net = f"{int(fil_runs[-1]['network_input_height'])}x{int(fil_runs[-1]['network_input_width'])}"
        torch_runs.append(run_json([a.python, os.path.join(here, "bench_torch.py"), "--size", net, "--batch",
                                    str(a.batch), "--threads", str(a.threads), "--seconds", str(a.seconds)]))
    med = lambda runs, k: statistics.median(r[k] for r in runs)
    result = {"size": a.size, "network_input": net, "batch": a.batch, "threads": a.threads, "runs": a.runs,
              "fil": {k: med(fil_runs, k) for k in KEYS}, "torch": {k: med(torch_runs, k) for k in KEYS}}
    result["ratio_fil_over_torch"] = {k: result["fil"][k] / result["torch"][k] for k in KEYS}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
