"""The Gymnasium door (iql_torch.gym): Gymnasium's own env checker, the vector env against
Gymnasium's SyncVectorEnv of single envs, action masks against the map, seeding, and
Stable-Baselines3's DQN learning the optimal path on a shipped map."""

import math
import os

import numpy as np
import pytest
import torch

torch.set_num_threads(1)

_REQUIRE = os.environ.get("IQL_TORCH_REQUIRE_GYM", "").lower() in ("1", "true", "yes")
if not _REQUIRE:
    pytest.importorskip("gymnasium", reason="the optional gymnasium extra: pip install -e '.[gymnasium]'")

import gymnasium  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402
from gymnasium.vector import SyncVectorEnv  # noqa: E402

from iql_torch.gym import GridGymEnv, GridVectorEnv  # noqa: E402
from iql_torch.world import load_shipped, shortest_path_lengths  # noqa: E402

from helpers import MAZE  # noqa: E402

# (dx, dy) of the 8 headings, counter-clockwise from east, y growing downwards (the library's numbering)
DIRECTIONS_8 = [(1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1), (0, 1), (1, 1)]


@pytest.mark.parametrize("observation", ["xy", "cell"])
@pytest.mark.parametrize("start", [None, (0, 0)])
def test_gymnasium_env_checker_passes(observation, start):
    env = GridGymEnv(MAZE, start=start, goal=(5, 4), observation=observation)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs) and info["action_mask"].dtype == np.bool_


def _legal(blocked: torch.Tensor, x: int, y: int) -> list[bool]:
    """Headings that change cell, worked out from the map: inside, free, no corner cut."""
    h, w = blocked.shape
    out = []
    for dx, dy in DIRECTIONS_8:
        nx, ny = x + dx, y + dy
        ok = 0 <= nx < w and 0 <= ny < h and not blocked[ny, nx]
        if ok and dx and dy:
            ok = not blocked[y, nx] and not blocked[ny, x]
        out.append(bool(ok))
    return out


def test_action_masks_are_the_maps_legal_moves_along_a_random_walk():
    env = GridGymEnv(MAZE, start=None, goal=(5, 4), observation="xy")
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=3)
    for _ in range(200):
        x, y = int(obs[0]), int(obs[1])
        assert info["action_mask"].tolist() == _legal(MAZE, x, y) == env.action_masks().tolist()
        obs, _, term, trunc, info = env.step(int(rng.integers(8)))
        if term or trunc:
            obs, info = env.reset()


def test_a_step_moves_as_the_heading_says_and_pays_its_length():
    for a, (dx, dy) in enumerate(DIRECTIONS_8):
        env = GridGymEnv(torch.zeros(4, 4, dtype=torch.bool), start=(1, 1), goal=(3, 3))
        env.reset(seed=0)
        obs, r, term, trunc, _ = env.step(a)
        assert obs[:2].tolist() == [1 + dx, 1 + dy] and obs[2:].tolist() == [3, 3]
        assert r == pytest.approx(-math.hypot(dx, dy), rel=1e-6) and not term and not trunc


def test_reset_seed_repeats_random_starts_and_other_seeds_differ():
    env = GridGymEnv(MAZE, start=None, goal=(5, 4), observation="cell")
    first = [env.reset(seed=11)[0]] + [env.reset()[0] for _ in range(9)]
    again = [env.reset(seed=11)[0]] + [env.reset()[0] for _ in range(9)]
    other = [env.reset(seed=12)[0]] + [env.reset()[0] for _ in range(9)]
    assert first == again and first != other


def test_the_vector_env_steps_as_gymnasiums_sync_vector_env_of_single_envs():
    starts = [(0, 0), (2, 0), (0, 4)]
    goal = (5, 4)
    ours = GridVectorEnv(MAZE, num_envs=3, start=starts, goal=goal, max_steps=12)
    ref = SyncVectorEnv([lambda s=s: GridGymEnv(MAZE, start=s, goal=goal, max_steps=12) for s in starts],
                        autoreset_mode=gymnasium.vector.AutoresetMode.NEXT_STEP)
    o1, i1 = ours.reset(seed=0)
    o2, i2 = ref.reset(seed=0)
    assert np.array_equal(o1, o2) and np.array_equal(i1["action_mask"], i2["action_mask"])
    rng = np.random.default_rng(1)
    ends = 0
    for _ in range(60):
        a = rng.integers(8, size=3)
        got, want = ours.step(a), ref.step(a)
        for g, w in zip(got[:4], want[:4]):
            assert np.array_equal(g, w)
        assert np.array_equal(got[4]["action_mask"], want[4]["action_mask"])
        ends += int((got[2] | got[3]).sum())
    assert ends >= 3  # the step cap of 12 ended episodes, so autoresets were compared too
    ref.close()


def test_bad_arguments_are_refused_with_a_message():
    with pytest.raises(ValueError, match="observation must be one of"):
        GridGymEnv(MAZE, goal=(5, 4), observation="pixels")
    with pytest.raises(ValueError, match="render_mode"):
        GridGymEnv(MAZE, goal=(5, 4), render_mode="human")
    with pytest.raises(ValueError, match="num_envs must be a positive int"):
        GridVectorEnv(MAZE, num_envs=0, goal=(5, 4))


@pytest.mark.slow  # about 25 s on one core
def test_stable_baselines3_dqn_learns_the_optimal_path_on_a_shipped_map():
    if not _REQUIRE:
        pytest.importorskip("stable_baselines3", reason="the test extra: pip install -e '.[gymnasium,test-gym]'")
    from stable_baselines3 import DQN

    grid, _ = load_shipped("empty-8-8")
    start, goal = (0, 0), (7, 5)
    env = GridGymEnv(grid, start=start, goal=goal, observation="cell", max_steps=64)
    model = DQN("MlpPolicy", env, learning_rate=1e-3, buffer_size=20_000, learning_starts=500, batch_size=64,
                gamma=0.99, target_update_interval=250, train_freq=1, exploration_fraction=0.4, exploration_final_eps=0.05,
                policy_kwargs=dict(net_arch=[64]), seed=0, device="cpu")
    model.learn(total_timesteps=8000)
    obs, _ = env.reset()
    length, term, trunc = 0.0, False, False
    while not (term or trunc):
        action, _ = model.predict(obs, deterministic=True)
        obs, r, term, trunc, _ = env.step(int(action))
        length -= r
    optimum = float(shortest_path_lengths(grid, [start], [goal])[0])
    assert term and length == pytest.approx(optimum, abs=1e-4)  # 2 + 5 sqrt 2, by the exact planner
