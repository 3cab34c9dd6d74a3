"""Regression tests for defects found in the review of the day's merges (hand-computed values)."""

import pytest
import torch

from iql_torch.core.ebu import ebu_targets
from iql_torch.rl import GridWorldEnv, make_pipeline


def test_forced_backtracking_does_not_sweep_a_cql_table():
    # make_pipeline(backtracking=True) records every env's chains (for a replay buffer) but a
    # CQL env must keep its plain TD updates: 0 -> 1 -> 2 (goal) east, reward -1, alpha 0.1.
    env = GridWorldEnv(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0), batch_size=[2])
    pipe = make_pipeline(env, ["cql", "iql"], backtracking=True)
    td = pipe.env.reset()
    for _ in range(2):
        td = pipe.env.step(td.set("action", torch.tensor([0, 0])))
        chains = pipe.learner.update(td)
        td = td["next"].clone()
    assert chains.shape == (4,)  # both envs' chains are handed over
    q = pipe.q.table[:, :, 0]
    # CQL: Q(0,E) = 0.1 * -1 = -0.1; Q(1,E) = 0.1 * -1 = -0.1 (goal: no bootstrap)
    assert q[0].tolist() == pytest.approx([-0.1, -0.1, 0.0])
    # IQL: then the sweep, last transition first: Q(1,E) = -0.1 + 0.1 * (-1 + 0.1) = -0.19,
    # Q(0,E) = -0.1 + 0.1 * (-1 + 0.99 * max(0, ...) + 0.1) = -0.19 (Q(1, other moves) = 0)
    assert q[1].tolist() == pytest.approx([-0.19, -0.19, 0.0])


def _one_episode(action):
    q = torch.tensor([[[1.0, 2.0], [0.0, 0.0]]])
    return (q, action, -torch.ones(1, 2), torch.ones(1, 2, 2, dtype=torch.bool),
            torch.tensor([[False, True]]), torch.tensor([[True, True]]))


def test_ebu_targets_refuse_an_action_out_of_range_on_a_real_transition():
    with pytest.raises(ValueError, match=r"action\[0, 1\] = 2 is not an action index in \[0, 2\)"):
        ebu_targets(*_one_episode(torch.tensor([[0, 2]])), gamma=1.0, beta=1.0)
    with pytest.raises(ValueError, match="action must be an integer tensor"):
        ebu_targets(*_one_episode(torch.tensor([[0.0, 1.0]])), gamma=1.0, beta=1.0)
    # junk at padding is fine: mask off the second transition
    q, a, r, legal, term, _ = _one_episode(torch.tensor([[1, 99]]))
    y = ebu_targets(q, a, r, legal, term, torch.tensor([[True, False]]), gamma=1.0, beta=1.0)
    assert y.tolist() == [[-1.0 + 2.0, 0.0]]  # r_0 + max(1, 2); nothing past the padding


def test_heuristic_q_init_refuses_a_problem_with_goals_drawn_per_episode():
    # goal_cell is -1 there: the table used to aim at the cell "-1" (x = W - 1, y = -1) silently
    from iql_torch.learn import AlgoConfig, heuristic_q
    from iql_torch.world import GridProblem

    p = GridProblem.build(torch.zeros(1, 3, dtype=torch.bool), starts=None, goals=None)
    with pytest.raises(ValueError, match=r"q_init='octile' \(env 0\).*draws every episode's goal"):
        heuristic_q(p, [AlgoConfig(q_init="octile", gamma=1.0)])
    q = heuristic_q(p, [AlgoConfig(q_init=-2.0)])  # a scalar q_init is fine
    assert q.unique().tolist() == [-2.0]


def test_map_networks_refuse_a_position_off_the_map():
    # (-1, 0) used to read column W - 1 (the other side of the map) silently; (3, 0) an IndexError
    from iql_torch.rl import ConvQ, VINQ
    from iql_torch.rl.planners import ConvQNet

    grid = torch.zeros(1, 3, 2, 3)
    for x, y in ((-1, 0), (3, 0), (0, 2)):
        with pytest.raises(ValueError, match=rf"position \(x, y\) = \({x}, {y}\) \(row 0\) is off the 3x2 map"):
            ConvQNet(4, (2,))(grid, torch.tensor([[x, y]]))
    from tensordict import TensorDict
    td = TensorDict({"map": grid, "position": torch.tensor([[2, 1]])}, [1])
    assert ConvQ(4, (2,))(td)["action_value"].shape == (1, 4) and VINQ(4, k=2)(td)["action_value"].shape == (1, 4)
    with pytest.raises(ValueError, match="position must be integer"):
        ConvQNet(4, (2,))(grid, torch.tensor([[0.0, 0.0]]))


@pytest.mark.parametrize("rows", ["2", 0, True, None])
def test_bench_maps_multi_names_a_bad_rows(rows):
    # a string used to die in `len(scenarios) < rows` with "'<' not supported between ..."
    from iql_torch.experiments import run_bench_maps
    from iql_torch.train import TrainSettings

    with pytest.raises(ValueError, match=rf"rows must be an int >= 1, got {rows!r}"):
        run_bench_maps("empty-8-8", rows=rows, train=TrainSettings(max_episodes=10))


def test_one_hot_q_refuses_cells_and_goals_off_the_table():
    # OneHotQNet(4 cells of a 2x2 grid): cell -1 used to read row 3, goal x = 2 the next row's cell
    from iql_torch.rl.nets import OneHotQNet

    net = OneHotQNet(4, 1, init=None)
    net.weight.data[:, 0] = torch.arange(4.0)
    assert net(torch.tensor([3, 0])).flatten().tolist() == [3.0, 0.0]
    with pytest.raises(ValueError, match=r"observation \(cell\) outside \[0, 4\)"):
        net(torch.tensor([-1]))
    g = OneHotQNet(4, 1, goal_width=2, init=None)
    g.weight.data[:, 0] = torch.arange(16.0)
    # cell 1 with goal (x, y) = (1, 1) = cell 3: row 1 * 4 + 3 = 7
    assert g(torch.tensor([1]), torch.tensor([[1, 1]])).flatten().tolist() == [7.0]
    with pytest.raises(ValueError, match="goal off the 2-wide grid"):
        g(torch.tensor([1]), torch.tensor([[2, 0]]))
    with pytest.raises(ValueError, match="goal_width must be the grid width"):
        OneHotQNet(6, 1, goal_width=4)


def test_visit_counts_and_episode_gif_refuse_cells_off_the_grid(tmp_path):
    # visit_counts([(2, 0)], (2, 2)) used to count cell 2 = (0, 1): x wrapped into the next row
    from iql_torch.viz import episode_gif, visit_counts
    from iql_torch.world import GridProblem

    assert visit_counts([(1, 0), (0, 1), (0, 1)], (2, 2)).tolist() == [0, 1, 2, 0]
    with pytest.raises(ValueError, match=r"cells\[1\] = \(2, 0\) is off the 2x2 grid"):
        visit_counts([(0, 0), (2, 0)], (2, 2))
    p = GridProblem.build(torch.zeros(2, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
    with pytest.raises(ValueError, match=r"cells\[2\] = \(3, 0\) is not an \(x, y\) on the 3x2 grid"):
        episode_gif(None, p, tmp_path / "e.gif", cells=[(0, 0), (1, 0), (3, 0)], dpi=30)


def test_make_pipeline_names_a_bad_backtracking_argument():
    env = GridWorldEnv(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
    with pytest.raises(ValueError, match=r"backtracking=False, but env 0's config backtracks"):
        make_pipeline(env, "iql", backtracking=False)
    with pytest.raises(TypeError, match=r"backtracking must be None, True or False, got 'yes'"):
        make_pipeline(env, "iql", backtracking="yes")
    pipe = make_pipeline(env, "cql", backtracking=False)  # nothing to sweep: fine
    assert pipe.backtracking is None and pipe.learner is not None


def test_backtracking_first_call_without_steps_is_a_clear_error():
    # [B, 0] on the first call used to be an IndexError from td[:, 0]; later ones return no chains
    from iql_torch.rl import Backtracking

    env = GridWorldEnv(torch.zeros(1, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
    td = env.rollout(2, lambda td: td.set("action", torch.tensor([0])), break_when_any_done=False)
    bt = Backtracking(batch=1, capacity=4)
    with pytest.raises(ValueError, match=r"at least one step, got \(1, 0\)"):
        bt(td[:, :0])
    assert bt(td)["chain_step"].tolist() == [0, 1]  # east, east: the goal
    assert bt(td[:, :0]).shape == (0,)
