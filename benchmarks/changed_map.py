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

With ``--nets DIR`` (or ``--net FILE``) it also measures the map-conditioned nets re-planning
with no training at all, on the old and the changed map (``--no-tabular``: that section alone)::

    python benchmarks/changed_map.py --no-tabular --nets DIR [--save-net FILE] [--pairs 64] [--nets-json FILE]
    python benchmarks/changed_map.py --no-tabular --net FILE [--pairs 64] [--nets-json FILE]

Two VIN policies play one greedy episode per start/goal pair (``evaluate_policy``): the
hand-set planner (``VINQ.planner``, exact value iteration) as the reference, and a learned
VIN-Bellman net, trained once by benchmarks/neural_planner.py's ``VIN-Bellman + neural IQL
from 8x8`` curriculum (16 384 frames on random 8x8 maps, then 2048 on 16x16 ones, seed 0)
into ``DIR`` and reused from there by later calls (``--save-net``: also write the net alone,
a small policy file; ``--net``: evaluate such a file, or a ``train-neural`` checkpoint,
instead of training).  Both plan with ``k`` passes, ``k`` at
least the longest optimal path in moves of the pairs; the pairs are the start and goal above
and ``--pairs`` random ones, the same on both maps (iql_torch.experiments.changed_map).
Zero env steps of training on either map.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from iql_torch.experiments.changed_map import replan, retrain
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
#: the learned net: benchmarks/neural_planner.py's curriculum variant, its map size, frames and seed
NET_VARIANT, NET_SIZE, NET_FRAMES, NET_SEED = "VIN-Bellman + neural IQL from 8x8", 16, 2048, 0


def maps():
    """``(old, new, start, goal, box)``: the planning grid before and after the box."""
    loaded, _ = load_shipped(MAP)
    old = robot_map(loaded, radius=RADIUS, resolution=RESOLUTION, crop=True)
    s, g = point_cell(old, START, "start"), point_cell(old, GOAL, "goal")
    x0, y0, x1, y1 = BOX
    box = (x0 - RADIUS, y0 - RADIUS, x1 + RADIUS, y1 + RADIUS)  # grown by the robot's radius (square corners)
    return old, add_boxes(old, [box]), s, g, box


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


def learned_net(root: Path):
    """The curriculum's 16x16 checkpoint under ``root`` (trained there first unless a run left it) and its record."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import neural_planner as npl

    d = npl.run_dir(root, NET_SIZE, NET_VARIANT, NET_FRAMES, NET_SEED)
    if not ((d / "record.json").is_file() and (d / "checkpoint.pt").is_file()):
        print(f"training {NET_VARIANT!r} (seed {NET_SEED}) into {d}", flush=True)
        npl.run_one(NET_SIZE, NET_VARIANT, NET_SEED, out=d, stages=root)
    return d / "checkpoint.pt", json.loads((d / "record.json").read_text())


def run_nets(old, new, s, g, n_pairs: int, root: Path | None = None, net_file: Path | None = None,
             save_net: Path | None = None, vin_k: int | None = None) -> dict:
    """:func:`~iql_torch.experiments.changed_map.replan` with the learned net of ``net_file``, else the
    curriculum's under ``root`` (:func:`learned_net`; ``save_net``: also written alone there)."""
    from iql_torch.experiments import load_policy, save_policy

    ckpt, record = (net_file, None) if net_file is not None else learned_net(root)
    learned = load_policy(ckpt)
    if save_net is not None:
        save_policy(learned, save_net)
    res = replan(old, new, s, g, n_pairs, learned, vin_k)
    return {"k": res["k"], "k_learned": res["k_learned"], "pairs": res["pairs"], "checkpoint": str(ckpt),
            "net_record": None if record is None else {
                x: record[x] for x in ("variant", "seed", "frames", "wall_s", "cpu_s", "final_success", "final_gap",
                                       "settings", "first")},
            "training_env_steps_on_these_maps": 0, "results": res["results"]}


def nets_table(res) -> str:
    out = [f"| net | passes k | map | the case above: reached, gap | {len(res['pairs']) - 1} random pairs: "
           "success, mean gap, optimal | wall |", "| --- | --- | --- | --- | --- | --- |"]
    for key, r in res["results"].items():
        name, label = key.split("/")
        c = r["case"]
        case = f"yes, {100 * c['gap']:.1f} %" if c["reached"] else "no"
        gap = "-" if r["mean_gap"] is None else f"{100 * r['mean_gap']:.1f} %"
        out.append(f"| {name} | {r['k']} | {'changed' if label == 'new' else 'original'} | {case} | "
                   f"{100 * r['success_rate']:.1f} %, {gap}, {r['optimal_rows']}/{r['pairs']} | {r['wall_s']:.2f} s |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--json", default=None, help="also write the rows as JSON here")
    ap.add_argument("--nets", metavar="DIR", default=None,
                    help="also measure the map-conditioned nets with no training (the learned one trained into DIR "
                    "unless DIR holds it)")
    ap.add_argument("--net", metavar="FILE", default=None,
                    help="like --nets, the learned net read from this policy file or checkpoint (no training)")
    ap.add_argument("--save-net", metavar="FILE", default=None, help="with --nets: also write the learned net here")
    ap.add_argument("--vin-k", type=int, default=None,
                    help="the learned net's passes (default: the pairs' longest optimal path in moves, or the "
                    "passes it trained with if more)")
    ap.add_argument("--pairs", type=int, default=64, help="random start/goal pairs for --nets (default 64)")
    ap.add_argument("--nets-json", default=None, help="write the --nets results as JSON here")
    ap.add_argument("--no-tabular", action="store_true", help="skip the tabular learners (with --nets)")
    args = ap.parse_args(argv)
    if args.nets and args.net:
        ap.error("--nets and --net: give one")
    if args.no_tabular and not (args.nets or args.net):
        ap.error("--no-tabular needs --nets DIR or --net FILE")
    if args.save_net and not args.nets:
        ap.error("--save-net needs --nets DIR")
    if args.vin_k is not None and args.vin_k < 1:
        ap.error(f"--vin-k must be >= 1, got {args.vin_k}")
    if args.pairs < 1:
        ap.error(f"--pairs must be >= 1, got {args.pairs}")
    torch.set_num_threads(1)
    old, new, s, g, box = maps()
    po, pn = shortest_path(old, s, g), shortest_path(new, s, g)
    print(f"{MAP} at {RESOLUTION:g} m ({old.width}x{old.height}), box ({', '.join(f'{v:.2f}' for v in box)}) m: "
          f"optimum {path_length(po) * RESOLUTION:.2f} m before, {path_length(pn) * RESOLUTION:.2f} m after")
    if not args.no_tabular:
        rows = {name: retrain(old, new, s, g, algo, over, args.seeds) for name, algo, over in VARIANTS}
        print(table(rows))
        if args.json:
            with open(args.json, "w") as f:
                json.dump({"box": box, "rows": rows}, f, indent=1)
    if args.nets or args.net:
        res = run_nets(old, new, s, g, args.pairs, root=args.nets and Path(args.nets),
                       net_file=args.net and Path(args.net), save_net=args.save_net and Path(args.save_net),
                       vin_k=args.vin_k)
        print(nets_table(res))
        if args.nets_json:
            with open(args.nets_json, "w") as f:
                json.dump({"box": box, **res}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
