"""What a very large map costs before and after training: load, set-up, greedy rollout.

Usage::

    python benchmarks/large_map.py [--size 2000] [--density 0.2] [--batch 5] [--json FILE]

Draws ``GridMap.random(size, size, density)`` (connected by construction), writes it as a
Moving AI ``.map`` into a temporary folder, then times, on one thread:

* ``load_map``: parsing the file;
* ``GridProblem.build``: the batch's validation and tables (start (0, 0), goal at the far
  corner; this includes the planner's reachability check of every start);
* ``greedy_paths``: the rollout after training, with a Q-table of zeros (a policy that
  loops at once: the rollout must stop at the first revisit) and with the planner's own
  greedy policy (a path of about ``size`` moves).

Prints one row per step with seconds and microseconds per cell.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch

from iql_torch.learn import greedy_paths
from iql_torch.world import GridMap, GridProblem, distance_to_goal, load_map


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=2000)
    ap.add_argument("--density", type=float, default=0.2)
    ap.add_argument("--batch", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", default=None, help="also write the rows here")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    n = a.size
    grid, t_draw = _timed(lambda: GridMap.random(n, n, a.density, seed=a.seed))
    free = grid.free.nonzero()
    start = (int(free[0, 1]), int(free[0, 0]))
    goal = (int(free[-1, 1]), int(free[-1, 0]))
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"random-{n}.map"
        grid.save(path)
        loaded, t_load = _timed(lambda: load_map(path))
    problem, t_build = _timed(lambda: GridProblem.build(loaded, starts=start, goals=goal, batch_size=a.batch))
    s, na = problem.n_cells, problem.n_actions
    zero = torch.zeros(a.batch, s, na)
    g0, t_zero = _timed(lambda: greedy_paths(zero, problem))
    # the planner's policy as a Q-table: Q(s, a) = -(move cost + distance to the goal of the next cell)
    dist, t_plan = _timed(lambda: distance_to_goal(loaded, goal))
    nxt = problem.tables.next_cell[0]
    cost = torch.where(torch.arange(na) % 2 == 1, 2**0.5, 1.0) if na == 8 else torch.ones(na)
    d_next = dist.flatten().to(torch.float64)[nxt]
    q = -(cost + d_next).nan_to_num(nan=1e18, posinf=1e18).to(torch.float32)
    gp, t_opt = _timed(lambda: greedy_paths(q.expand(a.batch, -1, -1).contiguous(), problem))
    rows = [
        {"step": "GridMap.random", "seconds": t_draw},
        {"step": "load_map", "seconds": t_load},
        {"step": f"GridProblem.build (B={a.batch})", "seconds": t_build},
        {"step": "distance_to_goal (planner, 1 goal)", "seconds": t_plan},
        {"step": f"greedy_paths, Q = 0 (stops after {int(g0.moves.max())} moves)", "seconds": t_zero},
        {"step": f"greedy_paths, planner policy ({int(gp.moves.max())} moves, reached {bool(gp.reached.all())})",
         "seconds": t_opt},
    ]
    print(f"{n}x{n} map, density {a.density}, {s} cells, batch {a.batch}, 1 thread")
    print(f"{'step':58s} {'seconds':>9s} {'us / cell':>10s}")
    for r in rows:
        r["us_per_cell"] = r["seconds"] / s * 1e6
        print(f"{r['step']:58s} {r['seconds']:9.3f} {r['us_per_cell']:10.3f}")
    if a.json:
        Path(a.json).write_text(json.dumps({"size": n, "density": a.density, "cells": s, "rows": rows}, indent=1))
    return rows


if __name__ == "__main__":
    main()
