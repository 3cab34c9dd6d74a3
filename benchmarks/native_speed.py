"""Env-steps/s of the native trainer vs the pure-torch TorchLoop, and the paper-scale run time.

Usage: ``python benchmarks/native_speed.py [--quick]``. Prints a table; medians of a few repeats.
The map is a seeded 25x25 grid with ~20 % obstacles, start (2, 2), goal 21 moves away.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time
from collections import deque

import torch

from iql_torch.train import native
from iql_torch.core.grid import build_tables, reward_params
from iql_torch.world import GridProblem
from iql_torch.train import TorchLoop, TrainSettings, train_tabular

H = W = 25
START = (2, 2)
GOAL_MOVES = 21


def bfs_moves(tables, start_cell: int) -> dict:
    """Fewest moves from ``start_cell`` to every reachable cell under the tables' move rule."""
    dist = {start_cell: 0}
    todo = deque([start_cell])
    nxt, legal = tables.next_cell[0].tolist(), tables.legal[0].tolist()
    while todo:
        c = todo.popleft()
        for a, ok in enumerate(legal[c]):
            n = nxt[c][a]
            if ok and n not in dist:
                dist[n] = dist[c] + 1
                todo.append(n)
    return dist


def paper_map(seed: int = 7, density: float = 0.2):
    """A seeded 25x25 grid with ~``density`` obstacles; the goal is the reachable cell
    ``GOAL_MOVES`` moves from START that lies furthest down-right. Returns (obs, tables, goal_xy)."""
    gen = torch.Generator().manual_seed(seed)
    obs = torch.rand(H, W, generator=gen) < density
    obs[START[1] - 1 : START[1] + 2, START[0] - 1 : START[0] + 2] = False
    t = build_tables(obs, 8, False)
    dist = bfs_moves(t, START[1] * W + START[0])
    goal = max((c for c, d in dist.items() if d == GOAL_MOVES), key=lambda c: (c % W + c // W, -c))
    return obs, t, (goal % W, goal // W)


def paper_problem(batch: int, tables, goal) -> GridProblem:
    """``batch`` copies of START -> ``goal`` (x, y) on ``tables`` (octile rewards, 4 * S step cap)."""
    z = lambda v: torch.full((batch,), v, dtype=torch.int64)  # noqa: E731
    f = dict(tables=tables, map_index=z(0), start_cell=z(START[1] * W + START[0]), goal_cell=z(goal[1] * W + goal[0]),
             start_candidates=None, reward=reward_params("octile", batch), max_steps=z(4 * H * W), slip_prob=None,
             map_names=["paper25"], obstacles=~tables.free.view(1, H, W))
    names = {x.name for x in dataclasses.fields(GridProblem)}
    return GridProblem(**{k: v for k, v in f.items() if k in names})


def med(f, n):
    out = [f() for _ in range(n)]
    return statistics.median(x[0] for x in out), out[0][1]


def native_rate(p, algo, threads, repeats, episodes=3000):
    torch.set_num_threads(threads)

    def once():
        r = train_tabular(p, algo, TrainSettings(max_episodes=episodes), seed=0, backend="native")
        return r.wall_time, int(r.metrics["total_steps"].sum())

    t, steps = med(once, repeats)
    return steps / t, t


def torch_rate(p, algo, threads, lock_steps=150):
    torch.set_num_threads(threads)
    tr = TorchLoop(p, algo, TrainSettings(max_episodes=3000), seed=0)
    tr.run(max_steps=10)  # warm up
    s0 = int(tr.tracker.total_steps.sum())
    t0 = time.perf_counter()
    tr.run(max_steps=lock_steps)
    dt = time.perf_counter() - t0
    return (int(tr.tracker.total_steps.sum()) - s0) / dt


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer repeats, no torch comparison at B=1024")
    args = ap.parse_args()
    if not native.available():
        raise SystemExit(f"native trainer unavailable: {native.load_error()!r}")
    obs, tables, goal = paper_map()
    print(f"map 25x25, {int(obs.sum())} obstacles ({obs.float().mean():.0%}), start {START}, goal {goal}, "
          f"{GOAL_MOVES} moves apart; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    reps = 5 if not args.quick else 1
    print(f"{'algo':6} {'B':>5} | {'native 1 thr':>13} {'native 2 thr':>13} | {'torch 1 thr':>12} | {'ratio':>6}")
    for algo in ("cql", "sarsa", "iql"):
        for b in (1, 32, 1024):
            p = paper_problem(b, tables, goal)
            n1, _ = native_rate(p, algo, 1, reps if b < 1024 else 1)
            n2, _ = native_rate(p, algo, 2, reps if b < 1024 else 1)
            tr = torch_rate(p, algo, 1) if not (args.quick and b == 1024) else float("nan")
            print(f"{algo:6} {b:5d} | {n1 / 1e6:9.1f} M/s {n2 / 1e6:9.1f} M/s | {tr / 1e3:8.1f} k/s | {n1 / tr:6.0f}")
    # the paper reproduction: 30 seeds x cql/sarsa/iql
    p = paper_problem(90, tables, goal)
    algos = ["cql"] * 30 + ["sarsa"] * 30 + ["iql"] * 30
    seeds = torch.arange(90) % 30
    for thr in (1, 2):
        torch.set_num_threads(thr)
        times = []
        for _ in range(reps):
            r = train_tabular(p, algos, TrainSettings(max_episodes=3000), seed=seeds, backend="native")
            times.append(r.wall_time)
        steps = int(r.metrics["total_steps"].sum())
        conv = r.metrics["converged"].view(3, 30).sum(1).tolist()
        print(f"paper run (90 envs, max_episodes=3000), {thr} thread(s): {statistics.median(times):.3f} s, "
              f"{steps / 1e6:.2f} M env-steps, converged cql/sarsa/iql = {conv}")


if __name__ == "__main__":
    main()
