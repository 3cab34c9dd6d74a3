"""The planner and tabular learners on the shipped ROS maps at two planning resolutions.

Usage::

    python benchmarks/robot_maps.py [--seeds 5] [--algos iql] [--json FILE]

For each shipped ROS map (``turtlebot3-world``, ``nav2-depot``) and each of its two
planning resolutions: the map inflated by the robot's radius (0.15 m, a robot 0.3 m wide)
at its own 0.05 m, resampled (a coarse cell blocked when any fine cell is) and cropped to
its free cells; the start and goal given in metres.  The exact planner's path and time,
then each algorithm's batch of seeds (one batched run, the default settings of
``iql-torch train``, an episode budget of 60000): greedy paths that reach the goal, that are
optimal, the convergence episode, env steps, the learned path in metres (cell centres, the
ends at the exact points) and the wall time.  Prints a Markdown table (docs/robot-maps.md).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time

import torch

from iql_torch.experiments import ReproduceSettings, finish, prepare
from iql_torch.train import train_tabular
from iql_torch.world import load_shipped, point_cell, robot_map, shortest_path, world_path

#: (map, start (m), goal (m), planning resolutions (m))
CASES = [
    ("turtlebot3-world", (-2.0, -0.5), (1.8, 0.5), (0.1, 0.2)),
    ("nav2-depot", (1.5, 1.5), (28.5, 13.5), (0.25, 0.5)),
]
RADIUS = 0.15
EPISODES = 60000


def _metres(points) -> float:
    return sum(math.dist(a, b) for a, b in zip(points, points[1:]))


def run_case(name, start_xy, goal_xy, resolution, seeds: int, algos) -> dict:
    """One map at one resolution: the planner's row and each algorithm's."""
    loaded, _ = load_shipped(name)
    m = robot_map(loaded, radius=RADIUS, resolution=resolution, crop=True)
    s, g = point_cell(m, start_xy, "start"), point_cell(m, goal_xy, "goal")
    t0 = time.perf_counter()
    opt = shortest_path(m, s, g)
    plan_s = time.perf_counter() - t0
    opt_m = _metres(world_path(m, opt, start_xy=start_xy, goal_xy=goal_xy))
    row = {"map": name, "resolution": resolution, "width": m.width, "height": m.height, "free": m.n_free,
           "planner_m": opt_m, "planner_moves": len(opt) - 1, "planner_s": plan_s, "algos": {}}
    for algo in algos:
        settings = ReproduceSettings(map=m, start=s, goal=g, seeds=seeds, algos=(algo,), ablations=False,
                                     episodes=EPISODES)
        prep = prepare(settings)
        batch = train_tabular(prep.problem, prep.configs, prep.train_settings, seed=prep.seeds, backend="auto")
        rep = finish(prep, batch)
        runs = rep.runs
        lengths = [_metres(world_path(m, r["greedy_path"], start_xy=start_xy, goal_xy=goal_xy))
                   for r in runs if r["greedy_reached"]]
        conv = [r["converged_episode"] for r in runs if r["converged"]]
        row["algos"][algo] = {
            "reached": sum(r["greedy_reached"] for r in runs), "optimal": sum(r["greedy_optimal"] for r in runs),
            "runs": len(runs), "converged": len(conv), "episode_mean": statistics.mean(conv) if conv else None,
            "env_steps_mean": statistics.mean(r["total_steps"] for r in runs),
            "path_m_mean": statistics.mean(lengths) if lengths else None, "wall_s": batch.wall_time,
            "backend": batch.backend,
        }
    return row


def table(rows) -> str:
    out = ["| map | cell | grid (free) | planner path | algo | reach / optimal | converged at episode | "
           "env steps | learned path | training s |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        for algo, a in r["algos"].items():
            ep = "-" if a["episode_mean"] is None else f"{a['episode_mean']:.0f}"
            path = "-" if a["path_m_mean"] is None else f"{a['path_m_mean']:.2f} m"
            out.append(f"| {r['map']} | {r['resolution']:g} m | {r['width']}x{r['height']} ({r['free']}) | "
                       f"{r['planner_m']:.2f} m, {r['planner_moves']} moves, {r['planner_s'] * 1000:.0f} ms | {algo} | "
                       f"{a['reached']}/{a['runs']} / {a['optimal']}/{a['runs']} | {ep} | "
                       f"{a['env_steps_mean'] / 1e6:.2f} M | {path} | {a['wall_s']:.1f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--algos", default="iql", help="comma-separated algorithms")
    ap.add_argument("--maps", default=",".join(c[0] for c in CASES), help="comma-separated shipped ROS maps")
    ap.add_argument("--json", default=None, help="also write the rows as JSON here")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    algos = tuple(a.strip() for a in args.algos.split(","))
    rows = [run_case(n, s, g, res, args.seeds, algos) for n, s, g, ress in CASES if n in args.maps.split(",")
            for res in ress]
    print(table(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
