"""Helpers shared by the test files (no test file imports another one).

* :func:`grid`: bool obstacles from strings, ``'#'`` blocked.
* :data:`MAZE`: the 6 x 5 maze the learner, pipeline and capture tests train on.
* :func:`mixed_problem`, :data:`ALGO_MIX`, :func:`mixed_host_run`: a 12-env batch with random
  starts, slips and every kind of algorithm, and its run in the plain host loop: the
  reference the sync-free and captured loops must reproduce (``tests/conftest.py`` hands
  it out once per session as the ``mixed_host_run`` fixture).
* :func:`assert_same_result`: two :class:`~iql_torch.train.TrainResult` equal bit for bit.

``tests/reference.py`` is kept apart on purpose: it is the independent plain-Python
implementation the learners are checked against, and shares nothing with the library but
the random-number definition; these helpers use the library freely.
"""

from __future__ import annotations

import re

import torch

from iql_torch.learn import ALGOS
from iql_torch.train import TorchLoop, TrainResult, TrainSettings
from iql_torch.world import GridProblem


def grid(*rows: str) -> torch.Tensor:
    """Bool obstacles from strings: ``'#'`` blocked, anything else free; rows top to bottom."""
    return torch.tensor([[c == "#" for c in r] for r in rows])


MAZE = grid(
    "......",
    ".##.#.",
    "..#...",
    "#...#.",
    "..#...",
)

ALGO_MIX = ["cql", "sarsa", "iql", "iql-no-heuristic", "iql-no-backtracking", "cql-2x-alpha",
            ALGOS["cql"].replace(name="esarsa", update="expected_sarsa"), "iql", "sarsa", "iql", "cql", "iql"]
MIXED_SETTINGS = TrainSettings(max_episodes=40, repeat=3)
MIXED_SEED = 11


def mixed_problem() -> GridProblem:
    """12 envs on a 6 x 5 map with two walls: random starts, four goals, slip 0.1."""
    obs = torch.zeros(5, 6, dtype=torch.bool)
    obs[1, 1:4] = True
    obs[3, 2:5] = True
    return GridProblem.build(obs, starts=None, goals=[(5, 4), (0, 4), (5, 0), (2, 2)] * 3, slip_prob=0.1)


def mixed_host_run() -> TrainResult:
    """:data:`ALGO_MIX` on :func:`mixed_problem` in the default host loop (torch backend)."""
    return TorchLoop(mixed_problem(), ALGO_MIX, MIXED_SETTINGS, seed=MIXED_SEED).run()


def assert_same_result(r1: TrainResult, r2: TrainResult, *, settings: bool = True) -> None:
    """Q-tables, every metric (NaN where NaN), the greedy paths, names and (unless
    ``settings=False``) the settings all equal."""
    assert r1.algos == r2.algos
    assert r1.q.dtype == r2.q.dtype == torch.float32
    assert torch.equal(r1.q, r2.q), f"Q differs in envs {(r1.q != r2.q).flatten(1).any(1).nonzero().flatten().tolist()}"
    assert r1.metrics.keys() == r2.metrics.keys()
    for k, a in r1.metrics.items():
        b = r2.metrics[k]
        assert a.dtype == b.dtype and a.shape == b.shape, k
        if a.is_floating_point():
            assert torch.equal(a.isnan(), b.isnan()), k
            assert torch.equal(a.nan_to_num(), b.nan_to_num()), k
        else:
            assert torch.equal(a, b), f"{k}: {a.tolist()} != {b.tolist()}"
    for f in ("cells", "reached", "moves", "octile"):
        assert torch.equal(getattr(r1.greedy, f), getattr(r2.greedy, f)), f
    if settings:
        assert r1.settings == r2.settings


def help_blocks(text: str) -> dict:
    """``--help`` output as {flag: its whole entry, wrapped lines joined}."""
    blocks, flag = {}, None
    for line in text.splitlines():
        m = re.match(r"  (--[a-z-]+)", line)
        if m:
            flag = m.group(1)
            blocks[flag] = line
        elif flag and line.startswith("     "):
            blocks[flag] += " " + line.strip()
        else:
            flag = None
    return blocks
