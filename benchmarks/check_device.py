"""Check that a device gives exactly the CPU's numbers (used by ``benchmarks/gpu.sh``).

Usage: ``python benchmarks/check_device.py --device cuda [--capture cuda-graph,compile] [--json FILE]``

Trains one small mixed batch (CQL, SARSA, Expected SARSA, IQL and its ablations; random
starts, slip, truncations, per-env goals) with the torch loop on the CPU (``sync_every=0``,
the per-step host check) and on ``--device`` with ``sync_every=8`` (the default off the
CPU: no per-step host sync) and ``sync_every=1``, and with ``--capture`` the captured blocks
(``cuda-graph``: a recorded CUDA graph; ``compile``: ``torch.compile``, on CUDA with CUDA
graphs), and compares Q-tables, every metric and the greedy paths with ``torch.equal``.
Also steps ``GridWorldEnv`` on both devices with the same actions and compares what it
emits. ``--device cpu`` runs the same code paths on the CPU
(a smoke test of the script and of the sync-free loop). Exit status 1 on any difference.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import torch

from iql_torch.learn import ALGOS
from iql_torch.world import GridMap
from iql_torch.world import GridProblem
from iql_torch.train import SYNC_EVERY, TorchLoop, TrainSettings, train_tabular

MAP = """\
..........
.##...#...
...#..#.#.
.#....#...
...##.....
.#.....##.
...#.#....
"""
ALGO_MIX = ["cql", "sarsa", "iql", "iql-no-heuristic", "iql-no-backtracking", "iql-cql-epsilon", "cql-2x-alpha",
            ALGOS["cql"].replace(name="esarsa", update="expected_sarsa")]
GOALS = [(9, 6), (0, 6), (9, 0), (4, 3)]


def problem(device, batch: int) -> GridProblem:
    grid = GridMap.from_ascii(MAP)
    goals = [GOALS[i % len(GOALS)] for i in range(batch)]
    return GridProblem.build(grid, starts=None, goals=goals, slip_prob=0.05, max_steps=100, device=device)


def compare(a, b) -> list[str]:
    bad = []
    if not torch.equal(a.q.cpu(), b.q.cpu()):
        bad.append(f"q (max |diff| {(a.q.cpu() - b.q.cpu()).abs().max().item():.3g})")
    for k in a.metrics:
        x, y = a.metrics[k].cpu(), b.metrics[k].cpu()
        same = torch.equal(x, y) if not x.is_floating_point() else torch.equal(x.nan_to_num(-7.0), y.nan_to_num(-7.0))
        if not same:
            bad.append(k)
    for k in ("cells", "reached", "moves"):
        if not torch.equal(getattr(a.greedy, k).cpu(), getattr(b.greedy, k).cpu()):
            bad.append(f"greedy.{k}")
    return bad


def check_env(device, batch: int, steps: int = 300) -> list[str]:
    from iql_torch.rl import GridWorldEnv

    grid = GridMap.from_ascii(MAP)
    envs = [GridWorldEnv(grid, goals=(9, 6), batch_size=batch, slip_prob=0.1, max_steps=40, seed=0, device=d)
            for d in ("cpu", device)]
    gen = torch.Generator().manual_seed(0)
    actions = torch.randint(0, 8, (steps, batch), generator=gen)
    tds = [e.reset() for e in envs]
    bad = []
    for i in range(steps):
        outs = []
        for e, td in zip(envs, tds):
            td["action"] = actions[i].to(e.device)
            outs.append(e.step_and_maybe_reset(td))
        (out_c, td_c), (out_d, td_d) = outs
        for key in ("observation", "position", "action_mask"):
            if not torch.equal(td_c[key], td_d[key].cpu()):
                bad.append(f"env step {i}: {key}")
        for key in ("rng_seed", "rng_counter"):  # the random streams (env state, not observations)
            if not torch.equal(getattr(envs[0].state, key), getattr(envs[1].state, key).cpu()):
                bad.append(f"env step {i}: state {key}")
        for key in ("reward", "done", "terminated", "truncated", "observation"):
            if not torch.equal(out_c["next", key], out_d["next", key].cpu()):
                bad.append(f"env step {i}: next {key}")
        tds = [td_c, td_d]
        if bad:
            break
    return bad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--batch", type=int, default=48, help="envs in the trained batch (default 48)")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--json", help="write the outcome here")
    ap.add_argument("--capture", default="",
                    help="comma-separated TorchLoop capture modes to check too (cuda-graph, compile)")
    ap.add_argument("--compile-backend", default="inductor", help="torch.compile backend for --capture compile")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    dev = torch.device(args.device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("CUDA is not available")
    settings = TrainSettings(max_episodes=args.episodes, repeat=4)
    algos = [ALGO_MIX[i % len(ALGO_MIX)] for i in range(args.batch)]
    t0 = time.perf_counter()
    ref = TorchLoop(problem("cpu", args.batch), algos, settings, seed=3, sync_every=0).run()
    t_cpu = time.perf_counter() - t0
    outcome = {"device": str(dev), "batch": args.batch, "episodes": args.episodes, "checks": {}}
    ok = True
    runs = [(SYNC_EVERY, None), (1, None)]  # SYNC_EVERY: the default off the CPU
    for capture in args.capture.split(",") if args.capture else []:
        runs.append((SYNC_EVERY, capture))
    for sync_every, capture in runs:
        t0 = time.perf_counter()
        got = TorchLoop(problem(dev, args.batch), algos, settings, seed=3,
                        sync_every=sync_every, capture=capture, compile_backend=args.compile_backend).run()
        dt = time.perf_counter() - t0
        bad = compare(ref, got)
        name = f"fused torch on {dev} (sync_every={sync_every}" + (f", capture={capture})" if capture else ")")
        outcome["checks"][name] = {"equal": not bad, "differs": bad, "seconds": dt}
        print(f"{'PASS' if not bad else 'FAIL'}  {name} == cpu (sync_every=0): "
              f"{'identical Q, metrics and greedy paths' if not bad else 'differs in ' + ', '.join(bad)} "
              f"[{dt:.1f} s vs {t_cpu:.1f} s on cpu]")
        ok &= not bad
    from iql_torch.train import native

    if native.available():
        nat = train_tabular(problem("cpu", args.batch), algos, settings, seed=3, backend="native")
        bad = compare(ref, nat)
        outcome["checks"]["native on cpu"] = {"equal": not bad, "differs": bad}
        print(f"{'PASS' if not bad else 'FAIL'}  native (cpu) == torch loop (cpu)" + ("" if not bad else f": {bad}"))
        ok &= not bad
    bad = check_env(dev, 64)
    outcome["checks"][f"GridWorldEnv on {dev}"] = {"equal": not bad, "differs": bad[:5]}
    print(f"{'PASS' if not bad else 'FAIL'}  GridWorldEnv.step_and_maybe_reset on {dev} == cpu (300 steps, 64 envs)"
          + ("" if not bad else f": {bad[:5]}"))
    ok &= not bad
    outcome["all_equal"] = bool(ok)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(outcome, f, indent=1)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
