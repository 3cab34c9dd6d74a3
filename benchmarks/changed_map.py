"""A map that changed after training: warm-started tabular learners against learning from scratch.

Usage::

    python benchmarks/changed_map.py [--seeds 5] [--json FILE]

The shipped ``turtlebot3-world`` map, inflated by a 0.15 m robot radius, at 0.2 m cells,
cropped; start (-2.0, -0.5) m, goal (1.8, 0.5) m.  Each learner first trains on it (one
batched run of ``--seeds`` seeds, ``iql-torch train``'s defaults, the native backend).  Then
a wall is added across the corridors the optimal path takes (:data:`BOX`, grown by the
robot's radius; the optimum grows from 4.57 m to 6.10 m), and on the changed map each
learner trains again, to its stop rule (the same successful path 10 times in
a row): from scratch (its usual initial Q-table), or warm-started from the Q-table it learned
on the old map (the moves into the new obstacles reset to their initial values).  Reported
per algorithm and variant: env steps on the changed map until the stop rule (mean over the
seeds), episodes, and how many seeds' final greedy paths are optimal on the changed map.
Prints a Markdown table (docs/robot-maps.md).
"""

from __future__ import annotations

import argparse
import json
import statistics

import torch

from iql_torch.experiments import ReproduceSettings, finish, prepare
from iql_torch.learn import illegal_slots
from iql_torch.train import BatchRun, NativeRun, train_batch
from iql_torch.world import add_boxes, load_shipped, path_length, point_cell, robot_map, shortest_path

MAP, RADIUS, RESOLUTION = "turtlebot3-world", 0.15, 0.2
START, GOAL = (-2.0, -0.5), (1.8, 0.5)
#: the obstacle added, (xmin, ymin, xmax, ymax) m: a 0.3 x 1.7 m wall between the middle pillar columns,
#: closing the corridors the optimal path takes
BOX = (0.4, -0.85, 0.7, 0.85)
#: (name, algorithm, setting overrides)
VARIANTS = [
    ("cql", "cql", {}),
    ("cql + octile init + planning 5", "cql", {"q_init": "octile", "planning_steps": 5}),
    ("iql", "iql", {}),
    ("iql + octile init + planning 5", "iql", {"q_init": "octile", "planning_steps": 5}),
]


def maps():
    """``(old, new, start, goal, box)``: the planning grid before and after the box."""
    loaded, _ = load_shipped(MAP)
    old = robot_map(loaded, radius=RADIUS, resolution=RESOLUTION, crop=True)
    s, g = point_cell(old, START, "start"), point_cell(old, GOAL, "goal")
    x0, y0, x1, y1 = BOX
    box = (x0 - RADIUS, y0 - RADIUS, x1 + RADIUS, y1 + RADIUS)  # grown by the robot's radius (square corners)
    return old, add_boxes(old, [box]), s, g, box


def _summary(rep, wall: float) -> dict:
    runs = rep.runs
    conv = [r["converged_episode"] for r in runs if r["converged"]]
    return {"env_steps_mean": statistics.mean(r["total_steps"] for r in runs),
            "episode_mean": statistics.mean(conv) if conv else None, "converged": len(conv),
            "optimal": sum(r["greedy_optimal"] for r in runs), "runs": len(runs), "wall_s": wall}


def run_variant(old, new, s, g, algo, over, seeds) -> dict:
    """One learner: trained on ``old``, then on ``new`` from scratch and warm-started."""
    kw = dict(start=s, goal=g, seeds=seeds, algos=(algo,), ablations=False, **over)
    prep_old = prepare(ReproduceSettings(map=old, **kw))
    first = train_batch(prep_old.problem, prep_old.configs, prep_old.train_settings, prep_old.seeds, backend="auto")
    prep = prepare(ReproduceSettings(map=new, **kw))
    scratch = train_batch(prep.problem, prep.configs, prep.train_settings, prep.seeds, backend="auto")
    run = NativeRun(prep.problem, prep.configs, prep.train_settings, prep.seeds)
    q = first.result.q.clone()
    idx, val = illegal_slots(prep.problem, run.q)  # the new map's illegal moves keep their initial values
    q.view(-1)[idx] = val
    run.q.copy_(q)
    res = run.run()
    warm = BatchRun(res, "native", res.wall_time, [(list(range(prep.problem.batch)), res.wall_time)])
    return {"old": _summary(finish(prep_old, first), first.wall_time),
            "scratch": _summary(finish(prep, scratch), scratch.wall_time),
            "warm": _summary(finish(prep, warm), warm.wall_time)}


def table(rows) -> str:
    out = ["| learner | on the old map: env steps | changed map, scratch: env steps (episodes), optimal | "
           "warm start: env steps (episodes), optimal | warm / scratch |", "| --- | --- | --- | --- | --- |"]
    for name, r in rows.items():
        cells = []
        for k in ("scratch", "warm"):
            a = r[k]
            ep = "-" if a["episode_mean"] is None else f"{a['episode_mean']:.0f}"
            cells.append(f"{a['env_steps_mean'] / 1e3:.1f} k ({ep}), {a['optimal']}/{a['runs']}")
        ratio = r["warm"]["env_steps_mean"] / r["scratch"]["env_steps_mean"]
        out.append(f"| {name} | {r['old']['env_steps_mean'] / 1e3:.1f} k | {cells[0]} | {cells[1]} | {ratio:.2f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--json", default=None, help="also write the rows as JSON here")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    old, new, s, g, box = maps()
    po, pn = shortest_path(old, s, g), shortest_path(new, s, g)
    print(f"{MAP} at {RESOLUTION:g} m ({old.width}x{old.height}), box ({', '.join(f'{v:.2f}' for v in box)}) m: "
          f"optimum {path_length(po) * RESOLUTION:.2f} m before, {path_length(pn) * RESOLUTION:.2f} m after")
    rows = {name: run_variant(old, new, s, g, algo, over, args.seeds) for name, algo, over in VARIANTS}
    print(table(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"box": box, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
