"""Rows per second of one sweep in-process and on a local Ray with 1 and 2 workers: Ray's cost, measured.

Usage::

    python benchmarks/sweep.py [--config examples/sweep_small.toml] [--threads 1,2] [--workers 1,2] [--json FILE]

The same sweep file runs, each time into a fresh folder:

* ``in-process`` (``--ray none``), with each of ``--threads`` torch / native threads (the
  native backend spreads a shard's envs over its threads);
* on a local Ray started here with each of ``--workers`` CPUs (one CPU per shard task, as
  the sweep file's ``[ray]`` says), the start of Ray timed apart from the run.

``rows/s`` is the rows (one run each) over the run's wall time, from the first shard to the
last table written; for Ray it includes each worker's first import of torch and iql_torch,
not the start of Ray itself (``ray start s``). Every run's table must be the same bytes as
the first's (``same table``). Needs Ray (``pip install -e '.[ray]'`` from the checkout).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import tempfile
import time
from pathlib import Path

import torch

from iql_torch.experiments import import_ray, load_sweep, plan_shards, run_sweep, write_atomic

HERE = Path(__file__).resolve().parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(HERE.parent / "examples" / "sweep_small.toml"), help="the sweep file")
    ap.add_argument("--threads", default="1,2", help="in-process runs: threads, comma-separated")
    ap.add_argument("--workers", default="1,2", help="local Ray runs: CPUs, comma-separated")
    ap.add_argument("--json", default=None, help="also write the results as JSON here")
    a = ap.parse_args()
    ray = import_ray()
    spec = load_sweep(a.config)
    shards = plan_shards(spec)
    runs, ref = [], None
    print(f"{a.config}: {len(shards)} shards, {sum(s.n_rows for s in shards)} rows")
    print(f"{'mode':10} {'cpus':>4} {'ray start s':>11} {'wall s':>7} {'rows/s':>7}  same table")
    with tempfile.TemporaryDirectory() as tmp:
        plans = [("in-process", int(n)) for n in a.threads.split(",")] + [("ray", int(n)) for n in a.workers.split(",")]
        for k, (mode, n) in enumerate(plans):
            start = 0.0
            if mode == "ray":
                t0 = time.perf_counter()
                ray.init(num_cpus=n, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
                start = time.perf_counter() - t0
            else:
                torch.set_num_threads(n)
            try:
                res = run_sweep(spec, Path(tmp) / f"run{k}", ray="local" if mode == "ray" else "none")
            finally:
                if mode == "ray":
                    ray.shutdown()
            data = res.table.read_bytes()
            ref = data if ref is None else ref
            row = {"mode": mode, "cpus": n, "ray_start_s": round(start, 2), "wall_s": round(res.wall_s, 2),
                   "rows": res.rows, "rows_per_s": round(res.rows_per_s, 2), "same_table": data == ref,
                   "failed": len(res.failed)}
            runs.append(row)
            print(f"{mode:10} {n:>4} {start:>11.1f} {res.wall_s:>7.1f} {res.rows_per_s:>7.1f}  "
                  f"{'yes' if row['same_table'] else 'NO'}", flush=True)
    if a.json:
        env = {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
               "torch": torch.__version__, "ray": ray.__version__}
        out = {"format": "iql_torch.bench-sweep/1", "config": os.path.relpath(a.config), "shards": len(shards),
               "environment": env, "runs": runs}
        write_atomic(a.json, json.dumps(out, indent=1) + "\n")
        print(f"wrote {a.json}")
    if not all(r["same_table"] for r in runs):
        raise SystemExit("the tables differ between runs")


if __name__ == "__main__":
    main()
