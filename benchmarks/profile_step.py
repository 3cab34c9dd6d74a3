"""Where the torch loop's time goes: per-component wall time and the top aten ops.

Usage: ``python benchmarks/profile_step.py [--algo iql] [--batch 16384] [--steps 100] [--device cpu]``

Trains from scratch on ``paper-25-25`` (as ``throughput.py`` does), warms up for 10 steps,
then times ``--steps`` lockstep steps of :meth:`TorchLoop.run_steps` twice: once with
wall-clock timers around each part of the step (action selection, environment
transition, TD update, chain append, episode tracking, episode ends and resets, reverse
sweeps), once under ``torch.profiler`` for the aten-op table. Eager CPU ops are
synchronous, so the part timers are exact on the CPU; on CUDA they are synchronised.
"""

from __future__ import annotations

import argparse
import collections
import time

import torch

import iql_torch.train.loop as loop_mod
from iql_torch.world import load_shipped
from iql_torch.world import GridProblem
from iql_torch.train import TorchLoop, TrainSettings


def trainer(algo, batch, device):
    grid, scen = load_shipped("paper-25-25")
    p = GridProblem.build(grid, starts=scen[0].start, goals=scen[0].goal, batch_size=batch, device=device)
    tr = TorchLoop(p, algo, TrainSettings(max_episodes=50), seed=0)
    tr.run_steps(10)
    return tr


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--algo", default="iql")
    ap.add_argument("--batch", type=int, default=16384)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--ops", type=int, default=15, help="aten ops to list")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    dev = torch.device(args.device)

    def sync():
        if dev.type == "cuda":
            torch.cuda.synchronize()

    tr = trainer(args.algo, args.batch, dev)
    acc = collections.Counter()
    calls = collections.Counter()

    def wrap(obj, name, label):
        f = getattr(obj, name)

        def timed(*a, **k):
            sync()
            t = time.perf_counter()
            r = f(*a, **k)
            sync()
            acc[label] += time.perf_counter() - t
            calls[label] += 1
            return r

        setattr(obj, name, timed)

    wrap(tr, "step", "whole step")
    wrap(tr.explorer, "select_bits", "select actions (eps-greedy, heuristic)")
    wrap(tr.learner, "apply_pending", "SARSA deferred update")
    wrap(loop_mod, "transition", "transition (move, reward)")
    wrap(tr.learner, "observe", "TD update (+ chain append)")
    if tr.learner.memory is not None:
        wrap(tr.learner.memory, "append", "  of which: chain append")
    wrap(tr.tracker, "step", "episode tracking (visits, path hash)")
    wrap(tr, "_book", "episode ends + resets")
    wrap(tr, "_sweep", "reverse sweeps")
    s0 = int(tr.tracker.total_steps.sum())
    sync()
    t0 = time.perf_counter()
    tr.run_steps(args.steps)
    sync()
    total = time.perf_counter() - t0
    steps = int(tr.tracker.total_steps.sum()) - s0
    n = args.steps
    print(f"{args.algo} B={args.batch} on {dev}, {torch.get_num_threads()} thread(s): {n} lockstep steps, "
          f"{steps} env-steps in {total:.3f} s = {steps / total / 1e6:.3f} M env-steps/s "
          f"({total / n * 1e3:.2f} ms per lockstep step, timers included)")
    print(f"{'part':42} {'ms/step':>8} {'share':>6} {'calls':>6}")
    for label, v in sorted(acc.items(), key=lambda kv: -kv[1]):
        print(f"{label:42} {v / n * 1e3:8.3f} {v / total:6.0%} {calls[label]:6d}")
    other = total - acc["whole step"] - acc["reverse sweeps"]
    print(f"{'loop overhead (host checks)':42} {other / n * 1e3:8.3f} {other / total:6.0%}")

    from torch.profiler import ProfilerActivity, profile

    tr = trainer(args.algo, args.batch, dev)
    acts = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if dev.type == "cuda" else [])
    with profile(activities=acts, record_shapes=True) as prof:
        tr.run_steps(args.steps)
        sync()
    key = "self_cuda_time_total" if dev.type == "cuda" else "self_cpu_time_total"
    print(prof.key_averages(group_by_input_shape=True).table(sort_by=key, row_limit=args.ops, max_name_column_width=28,
                                                             max_shapes_column_width=44))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
