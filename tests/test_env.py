"""GridWorldEnv: dynamics, rewards, episodes, observations, validation, TorchRL plumbing,
slips, random starts and seeding, on tiny hand-made maps with hand-computed answers."""

import pytest
import torch

torch.set_num_threads(1)

from hypothesis import HealthCheck, assume, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.envs.utils import RandomPolicy, check_env_specs, step_mdp  # noqa: E402

from iql_torch.world import planner as planning  # noqa: E402
from iql_torch.core.choices import RewardConfig  # noqa: E402
from iql_torch.core.grid import SQRT2, action_deltas, slip_actions  # noqa: E402
from iql_torch.core.rng import Lane, choose_index, uniform  # noqa: E402
from iql_torch.rl import GridWorldEnv  # noqa: E402
from iql_torch.world import EndpointError, GridMap, GridProblem  # noqa: E402

from helpers import grid  # noqa: E402

E, NE, N, NW, W, SW, S, SE = range(8)
E4, N4, W4, S4 = range(4)


def open_grid(h: int, w: int) -> torch.Tensor:
    return torch.zeros(h, w, dtype=torch.bool)


def step(env: GridWorldEnv, actions) -> TensorDict:
    """One env.step with the given actions (one int for all envs, or one per env); the 'next' td, with the env's
    book-keeping beside it (``"moved"``: env.last_moved, ``"rng"``: its state's key; no observations)."""
    a = torch.as_tensor(actions, dtype=torch.int64).expand(env.batch_size).clone()
    td = TensorDict({"action": a}, batch_size=env.batch_size)
    out = env.step(td)["next"]
    assert "moved" not in out.keys() and "rng" not in out.keys()
    return out.set("moved", env.last_moved).set("rng", torch.stack((env.state.rng_seed, env.state.rng_counter), -1))


def reward(td) -> list:
    return td["reward"].squeeze(-1).tolist()


def flags(td, key) -> list:
    return td[key].squeeze(-1).tolist()


# --------------------------------------------------------------------------- moves


def test_eight_moves_from_centre():
    env = GridWorldEnv(open_grid(5, 5), starts=(2, 2), goals=(0, 4), batch_size=8)
    env.reset()
    out = step(env, torch.arange(8))
    assert out["position"].tolist() == [[3, 2], [3, 1], [2, 1], [1, 1], [1, 2], [1, 3], [2, 3], [3, 3]]
    assert reward(out) == pytest.approx([-1, -SQRT2] * 4)
    assert out["moved"].tolist() == pytest.approx([1, SQRT2] * 4)
    assert not out["done"].any()


def test_four_moves_from_centre():
    env = GridWorldEnv(open_grid(5, 5), starts=(2, 2), goals=(0, 4), batch_size=4, n_actions=4)
    env.reset()
    out = step(env, torch.arange(4))
    assert out["position"].tolist() == [[3, 2], [2, 1], [1, 2], [2, 3]]
    assert reward(out) == pytest.approx([-1.0] * 4)
    assert out["action_mask"].shape == (4, 4)
    assert env.action_spec.space.n == 4


def test_bumps_at_border_stay_in_place_with_penalty():
    env = GridWorldEnv(open_grid(3, 3), starts=(0, 0), goals=(2, 2), batch_size=5)
    env.reset()
    out = step(env, [W, N, NW, NE, SW])
    assert out["position"].tolist() == [[0, 0]] * 5
    assert reward(out) == pytest.approx([-6, -6, -SQRT2 - 5, -SQRT2 - 5, -SQRT2 - 5])
    assert out["moved"].tolist() == [0.0] * 5
    # the far corner too
    env = GridWorldEnv(open_grid(3, 3), starts=(2, 2), goals=(0, 0), batch_size=3)
    env.reset()
    out = step(env, [E, S, SE])
    assert out["position"].tolist() == [[2, 2]] * 3
    assert reward(out) == pytest.approx([-6, -6, -SQRT2 - 5])


def test_bump_into_obstacle():
    obs = grid(
        "...",
        ".#.",
        "...",
    )
    env = GridWorldEnv(obs, starts=[(0, 1), (1, 0), (0, 0)], goals=(2, 2))
    env.reset()
    out = step(env, [E, S, SE])  # each straight/diagonal into the centre block
    assert out["position"].tolist() == [[0, 1], [1, 0], [0, 0]]
    assert reward(out) == pytest.approx([-6, -6, -SQRT2 - 5])
    assert out["moved"].tolist() == [0.0] * 3


@pytest.mark.parametrize("corner_cutting", [False, True])
def test_corner_rule(corner_cutting):
    obs = grid(
        ".#.",
        "...",
    )
    # from (0, 0), SE to (1, 1) passes the blocked (1, 0); from (2, 0), SW to (1, 1) too
    env = GridWorldEnv(obs, starts=[(0, 0), (2, 0), (0, 1)], goals=(2, 1), corner_cutting=corner_cutting)
    env.reset()
    mask = env.reset()["action_mask"]
    out = step(env, [SE, SW, NE])  # (0, 1) NE -> (1, 0) is the blocked cell itself
    if corner_cutting:
        assert out["position"].tolist() == [[1, 1], [1, 1], [0, 1]]
        assert reward(out) == pytest.approx([-SQRT2, -SQRT2, -SQRT2 - 5])
        assert mask[0, SE] and mask[1, SW]
    else:
        assert out["position"].tolist() == [[0, 0], [2, 0], [0, 1]]
        assert reward(out) == pytest.approx([-SQRT2 - 5] * 3)
        assert not mask[0, SE] and not mask[1, SW]
    assert not mask[2, NE]


# --------------------------------------------------------------------------- rewards


def test_octile_rewards_straight_diagonal_bump_goal():
    env = GridWorldEnv(open_grid(2, 3), starts=[(0, 0), (0, 0), (0, 0), (1, 1), (1, 0)], goals=(2, 1))
    env.reset()
    out = step(env, [E, SE, N, E, SE])  # straight, diagonal, bump, straight into goal, diagonal into goal
    assert reward(out) == pytest.approx([-1, -SQRT2, -6, -1, -SQRT2])
    assert flags(out, "terminated") == [False, False, False, True, True]


def test_paper_rewards_straight_diagonal_bump_goal():
    env = GridWorldEnv(
        open_grid(2, 3), starts=[(0, 0), (0, 0), (0, 0), (1, 1), (1, 0)], goals=(2, 1), reward="paper"
    )
    env.reset()
    out = step(env, [E, SE, N, E, SE])
    assert reward(out) == pytest.approx([-0.01, -0.01, -1.01, 0.99, 0.99])


def test_per_env_rewards_and_custom_config():
    custom = RewardConfig(goal=10.0, straight=-2.0, diagonal=-3.0, bump=-7.0)
    env = GridWorldEnv(open_grid(2, 3), starts=(0, 0), goals=(2, 1), reward=["octile", "paper", custom])
    expect = torch.tensor([[0, -1, -SQRT2, -5], [1, -0.01, -0.01, -1], [10, -2, -3, -7]])
    assert torch.allclose(env.problem.reward, expect)
    env.reset()
    out = step(env, N)
    assert reward(out) == pytest.approx([-6, -1.01, -9])


# --------------------------------------------------------------------------- episodes


def test_termination_at_goal():
    env = GridWorldEnv(open_grid(1, 3), starts=(0, 0), goals=(2, 0))
    env.reset()
    out = step(env, E)
    assert flags(out, "done") == [False] and flags(out, "terminated") == [False]
    out = step(env, E)
    assert out["position"].tolist() == [[2, 0]]
    assert flags(out, "done") == [True]
    assert flags(out, "terminated") == [True]
    assert flags(out, "truncated") == [False]
    assert reward(out) == pytest.approx([-1.0])


def test_truncation_at_max_steps_and_not_when_goal_on_last_step():
    # env 0 wanders (bumps), env 1 reaches the goal exactly on step max_steps = 3
    env = GridWorldEnv(open_grid(1, 4), starts=(0, 0), goals=(3, 0), batch_size=2, max_steps=3)
    env.reset()
    for _ in range(2):
        out = step(env, [W, E])
        assert not out["done"].any()
    out = step(env, [W, E])
    assert flags(out, "truncated") == [True, False]
    assert flags(out, "terminated") == [False, True]
    assert flags(out, "done") == [True, True]
    assert env.state.t.tolist() == [3, 3]


def test_per_env_max_steps():
    env = GridWorldEnv(open_grid(1, 4), starts=(0, 0), goals=(3, 0), batch_size=2, max_steps=[1, 2])
    env.reset()
    assert flags(step(env, W), "truncated") == [True, False]
    env.reset()
    assert env.problem.max_steps.tolist() == [1, 2]
    assert GridWorldEnv(open_grid(3, 4), starts=(0, 0), goals=(3, 0)).problem.max_steps.tolist() == [4 * 12]


def test_partial_reset_leaves_others_untouched():
    env = GridWorldEnv(open_grid(3, 3), starts=(0, 0), goals=(2, 2), batch_size=3)
    env.reset()
    step(env, E)
    step(env, S)
    assert env.cell_to_xy(env.state.cell).tolist() == [[1, 1]] * 3
    counters = env.state.rng_counter.clone()
    td = TensorDict(
        {"_reset": torch.tensor([[True], [False], [True]]), "done": torch.zeros(3, 1, dtype=torch.bool)},
        batch_size=[3],
    )
    out = env._reset(td)
    assert out["position"].tolist() == [[0, 0], [1, 1], [0, 0]]
    assert env.state.t.tolist() == [0, 2, 0]
    assert env.state.rng_counter.tolist() == counters.tolist()  # a reset draws no step numbers
    assert not out["done"].any()
    # through the public reset too
    step(env, E)
    out = env.reset(TensorDict({"_reset": torch.tensor([[False], [True], [False]])}, batch_size=[3]))
    assert env.cell_to_xy(env.state.cell).tolist() == [[1, 0], [0, 0], [1, 0]]
    assert env.state.t.tolist() == [1, 0, 1]


def test_partial_step_mask():
    env = GridWorldEnv(open_grid(3, 3), starts=(0, 0), goals=(2, 2), batch_size=2)
    env.reset()
    td = TensorDict({"action": torch.tensor([E, E]), "_step": torch.tensor([True, False])}, batch_size=[2])
    out = env._step(td)
    assert out["position"].tolist() == [[1, 0], [0, 0]]
    assert reward(out) == pytest.approx([-1.0, 0.0])
    assert env.state.t.tolist() == [1, 0] and env.state.rng_counter.tolist() == [1, 0]


# --------------------------------------------------------------------------- observations


def test_observations_xy_and_flat_cell():
    obs = grid(
        ".....",
        ".#...",
        ".....",
    )  # H = 3, W = 5
    env = GridWorldEnv(obs, starts=[(4, 0), (0, 2)], goals=[(3, 2), (4, 1)], seed=0)
    td = env.reset()
    assert td["position"].tolist() == [[4, 0], [0, 2]]
    assert td["goal"].tolist() == [[3, 2], [4, 1]]
    assert td["observation"].tolist() == [0 * 5 + 4, 2 * 5 + 0]
    assert env.last_moved.tolist() == [0.0, 0.0]
    assert env.state.rng_seed.tolist() == [0, 1] and env.state.rng_counter.tolist() == [0, 0]
    assert env.problem.goal_cell.tolist() == [2 * 5 + 3, 1 * 5 + 4]
    assert env.problem.start_cell.tolist() == [4, 10]
    out = step(env, [SW, NE])
    assert out["position"].tolist() == [[3, 1], [0, 2]]  # env 1's NE hits the block at (1, 1)
    assert out["observation"].tolist() == env.xy_to_cell(out["position"]).tolist()
    assert env.cell_to_xy(out["observation"]).tolist() == out["position"].tolist()
    assert out["rng"].tolist() == [[0, 1], [1, 1]]


def test_action_mask_equals_legal_moves():
    obs = grid(
        "..#",
        "...",
        "#..",
    )
    env = GridWorldEnv(obs, starts=[(1, 1), (0, 0), (2, 2)], goals=(2, 1))
    td = env.reset()
    m = td["action_mask"]
    # centre: N-E corner (2, 0) and S-W corner (0, 2) blocked; NE/SW are blocked targets
    assert m[0].tolist() == [True, False, True, True, True, False, True, True]
    # (0, 0): E, S and SE (both orthogonals free) only
    assert m[1].nonzero().flatten().tolist() == [E, S, SE]
    # (2, 2): N, W, NW; corner rule blocks nothing here
    assert m[2].nonzero().flatten().tolist() == [N, NW, W]
    # the mask predicts exactly which moves bump
    for a in range(8):
        env.reset()
        out = step(env, a)
        moved = out["moved"] > 0
        assert moved.tolist() == m[:, a].tolist()


def test_action_mask_transform_gives_masked_sampling():
    from torchrl.envs import ActionMask, TransformedEnv

    base = GridWorldEnv(grid("..#.", "....", "#..."), goals=(3, 2), batch_size=6, max_steps=15)
    env = TransformedEnv(base, ActionMask())
    check_env_specs(env)
    r = env.rollout(80, break_when_any_done=False)
    assert r["action_mask"].gather(-1, r["action"].unsqueeze(-1)).all()
    assert (r["next", "position"] != r["position"]).any(-1).all()  # so no move ever bumps
    # the base env's own spec is unmasked: all headings are sampled
    r = base.rollout(80, break_when_any_done=False)
    assert not r["action_mask"].gather(-1, r["action"].unsqueeze(-1)).all()


def test_per_env_maps_and_goals_in_one_batch():
    a = grid(
        "...",
        "...",
    )
    b = grid(
        ".#.",
        "...",
    )
    env = GridWorldEnv(torch.stack([a, b]), starts=(0, 0), goals=[(2, 0), (2, 1)])
    assert env.problem.map_index.tolist() == [0, 1] and env.problem.tables.n_maps == 2
    env.reset()
    out = step(env, E)
    assert out["position"].tolist() == [[1, 0], [0, 0]]
    assert reward(out) == pytest.approx([-1, -6])
    # a list of GridMaps works the same
    env2 = GridWorldEnv([GridMap.from_ascii("...\n..."), GridMap.from_ascii(".#.\n...")], starts=(0, 0), goals=(2, 1))
    assert env2.batch_size == torch.Size([2])
    assert env2.problem.obstacles.tolist() == torch.stack([a, b]).tolist()
    # a shared map has a single table
    env3 = GridWorldEnv(a, starts=(0, 0), goals=(2, 1), batch_size=4)
    assert env3.problem.tables.n_maps == 1 and env3.problem.map_index.tolist() == [0] * 4


def test_gridmap_input_and_render():
    m = GridMap.from_ascii("..#\n...")
    env = GridWorldEnv(m, starts=(0, 0), goals=(2, 1))
    env.reset()
    assert env.render(mode="ascii") == "A.#\n..G"
    step(env, E)
    assert env.render(mode="ascii") == "SA#\n..G"
    img = env.render(scale=2)
    assert img.shape == (4, 6, 3) and img.dtype.name == "uint8"
    with pytest.raises(ValueError, match="mode must be 'rgb' or 'ascii', got 'svg'"):
        env.render(mode="svg")


# --------------------------------------------------------------------------- validation


def test_endpoint_on_obstacle():
    obs = grid("..#", "...")
    with pytest.raises(EndpointError, match=r"env 1.*goal.*\(2, 0\).*obstacle"):
        GridWorldEnv(obs, starts=(0, 0), goals=[(2, 1), (2, 0)])
    with pytest.raises(EndpointError, match=r"env 0.*start.*\(2, 0\).*obstacle") as info:
        GridWorldEnv(obs, starts=(2, 0), goals=(0, 0))
    assert info.value.endpoint == "start" and info.value.cell == (2, 0)
    with pytest.raises(EndpointError, match=r"env 0 \(map 'ascii'\): goal") as info:
        GridWorldEnv(GridMap.from_ascii("..#\n..."), starts=(0, 0), goals=(2, 0))
    assert info.value.endpoint == "goal" and info.value.cell == (2, 0)


@pytest.mark.parametrize("bad", [(-1, 0), (3, 0), (0, 2), (0, -1)])
def test_endpoint_off_grid(bad):
    obs = open_grid(2, 3)
    with pytest.raises(EndpointError, match=rf"env 0.*start.*\({bad[0]}, {bad[1]}\).*off"):
        GridWorldEnv(obs, starts=bad, goals=(0, 0))
    with pytest.raises(EndpointError, match=rf"env 1.*goal.*\({bad[0]}, {bad[1]}\).*off"):
        GridWorldEnv(obs, starts=(1, 1), goals=[(0, 0), bad])
    assert issubclass(EndpointError, ValueError)


def test_unreachable_goal():
    obs = grid(
        "..#.",
        "..#.",
    )
    with pytest.raises(EndpointError, match=r"env 0.*goal.*\(3, 1\).*unreachable.*start.*\(0, 0\)"):
        GridWorldEnv(obs, starts=(0, 0), goals=(3, 1))
    # corner cutting does not get through a full wall; diagonal gap does
    obs = grid(
        ".#",
        "#.",
    )
    with pytest.raises(EndpointError, match=r"goal .*\(1, 1\) is unreachable from start"):
        GridWorldEnv(obs, starts=(0, 0), goals=(1, 1))
    GridWorldEnv(obs, starts=(0, 0), goals=(1, 1), corner_cutting=True)
    # random starts need at least one cell that reaches the goal
    with pytest.raises(EndpointError, match="no free cell"):
        GridWorldEnv(grid(".#.", "##."), goals=(0, 0))
    with pytest.raises(EndpointError, match="goal itself"):
        GridWorldEnv(open_grid(2, 2), starts=(1, 1), goals=(1, 1))


def test_bad_shapes_and_dtypes():
    obs = open_grid(3, 3)
    with pytest.raises(TypeError, match="starts"):
        GridWorldEnv(obs, starts=torch.tensor([[0.0, 0.0]]), goals=(2, 2))
    with pytest.raises(TypeError, match="starts"):
        GridWorldEnv(obs, starts=(0.0, 1.0), goals=(2, 2))
    with pytest.raises(ValueError, match="goals"):
        GridWorldEnv(obs, starts=(0, 0), goals=torch.tensor([[2, 2, 0]]))
    with pytest.raises(ValueError, match="goals"):
        GridWorldEnv(obs, starts=(0, 0), goals=[(2, 2, 1)])
    with pytest.raises(TypeError, match="bool"):
        GridWorldEnv(torch.zeros(3, 3), starts=(0, 0), goals=(2, 2))
    with pytest.raises(ValueError, match="grid_map"):
        GridWorldEnv(torch.zeros(3, dtype=torch.bool), starts=(0, 0), goals=(2, 0))
    with pytest.raises(ValueError, match="same height and width"):
        GridWorldEnv([open_grid(2, 2), open_grid(2, 3)], starts=(0, 0), goals=(1, 1))
    with pytest.raises(TypeError, match="grid_map"):
        GridWorldEnv("....", starts=(0, 0), goals=(1, 0))
    with pytest.raises(ValueError, match="goals"):
        GridWorldEnv(obs, starts=(0, 0))
    with pytest.raises(ValueError, match="n_actions"):
        GridWorldEnv(obs, starts=(0, 0), goals=(2, 2), n_actions=6)
    with pytest.raises(ValueError, match="preset"):
        GridWorldEnv(obs, starts=(0, 0), goals=(2, 2), reward="nope")
    with pytest.raises(ValueError, match="slip_prob"):
        GridWorldEnv(obs, starts=(0, 0), goals=(2, 2), slip_prob=1.5)
    with pytest.raises(ValueError, match="max_steps"):
        GridWorldEnv(obs, starts=(0, 0), goals=(2, 2), max_steps=0)
    with pytest.raises(TypeError, match="max_steps"):
        GridWorldEnv(obs, starts=(0, 0), goals=(2, 2), max_steps=2.5)


def test_batch_mismatch_names_the_argument():
    obs = open_grid(3, 3)
    with pytest.raises(ValueError, match="starts"):
        GridWorldEnv(obs, starts=[(0, 0), (0, 1)], goals=[(2, 2), (2, 1), (2, 0)])
    with pytest.raises(ValueError, match="goals"):
        GridWorldEnv(obs, starts=(0, 0), goals=[(2, 2), (2, 1)], batch_size=3)
    with pytest.raises(ValueError, match="grid_map"):
        GridWorldEnv(torch.stack([obs, obs]), starts=(0, 0), goals=(2, 2), batch_size=3)
    with pytest.raises(ValueError, match="reward"):
        GridWorldEnv(obs, starts=(0, 0), goals=(2, 2), batch_size=3, reward=["octile", "paper"])
    with pytest.raises(ValueError, match="slip_prob"):
        GridWorldEnv(obs, starts=(0, 0), goals=(2, 2), batch_size=3, slip_prob=torch.tensor([0.1, 0.2]))
    with pytest.raises(ValueError, match="batch_size"):
        GridWorldEnv(obs, starts=(0, 0), goals=(2, 2), batch_size=(2, 3))
    # singletons broadcast
    env = GridWorldEnv(obs, starts=[(0, 0)], goals=[(2, 2), (2, 1), (2, 0)], reward=["paper"])
    assert env.batch_size == torch.Size([3]) and env.problem.start_cell.tolist() == [0, 0, 0]


def test_the_env_is_a_shell_around_its_problem():
    obs = grid("....", ".#..")
    kwargs = dict(goals=[(3, 1), (0, 0)], slip_prob=0.2, max_steps=9, reward=["octile", "paper"])
    env = GridWorldEnv(obs, **kwargs)
    p = env.problem
    assert isinstance(p, GridProblem)
    built = GridProblem.build(obs, **kwargs)  # the same validation and description
    for name in ("obstacles", "map_index", "start_cell", "goal_cell", "start_candidates", "reward", "max_steps",
                 "slip_prob"):
        assert torch.equal(getattr(p, name), getattr(built, name)), name
    assert p.start_cell.tolist() == [-1, -1] and p.goal_cell.tolist() == [7, 0]
    assert p.max_steps.tolist() == [9, 9] and p.slip_prob.tolist() == pytest.approx([0.2, 0.2])
    assert (env.height, env.width, env.n_cells, env.n_actions) == (p.height, p.width, p.n_cells, p.n_actions)
    # the env keeps no copies of the problem's fields: only the problem and its own state
    copied = {"_tables", "_goal_cell", "_goal_xy", "_start_cell", "_reward_params", "_max_steps", "_slip_prob",
              "_map_index", "_obstacles", "_start_cand"}
    assert not copied & set(vars(env))
    with pytest.raises(AttributeError):
        env.problem = built  # read-only
    # a reset there draws the same start cells as a reset here
    mask = torch.ones(2, dtype=torch.bool)
    assert p.reset_cells(mask, env.state.rng_seed, env.state.rng_counter).tolist() == env.reset()["observation"].tolist()
    fixed = GridWorldEnv(obs, starts=(0, 0), goals=(3, 1)).problem
    assert fixed.start_cell.tolist() == [0] and fixed.start_candidates is None and fixed.slip_prob is None


def test_inputs_move_to_the_env_device():
    env = GridWorldEnv(open_grid(3, 3), starts=torch.tensor([[0, 0]]), goals=(2, 2), device="cpu")
    assert env.device == torch.device("cpu")
    assert all(t.device.type == "cpu" for t in (env.state.cell, env.problem.goal_cell, env.problem.tables.next_cell))
    assert env.to("cpu") is env


# --------------------------------------------------------------------------- TorchRL plumbing


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(starts=(0, 0), goals=(3, 2)),
        dict(starts=[(0, 0), (1, 0)], goals=[(3, 2), (3, 0)], n_actions=4),
        dict(goals=(3, 2), batch_size=5, slip_prob=0.3, reward="paper"),
    ],
)
def test_check_env_specs(kwargs):
    obs = grid(
        "....",
        ".#..",
        "....",
    )
    env = GridWorldEnv(obs, **kwargs)
    check_env_specs(env)
    spec = env.observation_spec
    B = env.batch_size[0]
    assert set(spec.keys()) == {"observation", "position", "goal", "action_mask"}  # the agent's view only
    assert spec["observation"].shape == (B,) and spec["observation"].space.n == 12
    assert spec["position"].shape == (B, 2) and spec["action_mask"].shape == (B, env.n_actions)
    assert env.action_spec.shape == (B,) and env.action_spec.dtype == torch.int64
    assert env.reward_spec.shape == (B, 1)
    assert set(env.full_done_spec.keys()) == {"done", "terminated", "truncated"}


def test_per_env_maps_check_env_specs():
    env = GridWorldEnv(torch.stack([open_grid(3, 4), grid("....", ".##.", "....")]), goals=(3, 2))
    check_env_specs(env)


def test_rollout_stops_and_auto_resets():
    env = GridWorldEnv(open_grid(3, 3), starts=(0, 0), goals=(2, 2), batch_size=4, max_steps=6)
    r = env.rollout(100)
    assert r.batch_size[0] == 4 and r.batch_size[1] <= 6
    assert r["next", "done"][:, -1].any()
    r = env.rollout(60, break_when_any_done=False)
    assert r.batch_size == torch.Size([4, 60])
    done = r["next", "done"].squeeze(-1)
    assert done.any()
    # after a done step the next root observation is a fresh start; otherwise it carries on
    nxt, root = r["next", "position"][:, :-1], r["position"][:, 1:]
    d = done[:, :-1]
    assert (root[d] == 0).all()
    assert (root[~d] == nxt[~d]).all()
    term = r["next", "terminated"].squeeze(-1)
    assert (r["next", "position"][term] == 2).all()
    assert (r["next", "truncated"].squeeze(-1) <= ~term).all()
    assert env.cell_to_xy(env.problem.goal_cell).tolist() == [[2, 2]] * 4  # buffers untouched by TorchRL's in-place updates


@pytest.mark.parametrize("random_policy", [False, True])
def test_collector(random_policy):
    from torchrl.collectors import Collector

    env = GridWorldEnv(open_grid(4, 4), goals=(3, 3), batch_size=4, max_steps=20, slip_prob=0.1)
    policy = RandomPolicy(env.full_action_spec) if random_policy else None
    collector = Collector(env, policy=policy, frames_per_batch=40, total_frames=120)
    n = 0
    for batch in collector:
        assert batch.numel() == 40
        assert (batch["next", "reward"] < 0).all()  # octile: every move costs
        n += batch.numel()
    collector.shutdown()
    assert n == 120


# --------------------------------------------------------------------------- slip


def test_slip_prob_one_always_turns_to_a_neighbour_about_half_each_way():
    B = 2000
    env = GridWorldEnv(open_grid(5, 5), starts=(2, 2), goals=(0, 4), batch_size=B, slip_prob=1.0, seed=3)
    env.reset()
    out = step(env, N)
    pos = out["position"].tolist()
    assert all(p in ([1, 1], [3, 1]) for p in pos)  # NW or NE, never N
    ne = sum(p == [3, 1] for p in pos) / B
    assert 0.45 < ne < 0.55
    # a turned diagonal move is rewarded as the diagonal it executed
    assert reward(out) == pytest.approx([-SQRT2] * B)


def test_slip_follows_the_random_number_protocol():
    env = GridWorldEnv(open_grid(5, 5), starts=(2, 2), goals=(0, 4), batch_size=64, slip_prob=0.5, seed=11)
    env.reset()
    action = torch.arange(64) % 8
    for _ in range(3):
        seed, counter, cell = env.state.rng_seed.clone(), env.state.rng_counter.clone(), env.state.cell.clone()
        executed = slip_actions(
            action, torch.full((64,), 0.5), uniform(seed, counter, Lane.SLIP), uniform(seed, counter, Lane.SLIP_DIR), 8
        )
        dr, dc = action_deltas(8)
        xy = env.cell_to_xy(cell)
        expect = torch.stack((xy[:, 0] + dc[executed], xy[:, 1] + dr[executed]), -1).clamp(0, 4)
        out = step(env, action)
        assert out["position"].tolist() == expect.tolist()
        assert env.state.rng_counter.tolist() == (counter + 1).tolist()
        assert out["rng"][:, 1].tolist() == (counter + 1).tolist()
        env.reset()


def test_per_env_slip_prob():
    env = GridWorldEnv(open_grid(5, 5), starts=(2, 2), goals=(0, 4), batch_size=2, slip_prob=torch.tensor([0.0, 1.0]))
    for _ in range(5):
        env.reset()
        out = step(env, N)
        assert out["position"][0].tolist() == [2, 1]  # never slips: north
        assert out["position"][1].tolist() in ([1, 1], [3, 1])  # always slips: NW or NE


# --------------------------------------------------------------------------- random starts


def test_random_starts_are_free_reachable_and_never_the_goal():
    obs = grid(
        "...#.",
        ".#.#.",
        "...##",
    )  # the column x = 4, rows 0-1, is cut off from the goal (0, 0)
    B = 300
    env = GridWorldEnv(obs, goals=(0, 0), batch_size=B, max_steps=3)
    assert env.problem.random_start and env.problem.start_cell.tolist() == [-1] * B
    allowed = {(x, y) for y in range(3) for x in range(5) if not obs[y, x]} - {(4, 0), (4, 1), (0, 0)}
    seen = set()
    for _ in range(4):
        td = env.reset()
        cells = {tuple(p) for p in td["position"].tolist()}
        assert cells <= allowed
        seen |= cells
        for _ in range(3):
            step(env, E)
    assert seen == allowed  # every candidate shows up
    cand = env.problem.start_candidates
    assert cand.shape == (B, 15) and cand.sum(-1).tolist() == [len(allowed)] * B


def test_random_start_protocol_and_partial_reset():
    env = GridWorldEnv(open_grid(4, 4), goals=(3, 3), batch_size=6, seed=5)
    step(env, E)
    step(env, E)
    seed, counter = env.state.rng_seed, env.state.rng_counter
    expect = choose_index(env.problem.start_candidates, uniform(seed, counter, Lane.START))
    before = env.state.cell.clone()
    mask = torch.tensor([True, False, True, False, False, True])
    env.reset(TensorDict({"_reset": mask.unsqueeze(-1)}, batch_size=[6]))
    assert env.state.cell.tolist() == torch.where(mask, expect, before).tolist()
    assert env.state.episode_start[mask].tolist() == expect[mask].tolist()
    assert env.state.rng_counter.tolist() == counter.tolist()


# --------------------------------------------------------------------------- seeding


def _trajectory(env: GridWorldEnv, actions: torch.Tensor) -> torch.Tensor:
    """Positions [T, B, 2] of a run with auto-resets, following actions [T, B]."""
    td = env.reset()
    out = []
    for a in actions:
        td["action"] = a
        td, td = env.step_and_maybe_reset(td)
        out.append(td["position"].clone())
    return torch.stack(out)


def _slippery(batch, seed):
    obs = grid(
        ".....",
        ".##..",
        ".....",
        "...#.",
    )
    return GridWorldEnv(obs, goals=(4, 3), batch_size=batch, slip_prob=0.4, max_steps=8, seed=seed)


def test_same_seed_same_episodes():
    actions = torch.randint(0, 8, (60, 3), generator=torch.Generator().manual_seed(0))
    a = _trajectory(_slippery(3, seed=42), actions)
    b = _trajectory(_slippery(3, seed=42), actions)
    assert torch.equal(a, b)
    c = _trajectory(_slippery(3, seed=43), actions)
    assert not torch.equal(a, c)
    # re-seeding an env replays it
    env = _slippery(3, seed=0)
    assert env.set_seed(42) == 45
    assert torch.equal(_trajectory(env, actions), a)


def test_envs_in_a_batch_get_distinct_streams():
    env = _slippery(4, seed=7)
    assert env.state.rng_seed.tolist() == [7, 8, 9, 10]
    actions = torch.full((60, 4), E)
    traj = _trajectory(env, actions)
    for i in range(4):
        for j in range(i):
            assert not torch.equal(traj[:, i], traj[:, j])


def test_env_b_of_a_batch_seeded_s_equals_single_env_seeded_s_plus_b():
    actions = torch.randint(0, 8, (60, 1), generator=torch.Generator().manual_seed(1))
    batch = _trajectory(_slippery(4, seed=10), actions.expand(60, 4))
    for b in range(4):
        single = _trajectory(_slippery(1, seed=10 + b), actions)
        assert torch.equal(batch[:, b], single[:, 0])
    # set_seed on an existing env does the same
    env = _slippery(4, seed=0)
    env.set_seed(10)
    assert torch.equal(_trajectory(env, actions.expand(60, 4)), batch)


def test_set_seeds_explicit():
    env = _slippery(2, seed=0)
    env.set_seeds(torch.tensor([12, 10]))
    actions = torch.randint(0, 8, (40, 1), generator=torch.Generator().manual_seed(2))
    traj = _trajectory(env, actions.expand(40, 2))
    assert torch.equal(traj[:, 0], _trajectory(_slippery(1, seed=12), actions)[:, 0])
    assert torch.equal(traj[:, 1], _trajectory(_slippery(1, seed=10), actions)[:, 0])
    with pytest.raises(ValueError, match="seeds"):
        env.set_seeds([1, 2, 3])


def test_reset_with_seed_is_set_seed_then_reset():
    actions = torch.randint(0, 8, (40, 3), generator=torch.Generator().manual_seed(3))
    expect = _trajectory(_slippery(3, seed=42), actions)
    env = _slippery(3, seed=0)
    _trajectory(env, actions)  # move the streams on
    td = env.reset(seed=42)  # EnvBase.reset hands its keywords to _reset: honoured, not dropped
    assert env.state.rng_seed.tolist() == [42, 43, 44] and env.state.rng_counter.tolist() == [0, 0, 0]
    assert td["observation"].tolist() == _slippery(3, seed=42).reset()["observation"].tolist()
    out = []
    for a in actions:
        td["action"] = a
        _, td = env.step_and_maybe_reset(td)
        out.append(td["position"].clone())
    assert torch.equal(torch.stack(out), expect)
    # per-env seeds, and through a TransformedEnv (which forwards the keyword to the base env)
    from torchrl.envs import StepCounter, TransformedEnv

    env.reset(seed=[5, 9, 7])
    assert env.state.rng_seed.tolist() == [5, 9, 7]
    TransformedEnv(env, StepCounter()).reset(seed=1)
    assert env.state.rng_seed.tolist() == [1, 2, 3]
    # what cannot be honoured is refused
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=2.5)
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=[1, 2])
    with pytest.raises(TypeError, match="unexpected keyword arguments \\['options'\\]"):
        env.reset(options={})


def test_shape_errors_name_the_shape_given():
    env = GridWorldEnv(open_grid(3, 3), starts=(0, 0), goals=(2, 2), batch_size=2)
    td = env.reset()
    with pytest.raises(ValueError, match=r"batch_size.*\(2, 3\)"):
        GridWorldEnv(open_grid(3, 3), starts=(0, 0), goals=(2, 2), batch_size=(2, 3))
    with pytest.raises(RuntimeError, match=r"torch.Size\(\[3\]\)"):  # TorchRL's own check of the td's batch
        env.reset(TensorDict({}, batch_size=[3]))
    with pytest.raises(ValueError, match=r"'_reset' must have shape \(2,\) or \(2, 1\).*got \(2, 3\)"):
        env.reset(TensorDict({"_reset": torch.ones(2, 3, dtype=torch.bool)}, batch_size=[2]))
    td["action"] = torch.zeros(2, 2, dtype=torch.int64)
    with pytest.raises(ValueError, match=r"'action' must have shape \(2,\) or \(2, 1\).*got \(2, 2\)"):
        env.step(td)
    td["action"] = torch.zeros(2, 1, dtype=torch.int64)  # [B, 1] is fine
    td["_step"] = torch.ones(2, 4, dtype=torch.bool)
    with pytest.raises(ValueError, match=r"'_step' must have shape.*got \(2, 4\)"):
        env.step(td)
    assert env.state.t.tolist() == [0, 0]  # nothing moved


# --------------------------------------------------------------------------- properties


@st.composite
def maps_and_goal(draw):
    """A random bool grid (2..7 x 2..7) and a free goal cell (x, y)."""
    h = draw(st.integers(2, 7))
    w = draw(st.integers(2, 7))
    density = draw(st.sampled_from([0.0, 0.2, 0.35]))
    cells = draw(st.lists(st.floats(0, 1, exclude_max=True), min_size=h * w, max_size=h * w))
    obs = (torch.tensor(cells) < density).view(h, w)
    free = (~obs).nonzero().tolist()
    assume(len(free) >= 2)
    gy, gx = free[draw(st.integers(0, len(free) - 1))]
    return obs, (gx, gy)


SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


@SETTINGS
@given(
    mg=maps_and_goal(),
    n_actions=st.sampled_from([4, 8]),
    corner_cutting=st.booleans(),
    actions=st.lists(st.integers(0, 7), min_size=1, max_size=40),
    seed=st.integers(0, 1000),
    slip=st.sampled_from([0.0, 0.3]),
)
def test_property_never_in_obstacle_off_grid_or_cutting_corners(mg, n_actions, corner_cutting, actions, seed, slip):
    obs, goal = mg
    h, w = obs.shape
    try:
        env = GridWorldEnv(
            obs, goals=goal, batch_size=3, n_actions=n_actions, corner_cutting=corner_cutting,
            slip_prob=slip, seed=seed, max_steps=10,
        )
    except EndpointError:
        assume(False)
    td = env.reset()
    for a in actions:
        prev = td["position"].clone()
        td["action"] = torch.full((3,), a % n_actions)
        full = env.step(td)
        moved = env.last_moved  # (a reset zeroes it)
        td = env.maybe_reset(step_mdp(full))
        nxt = full["next", "position"]
        x, y = nxt[:, 0], nxt[:, 1]
        assert ((x >= 0) & (x < w) & (y >= 0) & (y < h)).all()
        assert not obs[y, x].any()
        dx, dy = (nxt - prev).T
        assert (dx.abs() <= 1).all() and (dy.abs() <= 1).all()
        if n_actions == 4:
            assert ((dx == 0) | (dy == 0)).all()
        diag = (dx != 0) & (dy != 0)
        if not corner_cutting and diag.any():
            px, py = prev[diag].T
            assert not obs[py, px + dx[diag]].any() and not obs[py + dy[diag], px].any()
        length = torch.where(diag, SQRT2, ((dx != 0) | (dy != 0)).float())
        assert moved.tolist() == pytest.approx(length.tolist())
        assert (td["action_mask"].any(-1)).all()


@SETTINGS
@given(
    h=st.integers(2, 8),
    w=st.integers(2, 8),
    density=st.sampled_from([0.0, 0.15, 0.3]),
    map_seed=st.integers(0, 10_000),
    data=st.data(),
)
def test_property_optimal_path_return_is_minus_its_length(h, w, density, map_seed, data):
    m = GridMap.random(h, w, density, map_seed)
    free = (~m.obstacles).nonzero().tolist()
    assume(len(free) >= 2)
    i = data.draw(st.integers(0, len(free) - 1))
    j = data.draw(st.integers(0, len(free) - 1))
    assume(i != j)
    (sy, sx), (gy, gx) = free[i], free[j]
    try:
        path = planning.shortest_path(m, (sx, sy), (gx, gy))
    except EndpointError:  # unreachable goal
        assume(False)
    env = GridWorldEnv(m, starts=(sx, sy), goals=(gx, gy), reward="octile")
    env.reset()
    dr, dc = action_deltas(8)
    heading = {(int(dc[a]), int(dr[a])): a for a in range(8)}
    ret = 0.0
    for k, ((x0, y0), (x1, y1)) in enumerate(zip(path, path[1:])):
        out = step(env, heading[(x1 - x0, y1 - y0)])
        assert out["position"].tolist() == [[x1, y1]]
        ret += out["reward"].item()
        assert flags(out, "terminated") == [k == len(path) - 2]
    assert ret == pytest.approx(-planning.path_length(path), rel=1e-5, abs=1e-4)


def test_out_of_range_and_non_integer_actions_are_rejected():
    env = GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), starts=(1, 1), goals=(2, 2), batch_size=[2])
    td = env.reset()
    for bad, err in ((torch.tensor([0, -1]), "env 1: action -1"), (torch.tensor([8, 0]), "env 0: action 8")):
        td["action"] = bad
        with pytest.raises(ValueError, match=err):
            env.step(td)
    td["action"] = torch.tensor([0.0, 1.0])
    with pytest.raises(TypeError, match="integer headings"):
        env.step(td)
    env4 = GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), starts=(1, 1), goals=(2, 2), n_actions=4)
    td = env4.reset()
    td["action"] = torch.tensor([4])
    with pytest.raises(ValueError, match=r"\[0, 4\)"):
        env4.step(td)
    assert env4.state.cell.tolist() == [4]  # nothing moved


def test_non_finite_rewards_are_rejected():
    with pytest.raises(ValueError, match="finite"):
        GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2),
                     reward=torch.tensor([0.0, float("nan"), -1.4, -5.0]))
