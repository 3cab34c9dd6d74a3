"""Frames per second of ``train_neural`` (DQN) beside a stock TorchRL DQN loop, against the number of envs B.

Usage::

    .venv/bin/python benchmarks/neural.py [--quick] [--json FILE] [--batches 1,4,16,64,256] [--repeats 3]

Prints a table and (``--json FILE``) writes ``{"machine": {...}, "workload": {...}, "records": [...]}``
with one record per (driver, B): ``driver``, ``batch``, ``frames_per_s`` (median over
repeats), ``rates`` (every repeat), ``seconds`` (median wall time of the timed part),
``frames``, ``updates`` (done in the timed part, median), ``updates_per_frame`` and, for
``train_neural``, ``ratio_vs_torchrl`` (its rate over the stock loop's at the same B,
measured in the same run). ``--json`` never overwrites a file under the ignored ``results/``
or one git tracks (see ``throughput.py``).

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
  ``ReplayBuffer(LazyTensorStorage)`` extended with every collected frame, ``DQNLoss``
  (``delay_value=True``), Adam, ``HardUpdate``.
* ``train_neural``: :func:`iql_torch.rl.train_neural` with ``algo="dqn"`` (the same env in
  a ``TransformedEnv`` with ``EpisodeTracking``, ``FrameEpsilon``, ``Backtracking`` chains
  into ``NeuralLearner``'s transition buffer, ``DQNLoss`` over the legal-action max).

Warm-up: ``train_neural`` stores an episode's transitions once it has ended, so its first
updates come only after the first episodes end (up to 128 steps per env); the stock loop
stores every frame at once. To time both with their buffers ready, each driver first collects
``max(1024, 128 B)`` frames (untimed: every env has ended an episode by then;
``train_neural`` then checkpoints with ``stop_after``), then every repeat times the next ``max(4096, 32 B)`` frames: ``train_neural`` resumes from a copy
of that checkpoint (``resume=True, stop_after=...``; the time is its reported wall time minus
the warm-up's, so building and loading are not counted), the stock loop just keeps
collecting. Both plan for 10x more frames than they run (``horizon``), so epsilon anneals
alike in both and no greedy evaluation of ``train_neural`` falls in the timed part.
"""

from __future__ import annotations

import argparse
import json
import shutil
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

from iql_torch.experiments.neural_speed import (  # noqa: E402  (the workload; tested there)
    BATCH_SIZE, BATCHES, FRAMES_PER_UPDATE, HIDDEN, MAP, MAX_STEPS, N_EVAL, TARGET_UPDATE, settings,
)
from iql_torch.experiments.neural_speed import record as _record  # noqa: E402


def bench_train_neural(batch: int, warm: int, frames: int, repeats: int) -> dict:
    # the run is planned 10x longer than timed: no evaluation falls in the timed part (stop_after ends it)
    s = settings(batch, horizon(warm, frames))
    rates, secs, upd = [], [], []
    with tempfile.TemporaryDirectory() as d:
        base = Path(d) / "warm"
        first = train_neural(s, base, stop_after=warm)
        for i in range(repeats):
            run = Path(d) / f"r{i}"
            shutil.copytree(base, run)
            r = train_neural(s, run, resume=True, stop_after=warm + frames)
            dt = r.wall - first.wall
            rates.append((r.frames - first.frames) / dt)
            secs.append(dt)
            upd.append(r.updates - first.updates)
    return record("train_neural", batch, rates, secs, frames, upd)


def bench_torchrl(batch: int, warm: int, frames: int, repeats: int, seed: int = 0) -> dict:
    from tensordict.nn import TensorDictSequential
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.modules import EGreedyModule, QValueActor
    from torchrl.objectives import DQNLoss, HardUpdate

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
    optim = torch.optim.Adam(loss.parameters(), lr=s.algo.lr)
    updater = HardUpdate(loss, value_network_update_interval=TARGET_UPDATE)
    it = iter(collector)
    state = {"frames": 0, "updates": 0}

    def collect(n: int) -> None:
        goal = state["frames"] + n
        while state["frames"] < goal:
            data = next(it)
            rb.extend(data.reshape(-1))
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

    rates, secs, upd = [], [], []
    try:
        collect(warm)
        for _ in range(repeats):
            f0, u0 = state["frames"], state["updates"]
            t0 = time.perf_counter()
            collect(frames)
            dt = time.perf_counter() - t0
            rates.append((state["frames"] - f0) / dt)
            secs.append(dt)
            upd.append(state["updates"] - u0)
    finally:
        collector.shutdown()
    return record("torchrl-dqn", batch, rates, secs, frames, upd)


def record(driver: str, batch: int, rates, secs, frames: int, upd, **extra) -> dict:
    return _record(driver, batch, rates, secs, frames, upd, threads=torch.get_num_threads(), **extra)


def horizon(warm: int, frames: int) -> int:
    """The frames both drivers plan for (their epsilon schedules): 10x the warm-up plus a timed part."""
    return 10 * (warm + frames)


def frames_for(batch: int, quick: bool) -> int:
    n = max(4096, 32 * batch)  # at least 32 steps per env, 128 collector batches at B <= 32
    return n // 2 if quick else n


def print_row(r: dict | None) -> None:
    if r is None:
        print(f"{'driver':14} {'B':>5} {'frames/s':>10} {'x torchrl':>10} {'upd/frame':>10} {'seconds':>8}")
        return
    ratio = r.get("ratio_vs_torchrl")
    ratio = f"{ratio:10.2f}" if ratio is not None else f"{'':10}"
    print(f"{r['driver']:14} {r['batch']:5d} {r['frames_per_s']:10.0f} {ratio} {r['updates_per_frame']:10.4f} "
          f"{r['seconds']:8.2f}", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="one repeat, B = 1, 16 and 256, half-length timed parts")
    ap.add_argument("--json", metavar="FILE", help="write the records to FILE (never overwrites a record)")
    ap.add_argument("--batches", help="comma-separated numbers of envs (default 1,4,16,64,256)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    target = json_target(args.json) if args.json is not None else None
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore")
    batches = [int(b) for b in args.batches.split(",")] if args.batches else (
        [1, 16, 256] if args.quick else list(BATCHES))
    repeats = 1 if args.quick else args.repeats
    info = machine()
    print(f"{info['cpu']}, {info['cores']} cores, torch {info['torch']}, torchrl {info.get('torchrl')}, "
          f"load {info['load_average'][0]:.1f}")
    print_row(None)
    records = []
    for b in batches:
        warm, frames = max(1024, b * MAX_STEPS), frames_for(b, args.quick)
        base = bench_torchrl(b, warm, frames, repeats)
        print_row(base)
        ours = bench_train_neural(b, warm, frames, repeats)
        ours["ratio_vs_torchrl"] = ours["frames_per_s"] / base["frames_per_s"]
        print_row(ours)
        if ours["updates"] != base["updates"]:
            print(f"  note: B={b}: the drivers made {base['updates']} and {ours['updates']} updates in the timed part")
        records += [base, ours]
    workload = {"map": MAP, "pairs": f"split_pairs(n_eval={N_EVAL}, seed=0) training part, a pair per episode",
                "max_steps": MAX_STEPS, "net": f"GoalMLP hidden={list(HIDDEN)}", "optimizer": "adam lr=1e-3",
                "batch_size": BATCH_SIZE, "target_update": f"hard every {TARGET_UPDATE}",
                "frames_per_update": FRAMES_PER_UPDATE, "warmup_frames": "max(1024, 128 B) (untimed)",
                "repeats": repeats}
    if target is not None:
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(json.dumps({"machine": info, "workload": workload, "records": records}, indent=2) + "\n")
        print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
