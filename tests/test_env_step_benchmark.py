"""benchmarks/env_step.py's plain step does the env's work: the same observations, rewards, flags and resets."""

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from env_step import plain_step, plain_tables  # noqa: E402

from iql_torch.rl import GridWorldEnv  # noqa: E402


def test_plain_step_matches_step_and_maybe_reset():
    torch.set_num_threads(1)
    B, steps = 64, 60
    obstacles = torch.zeros(5, 5, dtype=torch.bool)
    obstacles[1:4, 2] = True  # a wall: bumps and corner cuts
    env = GridWorldEnv(obstacles, starts=(0, 0), goals=(3, 0), batch_size=B, max_steps=12, seed=0)
    tab = plain_tables(env)
    actions = torch.randint(0, env.n_actions, (steps, B), generator=torch.Generator().manual_seed(1))
    td = env.reset()
    cell, t = tab["start"].clone(), torch.zeros(B, dtype=torch.int64)
    ends = torch.zeros(2, dtype=torch.int64)
    for i in range(steps):
        out, td = env.step_and_maybe_reset(td.set("action", actions[i]))
        (obs, pos, goal, mask), reward, term, trunc, done, cell, t = plain_step(tab, cell, t, actions[i])
        nxt = out["next"]
        assert torch.equal(nxt["observation"], obs) and torch.equal(nxt["position"], pos)
        assert torch.equal(nxt["goal"], goal) and torch.equal(nxt["action_mask"], mask)
        assert torch.equal(nxt["reward"], reward)  # bit for bit
        assert torch.equal(nxt["terminated"], term) and torch.equal(nxt["truncated"], trunc)
        assert torch.equal(nxt["done"], done)
        assert torch.equal(td["observation"], cell) and torch.equal(env.state.t, t)  # the auto-reset
        ends += torch.stack((term.sum(), trunc.sum()))
    assert (ends > 0).all(), ends  # episodes reached the goal and hit the step cap (and were reset)
