#!/usr/bin/env python3
"""The fusion ablation's tables (pipelines/ablation-fusion.toml): for each fusion rule, its fused labels' MAE
against the withheld truth beside the best single teacher's (per training-seed chain, and in countryside), Table 1
(each cloud controller's failure rate per challenge kind against the local controller of its sensor), the
countryside failure rates, and the paired tests of each rule's cloud controllers against the local ones and
against the median's. Pairs: the same training seed, style, world seed, lap and challenge (`local_rgb_s1` with
`cloud-crh_rgb_s1`, and with the median's `cloud_rgb_s1`), the training seeds pooled; McNemar's exact test on the
discordant pairs.

A direction of Table 1 (sensor x challenge kind) holds where the cloud controllers fail no more often than the
local ones; it is reversed where they fail more often with p < 0.05.

usage: python3 scripts/fusion_ablation.py RUN_DIR [-o OUT.md]
       RUN_DIR: the ablation's output folder (runs/quickstart), holding results/table1-<rule>-<style>.parquet
       and cloud/fused[-<rule>]_s<seed>.quality.json

packages: pyarrow (pip install pyarrow).
"""
import collections
import glob
import json
import math
import os
import re
import sys

KINDS = ["obstacle", "turn", "straight"]
SENSORS = ["rgb", "depth", "semantic"]


def mcnemar_exact(b, c):
    n, k = b + c, min(b, c)
    if n == 0:
        return 1.0
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n)


def pct(f, n):
    return f"{100 * f / n:.1f} % ({f}/{n})" if n else "–"


def rule_of(model_id):
    """(rule, sensor, seed) of a controller: local_rgb_s0 -> (local, ...), cloud_rgb_s0 -> (median, ...),
    cloud-crh_rgb_s0 -> (crh, ...)."""
    m = re.fullmatch(r"(local|cloud)(?:-([a-z0-9]+))?_([a-z]+)_s(\d+)", model_id)
    if not m:
        return None
    kind, slug, sensor, seed = m.groups()
    if kind == "local":
        return "local", sensor, seed
    return (slug or "median"), sensor, seed


def main():
    args = sys.argv[1:]
    if any(a in ("-h", "--help") for a in args):
        print(__doc__)
        return
    out = None
    if "-o" in args:
        i = args.index("-o")
        if i + 1 >= len(args):
            sys.exit("-o needs a file name\n" + __doc__)
        out = args[i + 1]
        del args[i : i + 2]
    if len(args) != 1:
        sys.exit(__doc__)
    try:
        import pyarrow.parquet as pq
    except ImportError:
        sys.exit("fusion_ablation.py needs pyarrow: pip install pyarrow")
    run = args[0]
    files = sorted(glob.glob(os.path.join(run, "results", "table1-*-*.parquet")))
    if not files:
        sys.exit(f"{run}/results holds no table1-<rule>-<style>.parquet: run pipelines/ablation-fusion.toml first")
    # outcome[(rule, sensor, seed)][(style, world, lap, challenge)] = (kind, passed)
    outcome = collections.defaultdict(dict)
    for f in files:
        t = pq.read_table(f, columns=["model_id", "style", "seed", "lap", "challenge_id", "challenge_kind", "passed"])
        d = t.to_pydict()
        for mid, st, w, lap, cid, kind, ok in zip(*(d[c] for c in t.column_names)):
            r = rule_of(mid)
            if r:
                outcome[r][(st, w, lap, cid)] = (kind, ok)
    rules = sorted({r for r, _, _ in outcome if r != "local"}, key=lambda r: (r != "median", r == "oracle", r))
    lines = []
    say = lines.append

    # 1. Fused-label MAE against the best single teacher.
    say("### Fused labels against the withheld truth\n")
    say("MAE of each rule's labels and its multiple of the best single teacher's, per training-seed chain (calibrated: "
        "on the scenes it did not label); in countryside beside it.\n")
    say("| rule | chain | MAE | best teacher | × best | countryside MAE | best teacher there | scenes left out |")
    say("|---|---|---|---|---|---|---|---|")
    for f in sorted(glob.glob(os.path.join(run, "cloud", "fused*_s*.quality.json"))):
        m = re.search(r"fused(?:-([a-z0-9]+))?_s(\d+)\.quality\.json$", f)
        if not m:
            continue
        slug, chain = m.group(1) or "median", m.group(2)
        if slug not in rules:
            continue
        q = json.load(open(f))
        src = {r["source"]: r for r in q["sources"]}
        teachers = [r for r in q["sources"] if r["kind"] == "model"]
        best = min(teachers, key=lambda r: r["mae"])
        best_c = min(teachers, key=lambda r: r["mae_by_style"].get("countryside", math.inf))
        row = src.get(q["method"])
        if row is None:
            continue
        say(f"| {slug} (`{q['method']}`) | s{chain} | {row['mae']:.4f} | {best['mae']:.4f} ({best['source']}) | "
            f"{row['mae'] / best['mae']:.2f} | {row['mae_by_style'].get('countryside', math.nan):.4f} | "
            f"{best_c['mae_by_style'].get('countryside', math.nan):.4f} ({best_c['source']}) | {q.get('scenes_left_out', 0)} |")
    say("")

    def pairs(rule, sensor, other, style=None):
        """(n, fails of rule, fails of other, b, c) over challenges both drove, per kind."""
        res = collections.defaultdict(lambda: [0, 0, 0, 0, 0])
        for (r, s, seed), chal in outcome.items():
            if r != rule or s != sensor:
                continue
            o = outcome.get((other, sensor, seed), {})
            for key, (kind, ok) in chal.items():
                if key not in o or (style and key[0] != style):
                    continue
                ok2 = o[key][1]
                e = res[kind]
                e[0] += 1
                e[1] += not ok
                e[2] += not ok2
                e[3] += (not ok) and ok2
                e[4] += ok and (not ok2)
        return res

    # 2. Table 1 per rule, with the paired tests.
    say("### Table 1 per rule (held-out seeds of every style, clear weather, training seeds pooled)\n")
    say("Failure rate of each rule's cloud controllers and the local ones on the same challenges; p: McNemar's exact "
        "test against the local controllers, and against the median's cloud controllers.\n")
    say("| rule | sensor | kind | local | cloud | p vs local | median's cloud | p vs median |")
    say("|---|---|---|---|---|---|---|---|")
    summary = {}
    for rule in rules:
        holds = reversed_ = 0
        for sensor in SENSORS:
            vs_local = pairs(rule, sensor, "local")
            vs_med = pairs(rule, sensor, "median")
            for kind in KINDS:
                n, fc, fl, b, c = vs_local[kind]
                if n == 0:
                    continue
                p = mcnemar_exact(b, c)
                if fc <= fl:
                    holds += 1
                elif p < 0.05:
                    reversed_ += 1
                nm, fc2, fmed, b2, c2 = vs_med[kind]
                pm = mcnemar_exact(b2, c2) if rule != "median" else None
                say(f"| {rule} | {sensor} | {kind} | {pct(fl, n)} | {pct(fc, n)} | {p:.3g} | "
                    f"{pct(fmed, nm) if rule != 'median' else '–'} | {'–' if pm is None else f'{pm:.3g}'} |")
        summary[rule] = (holds, reversed_)
    say("")
    say("| rule | directions holding (of 9) | reversed (p < 0.05) |")
    say("|---|---|---|")
    for rule in rules:
        say(f"| {rule} | {summary[rule][0]} | {summary[rule][1]} |")
    say("")

    # 3. Countryside.
    say("### Countryside (no robot's style): failure rate over all its challenges\n")
    say("| rule | " + " | ".join(f"cloud {s}" for s in SENSORS) + " | " + " | ".join(f"local {s}" for s in SENSORS) + " |")
    say("|---|" + "---|" * (2 * len(SENSORS)))
    for rule in rules:
        cells, local = [], []
        for sensor in SENSORS:
            res = pairs(rule, sensor, "local", style="countryside")
            n = sum(v[0] for v in res.values())
            cells.append(pct(sum(v[1] for v in res.values()), n))
            local.append(pct(sum(v[2] for v in res.values()), n))
        say(f"| {rule} | " + " | ".join(cells) + " | " + " | ".join(local) + " |")
    text = "\n".join(lines) + "\n"
    if out:
        with open(out, "w") as f:
            f.write(text)
    sys.stdout.write(text)


if __name__ == "__main__":
    main()
