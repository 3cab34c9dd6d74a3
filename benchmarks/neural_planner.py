"""Map-conditioned planners on freshly drawn random maps: held-out success and optimality gap.

Usage::

    .venv/bin/python benchmarks/neural_planner.py [--quick] [--sizes 8,16] [--seeds 0,1,2]
        [--variants "VIN + DQN,VIN + neural IQL"] [--frames N] [--json results/neural-planner.json]
        [--out DIR]

Every run is one :func:`iql_torch.rl.train_neural` call on a pool ``random:NxN:0.2`` (every
env draws a fresh map, start and goal at each reset) with :data:`COMMON` settings, the size's
(:data:`SIZES`) and its variant's (:data:`VARIANTS`), then a greedy evaluation on ``n_eval``
held-out draws (streams no training env uses): success = reaching the goal within the step
cap, gap = mean ``length / optimum - 1`` over the successes (the exact planner's optimum).
The random policy's success on the same draws is printed beside it. Runs go one after the
other in this process (``torch.set_num_threads(1)``); wall time is this process's, frames
are env steps.

A curriculum variant (``"VIN + neural IQL from 8x8"``) starts from the net of an 8x8
``"VIN + neural IQL"`` run of 32768 frames and the same seed (``RunIO.init_from``;
the VIN with the size's ``vin_k``, learning rate 2e-4 and epsilon from 0.5 here): its
frames, wall time and updates count both stages, its curve's first point is the 8x8 net on
this size's held-out maps before any training here, and its record's ``first`` names the
first stage. ``--frames`` sets the second stage's frames only.

``--quick``: 8x8 only, seed 0, a quarter of the frames (a smoke test of the command, a few minutes).

Writes the JSON (``settings``, ``sizes``, ``variants``, one record per run: ``size``,
``variant``, ``seed``, ``curve`` [(frames, success, gap)], ``final_success``, ``final_gap``,
``random_success``, ``frames``, ``wall_s``, ``cpu_s``, ``updates``, ``first``) after every run and prints the
table (mean +- std over seeds).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))  # this checkout's iql_torch, whatever is installed

from iql_torch.experiments.planner_bench import (  # noqa: E402  (the settings, runs and reports; tested there)
    COMMON, NAMED_ONLY, SIZES, VARIANTS, grid, load_records, plot_curves, print_table, run_dir, run_one, stage_frames,
    summary,
)

__all__ = ["COMMON", "NAMED_ONLY", "SIZES", "VARIANTS", "grid", "load_records", "main", "plot_curves", "print_table",
           "run_dir", "run_one", "stage_frames", "summary"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="8x8, seed 0, a quarter of the frames")
    ap.add_argument("--sizes", default="8,16", help=f"comma-separated map sides from {list(SIZES)}")
    ap.add_argument("--seeds", help="comma-separated seeds for every size (default: each size's, see SIZES)")
    ap.add_argument("--variants", help="comma-separated subset of: " + ", ".join(VARIANTS))
    ap.add_argument("--frames", type=int, help="override every size's frames")
    ap.add_argument("--json", help="default results/neural-planner[-quick].json")
    ap.add_argument("--out", help="keep each run's train-neural directory (results.json, checkpoint.pt: the net, "
                    "for `iql-torch evaluate`, record.json) under DIR/SIZExSIZE-VARIANT-FRAMESf-seedS, a curriculum's "
                    "first stages too (reused by a later call with the same DIR; without --out they go to a "
                    "temporary folder, removed at the end)")
    ap.add_argument("--figure", help="also plot held-out success against frames (PNG) from this run's records")
    ap.add_argument("--plot", metavar="JSON,JSON", help="no training: plot --figure from these result files "
                    "(this script's JSON, or a run's record.json under --out)")
    args = ap.parse_args(argv)
    if args.plot:
        if not args.figure:
            raise SystemExit("--plot needs --figure PATH")
        records = load_records(args.plot.split(","))
        plot_curves(records, Path(args.figure))
        print(f"wrote {args.figure} ({len(records)} runs)")
        return 0
    sizes = [8] if args.quick else [int(s) for s in args.sizes.split(",")]
    given = None if args.seeds is None else [int(s) for s in args.seeds.split(",")]
    seeds = {size: [0] if args.quick else (given or list(SIZES[size]["seeds"])) for size in sizes}
    bad = [s for s in sizes if s not in SIZES]
    if bad:
        raise SystemExit(f"--sizes: no settings for {bad}; choose from {list(SIZES)}")
    variants = list(VARIANTS) if not args.variants else [v.strip() for v in args.variants.split(",")]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        raise SystemExit(f"--variants: unknown {bad}; choose from {list(VARIANTS)}")
    scale = 0.25 if args.quick else 1.0
    path = Path(args.json or ROOT / f"results/neural-planner{'-quick' if args.quick else ''}.json")
    command = "benchmarks/neural_planner.py " + " ".join(argv if argv is not None else sys.argv[1:])
    jobs = grid(sizes, seeds, variants if args.variants else None)
    print(f"{len(jobs)} runs, one at a time", flush=True)
    t0, records = time.perf_counter(), []

    def write(done: bool) -> None:  # after every run, so a cut-short grid keeps what it finished
        out = {"command": command, "complete": done, "settings": COMMON, "sizes": {s: SIZES[s] for s in sizes},
               "variants": VARIANTS, "seeds": seeds, "frames_scale": scale,
               "frames_override": args.frames, "total_wall_s": time.perf_counter() - t0,
               "summary": summary(records), "runs": records}
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(out, indent=1) + "\n")

    firsts = {}  # the first stages of the curriculum variants, run once per seed (run_one)
    with tempfile.TemporaryDirectory(prefix="neural-planner-") as tmp:  # first stages, unless --out keeps them
        stages = Path(args.out) if args.out is not None else Path(tmp)
        for size, v, s in jobs:
            out = None if args.out is None else run_dir(Path(args.out), size, v, stage_frames(size, v, scale,
                                                                                          args.frames), s)
            key = (size, v, stage_frames(size, v, scale, args.frames), s)
            if key in firsts:  # it ran already, as an earlier run's first stage
                records.append(firsts[key][0])
            else:
                records.append(run_one(size, v, s, scale, args.frames, firsts, out=out, stages=stages))
            write(False)
    write(True)
    print_table(summary(records))
    if args.figure:
        plot_curves(records, Path(args.figure))
    print(f"total wall {time.perf_counter() - t0:.0f} s; wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
