"""``evaluate_policy`` on every scenario row of a map, this checkout against an older one, side by side.

Usage::

    git worktree add /tmp/old COMMIT     # or: mkdir /tmp/old && git archive COMMIT iql_torch | tar -x -C /tmp/old
    python benchmarks/evaluate_speed.py --policy NET.pt --old /tmp/old [--new DIR] [--map maze-32-32-2]
        [--vin-k 64] [--repeats 3] [--json FILE]

Each measurement is a fresh process (``PYTHONPATH`` the older checkout or this one, one
thread) that loads the policy (a ``save_policy`` file or a ``train-neural`` checkpoint), plays
every row of the map's scenario file (``scenario_pool``) and reports the evaluation's own CPU
and wall time (imports and loading excluded); the two alternate. Prints the medians, the
ratio, and whether the two gave the same rows (every field but the times).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

DRIVER = """
import json, sys, time
import torch
torch.set_num_threads(1)
from iql_torch.experiments.evaluate import evaluate_policy, load_policy, scenario_pool
policy, spec, k = sys.argv[1], sys.argv[2], int(sys.argv[3])
net = load_policy(policy)
if k and hasattr(net, "with_k"):
    net.with_k(k)
pool = scenario_pool(spec)
c0, w0 = time.process_time(), time.perf_counter()
res = evaluate_policy(net, pool, seed=0)
cpu, wall = time.process_time() - c0, time.perf_counter() - w0
print(json.dumps({"cpu_s": cpu, "wall_s": wall, "rows": res["rows"], "overall": res["overall"]}))
"""


def run_once(path: Path, policy: str, spec: str, k: int) -> dict:
    """One evaluation in a fresh process with ``path`` first on ``PYTHONPATH``."""
    env = dict(os.environ, PYTHONPATH=str(path), OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", DRIVER, policy, spec, str(k)], capture_output=True, text=True,
                         env=env, cwd=str(path), timeout=3600)
    if out.returncode:
        raise SystemExit(f"evaluation under {path} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True)
    ap.add_argument("--old", required=True, help="a checkout of the older code (its iql_torch/ inside)")
    ap.add_argument("--new", default=str(ROOT), help="the newer checkout (default: this one)")
    ap.add_argument("--map", default="maze-32-32-2")
    ap.add_argument("--vin-k", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    policy = str(Path(a.policy).resolve())
    paths = {"old": Path(a.old).resolve(), "new": Path(a.new).resolve()}
    runs = {k: [] for k in paths}
    for _ in range(a.repeats):
        for k, p in paths.items():
            runs[k].append(run_once(p, policy, a.map, a.vin_k))
            print(f"{k}: {runs[k][-1]['cpu_s']:.2f} s CPU, {runs[k][-1]['wall_s']:.2f} s wall", flush=True)
    drop = lambda rows: [{f: v for f, v in r.items() if f != "total_s"} for r in rows]  # noqa: E731
    same = all(drop(r["rows"]) == drop(runs["old"][0]["rows"]) for k in runs for r in runs[k])
    med = {k: {m: statistics.median(r[m] for r in v) for m in ("cpu_s", "wall_s")} for k, v in runs.items()}
    o = runs["new"][0]["overall"]
    print(f"{a.map} ({o['rows']} rows, {o['successes']} reached), k = {a.vin_k}: old {med['old']['cpu_s']:.2f} s CPU "
          f"/ {med['old']['wall_s']:.2f} s wall, new {med['new']['cpu_s']:.2f} / {med['new']['wall_s']:.2f}: "
          f"{med['old']['cpu_s'] / med['new']['cpu_s']:.1f}x CPU, {med['old']['wall_s'] / med['new']['wall_s']:.1f}x "
          f"wall; the same rows: {same}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"map": a.map, "vin_k": a.vin_k, "repeats": a.repeats, "threads": 1, "rows": o["rows"],
                       "successes": o["successes"], "same_rows": same, "median": med,
                       "cpu_speedup": med["old"]["cpu_s"] / med["new"]["cpu_s"],
                       "wall_speedup": med["old"]["wall_s"] / med["new"]["wall_s"],
                       "runs": {k: [{m: r[m] for m in ("cpu_s", "wall_s")} for r in v] for k, v in runs.items()}},
                      f, indent=1)
        print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
