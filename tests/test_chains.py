"""Reverse chains as data: Backtracking on collected transitions, the pluggable Q module."""

import pickle

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv

from iql_torch.learn import ALGOS
from iql_torch.rl import (
    Backtracking, Bookkeeping, EpisodeTracking, EpsilonGreedy, GridWorldEnv, QValueActor, StagedExploration, TabularQ,
    make_pipeline, train_torchrl,
)
from iql_torch.train import TrainSettings

from helpers import MAZE

CONTRACT_KEYS = {"episode_id", "env_index", "chain_step"}


def _episodes_by_hand(td):
    """Every ended episode of a [B, T] rollout, rebuilt with plain Python: (env, [t, ...]) in end order."""
    b, t_len = td.shape
    done = td["next", "done"].reshape(b, t_len).tolist()
    out, start = [], [0] * b
    for t in range(t_len):
        for e in range(b):
            if done[e][t]:
                out.append((e, list(range(start[e], t + 1))))
                start[e] = t + 1
    return out


def _random_rollout(b=3, steps=60, max_steps=7, seed=0):
    env = TransformedEnv(GridWorldEnv(MAZE, starts=None, goals=(5, 4), batch_size=[b], max_steps=max_steps,
                                      seed=seed), Bookkeeping())  # "rng" and "moved" in the data too
    torch.manual_seed(seed)
    return env, env.rollout(steps, break_when_any_done=False)


@pytest.mark.parametrize("chunks", [[60], [1] * 60, [4, 13, 1, 30, 12]])
def test_chains_layout_matches_an_independent_reconstruction(chunks):
    env, td = _random_rollout()
    bt = Backtracking(3, capacity=7)
    parts, t0 = [], 0
    for n in chunks:  # [B, T] pieces, and single [B] steps
        piece = td[:, t0:t0 + n] if n > 1 else td[:, t0]
        parts.append(bt(piece))
        t0 += n
    chains = torch.cat(parts)
    assert chains.batch_dims == 1
    assert set(chains.keys(True, True)) == set(td.keys(True, True)) | CONTRACT_KEYS
    for k in CONTRACT_KEYS:
        assert chains[k].dtype == torch.int64 and chains[k].shape == chains.shape
    for k in ("reward", "terminated", "truncated", "done"):
        assert chains["next", k].shape == (chains.shape[0], 1)
    expected = _episodes_by_hand(td)
    assert len(expected) > 5 and any(len(ts) == 7 for _, ts in expected)  # some truncated at the step cap
    ids = chains["episode_id"]
    # contiguous episodes: one run per id
    starts = torch.cat([torch.tensor([True]), ids[1:] != ids[:-1]])
    assert int(starts.sum()) == len(set(ids.tolist())) == len(expected)
    seen = {}  # env -> its chains' (first, end) rows, in output order
    for i, s in enumerate(starts.nonzero().flatten().tolist() + [len(ids)]):
        if i:
            seen.setdefault(int(chains["env_index"][prev]), []).append((prev, s))
        prev = s
    by_env = {}
    for e, ts in expected:
        by_env.setdefault(e, []).append(ts)
    assert sorted(seen) == sorted(by_env)
    for e, runs in seen.items():
        assert len(runs) == len(by_env[e])
        for (a, z), ts in zip(runs, by_env[e]):  # each env's episodes come out in time order
            c = chains[a:z]
            ref = td[e, ts[0]:ts[-1] + 1]
            assert c["chain_step"].tolist() == list(range(len(ts)))
            for key in ("observation", "action", "position", ("next", "observation"), ("next", "reward"),
                        ("next", "terminated"), ("next", "truncated"), "rng"):
                assert torch.equal(c[key], ref[key]), key
            assert bool(c["next", "done"][-1]) and not bool(c["next", "done"][:-1].any())
            assert c["episode_id"].unique().numel() == 1 and int(c["episode_id"][0]) >> 32 == e
    assert bool((chains["next", "truncated"] & ~chains["next", "terminated"]).any())  # truncated ones come out


def test_no_chain_lost_with_multi_step_batches():
    b = 4
    env = GridWorldEnv(MAZE, starts=None, goals=(5, 4), batch_size=[b], max_steps=30, seed=2)
    pipe = make_pipeline(env, "iql", TrainSettings(max_episodes=10**6))
    collector = Collector(pipe.env, pipe.policy, frames_per_batch=4 * b, total_frames=4 * b * 100,
                          auto_register_policy_transforms=False)
    n_chains, n_ended, n_goal, frames = 0, 0, 0, 0
    for td in collector:
        assert td.shape == (b, 4)
        ended = td["next", "done"].squeeze(-1) & td["learning"]  # counted from the collected flags
        n_ended += int(ended.sum())
        n_goal += int((td["next", "terminated"].squeeze(-1) & td["learning"]).sum())
        chains = pipe.backtracking(td)
        n_chains += int((chains["chain_step"] == 0).sum())
        frames += chains.shape[0]
    collector.shutdown()
    assert n_chains == n_ended and n_goal > 10
    assert frames + int(pipe.backtracking.length.sum()) == 4 * b * 100  # every transition is in a chain or pending


def test_partial_chains_survive_a_checkpoint_and_pickling():
    env, td = _random_rollout(steps=40, seed=3)
    ref = Backtracking(3, capacity=7)
    whole = torch.cat([ref(td[:, :18]), ref(td[:, 18:])])
    first = Backtracking(3, capacity=7)
    head = first(td[:, :18])
    assert int(first.length.sum()) > 0  # something is pending at the cut
    state = first.state_dict()
    resumed = Backtracking(3, capacity=7)
    resumed.load_state_dict(state)
    copied = pickle.loads(pickle.dumps(first))
    for bt in (resumed, copied):
        rest = bt(td[:, 18:])
        assert (torch.cat([head, rest]) == whole).all()


def test_backtracking_in_a_transformed_env_says_where_it_goes():
    env = GridWorldEnv(MAZE, starts=(0, 0), goals=(5, 4), batch_size=[2])
    with pytest.raises(TypeError, match="not an env transform.*chains = backtracking"):
        TransformedEnv(env, Backtracking(2, capacity=10))


def test_backtracking_rejects_bad_input():
    with pytest.raises(ValueError, match=r"expected \[2\] or \[2, T\]"):
        Backtracking(2, capacity=5)(TensorDict({"next": {"done": torch.zeros(3, 1, dtype=torch.bool)}}, [3]))
    with pytest.raises(KeyError, match=r"Backtracking needs key \('next', 'done'\)"):
        Backtracking(2, capacity=5)(TensorDict({"observation": torch.zeros(2)}, [2]))
    env, td = _random_rollout(steps=10, max_steps=7)
    with pytest.raises(ValueError, match="longer than capacity=3"):
        Backtracking(3, capacity=3)(td)


class _QNet(nn.Module):
    def __init__(self, n_cells, n_actions):
        super().__init__()
        self.n_cells = n_cells
        self.lin = nn.Linear(2 * n_cells, n_actions)

    def forward(self, observation, goal_cell):
        x = torch.cat([nn.functional.one_hot(observation, self.n_cells),
                       nn.functional.one_hot(goal_cell, self.n_cells)], -1).float()
        return self.lin(x)


def test_a_network_runs_through_make_pipeline_with_staged_exploration_and_chains():
    b = 3
    env = GridWorldEnv(MAZE, starts=(0, 0), goals=(5, 4), batch_size=[b], max_steps=20)
    env.set_seed(0)
    torch.manual_seed(0)
    net = TensorDictModule(_QNet(env.n_cells, env.n_actions), in_keys=["observation", "goal_cell"],
                           out_keys=["action_value"])
    goal = TensorDictModule(lambda g: g[..., 1] * env.width + g[..., 0], in_keys=["goal"], out_keys=["goal_cell"])
    from tensordict.nn import TensorDictSequential
    q = TensorDictSequential(goal, net)
    pipe = make_pipeline(env, "iql", q_module=q, exploration=StagedExploration(batch=b, width=env.width))
    assert pipe.learner is None and pipe.backtracking is not None
    td = pipe.env.rollout(50, pipe.policy, break_when_any_done=False)
    legal = td["action_mask"].gather(-1, td["action"].unsqueeze(-1))
    assert legal.all() and td["action_value"].shape == (b, 50, env.n_actions)
    chains = pipe.backtracking(td)
    assert chains.shape[0] > 0 and "goal_cell" in chains.keys()
    with pytest.raises(TypeError, match="train_torchrl trains a TabularQ"):
        train_torchrl(env, "iql", q_module=net)


def test_torchrl_egreedy_module_plugs_into_the_pipeline():
    from torchrl.modules import EGreedyModule

    env = GridWorldEnv(MAZE, starts=(0, 0), goals=(5, 4), batch_size=[2])
    eg = EGreedyModule(env.full_action_spec, eps_init=0.5, action_mask_key="action_mask")
    pipe = make_pipeline(env, ["sarsa", "iql"], exploration=eg)
    collector = Collector(pipe.env, pipe.policy, frames_per_batch=2, total_frames=2 * 60,
                          auto_register_policy_transforms=False)
    for td in collector:
        pipe.learner.update(td)
        assert td["action_mask"].gather(-1, td["action"].unsqueeze(-1)).all()
    collector.shutdown()
    assert (pipe.q.table != 0).any()


def test_missing_keys_name_the_key_and_the_module():
    env = GridWorldEnv(MAZE, starts=(0, 0), goals=(5, 4), batch_size=[2])
    q = TabularQ.create("cql", env.n_cells, env.n_actions, batch=2)
    td = q(env.reset())
    for m in (StagedExploration(batch=2, width=env.width), EpsilonGreedy(batch=2, width=env.width)):
        name = type(m).__name__
        with pytest.raises(KeyError, match=f"{name} needs key 'rng' \\(written by EpisodeTracking\\): "
                                           "add EpisodeTracking to the env's transforms"):
            m(td.clone())
    with pytest.raises(KeyError, match="needs key 'action_value'"):
        StagedExploration(batch=2, width=env.width)(env.reset())
    tracked = TransformedEnv(env, EpisodeTracking.for_env(env)).reset()
    out = StagedExploration(batch=2, width=env.width)(q(tracked))  # with the tracker it runs
    assert out["action"].shape == (2,)


def test_qvalue_actor_takes_the_batched_action_spec():
    env = GridWorldEnv(MAZE, starts=(0, 0), goals=(5, 4), batch_size=[2])
    q = TabularQ.create("cql", n_cells=env.n_cells, n_actions=8, batch=2)
    q.table[0, 0, 6] = 1.0
    outs = [QValueActor(q, spec=s, action_space="categorical", action_mask_key="action_mask")(env.reset())["action"]
            for s in (env.action_spec, env.full_action_spec, env.action_spec_unbatched)]
    assert all(o.tolist() == [6, 0] for o in outs)


@pytest.mark.slow
def test_train_torchrl_takes_a_starting_table():
    env = GridWorldEnv(torch.zeros(3, 3, dtype=torch.bool), starts=(0, 0), goals=(2, 2), batch_size=[1])
    s = TrainSettings(max_episodes=50)
    a = train_torchrl(env, "iql", s, seed=1)
    b = train_torchrl(env, "iql", s, seed=1, q_module=TabularQ.create("iql", env.n_cells, env.n_actions))
    assert torch.equal(a.q, b.q)


@pytest.mark.slow  # spawned workers import torch and TorchRL: ~20 s on 2 shared cores
def test_multi_sync_collector_chains_all_reach_the_learner():
    from torchrl.collectors import MultiSyncCollector
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    bw = 2
    env = GridWorldEnv(torch.zeros(3, 4, dtype=torch.bool), starts=None, goals=(3, 2), batch_size=[bw], max_steps=6)
    pipe = make_pipeline(env, "iql", TrainSettings(max_episodes=10**6))
    bt = Backtracking(2 * bw, capacity=6)  # both workers' envs: env index w * bw + b
    rb = ReplayBuffer(storage=LazyTensorStorage(10_000))
    collector = MultiSyncCollector([pipe.env, pipe.env], pipe.policy, frames_per_batch=2 * bw * 5,
                                   total_frames=2 * bw * 5 * 6, num_threads=1, auto_register_policy_transforms=False)
    n_ended, frames = 0, 0
    try:
        collector.set_seed(3)  # distinct workers: seeds 3, 4 and 5, 6
        for td in collector:
            assert td["rng"][:, :, 0, 0].tolist() == [[3, 4], [5, 6]]
            assert td.shape == (2, bw, 5)  # workers, envs, steps
            n_ended += int((td["next", "done"].squeeze(-1) & td["learning"]).sum())
            frames += td.numel()
            chains = bt(td)
            if chains.shape[0]:
                rb.extend(chains)
    finally:
        collector.shutdown()
    data = rb[:]
    assert n_ended > 10 and data["episode_id"].unique().numel() == n_ended
    assert len(rb) + int(bt.length.sum()) == frames
    # consistent env indices: within a chain every step starts where the last one ended
    same = data["episode_id"][1:] == data["episode_id"][:-1]
    assert torch.equal(data["next", "observation"][:-1][same], data["observation"][1:][same])


def test_new_modules_pickle():
    from torchrl.modules import EGreedyModule

    env = GridWorldEnv(MAZE, starts=(0, 0), goals=(5, 4), batch_size=[2])
    q = TabularQ.create("cql", n_cells=env.n_cells, n_actions=8, batch=2)
    q.table[1, 0, 6] = 1.0
    actor = QValueActor(q, spec=env.action_spec, action_space="categorical", action_mask_key="action_mask")
    clone = pickle.loads(pickle.dumps(actor))
    assert type(clone) is QValueActor and clone(env.reset())["action"].tolist() == [0, 6]
    pipe = make_pipeline(env, "cql", exploration=EGreedyModule(env.full_action_spec, eps_init=0.0, eps_end=0.0,
                                                               action_mask_key="action_mask"))
    policy = pickle.loads(pickle.dumps(pipe.policy))
    td = pipe.env.reset()
    assert torch.equal(policy(td.clone())["action"], pipe.policy(td.clone())["action"])


def test_backtracking_moves_with_to():
    env, td = _random_rollout(steps=5)
    bt = Backtracking(3, capacity=7)
    bt(td)
    moved = bt.to("meta")
    assert moved.buffer.device == torch.device("meta") and moved.length.device == torch.device("meta")
