#!/usr/bin/env python3
"""Table 1 split by world style: each cloud controller against the local one of its sensor, over the challenges
both drove (paired by training seed, style, world seed, weather, lap and challenge: `local_rgb_s1` with `cloud_rgb_s1`,
the training seeds pooled), in the styles other than EXCLUDED and in EXCLUDED alone, per challenge kind; McNemar's
exact test on the discordant pairs.

A post-hoc cut, for reading the full Table 1 (`fil report`'s per-style diagnostics show where the failures are).

usage: python3 scripts/table1_by_style.py RESULTS_DIR [EXCLUDED]    (default: countryside)
       RESULTS_DIR holds the table1-<style>.parquet files of pipelines/paper-table1.toml (runs/paper/results)

packages: pyarrow (pip install pyarrow).
"""
import collections
import glob
import math
import os
import re
import sys


def mcnemar_exact(b, c):
    n, k = b + c, min(b, c)
    if n == 0:
        return 1.0
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n)


def main():
    if any(a in ("-h", "--help") for a in sys.argv[1:]):
        print(__doc__)
        return
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    try:
        import pyarrow.parquet as pq
    except ImportError:
        sys.exit("table1_by_style.py needs pyarrow: pip install pyarrow")
    results, excluded = sys.argv[1], (sys.argv[2] if len(sys.argv) > 2 else "countryside")
    files = sorted(glob.glob(os.path.join(results, "table1-*.parquet")))
    if not files:
        sys.exit(f"{results}: no table1-*.parquet")
    # (role, sensor) -> challenge key (training seed first) -> row
    by = collections.defaultdict(dict)
    for f in files:
        for r in pq.read_table(f).to_pylist():
            m = re.fullmatch(r"(local|cloud)_([a-z]+?)(?:_s(\d+))?", r["model_id"])
            if not m:
                continue
            key = (m.group(3), r["style"], r["seed"], r["weather"], r["lap"], r["challenge_id"])
            by[(m.group(1), m.group(2))][key] = r
    print("| Sensor | Styles | Challenges | Pairs | Local fails | Cloud fails | b / c | McNemar exact p |")
    print("|---|---|---|---|---|---|---|---|")
    for sensor, name in [("rgb", "RGB"), ("depth", "depth"), ("semantic", "segmentation")]:
        local, cloud = by.get(("local", sensor), {}), by.get(("cloud", sensor), {})
        for inside, label in [(False, f"all but {excluded}"), (True, excluded)]:
            for kind in ["obstacle", "turn", "straight", "all"]:
                keys = [k for k in local if k in cloud and (k[1] == excluded) == inside
                        and (kind == "all" or local[k]["challenge_kind"] == kind)]
                if not keys:
                    continue
                lf = sum(not local[k]["passed"] for k in keys)
                cf = sum(not cloud[k]["passed"] for k in keys)
                b = sum((not cloud[k]["passed"]) and local[k]["passed"] for k in keys)
                c = sum((not local[k]["passed"]) and cloud[k]["passed"] for k in keys)
                n = len(keys)
                print(f"| {name} | {label} | {kind} | {n} | {100 * lf / n:.1f}% ({lf}) | {100 * cf / n:.1f}% ({cf}) "
                      f"| {b} / {c} | {mcnemar_exact(b, c):.2g} |")


if __name__ == "__main__":
    main()
