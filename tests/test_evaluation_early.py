"""Evaluation that stops early: each row's optimum in a few batched searches (world.row_path_lengths) and a greedy
episode of the library's nets ended at its first revisit, against one planner call per row and the full-cap
rollout."""

import pytest
import torch
from tensordict.nn import TensorDictModule

from iql_torch.experiments.evaluate import evaluate_policy, scenario_pool
from iql_torch.rl import VINQ, MapPoolEnv
from iql_torch.world import row_path_lengths, shortest_path_lengths

torch.set_num_threads(1)


def test_row_path_lengths_are_one_call_per_row_bit_for_bit():
    pool = scenario_pool("maze-32-32-2", rows=30)  # rows (map, start cell, goal cell)
    maze, w = pool.obstacles[0], pool.obstacles.shape[-1]
    starts = [(c % w, c // w) for c in pool.rows[:, 1].tolist()]
    goals = [(c % w, c // w) for c in pool.rows[:, 2].tolist()]
    # repeats: the same row twice, a start shared with another goal, a goal shared with another start
    starts += [starts[0], starts[1], starts[3]]
    goals += [goals[0], goals[2], goals[4]]
    g = torch.Generator().manual_seed(0)
    other = torch.rand(32, 32, generator=g) < 0.25
    other[0, 0] = other[31, 31] = other[5, 7] = False
    obstacles = [maze] * len(starts) + [other, other, other]  # a second map, its rows batched apart
    starts += [(0, 0), (0, 0), (7, 5)]
    goals += [(31, 31), (7, 5), (7, 5)]  # the last: start is goal
    obstacles = torch.stack([torch.as_tensor(o) for o in obstacles])
    got = row_path_lengths(obstacles, starts, goals)
    want = torch.cat([shortest_path_lengths(obstacles[i], [starts[i]], [goals[i]]) for i in range(len(starts))])
    assert torch.equal(got, want) and got[-1] == 0.0 and bool(torch.isfinite(got[:30]).all())
    # the other move rules too
    for kw in (dict(corner_cutting=True), dict(diagonal=False)):
        got = row_path_lengths(obstacles[-6:], starts[-6:], goals[-6:], **kw)
        want = torch.cat([shortest_path_lengths(obstacles[i], [starts[i]], [goals[i]], **kw)
                          for i in range(len(starts) - 6, len(starts))])
        assert torch.equal(got, want)


def test_row_path_lengths_refuse_mismatched_rows():
    with pytest.raises(ValueError, match="2 maps need 2 starts and goals"):
        row_path_lengths(torch.zeros(2, 3, 3, dtype=torch.bool), [(0, 0)], [(1, 1)])
    with pytest.raises(ValueError, match="bool"):
        row_path_lengths(torch.zeros(2, 3, 3), [(0, 0), (0, 0)], [(1, 1), (1, 1)])


def _stepped_to_cap(net):
    """The same net behind a module evaluate_policy does not know: its episodes run to their step cap."""
    return TensorDictModule(net.module, in_keys=list(net.in_keys), out_keys=list(net.out_keys))


def test_early_stops_give_the_full_cap_rollouts_rows():
    torch.manual_seed(3)
    net = VINQ(8, k=6, hidden=4, init="shifts", boundary="frame", terminal="goal", kernel="fixed", discount=0.9)
    early = evaluate_policy(net, "random:7x7:0.2", episodes=24, seed=5)
    full = evaluate_policy(_stepped_to_cap(net), "random:7x7:0.2", episodes=24, seed=5)
    keys = ("start", "goal", "optimum", "reached", "steps", "moves", "octile", "gap")
    assert [[r[k] for k in keys] for r in early["rows"]] == [[r[k] for k in keys] for r in full["rows"]]
    reached = [r["reached"] for r in early["rows"]]
    assert any(reached) and not all(reached)  # some finish, some loop (steps = the cap of 4 * 7 * 7)
    assert {r["steps"] for r in early["rows"] if not r["reached"]} == {196}
    for r in early["rows"]:  # each optimum is the planner's own for the row
        grid = MapPoolEnv("random:7x7:0.2", 1, seed=5 + r["row"]).problem.obstacles[0]
        assert r["optimum"] == float(shortest_path_lengths(grid, [r["start"]], [r["goal"]])[0])


def test_pool_optimum_is_the_planners_length_of_each_draw():
    from iql_torch.rl import pool_optimum
    got = pool_optimum("random:6x6:0.2", episodes=5, seed=2)
    env = MapPoolEnv("random:6x6:0.2", 5, seed=2)
    xy = [(int(c) % 6, int(c) // 6) for c in env.state.cell], [(int(c) % 6, int(c) // 6) for c in env.state.goal]
    want = torch.cat([shortest_path_lengths(env.problem.obstacles[i], [xy[0][i]], [xy[1][i]]) for i in range(5)])
    assert torch.equal(got, want)
