"""Held-out success of the greedy policy against env frames: DQN, DQN + staged, EBU, EBU + staged ("neural IQL").

Usage::

    .venv/bin/python benchmarks/neural_evidence.py [--seeds 0,1,2] [--jobs 2] [--frames N]
        [--json results/neural-evidence.json] [--figure docs/figures/neural_success.png]
    .venv/bin/python benchmarks/neural_evidence.py --plot-only benchmarks/results/neural-evidence.json

Every run is one :func:`iql_torch.rl.train_neural` call with :data:`COMMON` settings plus
its variant's (:data:`VARIANTS`) and a seed: goal-conditioned on ``random-32-32-10``, trained
on the training part of ``split_pairs(map, n_eval, seed=0)`` (a pair drawn per episode) and
evaluated, every ``eval_every`` frames, greedily on the ``n_eval`` held-out pairs (success =
reaching the goal within the step cap). The seed changes the network's initialisation, the
env's random streams (pairs drawn, exploration) and the replay sampling; the pairs split
stays the same. Runs go in ``--jobs`` processes at once (wall time per run is measured in
its own process, so it grows when runs share the cores).

Writes the JSON (``settings``, ``variants``, one record per run: ``variant``, ``seed``,
``curve`` [(frames, success, gap)], ``random_success``, ``final_success``, ``wall_s``,
``cpu_s``, ``fps``, ``updates``) and the figure (one panel per variant: every seed thin, the
mean thick, the random policy's success dashed), and prints the table of final success
(mean +- std over seeds).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

from iql_torch.experiments.evidence_bench import (  # noqa: E402  (the settings, runs and reports; tested there)
    COMMON, VARIANTS, figure, print_table, run_one, summary,
)

__all__ = ["COMMON", "VARIANTS", "figure", "main", "print_table", "run_one", "summary"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--variants", help="comma-separated subset of: " + ", ".join(VARIANTS))
    ap.add_argument("--jobs", type=int, default=2, help="runs at once (processes)")
    ap.add_argument("--frames", type=int, help=f"override frames (default {COMMON['frames']})")
    ap.add_argument("--eval-every", type=int, help=f"override eval_every (default {COMMON['eval_every']})")
    ap.add_argument("--json", default=str(ROOT / "results/neural-evidence.json"))
    ap.add_argument("--figure", default=str(ROOT / "docs/figures/neural_success.png"))
    ap.add_argument("--plot-only", metavar="JSON", help="redraw the figure and table from a JSON written before")
    args = ap.parse_args(argv)
    if args.plot_only:
        data = json.loads(Path(args.plot_only).read_text())
        print_table(summary(data["runs"]))
        figure(data["runs"], Path(args.figure))
        return 0
    variants = list(VARIANTS) if not args.variants else [v.strip() for v in args.variants.split(",")]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        raise SystemExit(f"--variants: unknown {bad}; choose from {list(VARIANTS)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    overrides = {k: v for k, v in (("frames", args.frames), ("eval_every", args.eval_every)) if v is not None}
    jobs = [(v, s, overrides) for s in seeds for v in variants]
    sys.path.insert(0, str(HERE))
    from throughput import machine

    info = machine()
    print(f"{len(jobs)} runs, {args.jobs} at a time; load average {info['load_average'][0]:.1f}", flush=True)
    t0 = time.perf_counter()
    records: list[dict] = []
    command = "benchmarks/neural_evidence.py " + " ".join(argv if argv is not None else sys.argv[1:])

    def write(done: bool) -> None:  # after every run, so a cut-short grid keeps what it finished
        order = {(v, s): i for i, (v, s, _) in enumerate(jobs)}
        recs = sorted(records, key=lambda r: order[(r["variant"], r["seed"])])
        out = {"machine": info, "settings": COMMON, "variants": VARIANTS, "seeds": seeds, "overrides": overrides,
               "complete": done, "total_wall_s": time.perf_counter() - t0, "summary": summary(recs), "runs": recs,
               "command": command}
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")

    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as ex:
            for fut in as_completed([ex.submit(run_one, j) for j in jobs]):
                records.append(fut.result())
                write(False)
    else:
        for j in jobs:
            records.append(run_one(j))
            write(False)
    write(True)
    total = time.perf_counter() - t0
    rows = summary(records)
    print_table(rows)
    print(f"total wall {total:.0f} s, CPU {sum(r['cpu_s'] for r in records):.0f} s")
    figure(records, Path(args.figure))
    print(f"wrote {args.json} and {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
