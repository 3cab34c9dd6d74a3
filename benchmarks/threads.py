"""1 vs 2 (or more) threads per backend and batch size on paper-25-25: what the default thread count rests on.

Usage::

    python benchmarks/threads.py [--batches 5,90] [--threads 1,2] [--repeats 3] [--torch-steps 300]

* ``native``: :class:`~iql_torch.train.NativeLoop` of IQL, B seeds, to the end (3000-episode
  budget); env-steps / s over the whole run.
* ``torch``: ``TorchLoop.run_steps(N)`` of IQL from scratch (the early,
  long-episode phase) after 32 warm-up steps; live env-steps / s.

Prints one row per (backend, batch, threads): the median rate over the repeats.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from iql_torch.experiments import ReproduceSettings, prepare
from iql_torch.train import TorchLoop, NativeLoop


def _native(prep) -> float:
    run = NativeLoop(prep.problem, prep.configs, prep.train_settings, prep.seeds)
    t0 = time.perf_counter()
    res = run.run()
    return float(res.metrics["total_steps"].sum()) / (time.perf_counter() - t0)


def _torch(prep, steps: int) -> float:
    t = TorchLoop(prep.problem, prep.configs, prep.train_settings, seed=prep.seeds)
    t.run_steps(32)
    before = int(t.tracker.total_steps.sum())
    t0 = time.perf_counter()
    t.run_steps(steps)
    return (int(t.tracker.total_steps.sum()) - before) / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="5,90")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--torch-steps", type=int, default=300)
    a = ap.parse_args()
    print(f"{'backend':8} {'batch':>5} {'threads':>7} {'M env-steps/s':>14}")
    for backend in ("native", "torch"):
        for b in map(int, a.batches.split(",")):
            prep = prepare(ReproduceSettings(map="paper-25-25", seeds=b, algos=("iql",)))
            for n in map(int, a.threads.split(",")):
                torch.set_num_threads(n)
                rates = [_native(prep) if backend == "native" else _torch(prep, a.torch_steps)
                         for _ in range(a.repeats)]
                print(f"{backend:8} {b:>5} {n:>7} {statistics.median(rates) / 1e6:>14.4f}", flush=True)


if __name__ == "__main__":
    main()
