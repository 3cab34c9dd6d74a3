"""``iql_torch.experiments.plain_loop`` (the plain-Python speed baseline) follows the library's rules.

It draws from ``random.Random`` and computes in float64, so its runs are not the library's
draw for draw; what is checked is that its update rules are the library's and that its runs
follow the same distribution (means within a few standard errors over many seeds).
"""

import math
import statistics

import pytest
import torch

from iql_torch.core.td import expected_sarsa_target
from iql_torch.experiments import plain_loop
from iql_torch.experiments.plain_loop import expected_value, run_plain
from iql_torch.train import TorchLoop, TrainSettings
from iql_torch.world import GridProblem, load_shipped

torch.set_num_threads(1)


def test_truncation_bootstrap_is_the_librarys_expected_sarsa_value():
    g = torch.Generator().manual_seed(0)
    for _ in range(50):
        q = torch.randn(8, generator=g).round(decimals=2)
        legal = torch.rand(8, generator=g) < 0.6
        legal[int(torch.randint(8, (1,), generator=g))] = True
        eps = float(torch.rand(1, generator=g))
        want = expected_sarsa_target(torch.zeros(1), q[None], legal[None], torch.tensor([eps]), torch.ones(1),
                                     torch.zeros(1, dtype=torch.bool))
        got = expected_value(q.tolist(), legal.nonzero().flatten().tolist(), eps)
        assert math.isclose(got, float(want), rel_tol=1e-5, abs_tol=1e-5)


def _z(a, b):
    se = math.sqrt(statistics.pvariance(a) / len(a) + statistics.pvariance(b) / len(b))
    return abs(statistics.mean(a) - statistics.mean(b)) / max(se, 1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("algo,max_steps", [("cql", None), ("sarsa", None), ("iql", None), ("sarsa", 12)])
def test_plain_loop_runs_follow_the_librarys_distribution(algo, max_steps):
    """64 seeds each; a rule that differed (e.g. another target at a truncation) moves the means."""
    grid, rows = load_shipped("empty-8-8")
    row, n, episodes = rows[0], 64, 300
    plain = [run_plain(grid.obstacles.tolist(), row.start, row.goal, algo, seed=s, max_episodes=episodes,
                       max_steps=max_steps) for s in range(n)]
    cap = {} if max_steps is None else {"max_steps": max_steps}
    p = GridProblem.build(grid, starts=row.start, goals=row.goal, batch_size=n, **cap)
    lib = TorchLoop(p, algo, TrainSettings(max_episodes=episodes, history=False), seed=1000).run().metrics
    for key in ("total_steps", "episodes"):
        z = _z([float(r[key]) for r in plain], lib[key].double().tolist())
        assert z < 4.5, f"{algo} {key}: plain and library means differ by {z:.1f} standard errors"
    assert abs(sum(r["converged"] for r in plain) - int(lib["converged"].sum())) <= 0.15 * n


@pytest.mark.parametrize("algo", ["sarsa", "cql"])
def test_sarsa_bootstraps_on_the_expected_value_at_every_truncation_and_only_there(monkeypatch, algo):
    calls = []
    real = plain_loop.expected_value
    monkeypatch.setattr(plain_loop, "expected_value", lambda *a: calls.append(a) or real(*a))
    grid, rows = load_shipped("empty-8-8")
    # a step cap of 3 on a 7-move path: every episode is truncated
    out = plain_loop.run_plain(grid.obstacles.tolist(), (0, 0), (7, 7), algo, seed=0, max_episodes=40, max_steps=3)
    assert out["total_steps"] == 3 * 40
    assert len(calls) == (40 if algo == "sarsa" else 0)
