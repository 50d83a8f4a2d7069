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

With --robots, the robots ablation (pipelines/ablation-robots.toml) instead: per number of robots, each rule's
fused-label MAE with a 95 % interval (clean, and with one upload broken), the best single teacher's, and the failure
rate of the guides and of the local controllers with Wilson intervals; an SVG chart of both beside OUT.md.

usage: python3 scripts/fusion_ablation.py RUN_DIR [-o OUT.md]
       RUN_DIR: the ablation's output folder (runs/quickstart, or runs/paper for ablation-fusion-paper.toml),
       holding results/table1-<rule>-<style>.parquet and cloud/fused[-<rule>]_s<seed>.quality.json
       python3 scripts/fusion_ablation.py --robots RUN_DIR [-o OUT.md]   (runs/ablation-robots)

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
    robots = "--robots" in args
    if robots:
        args.remove("--robots")
    if len(args) != 1:
        sys.exit(__doc__)
    try:
        import pyarrow.parquet as pq
    except ImportError:
        sys.exit("fusion_ablation.py needs pyarrow: pip install pyarrow")
    run = args[0]
    if robots:
        return robots_ablation(pq, run, out)
    # Every Table 1 file: the rule is in each row's model id, so the paper's own table1-<style>.parquet
    # gives the median's rows of ablation-fusion-paper.toml.
    files = sorted(glob.glob(os.path.join(run, "results", "table1-*.parquet")))
    if not any(re.search(r"table1-[a-z0-9]+-[a-z]+\.parquet$", f) for f in files):
        sys.exit(f"{run}/results holds no table1-<rule>-<style>.parquet: run pipelines/ablation-fusion.toml "
                 "(or ablation-fusion-paper.toml) first")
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
        clusters = "" if q.get("clusters", "style") == "style" else f" --clusters {q['clusters']}"
        say(f"| {slug} (`{q['method']}{clusters}`) | s{chain} | {row['mae']:.4f} | {best['mae']:.4f} ({best['source']}) | "
            f"{row['mae'] / best['mae']:.2f} | {row['mae_by_style'].get('countryside', math.nan):.4f} | "
            f"{best_c['mae_by_style'].get('countryside', math.nan):.4f} ({best_c['source']}) | {q.get('scenes_left_out', 0)} |")
    say("")

    def pairs(rule, sensor, other, style=None, chain=None):
        """(n, fails of rule, fails of other, b, c) over challenges both drove, per kind (one training-seed chain:
        chain)."""
        res = collections.defaultdict(lambda: [0, 0, 0, 0, 0])
        for (r, s, seed), chal in outcome.items():
            if r != rule or s != sensor or (chain is not None and seed != chain):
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
    say("")

    # 4. Each training-seed chain on its own: Table 1's directions and countryside.
    say("### Per training-seed chain\n")
    say("Table 1's directions (cloud against local, McNemar's exact test) and the cloud controllers' countryside "
        "failures, each chain alone.\n")
    say("| rule | chain | directions holding (of 9) | reversed (p < 0.05) | " +
        " | ".join(f"countryside cloud {s}" for s in SENSORS) + " |")
    say("|---|---|---|---|" + "---|" * len(SENSORS))
    for rule in rules:
        for chain in sorted({seed for r, _, seed in outcome if r == rule}, key=int):
            holds = reversed_ = 0
            cells = []
            for sensor in SENSORS:
                res = pairs(rule, sensor, "local", chain=chain)
                for kind in KINDS:
                    n, fc, fl, b, c = res[kind]
                    if n == 0:
                        continue
                    if fc <= fl:
                        holds += 1
                    elif mcnemar_exact(b, c) < 0.05:
                        reversed_ += 1
                cs = pairs(rule, sensor, "local", style="countryside", chain=chain)
                cells.append(pct(sum(v[1] for v in cs.values()), sum(v[0] for v in cs.values())))
            say(f"| {rule} | s{chain} | {holds} | {reversed_} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    if out:
        with open(out, "w") as f:
            f.write(text)
    sys.stdout.write(text)


def wilson(f, n):
    if n == 0:
        return (math.nan, math.nan)
    z, p = 1.96, f / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (c - h, c + h)


def svg_chart(path, panels):
    """panels: [(title, y label, {series: [(x, y, lo, hi)]})] side by side, x on a log2 axis."""
    W, H, L, B, T = 420, 300, 60, 40, 30
    colours = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b"]
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W * len(panels)}" height="{H}" font-family="sans-serif" font-size="11">']
    for pi, (title, ylab, series) in enumerate(panels):
        x0 = pi * W
        pts = [p for v in series.values() for p in v if not math.isnan(p[1])]
        if not pts:
            continue
        xs = sorted({p[0] for p in pts})
        ymax = max(p[3] if not math.isnan(p[3]) else p[1] for p in pts) * 1.1 or 1
        lx = lambda x: x0 + L + (math.log2(x) - math.log2(xs[0])) / max(1e-9, math.log2(xs[-1]) - math.log2(xs[0])) * (W - L - 20)
        ly = lambda y: T + (1 - y / ymax) * (H - T - B)
        out.append(f'<text x="{x0 + W / 2}" y="16" text-anchor="middle" font-size="13">{title}</text>')
        out.append(f'<line x1="{x0 + L}" y1="{H - B}" x2="{x0 + W - 20}" y2="{H - B}" stroke="black"/>')
        out.append(f'<line x1="{x0 + L}" y1="{T}" x2="{x0 + L}" y2="{H - B}" stroke="black"/>')
        for x in xs:
            out.append(f'<text x="{lx(x)}" y="{H - B + 14}" text-anchor="middle">{x}</text>')
        for k in range(5):
            y = ymax * k / 4
            out.append(f'<text x="{x0 + L - 4}" y="{ly(y) + 4}" text-anchor="end">{y:.3g}</text>')
        out.append(f'<text x="{x0 + W / 2}" y="{H - 6}" text-anchor="middle">robots</text>')
        out.append(f'<text x="{x0 + 12}" y="{H / 2}" transform="rotate(-90 {x0 + 12} {H / 2})" text-anchor="middle">{ylab}</text>')
        for si, (name, v) in enumerate(series.items()):
            c = colours[si % len(colours)]
            v = [p for p in v if not math.isnan(p[1])]
            out.append('<polyline fill="none" stroke="%s" stroke-width="1.5" points="%s"/>' % (c, " ".join(f"{lx(x):.1f},{ly(y):.1f}" for x, y, _, _ in v)))
            for x, y, lo, hi in v:
                if not math.isnan(lo):
                    out.append(f'<line x1="{lx(x):.1f}" y1="{ly(lo):.1f}" x2="{lx(x):.1f}" y2="{ly(hi):.1f}" stroke="{c}"/>')
                out.append(f'<circle cx="{lx(x):.1f}" cy="{ly(y):.1f}" r="2.5" fill="{c}"/>')
            out.append(f'<text x="{x0 + L + 8}" y="{T + 12 + 13 * si}" fill="{c}">{name}</text>')
    out.append("</svg>")
    with open(path, "w") as f:
        f.write("\n".join(out) + "\n")


def robots_ablation(pq, run, out):
    truth = pq.read_table(os.path.join(run, "cloud", "truth.parquet"), columns=["scene_id", "action.steering"]).to_pydict()
    y = dict(zip(truth["scene_id"], truth["action.steering"]))
    lines = []
    say = lines.append
    mae_series = collections.defaultdict(list)
    say("### Fused labels against the number of robots\n")
    say("MAE of the fused labels against the withheld truth with a 95 % interval (normal, over the scenes scored), and "
        "the best single teacher's; with one upload broken (rgb's first robot stuck at +1) beside it.\n")
    say("| robots | rule | MAE [95 %] | broken upload | best teacher |")
    say("|---|---|---|---|---|")
    sizes = sorted({int(m.group(1)) for f in glob.glob(os.path.join(run, "cloud", "fused-n*-*.quality.json"))
                    for m in [re.search(r"fused-n(\d+)-", f)] if m})
    if not sizes:
        sys.exit(f"{run}/cloud holds no fused-n<N>-<rule>.quality.json: run pipelines/ablation-robots.toml first")

    def mae_ci(path, skip=()):
        t = pq.read_table(path, columns=["scene_id", "label"]).to_pydict()
        e = [abs(l - y[s]) for s, l in zip(t["scene_id"], t["label"]) if l is not None and s in y and s not in skip]
        n = len(e)
        m = sum(e) / n
        sd = math.sqrt(sum((x - m) ** 2 for x in e) / (n - 1))
        return m, m - 1.96 * sd / math.sqrt(n), m + 1.96 * sd / math.sqrt(n)

    for n in sizes:
        for f in sorted(glob.glob(os.path.join(run, "cloud", f"fused-n{n}-*.quality.json"))):
            m = re.search(rf"fused-n{n}-([a-z0-9]+)\.quality\.json$", f)
            if not m:
                continue
            slug = m.group(1)
            q = json.load(open(f))
            teachers = [r for r in q["sources"] if r["kind"] == "model"]
            best = min(teachers, key=lambda r: r["mae"])
            mid = q["method"]
            row = {r["source"]: r for r in q["sources"]}[mid]
            # calibrated: scored on the scenes it did not label (as its quality row is).
            skip = set()
            if mid.startswith("calibrated"):
                k = row["scenes"]
                skip = None
            m_, lo, hi = mae_ci(f.replace(".quality.json", ".parquet")) if skip is not None else (row["mae"], math.nan, math.nan)
            mae_series[slug].append((n, m_, lo, hi))
            broken = f.replace(".quality.json", "-broken.quality.json")
            btxt = "–"
            if os.path.exists(broken):
                qb = json.load(open(broken))
                rb = {r["source"]: r for r in qb["sources"]}[qb["method"]]
                bm, blo, bhi = mae_ci(broken.replace(".quality.json", ".parquet"))
                btxt = f"{bm:.4f} [{blo:.4f}, {bhi:.4f}]"
                mae_series[slug + " (broken upload)"].append((n, bm, blo, bhi))
            ci = f" [{lo:.4f}, {hi:.4f}]" if not math.isnan(lo) else ""
            say(f"| {n} | {slug} (`{mid}`) | {m_:.4f}{ci} | {btxt} | {best['mae']:.4f} ({best['source']}) |")
        mae_series["best teacher"].append((n, best["mae"], math.nan, math.nan))
    say("")

    # Closed loop: the guides per size and rule, the local controllers of each size.
    fails = collections.defaultdict(lambda: [0, 0])
    for f in sorted(glob.glob(os.path.join(run, "results", "robots-*.parquet"))):
        t = pq.read_table(f, columns=["model_id", "style", "passed"]).to_pydict()
        for mid, st, ok in zip(t["model_id"], t["style"], t["passed"]):
            for key in [(mid, None), (mid, st)]:
                fails[key][0] += 1
                fails[key][1] += not ok
    fail_series = collections.defaultdict(list)
    if fails:
        say("### Closed loop against the number of robots\n")
        say("Failure rate over every challenge of the held-out seeds of every style (countryside beside it), with Wilson "
            "95 % intervals: the guides of each size and rule (the three sensors pooled), and that size's local "
            "controllers (pooled).\n")
        say("| robots | controllers | failures [95 %] | countryside |")
        say("|---|---|---|---|")
        ids = {m for m, _ in fails}
        for n in sizes:
            groups = {}
            per = n // 3
            groups["local"] = [m for m in ids if (mm := re.fullmatch(r"local-([a-z]+)(\d+)_[a-z]+_s0", m)) and int(mm.group(2)) < per]
            for slug in sorted({mm.group(1) for m in ids if (mm := re.fullmatch(rf"cloud-n{n}([a-z0-9]+)_[a-z]+_s0", m))}):
                groups[slug] = [m for m in ids if re.fullmatch(rf"cloud-n{n}{slug}_[a-z]+_s0", m)]
            for g, ms in groups.items():
                if not ms:
                    continue
                N = sum(fails[(m, None)][0] for m in ms)
                F = sum(fails[(m, None)][1] for m in ms)
                Nc = sum(fails[(m, "countryside")][0] for m in ms)
                Fc = sum(fails[(m, "countryside")][1] for m in ms)
                lo, hi = wilson(F, N)
                fail_series[g].append((n, F / N, lo, hi))
                say(f"| {n} | {g} ({len(ms)}) | {pct(F, N)} [{100 * lo:.1f}, {100 * hi:.1f}] | {pct(Fc, Nc)} |")
        say("")
    text = "\n".join(lines) + "\n"
    if out:
        with open(out, "w") as f:
            f.write(text)
        svg_chart(os.path.splitext(out)[0] + ".svg", [
            ("Fused-label MAE", "MAE", dict(mae_series)),
            ("Closed-loop failure rate", "share of challenges failed", dict(fail_series)),
        ])
    sys.stdout.write(text)


if __name__ == "__main__":
    main()
