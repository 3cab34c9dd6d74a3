"""One VIN-Bellman update, the fixed-kernel passes with their Q channels in every pass against without.

Usage::

    python benchmarks/vin_bellman.py [--sizes 8,16,32] [--batch 256] [--repeats 5] [--json FILE]

An update is what a learner's gradient step pays for the net: the forward of ``VINQNet``
(``boundary="frame"``, ``terminal="goal"``, ``kernel="fixed"``, ``discount=0.99``,
``init="shifts"``; ``k = 2 x side``) over a batch of random maps (20 % obstacles, one goal), the
read-out at each row's cell, the backward of a weighted sum of the action values and an Adam
step. ``materialised``: every pass builds its Q channels as shifted copies of V and takes the
max, autograd's backward through all of them (the implementation before
:mod:`iql_torch.rl.vin_passes`, kept here as the reference); ``kept arg-max``: the library's
:func:`~iql_torch.rl.vin_passes.fixed_passes`. The two alternate, one warm-up each, on one
thread; prints the median milliseconds (wall) over the repeats and the ratio, the ratio of the median
CPU times (this process's; steadier on a shared machine), and checks that the two plans agree bit for bit.
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import time

import torch
import torch.nn.functional as F

from iql_torch.rl.planners import VINQNet, _at, _flatten, _framed

SHAPE = dict(boundary="frame", terminal="goal", kernel="fixed", discount=0.99)


class MaterialisedVIN(VINQNet):
    """VINQNet with the fixed-kernel plan as it was: k + 1 passes of ``q_r + cat(shifted V) * discount`` and a max,
    the action values read from the whole plan's Q."""

    def forward(self, grid, position):
        lead, x, pos = _flatten(grid, position, "MaterialisedVIN")
        q, _ = self.plan(x)
        return self.head(_at(q, pos)).reshape(*lead, -1)

    def plan(self, grid):
        grid = _framed(grid.to(self.q.weight.dtype))
        N, _, H, W = grid.shape
        r = F.pad(self.reward(grid), (1, 1, 1, 1), mode="replicate")
        A = self.head.out_features
        stay = (torch.arange(self.q.out_channels) >= A).view(1, -1, 1, 1) & (grid[:, 1:2] <= 0.5)
        v = self.pad_value.expand(N, H, W)
        q_r = F.conv2d(r, self.q.weight[:, :-1], self.q.bias)
        targets = self._move_targets()
        rest = q_r.new_zeros(N, self.q.out_channels - len(targets), H, W)
        for _ in range(self.k + 1):
            vp = F.pad(v.unsqueeze(1), (1, 1, 1, 1), mode="replicate")
            q = q_r + torch.cat([vp[:, :, i:i + H, j:j + W] for i, j in targets] + [rest], 1) * self.discount
            v = q.masked_fill(stay, float("-inf")).max(1).values
        return q[..., 1:-1, 1:-1], v[..., 1:-1, 1:-1]


def batch(size: int, n: int):
    """``n`` random maps of ``size`` x ``size`` (20 % obstacles, one goal), and a cell of each."""
    g = torch.Generator().manual_seed(size)
    grid = torch.zeros(n, 3, size, size)
    grid[:, 0] = (torch.rand(n, size, size, generator=g) < 0.2).float()
    grid[torch.arange(n), 1, torch.randint(0, size, (n,), generator=g), torch.randint(0, size, (n,), generator=g)] = 1.0
    return grid, torch.randint(0, size, (n, 2), generator=g)


def update(net, opt, grid, pos, w) -> tuple[float, float]:
    """(wall, CPU) seconds of one update: forward, backward of ``(action_value * w).sum()``, an Adam step."""
    t0, c0 = time.perf_counter(), time.process_time()
    opt.zero_grad()
    (net(grid, pos) * w).sum().backward()
    opt.step()
    return time.perf_counter() - t0, time.process_time() - c0


def measure(size: int, n: int, repeats: int) -> dict:
    """The medians (ms) of both implementations at one map size, alternated."""
    grid, pos = batch(size, n)
    torch.manual_seed(0)
    new = VINQNet(8, k=2 * size, init="shifts", **SHAPE)
    old = MaterialisedVIN(8, k=2 * size, init="shifts", **SHAPE)
    old.load_state_dict(copy.deepcopy(new.state_dict()))
    with torch.no_grad():
        same = all(torch.equal(a, b) for a, b in zip(new.plan(grid), old.plan(grid)))
    w = torch.randn(n, 8, generator=torch.Generator().manual_seed(1))
    nets = {"materialised": old, "kept arg-max": new}
    opts = {k: torch.optim.Adam(m.parameters(), lr=1e-3) for k, m in nets.items()}
    times, cpus = {k: [] for k in nets}, {k: [] for k in nets}
    for i in range(repeats + 1):
        for k, m in nets.items():
            s, c = update(m, opts[k], grid, pos, w)
            if i:
                times[k].append(s * 1e3)
                cpus[k].append(c * 1e3)
    ms = {k: statistics.median(v) for k, v in times.items()}
    cpu = {k: statistics.median(v) for k, v in cpus.items()}
    return {"size": size, "k": 2 * size, "batch": n, "plans_equal": same, "materialised_ms": ms["materialised"],
            "kept_argmax_ms": ms["kept arg-max"], "speedup": ms["materialised"] / ms["kept arg-max"],
            "spread_ms": {k: [min(v), max(v)] for k, v in times.items()},
            "cpu_ms": cpu, "cpu_speedup": cpu["materialised"] / cpu["kept arg-max"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="8,16,32")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    print(f"{'maps':>7} {'k':>3} {'materialised ms':>16} {'kept arg-max ms':>16} {'speed-up':>9} {'CPU speed-up':>13} "
          "plans equal")
    for size in map(int, a.sizes.split(",")):
        r = measure(size, a.batch, a.repeats)
        rows.append(r)
        print(f"{size:>3}x{size:<3} {r['k']:>3} {r['materialised_ms']:>16.1f} {r['kept_argmax_ms']:>16.1f} "
              f"{r['speedup']:>8.1f}x {r['cpu_speedup']:>12.1f}x {r['plans_equal']}", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"batch": a.batch, "repeats": a.repeats, "threads": 1, "shape": SHAPE, "optimizer": "Adam",
                       "torch": torch.__version__, "rows": rows}, f, indent=1)
        print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
