#!/usr/bin/env python3
"""PyTorch CPU reference for `cargo run --release -p fil-kernels --example bench`.

Same PilotNet-shaped network (conv 5x5/2 -> 24, 36, 48; conv 3x3/1 -> 64, 64; FC 100, 50, 10, 1;
ELU; padding 0 when height and width are >= 61, else 2 on 5x5 and 1 on 3x3 layers), same random
3-channel input, same batch, AdamW; prints one JSON line with train_samples_per_s,
infer_samples_per_s and infer1_frames_per_s.

usage: python3 scripts/bench_torch.py [--size 66x200] [--batch 32] [--threads 2] [--seconds 3]
       (--size: the network input; scripts/bench_vs_torch.py passes fil's crop of its image size)

packages: torch (pip install torch); without it the script exits saying so.
"""
import argparse
import json
import sys
import time


def pilotnet_paddings(h, w):
    return (0, 0) if min(h, w) >= 61 else (2, 1)


def build(torch, h, w):
    nn = torch.nn
    p5, p3 = pilotnet_paddings(h, w)
    convs = [(24, 5, 2, p5), (36, 5, 2, p5), (48, 5, 2, p5), (64, 3, 1, p3), (64, 3, 1, p3)]
    layers, c = [], 3
    for o, k, s, p in convs:
        layers += [nn.Conv2d(c, o, k, stride=s, padding=p), nn.ELU()]
        c = o
    feats = nn.Sequential(*layers)
    with torch.no_grad():
        flat = feats(torch.zeros(1, 3, h, w)).numel()
    fcs, fan_in = [], flat
    for i, out in enumerate([100, 50, 10, 1]):
        fcs.append(nn.Linear(fan_in, out))
        if i < 3:
            fcs.append(nn.ELU())
        fan_in = out
    return nn.Sequential(feats, nn.Flatten(), *fcs)


def rate(seconds, step):
    step()
    start, calls = time.perf_counter(), 0
    while calls < 2 or time.perf_counter() - start < seconds:
        step()
        calls += 1
    return calls / (time.perf_counter() - start)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", default="66x200")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=3.0)
    a = ap.parse_args()
    try:
        h, w = (int(v) for v in a.size.split("x"))
    except ValueError:
        sys.exit(f"--size wants HxW, got {a.size}")
    try:
        import torch
    except ImportError:
        sys.exit("bench_torch.py needs torch: pip install torch")
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    net = build(torch, h, w)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
    x = torch.rand(a.batch, 3, h, w) * 2 - 1
    y = torch.rand(a.batch, 1) * 2 - 1

    def train_step():
        opt.zero_grad(set_to_none=True)
        loss = ((net(x) - y) ** 2).mean()
        loss.backward()
        opt.step()

    train = rate(a.seconds, train_step) * a.batch
    x1 = x[:1].clone()
    with torch.no_grad():
        infer = rate(a.seconds, lambda: net(x)) * a.batch
        infer1 = rate(a.seconds, lambda: net(x1))
    print(json.dumps({
        "impl": "torch",
        "torch": torch.__version__,
        "size": f"{h}x{w}",
        "batch": a.batch,
        "threads": a.threads,
        "train_samples_per_s": round(train, 1),
        "infer_samples_per_s": round(infer, 1),
        "infer1_frames_per_s": round(infer1, 1),
    }))


if __name__ == "__main__":
    main()
