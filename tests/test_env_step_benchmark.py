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


def _generic_twin(env_fn):
    """(env, twin): two envs built alike; the twin's step_and_maybe_reset is TorchRL's generic one."""
    from torchrl.envs import EnvBase
    env, twin = env_fn(), env_fn()
    twin._step_and_maybe_reset = lambda td: EnvBase._step_and_maybe_reset(twin, td)
    return env, twin


def _same(a, b):
    assert sorted(map(str, a.keys(True, True))) == sorted(map(str, b.keys(True, True)))
    for k in a.keys(True, True):
        assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), k


def _run_pair(env_fn, B, steps, seed):
    env, twin = _generic_twin(env_fn)
    g = torch.Generator().manual_seed(seed)
    tds = [env.reset(), twin.reset()]
    partial = full = 0
    for i in range(steps):
        action = torch.randint(0, env.n_actions, (B,), generator=g)
        extra = torch.randn(B, 2, generator=g)  # a key of the policy's: zero-filled where an env is reset
        outs = [e.step_and_maybe_reset(td.set("action", action.clone()).set("extra", extra.clone()))
                for e, td in zip((env, twin), tds)]
        (out, nxt), (out_g, nxt_g) = outs
        _same(out, out_g)  # the step's record, its "next" included
        _same(nxt, nxt_g)  # the next root: the reset envs' new episodes, the others' next observation
        for a, b in zip(env.state, twin.state):  # cells, step counts, random streams' counters, goals
            assert torch.equal(a, b)
        done = out["next", "done"].view(-1)
        partial += int(done.any() and not done.all())
        full += int(done.all())
        tds = [nxt, nxt_g]
    return env, twin, partial, full


def test_step_and_maybe_reset_gives_torchrls_generic_outputs():
    # random starts and goals (a reset draws from each env's stream), a wall, a short step cap: partial resets
    obstacles = torch.zeros(5, 5, dtype=torch.bool)
    obstacles[1:4, 2] = True
    B = 16
    _, _, partial, _ = _run_pair(lambda: GridWorldEnv(obstacles, batch_size=B, max_steps=4, seed=3), B, 40, 0)
    assert partial > 10
    # every env ends at once (a step cap of 1): the reset takes the whole batch, the other keys are kept
    _, _, _, full = _run_pair(lambda: GridWorldEnv(obstacles, starts=(0, 0), goals=(4, 4), batch_size=4,
                                                   max_steps=1, seed=1), 4, 5, 1)
    assert full == 5


def test_map_pool_step_and_maybe_reset_gives_torchrls_generic_outputs():
    from iql_torch.rl import MapPoolEnv
    B = 8
    env, twin, partial, _ = _run_pair(lambda: MapPoolEnv("random:6x6:0.2", batch_size=B, max_steps=6, seed=2), B,
                                      30, 2)
    assert partial > 5 and torch.equal(env.map_counter, twin.map_counter)
