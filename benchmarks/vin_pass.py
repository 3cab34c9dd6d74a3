"""The cost of one VIN update: forward and backward of ``VINQNet`` over a batch of maps, per shape and map size.

Usage::

    python benchmarks/vin_pass.py [--sizes 8,16] [--batch 256] [--repeats 7] [--json FILE]

What a learner's gradient step pays for the net (EBU's batch of 4 episodes of up to 64 steps
on 8x8 maps is about 256 rows; the target net's forward comes on top): ``plan`` with ``k = 2 x
side`` passes, the read-out and the backward of a sum of the action values. Shapes: ``pad`` (the
default VIN with ``init="shifts"``), ``frame + goal`` (learned kernel) and ``VIN-Bellman``
(``frame + goal``, fixed kernel, discount 0.99). One thread; prints the median milliseconds per
update over the repeats, after one warm-up (run it at two commits to compare them: the same
seeds draw the same maps).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from iql_torch.rl.planners import VINQNet

SHAPES = {"pad": dict(),
          "frame + goal": dict(boundary="frame", terminal="goal"),
          "VIN-Bellman": dict(boundary="frame", terminal="goal", kernel="fixed", discount=0.99)}


def update_ms(net: VINQNet, grid: torch.Tensor, pos: torch.Tensor, repeats: int) -> float:
    """Median milliseconds of ``net(grid, pos).sum().backward()`` over ``repeats`` (after one warm-up)."""
    times = []
    for i in range(repeats + 1):
        net.zero_grad()
        t0 = time.perf_counter()
        net(grid, pos).sum().backward()
        if i:
            times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="8,16")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    print(f"{'size':>5} {'shape':14} {'k':>3} {'ms / update':>12}")
    for size in map(int, a.sizes.split(",")):
        g = torch.Generator().manual_seed(size)
        grid = (torch.rand(a.batch, 3, size, size, generator=g) < 0.2).float()
        grid[:, 1:] = 0.0
        grid[torch.arange(a.batch), 1, torch.randint(0, size, (a.batch,), generator=g),
             torch.randint(0, size, (a.batch,), generator=g)] = 1.0
        pos = torch.randint(0, size, (a.batch, 2), generator=g)
        for name, kw in SHAPES.items():
            torch.manual_seed(0)
            net = VINQNet(8, k=2 * size, init="shifts", **kw)
            ms = update_ms(net, grid, pos, a.repeats)
            rows.append({"size": size, "shape": name, "k": 2 * size, "batch": a.batch, "ms_per_update": ms})
            print(f"{size:>5} {name:14} {2 * size:>3} {ms:>12.1f}", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"batch": a.batch, "repeats": a.repeats, "threads": 1, "shapes": SHAPES, "rows": rows}, f,
                      indent=1)
        print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
