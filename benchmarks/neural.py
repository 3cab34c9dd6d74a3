"""Frames per second of ``train_neural`` (DQN) beside a stock TorchRL DQN loop, against the number of envs B.

Usage::

    .venv/bin/python benchmarks/neural.py [--quick] [--json FILE] [--batches 1,4,16,64,256] [--repeats 3]
    .venv/bin/python benchmarks/neural.py --ablation [--json FILE] [--batches ...] [--repeats 3]
    .venv/bin/python benchmarks/neural.py --one DRIVER B SEED --json-line   # one measurement

Protocol: every measurement (one driver, one B, one repeat) runs in a fresh Python process
(``--one``), so neither driver inherits the other's caches, allocator or JIT state. At each B
the parent runs ``--repeats`` (default 3) pairs, the stock loop first in even repeats and
``train_neural`` first in odd ones (``ABBAAB...``); repeat ``r`` uses seed ``r`` for both drivers.
Both drivers copy the target net after every 10th update (:func:`~iql_torch.experiments.neural_speed.hard_update`
gives the stock ``HardUpdate`` the rule of ``NeuralLearner``) and store the keys the DQN loss reads
(:func:`~iql_torch.experiments.neural_speed.loss_keys`; ``train_neural`` adds its ``episode_id`` and
``chain_step``). The table prints per B each driver's median frames/s with its min-max over the
repeats, and the ratio of the medians.

``--json FILE`` writes ``{"machine": {...}, "workload": {...}, "summary": [...]}``: ``machine``
as in ``throughput.py`` plus ``load_average_end`` (the load averages after the last measurement:
on a shared machine they say how loaded it was) and ``wall_s`` (the whole run's wall time);
``summary`` holds one row per B: ``batch``, ``frames`` (timed per measurement), ``ratio``
(``train_neural``'s median over the stock loop's) and per driver (``"torchrl-dqn"``,
``"train_neural"``) ``median``, ``min``, ``max`` (frames/s), ``rates`` (one per repeat, in
repeat order), ``seconds`` and ``updates`` (medians over the repeats, of the timed part).
``--json`` never overwrites a file under the ignored ``results/`` or one git tracks (see
``throughput.py``).

Workload: the shipped ``random-32-32-10`` map, goal-conditioned over the training part of
``split_pairs(map, n_eval=8, seed=0)`` (a (start, goal) pair drawn per episode), step cap
128 (2 * (H + W), as in ``neural_evidence.py``), octile rewards, the same :class:`~iql_torch.rl.GoalMLP` (hidden
(128, 128)), Adam at 1e-3, gamma 0.99, batches of 128 transitions, a hard target update
every 10 updates, epsilon 1 -> 0.05 over the run. Both drivers make the SAME number of
gradient updates per collected frame: ``frames_per_batch = max(32, B)`` and
``updates_per_batch = frames_per_batch / 32`` (one update of 128 transitions per 32
frames, a replay ratio of 4), so the comparison is of the machinery around the same
network and the same amount of learning.

* ``torchrl-dqn``: the loop of TorchRL's DQN tutorial, written with TorchRL's parts only:
  ``Collector`` over the plain ``GridWorldEnv`` (no transform), ``QValueActor`` (the
  network + a masked argmax) followed by ``EGreedyModule`` (annealed per frame),
  ``ReplayBuffer(LazyTensorStorage)`` extended with the loss's keys of every collected frame,
  ``DQNLoss`` (``delay_value=True``), Adam, ``HardUpdate``.
* ``train_neural``: :func:`iql_torch.rl.train_neural` with ``algo="dqn"`` and its default
  ``collector="fused"`` (the same env, ``EpisodeTracking`` and ``FrameEpsilon`` stepped as plain
  tensor code by :class:`~iql_torch.rl.fused_collect.FusedCollector`, ``Backtracking`` chains
  into ``NeuralLearner``'s transition buffer, ``DQNLoss`` over the legal-action max).

``--ablation`` measures, by the same protocol (the order of the variants turned each repeat),
what ``train_neural``'s fast paths buy: ``train_neural`` (the fused collector and
:class:`~iql_torch.rl.dqn_plain.PlainDQN`, the defaults), ``train_neural:dqnloss`` (TorchRL's
``DQNLoss`` itself: passed as the run's ``loss_module``, over a ``q_module`` of the same class and
seed), ``train_neural:torchrl`` (``collection.collector="torchrl"``: TorchRL's ``Collector``) and
``train_neural:torchrl+dqnloss`` (both). Its table prints each variant's median frames/s
(min-max) and the default's ratio to it; its JSON's ``summary`` holds per B each variant's
``median``, ``min``, ``max``, ``rates``, ``seconds``, ``updates`` and ``ratio`` (the default's median
over the variant's).

Warm-up: ``train_neural`` stores an episode's transitions once it has ended, so its first
updates come only after the first episodes end (up to 128 steps per env); the stock loop
stores every frame at once. To time both with their buffers ready, each driver first collects
``max(1024, 128 B)`` frames (untimed: every env has ended an episode by then;
``train_neural`` then checkpoints with ``stop_after``), then times the next ``max(4096, 32 B)``
frames (half that with ``--quick``): ``train_neural`` resumes from that checkpoint
(``resume=True, stop_after=...``; the time is its reported wall time minus the warm-up's, so
building and loading are not counted), the stock loop just keeps collecting. Both plan for
10x more frames than they run (``horizon``), so epsilon anneals alike in both and no greedy
evaluation of ``train_neural`` falls in the timed part.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from throughput import json_target, machine  # noqa: E402

from iql_torch.rl import GoalMLP, GridWorldEnv, train_neural  # noqa: E402
from iql_torch.rl.tasks import make_pairs  # noqa: E402
from iql_torch.world import load_shipped  # noqa: E402

from iql_torch.experiments.neural_speed import (  # noqa: E402  (the workload and protocol; tested there)
    BATCH_SIZE, BATCHES, DRIVERS, FRAMES_PER_UPDATE, HIDDEN, MAP, MAX_STEPS, N_EVAL, TARGET_UPDATE, hard_update,
    loss_keys, order, settings, summary,
)
from iql_torch.experiments.neural_speed import record as _record  # noqa: E402


#: train_neural's variants for --ablation: (collection.collector, the loss: PlainDQN or DQNLoss itself)
VARIANTS = {"train_neural": ("fused", "plain"), "train_neural:dqnloss": ("fused", "dqnloss"),
            "train_neural:torchrl": ("torchrl", "plain"), "train_neural:torchrl+dqnloss": ("torchrl", "dqnloss")}


def _modules(s, seed: int, loss: str) -> dict:
    """No modules (the built-ins), or a GoalMLP and TorchRL's DQNLoss over it (``loss="dqnloss"``)."""
    if loss == "plain":
        return {}
    from iql_torch.rl.driver import make_net
    from iql_torch.rl.losses import dqn_loss

    torch.manual_seed(seed)
    net = make_net(s, 32, 32)
    return {"q_module": net, "loss_module": dqn_loss(net, s.algo.gamma)}


def bench_train_neural(batch: int, warm: int, frames: int, seed: int, variant: str = "train_neural") -> dict:
    # the run is planned 10x longer than timed: no evaluation falls in the timed part (stop_after ends it)
    collector, loss = VARIANTS[variant]
    s = settings(batch, horizon(warm, frames), seed)
    s = dataclasses.replace(s, collection=dataclasses.replace(s.collection, collector=collector))
    with tempfile.TemporaryDirectory() as d:
        run = Path(d) / "run"
        first = train_neural(s, run, stop_after=warm, **_modules(s, seed, loss))
        r = train_neural(s, run, resume=True, stop_after=warm + frames, **_modules(s, seed, loss))
    dt = r.wall - first.wall
    return record(variant, batch, [(r.frames - first.frames) / dt], [dt], frames, [r.updates - first.updates],
                  seed=seed)


def bench_torchrl(batch: int, warm: int, frames: int, seed: int) -> dict:
    from tensordict.nn import TensorDictSequential
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.modules import EGreedyModule, QValueActor
    from torchrl.objectives import DQNLoss

    s = settings(batch, horizon(warm, frames), seed)  # epsilon anneals over the same horizon as train_neural's
    grid = load_shipped(MAP)[0]
    train, _ = make_pairs(s, grid)
    torch.manual_seed(seed)
    env = GridWorldEnv(grid, pairs=train, batch_size=batch, max_steps=MAX_STEPS, seed=seed)
    net = GoalMLP(grid.height, grid.width, env.n_actions, hidden=HIDDEN)
    spec = env.full_action_spec  # TorchRL's QValueActor needs the composite spec on a batched env
    actor = QValueActor(net, in_keys=["position", "goal"], spec=spec, action_space="categorical",
                        action_mask_key="action_mask")
    greedy = EGreedyModule(spec, eps_init=s.exploration.eps_start, eps_end=s.exploration.eps_end,
                           annealing_num_steps=s.collection.frames,
                           action_mask_key="action_mask")
    policy = TensorDictSequential(actor, greedy)
    fpb, upb = s.collection.frames_per_batch, s.algo.updates_per_batch
    collector = Collector(env, policy, frames_per_batch=fpb, total_frames=-1)
    rb = ReplayBuffer(storage=LazyTensorStorage(100_000), batch_size=BATCH_SIZE)
    loss = DQNLoss(actor, action_space="categorical", delay_value=True)
    loss.make_value_estimator(gamma=s.algo.gamma)
    keys = loss_keys(loss)
    optim = torch.optim.Adam(loss.parameters(), lr=s.algo.lr)
    updater = hard_update(loss, TARGET_UPDATE)
    it = iter(collector)
    state = {"frames": 0, "updates": 0}

    def collect(n: int) -> None:
        goal = state["frames"] + n
        while state["frames"] < goal:
            data = next(it)
            rb.extend(data.reshape(-1).select(*keys))
            if len(rb) >= BATCH_SIZE:
                for _ in range(upb):
                    sample = rb.sample()
                    loss_vals = loss(sample)
                    optim.zero_grad()
                    loss_vals["loss"].backward()
                    optim.step()
                    updater.step()
                    state["updates"] += 1
            greedy.step(data.numel())
            state["frames"] += data.numel()

    try:
        collect(warm)
        f0, u0 = state["frames"], state["updates"]
        t0 = time.perf_counter()
        collect(frames)
        dt = time.perf_counter() - t0
    finally:
        collector.shutdown()
    return record("torchrl-dqn", batch, [(state["frames"] - f0) / dt], [dt], frames, [state["updates"] - u0],
                  seed=seed)


def record(driver: str, batch: int, rates, secs, frames: int, upd, **extra) -> dict:
    return _record(driver, batch, rates, secs, frames, upd, threads=torch.get_num_threads(), **extra)


def horizon(warm: int, frames: int) -> int:
    """The frames both drivers plan for (their epsilon schedules): 10x the warm-up plus a timed part."""
    return 10 * (warm + frames)


def frames_for(batch: int, quick: bool) -> int:
    n = max(4096, 32 * batch)  # at least 32 steps per env, 128 collector batches at B <= 32
    return n // 2 if quick else n


def measure_one(driver: str, batch: int, seed: int, quick: bool) -> dict:
    """One measurement in this process: the warm-up, then one timed part."""
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore")
    warm, frames = max(1024, batch * MAX_STEPS), frames_for(batch, quick)
    if driver == "torchrl-dqn":
        return bench_torchrl(batch, warm, frames, seed)
    return bench_train_neural(batch, warm, frames, seed, driver)


def run_one(driver: str, batch: int, seed: int, quick: bool) -> dict:
    """One measurement in a fresh Python process; its record (the last line it prints)."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--one", driver, str(batch), str(seed), "--json-line"]
    if quick:
        cmd.append("--quick")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if out.returncode != 0:
        raise SystemExit(f"{driver} at B={batch}, seed {seed} failed:\n{out.stderr[-2000:]}")
    return json.loads([line for line in out.stdout.splitlines() if line.startswith("{")][-1])


def print_row(row: dict | None) -> None:
    if row is None:
        print(f"{'B':>5} {'stock frames/s':>16} {'(min-max)':>13} {'train_neural':>13} {'(min-max)':>13} "
              f"{'ratio':>6} {'upd/frame':>10}")
        return
    a, b = row["torchrl-dqn"], row["train_neural"]
    span = lambda d: f"({d['min']:.0f}-{d['max']:.0f})"  # noqa: E731
    print(f"{row['batch']:5d} {a['median']:16.0f} {span(a):>13} {b['median']:13.0f} {span(b):>13} "
          f"{row['ratio']:6.2f} {b['updates'] / row['frames']:10.4f}", flush=True)


ONE = ("torchrl-dqn", *VARIANTS)


def ablation_rows(batches, repeats: int, quick: bool) -> list:
    """--ablation: per B, the variants of :data:`VARIANTS` (fresh processes, the order turned each repeat)."""
    names, rows = list(VARIANTS), []
    print(f"{'B':>5} " + " ".join(f"{n.replace('train_neural', 'tn'):>22}" for n in names) + "   default / each")
    for b in batches:
        runs = [run_one(d, b, r, quick) for r in range(repeats) for d in names[r % len(names):] + names[:r % len(names)]]
        row = {"batch": b, "frames": runs[0]["frames"]}
        for n in names:
            rates = [x["frames_per_s"] for x in runs if x["driver"] == n]
            row[n] = {"median": statistics.median(rates), "min": min(rates), "max": max(rates), "rates": rates,
                      "seconds": statistics.median(x["seconds"] for x in runs if x["driver"] == n),
                      "updates": statistics.median(x["updates"] for x in runs if x["driver"] == n)}
        for n in names:
            row[n]["ratio"] = row["train_neural"]["median"] / row[n]["median"]
        span = lambda d: f"{d['median']:.0f} ({d['min']:.0f}-{d['max']:.0f})"  # noqa: E731
        cells = " ".join(f"{span(row[n]):>22}" for n in names)
        print(f"{b:5d} {cells}   " + " ".join(f"{row[n]['ratio']:.2f}" for n in names[1:]), flush=True)
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="B = 1, 16 and 256, half-length timed parts")
    ap.add_argument("--json", metavar="FILE", help="write the summary to FILE (never overwrites a record)")
    ap.add_argument("--batches", help="comma-separated numbers of envs (default 1,4,16,64,256)")
    ap.add_argument("--repeats", type=int, default=3, help="pairs of fresh-process measurements per B (default 3)")
    ap.add_argument("--ablation", action="store_true", help="train_neural with and without its fast paths "
                    "(the fused collector, PlainDQN) instead of the stock loop")
    ap.add_argument("--one", nargs=3, metavar=("DRIVER", "B", "SEED"),
                    help=f"run one measurement in this process (DRIVER: {', '.join(ONE)})")
    ap.add_argument("--json-line", action="store_true", help="with --one: print its record as one JSON line")
    args = ap.parse_args(argv)
    if args.one is not None:
        driver, batch, seed = args.one
        if driver not in ONE:
            ap.error(f"--one: DRIVER must be one of {', '.join(ONE)}, got {driver!r}")
        rec = measure_one(driver, int(batch), int(seed), args.quick)
        print(json.dumps(rec) if args.json_line else rec, flush=True)
        return 0
    if args.repeats < 1:
        ap.error(f"--repeats must be >= 1, got {args.repeats}")
    target = json_target(args.json) if args.json is not None else None
    torch.set_num_threads(1)
    batches = [int(b) for b in args.batches.split(",")] if args.batches else (
        [1, 16, 256] if args.quick else list(BATCHES))
    info = machine()
    print(f"{info['cpu']}, {info['cores']} cores, torch {info['torch']}, torchrl {info.get('torchrl')}, "
          f"load {info['load_average'][0]:.1f}; one fresh process per measurement, {args.repeats} repeats, "
          f"alternated")
    rows, t0 = [], time.perf_counter()
    if args.ablation:
        rows = ablation_rows(batches, args.repeats, args.quick)
    else:
        print_row(None)
    for b in [] if args.ablation else batches:
        runs = [run_one(d, b, r, args.quick) for r in range(args.repeats) for d in order(r)]
        row = {**summary(runs)[0], "frames": runs[0]["frames"]}
        print_row(row)
        rows.append(row)
    info["load_average_end"], info["wall_s"] = os.getloadavg(), round(time.perf_counter() - t0, 1)
    print(f"{info['wall_s']:.0f} s in all; load average at the end: "
          f"{', '.join(f'{x:.1f}' for x in info['load_average_end'])}")
    workload = {"map": MAP, "pairs": f"split_pairs(n_eval={N_EVAL}, seed=0) training part, a pair per episode",
                "max_steps": MAX_STEPS, "net": f"GoalMLP hidden={list(HIDDEN)}", "optimizer": "adam lr=1e-3",
                "batch_size": BATCH_SIZE, "target_update": f"hard, after every {TARGET_UPDATE}th update (both)",
                "frames_per_update": FRAMES_PER_UPDATE, "warmup_frames": "max(1024, 128 B) (untimed)",
                "timed_frames": "max(4096, 32 B)" + (" / 2" if args.quick else ""), "repeats": args.repeats,
                "protocol": "a fresh process per measurement; stock first in even repeats, train_neural first "
                            "in odd ones; seed = repeat", "train_neural_collector": "fused"}
    if args.ablation:
        workload["protocol"] = "a fresh process per measurement; the variants' order turned each repeat; seed = repeat"
        workload["variants"] = {n: {"collector": c, "loss": x} for n, (c, x) in VARIANTS.items()}
    if target is not None:
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(json.dumps({"machine": info, "workload": workload, "summary": rows}, indent=2) + "\n")
        print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
