"""The env shell's cost: ``GridWorldEnv`` steps against a plain batched tensor step doing the same work.

Usage::

    python benchmarks/env_step.py [--batches 1,1024,16384] [--steps 200] [--repeats 5] [--json FILE]

The plain step (:func:`plain_step`) is the grid step written as bare tensor code on prebuilt
tables (gathers by ``index_select``, the fastest CPU gather): next cell and legality looked up by (cell, action), the reward, the terminated /
truncated / done flags, the next observation (cell, (x, y), goal (x, y), action mask) and the
auto-reset of the done envs to their start. Against it, on ``paper-25-25`` with the first
scenario's start and goal (deterministic), the same random actions:

* ``step``: ``env.step(td)`` (the ``"next"`` entry fed back, as ``step_mdp`` would);
* ``step_and_maybe_reset``: ``env.step_and_maybe_reset(td)``, TorchRL's collector step (the env's own
  tensor code for it);
* ``generic_step_and_maybe_reset``: the same through TorchRL's generic ``EnvBase._step_and_maybe_reset``
  (``step``, ``step_mdp``, ``maybe_reset`` and its ``TensorDict.where`` merge), the same outputs;
* ``rollout``: ``env.rollout(steps, break_when_any_done=False)`` per step.

One thread; microseconds per step, the median of ``--repeats`` runs of ``--steps`` steps (after
a warm-up; the runs interleaved in each repeat), and each env column's ratio to the plain step,
by wall time and by this process's CPU time (steadier on a shared machine).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from torchrl.envs import EnvBase

from iql_torch.rl import GridWorldEnv
from iql_torch.world import load_shipped


def plain_tables(env: GridWorldEnv) -> dict:
    """The prebuilt tables the plain step reads (one map: rows are cells, columns headings)."""
    p = env.problem
    t = p.tables
    legal = t.legal[0]
    return dict(next_cell=t.next_cell[0].reshape(-1), legal=legal.reshape(-1), n_actions=t.n_actions,
                mask=legal | ~legal.any(-1, keepdim=True),
                xy=torch.stack((torch.arange(t.n_cells) % t.width, torch.arange(t.n_cells) // t.width), -1),
                diag=(torch.arange(t.n_actions) & 1).bool(), reward=p.reward.t().contiguous().t(), start=p.start_cell,
                goal=p.goal_cell, max_steps=p.max_steps)


def plain_step(tab: dict, cell: torch.Tensor, t: torch.Tensor, action: torch.Tensor):
    """One batched grid step with auto-reset: (obs, reward, terminated, truncated, done, next cell, next t)."""
    flat = cell * tab["n_actions"] + action
    nxt = tab["next_cell"].index_select(0, flat)
    bumped = ~tab["legal"].index_select(0, flat)
    r = tab["reward"]
    reached = nxt == tab["goal"]
    diag = tab["diag"].index_select(0, action)
    reward = torch.where(diag, r[:, 2], r[:, 1]) + r[:, 3] * bumped + r[:, 0] * reached
    t = t + 1
    truncated = (t >= tab["max_steps"]) & ~reached
    done = reached | truncated
    xy, mask = tab["xy"], tab["mask"]
    obs = (nxt, xy.index_select(0, nxt), xy.index_select(0, tab["goal"]), mask.index_select(0, nxt))
    cell = torch.where(done, tab["start"], nxt)  # auto-reset
    t = t.masked_fill(done, 0)
    return obs, reward.unsqueeze(-1), reached.unsqueeze(-1), truncated.unsqueeze(-1), done.unsqueeze(-1), cell, t


def make_env(batch: int) -> GridWorldEnv:
    """``paper-25-25`` with its first scenario's start and goal, ``batch`` envs, seed 0."""
    grid, scen = load_shipped("paper-25-25")
    return GridWorldEnv(grid, starts=scen[0].start, goals=scen[0].goal, batch_size=batch, seed=0)


def timed(runs: dict, steps: int, repeats: int) -> tuple[dict, dict]:
    """Median microseconds per step of each ``run(steps)`` over ``repeats``, wall and CPU, the runs interleaved
    (one of each per repeat, so a busy spell of the machine hits them all), after one warm-up."""
    times, cpus = {name: [] for name in runs}, {name: [] for name in runs}
    for i in range(repeats + 1):
        for name, run in runs.items():
            t0, c0 = time.perf_counter(), time.process_time()
            run(steps if i else min(steps, 20))
            if i:
                times[name].append((time.perf_counter() - t0) * 1e6 / steps)
                cpus[name].append((time.process_time() - c0) * 1e6 / steps)
    return ({name: statistics.median(v) for name, v in times.items()},
            {name: statistics.median(v) for name, v in cpus.items()})


def measure(batch: int, steps: int, repeats: int) -> dict:
    """(wall, CPU) microseconds per step of the plain step and of the env's paths at one batch size."""
    env = make_env(batch)
    tab = plain_tables(env)
    actions = torch.randint(0, env.n_actions, (steps, batch), generator=torch.Generator().manual_seed(0))

    def plain(n):
        cell, t = tab["start"].clone(), torch.zeros(batch, dtype=torch.int64)
        for i in range(n):
            *_, cell, t = plain_step(tab, cell, t, actions[i])

    def step(n):
        td = env.reset()
        for i in range(n):
            td = env.step(td.set("action", actions[i]))["next"]

    def step_and_maybe_reset(n):
        td = env.reset()
        for i in range(n):
            _, td = env.step_and_maybe_reset(td.set("action", actions[i]))

    def generic_step_and_maybe_reset(n):
        td = env.reset()
        for i in range(n):
            _, td = EnvBase._step_and_maybe_reset(env, td.set("action", actions[i]))

    def rollout(n):
        env.rollout(n, break_when_any_done=False)

    runs = {"plain": plain, "step": step, "step_and_maybe_reset": step_and_maybe_reset,
            "generic_step_and_maybe_reset": generic_step_and_maybe_reset, "rollout": rollout}
    return timed(runs, steps, repeats)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batches", default="1,1024,16384")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default=None, help="write the table here")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    rows = {}
    print(f"{'B':>6} {'plain us':>9} {'step us':>9} {'x':>5} {'s&mr us':>9} {'x':>5} {'generic':>9} {'x':>5} "
          f"{'rollout us':>10} {'x':>5}   CPU x: step, s&mr, generic, rollout")
    for b in (int(x) for x in args.batches.split(",")):
        us, cpu = measure(b, args.steps, args.repeats)
        ratio = {k: us[k] / us["plain"] for k in us if k != "plain"}
        cpu_ratio = {k: cpu[k] / cpu["plain"] for k in cpu if k != "plain"}
        rows[b] = {"us_per_step": {k: round(v, 1) for k, v in us.items()},
                   "ratio_to_plain": {k: round(v, 2) for k, v in ratio.items()},
                   "cpu_us_per_step": {k: round(v, 1) for k, v in cpu.items()},
                   "cpu_ratio_to_plain": {k: round(v, 2) for k, v in cpu_ratio.items()}}
        print(f"{b:>6} {us['plain']:>9.1f} {us['step']:>9.1f} {ratio['step']:>5.2f} "
              f"{us['step_and_maybe_reset']:>9.1f} {ratio['step_and_maybe_reset']:>5.2f} "
              f"{us['generic_step_and_maybe_reset']:>9.1f} {ratio['generic_step_and_maybe_reset']:>5.2f} "
              f"{us['rollout']:>10.1f} {ratio['rollout']:>5.2f}   " +
              ", ".join(f"{cpu_ratio[k]:.2f}" for k in ("step", "step_and_maybe_reset",
                                                          "generic_step_and_maybe_reset", "rollout")))
    if args.json:
        meta = {"command": "python benchmarks/env_step.py " + " ".join(argv or []), "threads": 1,
                "steps": args.steps, "repeats": args.repeats, "map": "paper-25-25", "torch": torch.__version__}
        with open(args.json, "w") as f:
            json.dump({"meta": meta, "batches": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
