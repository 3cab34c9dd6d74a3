"""Backtracking over a [B, T] block at once gives what it gives step by step: chains, buffer, counters."""

import pytest
import torch
from torchrl.envs import TransformedEnv

from iql_torch.rl import Backtracking, Bookkeeping, GridWorldEnv

from helpers import MAZE


def _rollout(b, steps, max_steps, seed):
    env = TransformedEnv(GridWorldEnv(MAZE, starts=None, goals=(5, 4), batch_size=[b], max_steps=max_steps,
                                      seed=seed), Bookkeeping())
    torch.manual_seed(seed)
    return env.rollout(steps, break_when_any_done=False)


def _same(a, b):
    assert set(a.keys(True, True)) == set(b.keys(True, True)) and a.batch_size == b.batch_size
    for key in a.keys(True, True):
        x, y = a.get(key), b.get(key)
        assert x.dtype == y.dtype and torch.equal(x, y), key


@pytest.mark.parametrize("seed,chunks", [(0, [60]), (1, [5, 17, 1, 30, 7]), (2, [2, 2, 56])])
def test_a_block_gives_the_chains_and_state_of_single_steps(seed, chunks):
    b, steps = 4, 60
    td = _rollout(b, steps, max_steps=7, seed=seed)
    gen = torch.Generator().manual_seed(seed)
    td.set("learning", torch.rand(b, steps, 1, generator=gen) < 0.8)  # some steps not recorded
    record = torch.tensor([True, False, True, True])
    block, single = Backtracking(b, capacity=7, record=record), Backtracking(b, capacity=7, record=record)
    t0, got, want = 0, [], []
    for n in chunks:
        got.append(block(td[:, t0:t0 + n]))
        want += [single(td[:, t]) for t in range(t0, t0 + n)]
        t0 += n
    got, want = torch.cat(got), torch.cat(want)
    assert got.shape[0] > 10  # episodes ended, some spanning two calls
    _same(got, want)
    for (k, x), (k2, y) in zip(block.state_dict().items(), single.state_dict().items()):
        assert k == k2 and torch.equal(x, y), k


def test_an_episode_over_capacity_is_still_refused_in_a_block():
    td = _rollout(2, 20, max_steps=9, seed=3)
    with pytest.raises(ValueError, match="longer than capacity=3"):
        Backtracking(2, capacity=3)(td)
