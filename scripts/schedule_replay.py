#!/usr/bin/env python3
"""Replays a pipeline's stage times through list scheduling with K workers, the ready stages taken
in name order or longest chain first (the runner's rule), and prints both makespans and the lower
bound (the work over K). A model, not a measurement: each stage keeps the time it took in the run.

usage: fil run P.toml --dag dot > g.dot
       python3 scripts/schedule_replay.py g.dot RUN.log[,RUN2.log] K
RUN.log: the runner's stderr (its `done NAME in S s` lines); stages without one count 0 s.

packages: none (the standard library)."""
import re, sys, heapq
if any(a in ("-h", "--help") for a in sys.argv[1:]):
    print(__doc__)
    sys.exit(0)
if len(sys.argv) != 4 or not sys.argv[3].isdigit() or int(sys.argv[3]) < 1:
    sys.exit(__doc__)
dot, logs, k = sys.argv[1], sys.argv[2].split(","), int(sys.argv[3])
nodes, edges = [], []
for line in open(dot):
    m = re.match(r'\s*"([^"]+)" -> "([^"]+)";', line)
    if m: edges.append(m.groups()); continue
    m = re.match(r'\s*"([^"]+)";', line)
    if m: nodes.append(m.group(1))
nodes = sorted(set(nodes) | {a for e in edges for a in e})
idx = {n: i for i, n in enumerate(nodes)}
dur = {n: 0.0 for n in nodes}
for lg in logs:
    for line in open(lg):
        m = re.match(r'done\s+(\S+) in ([\d.]+) s', line)
        if m and m.group(1) in dur: dur[m.group(1)] = float(m.group(2))
up = {n: set() for n in nodes}; down = {n: set() for n in nodes}
for a, b in edges: up[b].add(a); down[a].add(b)
height = {}
def h(n):
    if n not in height: height[n] = 1 + max((h(d) for d in down[n]), default=0)
    return height[n]
for n in nodes: h(n)
def sim(key):
    waiting = {n: len(up[n]) for n in nodes}
    ready = sorted([n for n in nodes if waiting[n] == 0], key=key)
    t, run, done = 0.0, [], 0
    while ready or run:
        while ready and len(run) < k:
            n = ready.pop(0); heapq.heappush(run, (t + dur[n], n))
        t, n = heapq.heappop(run)
        for d in down[n]:
            waiting[d] -= 1
            if waiting[d] == 0: ready.append(d)
        ready.sort(key=key)
    return t
print(f"stages {len(nodes)}, work {sum(dur.values())/60:.1f} min over {k} slots "
      f"(lower bound {sum(dur.values())/k/60:.1f} min)")
print(f"name order:          {sim(lambda n: idx[n])/60:.1f} min")
print(f"longest chain first: {sim(lambda n: (-height[n], idx[n]))/60:.1f} min")
