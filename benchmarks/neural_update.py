"""The cost of one DQN update of ``benchmarks/neural.py``'s learner, by loss path and optimizer.

Usage::

    .venv/bin/python benchmarks/neural_update.py [--updates 300] [--repeats 5] [--json FILE]

The learner of ``benchmarks/neural.py`` (:class:`~iql_torch.rl.NeuralLearner`, DQN, the
``GoalMLP`` of hidden (128, 128) on ``random-32-32-10``'s 32 x 32, Adam at 1e-3, batches of
128, a hard target copy after every 10th update) over a replay of 4096 random transitions
(legal actions, some terminal). Each variant starts from the same weights and replay and makes
the same updates; ``--repeats`` rounds run the variants one after the other (the order turned
each round), ``--updates`` timed updates each, after 30 untimed ones (where a compiled variant
compiles: its first update's seconds are printed apart). The table prints each variant's
median milliseconds per update (min-max over the rounds), its ratio to ``DQNLoss``, and whether
its weights after all updates equal the default's (``plain``) to the bit.

Variants:

* ``dqnloss``: TorchRL's ``DQNLoss`` (``NeuralLearner.plain = None``), Adam (for-loop).
* ``plain``: :class:`~iql_torch.rl.dqn_plain.PlainDQN` (the default), Adam (for-loop).
* ``plain+foreach``, ``plain+fused``: Adam with ``foreach=True`` / ``fused=True``.
* ``plain+compile``: ``torch.compile`` of :meth:`PlainDQN.loss_tensors
  <iql_torch.rl.dqn_plain.PlainDQN.loss_tensors>` (forward and backward).
* ``plain+compile-step``: ``torch.compile`` of the optimizer's ``step``.

``--json FILE`` writes ``{"machine": ..., "workload": ..., "rows": [...]}``, one row per
variant: ``variant``, ``median_ms``, ``min_ms``, ``max_ms``, ``ms`` (one per round),
``first_update_s``, ``ratio_to_dqnloss`` and ``same_weights_as_plain``; it never overwrites a
record (see ``throughput.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
import warnings
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from throughput import json_target, machine  # noqa: E402

from iql_torch.experiments.neural_speed import BATCH_SIZE, HIDDEN, TARGET_UPDATE  # noqa: E402
from iql_torch.rl import GoalMLP  # noqa: E402
from iql_torch.rl.neural import NeuralLearner  # noqa: E402

VARIANTS = ("dqnloss", "plain", "plain+foreach", "plain+fused", "plain+compile", "plain+compile-step")
SIZE, N_ACTIONS, REPLAY, WARM = 32, 8, 4096, 30


def replay(n: int = REPLAY, seed: int = 1):
    """``n`` random transitions with the keys the learner stores (a legal action, a fifth terminal)."""
    from tensordict import TensorDict

    g = torch.Generator().manual_seed(seed)
    pos, nxt, goal = (torch.randint(0, SIZE, (n, 2), generator=g) for _ in range(3))
    mask, next_mask = (torch.rand(n, N_ACTIONS, generator=g) < 0.7 for _ in range(2))
    mask[:, 0] = next_mask[:, 0] = True
    term = torch.rand(n, 1, generator=g) < 0.2
    return TensorDict({"position": pos, "goal": goal, "action": torch.multinomial(mask.float(), 1, generator=g)[:, 0],
                       "action_mask": mask, "episode_id": torch.zeros(n, dtype=torch.long), "chain_step": torch.arange(n),
                       "next": {"position": nxt, "goal": goal, "action_mask": next_mask, "terminated": term,
                                "done": term, "reward": -torch.rand(n, 1, generator=g)}}, [n])


def learner(variant: str) -> NeuralLearner:
    """The benchmark's learner with ``variant``'s loss path and optimizer, its replay filled."""
    torch.manual_seed(0)
    ln = NeuralLearner(GoalMLP(SIZE, SIZE, N_ACTIONS, hidden=HIDDEN), algo="dqn", gamma=0.99, lr=1e-3,
                       batch_size=BATCH_SIZE, target_update=TARGET_UPDATE, seed=0)
    ln.extend(replay())
    params = ln.optimizer.param_groups[0]["params"]
    if variant == "dqnloss":
        ln.plain = None
    elif variant in ("plain+foreach", "plain+fused"):
        ln.optimizer = torch.optim.Adam(params, lr=1e-3, **{variant.split("+")[1]: True})
    elif variant == "plain+compile":
        ln.plain.loss_tensors = torch.compile(ln.plain.loss_tensors)
    elif variant == "plain+compile-step":
        ln.optimizer.step = torch.compile(ln.optimizer.step)
    return ln


def run_round(ln: NeuralLearner, updates: int) -> float:
    """Milliseconds per update over ``updates`` updates."""
    t0 = time.perf_counter()
    for _ in range(updates):
        ln.update()
    return 1e3 * (time.perf_counter() - t0) / updates


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--updates", type=int, default=300, help="timed updates per variant and round (default 300)")
    ap.add_argument("--repeats", type=int, default=5, help="rounds over the variants (default 5)")
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, of {', '.join(VARIANTS)}")
    ap.add_argument("--json", metavar="FILE", help="write the rows to FILE (never overwrites a record)")
    args = ap.parse_args(argv)
    variants = args.variants.split(",")
    bad = [v for v in variants if v not in VARIANTS]
    if bad or args.updates < 1 or args.repeats < 1:
        ap.error(f"unknown variant(s) {bad}" if bad else "--updates and --repeats must be >= 1")
    target = json_target(args.json) if args.json is not None else None
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore")
    info = machine()
    learners, first = {}, {}
    for v in variants:
        learners[v] = learner(v)
        t0 = time.perf_counter()
        learners[v].update()
        first[v] = time.perf_counter() - t0
        for _ in range(WARM - 1):
            learners[v].update()
    ms = {v: [] for v in variants}
    for r in range(args.repeats):
        for v in (variants if r % 2 == 0 else variants[::-1]):
            ms[v].append(run_round(learners[v], args.updates))
    ref = learners.get("plain")
    base = statistics.median(ms["dqnloss"]) if "dqnloss" in ms else None
    rows = []
    print(f"{info['cpu']}, torch {info['torch']}, load {info['load_average'][0]:.1f}; {args.repeats} rounds of "
          f"{args.updates} updates, batch {BATCH_SIZE}")
    print(f"{'variant':20s} {'ms/update':>10s} {'(min-max)':>14s} {'vs DQNLoss':>11s} {'first (s)':>10s} "
          f"{'same weights':>13s}")
    for v in variants:
        med = statistics.median(ms[v])
        same = None if ref is None else all(torch.equal(a, b) for a, b in zip(ref.net.parameters(),
                                                                              learners[v].net.parameters()))
        row = {"variant": v, "median_ms": med, "min_ms": min(ms[v]), "max_ms": max(ms[v]), "ms": ms[v],
               "first_update_s": first[v], "ratio_to_dqnloss": None if base is None else base / med,
               "same_weights_as_plain": same}
        rows.append(row)
        ratio = "" if base is None else f"{base / med:.2f}x"
        print(f"{v:20s} {med:10.3f} {f'({min(ms[v]):.2f}-{max(ms[v]):.2f})':>14s} {ratio:>11s} "
              f"{first[v]:10.2f} {str(same):>13s}", flush=True)
    info["load_average_end"] = os.getloadavg()
    if target is not None:
        workload = {"net": f"GoalMLP hidden={list(HIDDEN)} on {SIZE}x{SIZE}", "batch_size": BATCH_SIZE,
                    "target_update": TARGET_UPDATE, "optimizer": "adam lr=1e-3", "replay": f"{REPLAY} random transitions",
                    "warmup_updates": WARM, "updates": args.updates, "repeats": args.repeats}
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(json.dumps({"machine": info, "workload": workload, "rows": rows}, indent=2) + "\n")
        print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
